//! The `cinder` command line: train, evaluate, inspect and export agents; list and check
//! environments; plot learning curves; run benchmarks.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use clap::{Parser, Subcommand, ValueEnum};
use serde_json::json;

use cinder::Error;
use cinder::agent::{self, ALGORITHMS};
use cinder::bench::Operands;
use cinder::config::{Backend, MAX_EVAL_EPISODES, Preset};
use cinder::env::{self, golden, make_from_spec};
use cinder::plot::{self, CurveKind, PlotOptions};
use cinder::train::resume::RunSettings;
use cinder::train::{OnNan, TrainConfig, Trainer, evaluate};

#[derive(Parser)]
#[command(
    name = "cinder",
    version,
    about = "Deep reinforcement learning on Burn, CPU-first"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train an agent (default: DQN on CartPole-v1 with its preset) and write metrics.csv and
    /// model.safetensors to the run directory.
    Train {
        /// Algorithm id (default dqn; taken from --preset when given).
        #[arg(long)]
        algo: Option<String>,
        /// Environment id (default CartPole-v1; overrides the preset's env when given);
        /// `gym:<id>` for any Gymnasium env (feature `gymnasium`).
        #[arg(long)]
        env: Option<String>,
        /// The env's keyword arguments as a JSON object, e.g. '{"ctrl_cost_weight": 0.1}'
        /// (replaces the preset's env_kwargs).
        #[arg(long)]
        env_kwargs: Option<String>,
        /// Keep only these observation components, e.g. 0,1,2,3,4,5,6,7 (replaces the
        /// preset's mask).
        #[arg(long, value_delimiter = ',')]
        mask: Option<Vec<usize>>,
        /// A preset TOML file (default: the embedded preset for algo and env, if any).
        #[arg(long)]
        preset: Option<PathBuf>,
        /// Env steps to train (overrides the preset).
        #[arg(long)]
        steps: Option<u64>,
        /// Seed (overrides the preset's agent seed).
        #[arg(long)]
        seed: Option<u64>,
        /// Run directory (default: runs/<algo>-<env>-s<seed>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// CPU backend (default flex).
        #[arg(long)]
        backend: Option<String>,
        /// Evaluate every N steps (overrides the preset; 0 = only at the end).
        #[arg(long)]
        eval_freq: Option<u64>,
        /// Present the last L (observation, previous action) pairs as the observation
        /// (HistoryWindow; the frame-stack input for POMDPs).
        #[arg(long)]
        window: Option<usize>,
        /// Demonstrations for behaviour cloning (`cinder record`; sets the agent's `demos`).
        #[arg(long)]
        demos: Option<PathBuf>,
        /// Hide the progress bar.
        #[arg(long)]
        no_progress: bool,
        /// Write a resumable checkpoint every N env steps (0: only when stopped by Ctrl-C or
        /// SIGTERM; default 10000, or the preset's).
        #[arg(long)]
        checkpoint_freq: Option<u64>,
        /// Include the replay buffer in checkpoints (replay.safetensors): a resumed run is then
        /// bit-identical to an uninterrupted one.
        #[arg(long)]
        save_replay: bool,
        /// Replace an earlier run in the run directory.
        #[arg(long)]
        overwrite: bool,
        /// What a NaN or infinite loss does: stop the run (after writing diverged.safetensors)
        /// or skip that update and count it.
        #[arg(long, value_enum)]
        on_nan: Option<NanChoice>,
        /// Continue the run in this directory from its last checkpoint; its settings are in the
        /// directory, so no other option is needed.
        #[arg(long, conflicts_with_all = [
            "algo", "env", "env_kwargs", "mask", "preset", "steps", "seed", "out", "backend",
            "eval_freq", "window", "demos", "checkpoint_freq", "save_replay", "overwrite",
            "on_nan",
        ])]
        resume: Option<PathBuf>,
    },
    /// Evaluate a checkpoint on its env; prints one JSON line.
    Eval {
        /// The checkpoint.
        checkpoint: PathBuf,
        /// Episodes to run.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Seed of the first episode (episode i uses seed + i).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Sample actions instead of taking the deterministic one.
        #[arg(long)]
        stochastic: bool,
        /// CPU backend.
        #[arg(long, default_value = "flex")]
        backend: String,
    },
    /// Roll out a checkpoint on its env and write the transitions as demonstrations (for
    /// `train --algo bc`); prints one JSON line.
    Record {
        /// The demonstrator's checkpoint.
        checkpoint: PathBuf,
        /// Episodes to record.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Seed of the first episode (episode i uses seed + i).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Sample actions instead of taking the deterministic one.
        #[arg(long)]
        stochastic: bool,
        /// Output file (.safetensors).
        #[arg(long)]
        out: PathBuf,
        /// CPU backend.
        #[arg(long, default_value = "flex")]
        backend: String,
    },
    /// The deterministic action of a checkpoint for one observation; prints one JSON line.
    Act {
        /// The checkpoint.
        checkpoint: PathBuf,
        /// The observation, comma-separated.
        #[arg(long, allow_hyphen_values = true)]
        obs: String,
        /// CPU backend.
        #[arg(long, default_value = "flex")]
        backend: String,
    },
    /// Rewrite a checkpoint (e.g. in PyTorch's layout for torch.nn.Linear).
    Export {
        /// The checkpoint.
        checkpoint: PathBuf,
        /// Transpose Linear weights to PyTorch's [out, in].
        #[arg(long)]
        torch_layout: bool,
        /// Output file.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// List the registered environments with their spaces.
    Envs {
        /// One JSON object per line.
        #[arg(long)]
        json: bool,
    },
    /// List the algorithm ids.
    Algos,
    /// Replay Gymnasium reference traces against our envs; one JSON line per file, exit 1 on
    /// any mismatch.
    CheckEnv {
        /// Trace files (trajectory or transition-table format).
        #[arg(required = true)]
        traces: Vec<PathBuf>,
    },
    /// Plot learning curves (return vs env steps) of one or more runs' metrics.csv.
    Plot {
        /// metrics.csv files.
        #[arg(required = true)]
        metrics: Vec<PathBuf>,
        /// Output image (.svg or .png).
        #[arg(short, long)]
        output: PathBuf,
        /// Chart title.
        #[arg(long, default_value = "learning curve")]
        title: String,
        /// Which rows to draw.
        #[arg(long, value_enum, default_value_t = Kind::Auto)]
        kind: Kind,
        /// Trailing-mean window for training returns, in episodes.
        #[arg(long, default_value_t = 10)]
        smooth: usize,
        /// Legend labels, one per file (default: the run directory's name).
        #[arg(long)]
        label: Vec<String>,
        /// Draw a dashed reference line at this return.
        #[arg(long, allow_hyphen_values = true)]
        reference: Option<f64>,
        /// Legend label of the reference line.
        #[arg(long, default_value = "target")]
        reference_label: String,
    },
    /// Benchmarks that print figures.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Env steps per second with random actions, for every registered env.
    Envs {
        /// Steps per env.
        #[arg(long, default_value_t = 1_000_000)]
        steps: u64,
        /// Instead: the Gymnasium bridge's cost per step on gym:Pendulum-v1 and
        /// gym:HalfCheetah-v5 against the same loop in Python (feature `gymnasium`).
        #[arg(long)]
        gym: bool,
    },
    /// MLP training step and batch-1 inference on both CPU backends (DQN's and DDPG's sizes),
    /// then the raw matrix product on the shapes the updates spend their time in (forward
    /// and both backward layouts), in GFLOP/s.
    Backends {
        /// Steps per timed block.
        #[arg(long, default_value_t = 300)]
        steps: usize,
    },
    /// Milliseconds per learning step of the off-policy presets (TD3, SAC, μLV-Rep, Diff-SR,
    /// CTRL-SR, SPEDER), in one run so they compare as ratios.
    Updates {
        /// Timed steps per agent (after a 1,000-step warm-up).
        #[arg(long, default_value_t = 500)]
        steps: u64,
        /// Only the cases whose label contains this text (e.g. `diffsr`). The μLV-Rep cases
        /// over long windows (L = 33, 65, 128; up to seconds per step) run only when the text
        /// names them, e.g. `--only window_len` or `--only "window_len = 65"`.
        #[arg(long)]
        only: Option<String>,
    },
    /// Replay storage of history windows, flat against token by token: MB, µs per push and
    /// per sampled batch, on the memory tasks' windows and a frame stack.
    Replay {
        /// Transitions stored per case.
        #[arg(long, default_value_t = 100_000)]
        transitions: usize,
        /// Rows per sampled batch.
        #[arg(long, default_value_t = 128)]
        batch: usize,
    },
    /// How cost grows: ms per gradient step of DQN and TD3 against batch size and hidden
    /// width (64…1024) and of μLV-Rep against window length (4…128), each beside its GEMM
    /// floor (the step's matrix-product FLOPs at the peak rate measured in the same run).
    Scaling {
        /// Timed learning steps per DQN/TD3 point (after a 500-step warm-up).
        #[arg(long, default_value_t = 100)]
        steps: u64,
        /// Timed learning steps per μLV-Rep window length.
        #[arg(long, default_value_t = 20)]
        window_steps: u64,
        /// Also draw scaling-batch.svg, scaling-width.svg and scaling-window.svg here.
        #[arg(long)]
        plot_dir: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum NanChoice {
    Stop,
    Continue,
}

#[derive(Clone, Copy, ValueEnum)]
enum Kind {
    Auto,
    Eval,
    Train,
}

fn main() -> ExitCode {
    keep_freed_memory();
    let cli = Cli::parse();
    match run(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(EXIT_ERROR)
        }
    }
}

/// glibc hands freed memory back to the OS eagerly (a 128 KiB trim threshold that adapts
/// per arena), so the few-hundred-KiB tensors of every update are page-faulted and zeroed
/// anew; measured here as 0.5–2.5 s of system time per 1000 DDPG updates. Keeping the heap
/// removes that. The library does not do this: allocation policy is the program's choice.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    unsafe extern "C" {
        fn mallopt(param: i32, value: i32) -> i32;
    }
    const M_TRIM_THRESHOLD: i32 = -1;
    const M_TOP_PAD: i32 = -2;
    const M_MMAP_THRESHOLD: i32 = -3;
    // SAFETY: mallopt only changes allocator tunables; it is called before any thread starts.
    unsafe {
        mallopt(M_MMAP_THRESHOLD, 32 << 20);
        mallopt(M_TRIM_THRESHOLD, 1 << 30);
        mallopt(M_TOP_PAD, 64 << 20);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}

fn backend(name: &str) -> Result<Backend, Error> {
    Ok(name.parse::<Backend>()?)
}

fn run(command: Command) -> Result<ExitCode, Error> {
    match command {
        Command::Train {
            algo,
            env,
            env_kwargs,
            mask,
            preset,
            steps,
            seed,
            out,
            backend: backend_name,
            eval_freq,
            window,
            demos,
            no_progress,
            checkpoint_freq,
            save_replay,
            overwrite,
            on_nan,
            resume,
        } => {
            let settings = match &resume {
                Some(dir) => RunSettings::read(dir)?,
                None => {
                    let options = TrainOptions {
                        algo,
                        env,
                        env_kwargs: env_kwargs
                            .map(|text| cinder::config::kwargs_from_json(&text))
                            .transpose()?,
                        mask,
                        preset,
                        steps,
                        seed,
                        backend: backend_name.unwrap_or_else(|| "flex".into()),
                        eval_freq,
                        window,
                        demos,
                        checkpoint_freq,
                        save_replay,
                        on_nan,
                    };
                    resolve_run(options)?
                }
            };
            let out = match &resume {
                Some(dir) => dir.clone(),
                None => out.unwrap_or_else(|| {
                    PathBuf::from("runs").join(format!(
                        "{}-{}-s{}",
                        settings.algo,
                        settings.env.replace([':', '/'], "-"),
                        settings.seed
                    ))
                }),
            };
            let device = backend(&settings.backend)?.device();
            let mut environment = make_from_spec(&settings.env_spec()?)?;
            let mut agent = agent::build(
                &settings.algo,
                &settings.agent,
                Some(settings.seed),
                environment.as_ref(),
                &device,
            )?;
            // Before anything is written: a bad `[train]` value leaves no run directory.
            settings.train.validate()?;
            if resume.is_none() {
                let existing = cinder::train::resume::run_files(&out);
                if !existing.is_empty() {
                    if !overwrite {
                        return Err(cinder::config::ConfigError::Invalid {
                            field: "out".into(),
                            message: format!(
                                "{} already holds a run ({}); pass --overwrite to replace it or \
                                 `--resume {}` to continue it",
                                out.display(),
                                existing
                                    .iter()
                                    .filter_map(|p| p.file_name())
                                    .map(|n| n.to_string_lossy().into_owned())
                                    .collect::<Vec<_>>()
                                    .join(", "),
                                out.display()
                            ),
                        }
                        .into());
                    }
                    cinder::train::resume::remove_run_files(&out)?;
                }
                settings.write(&out)?;
            }
            let mut train = settings.train.clone();
            train.progress = !no_progress;
            let stop = stop_on_signals();
            let mut trainer = Trainer::new(train).run_dir(&out);
            if let Some(flag) = stop {
                trainer = trainer.stop_flag(flag);
            }
            let outcome = match resume {
                Some(_) => trainer.resume(agent.as_mut(), environment.as_mut()),
                None => trainer.run(agent.as_mut(), environment.as_mut()),
            };
            let report = match outcome {
                Ok(report) => report,
                Err(e @ Error::Interrupted { .. }) => {
                    // Keep the current policy beside the resumable checkpoint.
                    agent.save(&out.join(cinder::train::FINAL_CHECKPOINT))?;
                    eprintln!("{e}");
                    return Ok(ExitCode::from(EXIT_INTERRUPTED));
                }
                Err(e) => return Err(e),
            };
            let eval = report.final_eval.as_ref();
            println!(
                "{}",
                json!({
                    "algo": settings.algo,
                    "env": settings.env,
                    "seed": settings.seed,
                    "backend": settings.backend,
                    "steps": report.steps,
                    "episodes": report.episodes,
                    "wall_time_s": report.wall_time_s,
                    "steps_per_s": report.steps_per_s,
                    "eval_mean": eval.map(|e| e.mean),
                    "eval_std": eval.map(|e| e.std),
                    "best_eval_mean": report.best_eval.as_ref().map(|e| e.mean),
                    "skipped_updates": report.skipped_updates,
                    "checkpoint": out.join(cinder::train::FINAL_CHECKPOINT),
                    "best_checkpoint": out.join(cinder::train::BEST_CHECKPOINT),
                    "metrics": out.join("metrics.csv"),
                })
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Eval {
            checkpoint,
            episodes,
            seed,
            stochastic,
            backend: backend_name,
        } => {
            if !(1..=MAX_EVAL_EPISODES).contains(&episodes) {
                return Err(cinder::config::ConfigError::Invalid {
                    field: "episodes".into(),
                    message: format!("{episodes} is not in 1..={MAX_EVAL_EPISODES}"),
                }
                .into());
            }
            let device = backend(&backend_name)?.device();
            let mut agent = agent::load(&checkpoint, &device)?;
            // The checkpoint's env spec, as the loaded agent read it.
            let spec = agent.info().env.clone();
            let mut environment = make_from_spec(&spec)?;
            let result = evaluate(
                agent.as_mut(),
                environment.as_mut(),
                episodes,
                seed,
                !stochastic,
            )?;
            println!(
                "{}",
                json!({
                    "env": spec.id,
                    "algo": agent.algorithm(),
                    "episodes": episodes,
                    "mean": result.mean,
                    "std": result.std,
                    "mean_length": result.mean_length(),
                    "deterministic": !stochastic,
                    "seed": seed,
                })
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Record {
            checkpoint,
            episodes,
            seed,
            stochastic,
            out,
            backend: backend_name,
        } => {
            if !(1..=MAX_EVAL_EPISODES).contains(&episodes) {
                return Err(cinder::config::ConfigError::Invalid {
                    field: "episodes".into(),
                    message: format!("{episodes} is not in 1..={MAX_EVAL_EPISODES}"),
                }
                .into());
            }
            let device = backend(&backend_name)?.device();
            let mut agent = agent::load(&checkpoint, &device)?;
            // The checkpoint's env spec, as the loaded agent read it.
            let spec = agent.info().env.clone();
            let mut environment = make_from_spec(&spec)?;
            let demos = cinder::data::Demonstrations::record(
                agent.as_mut(),
                environment.as_mut(),
                episodes,
                seed,
                stochastic,
            )?;
            demos.write(&out)?;
            let returns = demos.episode_returns();
            println!(
                "{}",
                json!({
                    "written": out,
                    "env": spec.id,
                    "algo": agent.algorithm(),
                    "episodes": episodes,
                    "transitions": demos.len(),
                    "return_mean": returns.iter().sum::<f64>() / returns.len().max(1) as f64,
                })
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Act {
            checkpoint,
            obs,
            backend: backend_name,
        } => {
            let device = backend(&backend_name)?.device();
            let mut agent = agent::load(&checkpoint, &device)?;
            let observation = cinder::config::parse_floats(&obs, "obs")?;
            let info = agent.inspect(&observation)?;
            println!("{}", serde_json::to_string(&info).expect("serialisable"));
            Ok(ExitCode::SUCCESS)
        }
        Command::Export {
            checkpoint,
            torch_layout,
            output,
        } => {
            let same_file = match (checkpoint.canonicalize(), output.canonicalize()) {
                (Ok(a), Ok(b)) => a == b,
                _ => false,
            };
            if same_file && torch_layout {
                return Err(cinder::config::ConfigError::Invalid {
                    field: "output".into(),
                    message: format!(
                        "{} is the checkpoint itself: a PyTorch-layout export cannot be loaded \
                         back by cinder, so it must not replace the original; choose another -o",
                        output.display()
                    ),
                }
                .into());
            }
            let agent = agent::load(&checkpoint, &Backend::default().device())?;
            if torch_layout {
                agent.save_torch_layout(&output)?;
            } else {
                agent.save(&output)?;
            }
            println!(
                "{}",
                json!({ "written": output, "torch_layout": torch_layout })
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Envs { json } => {
            for info in env::registered() {
                if json {
                    println!("{}", serde_json::to_string(&info).expect("serialisable"));
                } else {
                    println!(
                        "{:<28} obs {:<40} act {:<24} limit {:>4}{}",
                        info.id,
                        info.observation_space.to_string(),
                        info.action_space.to_string(),
                        info.max_episode_steps,
                        info.reward_threshold
                            .map(|t| format!("  solved at {t}"))
                            .unwrap_or_default()
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Algos => {
            for a in ALGORITHMS {
                println!("{a}");
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::CheckEnv { traces } => {
            let (mut mismatch, mut unreadable) = (false, false);
            for path in &traces {
                match golden::check_file(path) {
                    Ok(report) => {
                        mismatch |= !report.passed();
                        println!("{}", serde_json::to_string(&report).expect("serialisable"));
                    }
                    Err(e) => {
                        unreadable = true;
                        println!("{}", json!({ "file": path, "error": e.to_string() }));
                    }
                }
            }
            Ok(if unreadable {
                ExitCode::from(EXIT_UNREADABLE_TRACE)
            } else if mismatch {
                ExitCode::from(EXIT_MISMATCH)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Plot {
            metrics,
            output,
            title,
            kind,
            smooth,
            label,
            reference,
            reference_label,
        } => {
            let kind = match kind {
                Kind::Auto => CurveKind::Auto,
                Kind::Eval => CurveKind::Eval,
                Kind::Train => CurveKind::Train,
            };
            let series = metrics
                .iter()
                .enumerate()
                .map(|(i, path)| {
                    let name = label.get(i).cloned().unwrap_or_else(|| run_name(path));
                    plot::series_from_metrics(path, &name, kind, smooth)
                })
                .collect::<Result<Vec<_>, _>>()?;
            let options = PlotOptions {
                title,
                reference: reference.map(|y| (y, reference_label)),
                ..PlotOptions::default()
            };
            plot::plot(&series, &output, &options)?;
            println!("{}", json!({ "written": output, "series": series.len() }));
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { what } => match what {
            BenchCommand::Backends { steps } => {
                for (widths, batch) in [
                    (&[4usize, 256, 256, 2][..], 64),
                    (&[4, 400, 300, 1][..], 256),
                ] {
                    for b in [Backend::Flex, Backend::Ndarray] {
                        let r = cinder::bench::bench_backend(b, widths, batch, steps);
                        println!("{}", serde_json::to_string(&r).expect("serialisable"));
                    }
                }
                // The raw product on the shapes the updates spend their time in, in the three
                // layouts a linear layer's forward and backward passes use.
                let device = Backend::Flex.device();
                for (case, shape) in cinder::bench::kernel_cases() {
                    let flop = 2.0 * shape.iter().product::<usize>() as f64;
                    // About 0.2 GFLOP per block, at least 3 products.
                    let reps = ((2e8 / flop) as usize).clamp(3, steps.max(3));
                    for operands in [Operands::Nn, Operands::Nt, Operands::Tn] {
                        let r = cinder::bench::bench_kernel(case, operands, shape, reps, &device);
                        println!("{}", serde_json::to_string(&r).expect("serialisable"));
                    }
                }
                Ok(ExitCode::SUCCESS)
            }
            BenchCommand::Updates { steps, only } => {
                let device = Backend::Flex.device();
                // Diff-SR with the starting sizes, beside the preset's smaller ones.
                let diffsr_large: toml::Table = toml::from_str(
                    "feature_dim = 256\nscore_hidden = [512]\nreward_hidden = 256\n\
                     critic_fourier = 256\ncritic_hidden = [256]\npsi_hidden = [256, 256]",
                )
                .expect("valid TOML");
                // The same with ψ one hidden layer deep, as the authors' agent
                // (tests/peers/diffsr_authors_per_update.py times theirs).
                let mut diffsr_authors = diffsr_large.clone();
                diffsr_authors.insert(
                    "psi_hidden".into(),
                    toml::Value::Array(vec![toml::Value::Integer(256)]),
                );
                // μLV-Rep with the critic training the representation (one joint step).
                let joint: toml::Table =
                    toml::from_str("critic_trains_representation = true").expect("valid TOML");
                // μLV-Rep's transformer over longer windows (the memory tasks' L).
                let window = |len: usize| -> toml::Table {
                    toml::from_str(&format!("window_len = {len}")).expect("valid TOML")
                };
                let cases = [
                    ("td3-Pendulum-v1", toml::Table::new()),
                    ("td3-PendulumNoVel-v1", toml::Table::new()),
                    ("sac-Pendulum-v1", toml::Table::new()),
                    ("mulvrep-PendulumNoVel-v1", toml::Table::new()),
                    ("mulvrep-PendulumNoVel-v1", joint),
                    ("diffsr-Pendulum-v1", toml::Table::new()),
                    ("ctrlsr-Pendulum-v1", toml::Table::new()),
                    ("speder-Pendulum-v1", toml::Table::new()),
                    ("diffsr-Pendulum-v1", diffsr_large),
                    ("diffsr-Pendulum-v1", diffsr_authors),
                    ("mulvrep-PendulumNoVel-v1", window(33)),
                    ("mulvrep-PendulumNoVel-v1", window(65)),
                    ("mulvrep-PendulumNoVel-v1", window(128)),
                ];
                for (name, overrides) in cases {
                    let (algo, env) = name.split_once('-').expect("preset names are algo-env");
                    let preset = cinder::config::Preset::embedded(algo, env)?;
                    let label = if overrides.is_empty() {
                        name.to_string()
                    } else {
                        format!(
                            "{name} + {}",
                            toml::to_string(&overrides)
                                .unwrap_or_default()
                                .replace('\n', " ")
                        )
                    };
                    let long_window = label.contains("window_len");
                    let text = only.as_deref().unwrap_or("");
                    if !label.contains(text) || (long_window && !text.contains("window_len")) {
                        continue;
                    }
                    let r = cinder::bench::bench_updates(
                        &label, &preset, &overrides, 1_000, steps, &device,
                    )?;
                    println!("{}", serde_json::to_string(&r).expect("serialisable"));
                }
                Ok(ExitCode::SUCCESS)
            }
            BenchCommand::Scaling {
                steps,
                window_steps,
                plot_dir,
            } => {
                let points = cinder::bench::bench_scaling(
                    &[64, 128, 256, 512, 1024],
                    &[4, 8, 16, 33, 65, 128],
                    steps,
                    window_steps,
                    &Backend::Flex.device(),
                )?;
                for p in &points {
                    println!("{}", serde_json::to_string(p).expect("serialisable"));
                }
                if let Some(dir) = plot_dir {
                    plot_scaling(&points, &dir)?;
                }
                Ok(ExitCode::SUCCESS)
            }
            BenchCommand::Replay { transitions, batch } => {
                for (env, window_len) in [
                    ("CountRecallEasy-v0", 52),
                    ("RepeatPreviousHard-v0", 65),
                    ("TMazePassive-v0", 51),
                    ("PendulumNoVel-v1", 4),
                ] {
                    let result =
                        cinder::bench::bench_replay(env, window_len, transitions, batch, 2_000)?;
                    println!("{}", serde_json::to_string(&result).expect("serialisable"));
                }
                Ok(ExitCode::SUCCESS)
            }
            BenchCommand::Envs { steps, gym: true } => bench_gym_bridge(steps),
            BenchCommand::Envs { steps, gym: false } => {
                for result in cinder::bench::bench_all_envs(steps, 0)? {
                    println!("{}", serde_json::to_string(&result).expect("serialisable"));
                }
                Ok(ExitCode::SUCCESS)
            }
        },
    }
}

/// One picture per scan of `cinder bench scaling`: each case's measured cost (CPU ms where
/// measured) and its GEMM floor.
fn plot_scaling(points: &[cinder::bench::ScalingPoint], dir: &Path) -> Result<(), Error> {
    for (scan, x_label) in [
        ("batch", "batch size"),
        ("width", "hidden width (both layers)"),
        ("window", "window length L"),
    ] {
        let mut cases: Vec<&str> = Vec::new();
        for p in points.iter().filter(|p| p.scan == scan) {
            if !cases.contains(&p.case.as_str()) {
                cases.push(&p.case);
            }
        }
        let mut series = Vec::new();
        for case in cases {
            let of_case = || {
                points
                    .iter()
                    .filter(move |p| p.scan == scan && p.case == case)
            };
            series.push(plot::Series {
                label: format!("{case}: measured"),
                points: of_case()
                    .map(|p| (p.x, p.cpu_ms_per_step.unwrap_or(p.ms_per_step)))
                    .collect(),
            });
            series.push(plot::Series {
                label: format!("{case}: GEMM floor"),
                points: of_case().map(|p| (p.x, p.floor_ms)).collect(),
            });
        }
        if series.is_empty() {
            continue;
        }
        let options = PlotOptions {
            title: format!("cost per gradient step against {x_label}"),
            x_label: x_label.into(),
            y_label: "CPU ms per learning step".into(),
            ..PlotOptions::default()
        };
        plot::plot(&series, &dir.join(format!("scaling-{scan}.svg")), &options)?;
    }
    Ok(())
}

/// `cinder bench envs --gym`: one JSON line per env.
#[cfg(feature = "gymnasium")]
fn bench_gym_bridge(steps: u64) -> Result<ExitCode, Error> {
    for id in ["Pendulum-v1", "HalfCheetah-v5"] {
        let result = cinder::bench::bench_gym_bridge(id, steps, 0)?;
        println!("{}", serde_json::to_string(&result).expect("serialisable"));
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(feature = "gymnasium"))]
fn bench_gym_bridge(_steps: u64) -> Result<ExitCode, Error> {
    Err(env::EnvError::NeedsFeature {
        env: "gym:Pendulum-v1".into(),
        feature: "gymnasium",
    }
    .into())
}

/// The `train` options that choose a run (everything but where it goes).
struct TrainOptions {
    algo: Option<String>,
    env: Option<String>,
    env_kwargs: Option<toml::Table>,
    mask: Option<Vec<usize>>,
    preset: Option<PathBuf>,
    steps: Option<u64>,
    seed: Option<u64>,
    backend: String,
    eval_freq: Option<u64>,
    window: Option<usize>,
    demos: Option<PathBuf>,
    checkpoint_freq: Option<u64>,
    save_replay: bool,
    on_nan: Option<NanChoice>,
}

/// Default checkpoint interval of `cinder train`, in env steps.
const DEFAULT_CHECKPOINT_FREQ: u64 = 10_000;

/// The run's settings from the preset (given, embedded or defaults) and the overrides.
fn resolve_run(o: TrainOptions) -> Result<RunSettings, Error> {
    backend(&o.backend)?;
    let preset = match o.preset {
        Some(path) => {
            let mut p = Preset::from_file(&path)?;
            if let Some(a) = o.algo.filter(|a| *a != p.algo) {
                return Err(cinder::config::ConfigError::Invalid {
                    field: "algo".into(),
                    message: format!("--algo {a} contradicts the preset's algo {}", p.algo),
                }
                .into());
            }
            if let Some(e) = o.env.filter(|e| *e != p.env) {
                // The preset's kwargs and mask were for its own env.
                if !p.env_kwargs.is_empty() || p.mask.is_some() {
                    eprintln!(
                        "note: --env {e} replaces the preset's {}; its env_kwargs and mask are dropped",
                        p.env
                    );
                    p.env_kwargs.clear();
                    p.mask = None;
                }
                p.env = e;
            }
            p
        }
        None => {
            let algo = o.algo.unwrap_or_else(|| "dqn".into());
            let env = o.env.unwrap_or_else(|| "CartPole-v1".into());
            match Preset::embedded(&algo, &env) {
                Ok(p) => p,
                Err(cinder::config::ConfigError::NoPreset { .. }) => {
                    eprintln!("note: no preset for {algo} on {env}; using the defaults");
                    Preset {
                        algo: algo.clone(),
                        env: env.clone(),
                        train: TrainConfig {
                            checkpoint_freq: DEFAULT_CHECKPOINT_FREQ,
                            ..TrainConfig::default()
                        },
                        agent: toml::Table::new(),
                        env_kwargs: toml::Table::new(),
                        mask: None,
                        window: None,
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
    };
    let mut train = preset.train.clone();
    if let Some(s) = o.steps {
        train.total_steps = s;
    }
    if train.total_steps == 0 {
        return Err(cinder::config::ConfigError::Invalid {
            field: "steps".into(),
            message: "a run needs at least one env step".into(),
        }
        .into());
    }
    if let Some(f) = o.eval_freq {
        train.eval_freq = f;
    }
    train.checkpoint_freq = o.checkpoint_freq.unwrap_or(if train.checkpoint_freq > 0 {
        train.checkpoint_freq
    } else {
        DEFAULT_CHECKPOINT_FREQ
    });
    train.save_replay |= o.save_replay;
    if let Some(choice) = o.on_nan {
        train.on_nan = match choice {
            NanChoice::Stop => OnNan::Stop,
            NanChoice::Continue => OnNan::Continue,
        };
    }
    let mut preset = preset;
    if let Some(path) = o.demos {
        preset.agent.insert(
            "demos".into(),
            toml::Value::String(path.to_string_lossy().into_owned()),
        );
    }
    let needed = agent::required_window(&preset.algo, &preset.agent)?;
    if let (Some(given), Some(needed)) = (o.window.or(preset.window), needed)
        && given != needed
    {
        return Err(cinder::config::ConfigError::Invalid {
            field: "window".into(),
            message: format!(
                "{} is configured for windows of {needed}, not {given}",
                preset.algo
            ),
        }
        .into());
    }
    let seed = match o.seed {
        Some(s) => s,
        None => match preset.agent.get("seed") {
            Some(toml::Value::Integer(s)) => {
                u64::try_from(*s).map_err(|_| cinder::config::ConfigError::Invalid {
                    field: "seed".into(),
                    message: format!("{s} is negative"),
                })?
            }
            Some(other) => {
                return Err(cinder::config::ConfigError::Invalid {
                    field: "seed".into(),
                    message: format!("{other} is not an integer"),
                }
                .into());
            }
            None => 0,
        },
    };
    Ok(RunSettings {
        algo: preset.algo,
        env: preset.env,
        env_kwargs: o.env_kwargs.unwrap_or(preset.env_kwargs),
        mask: o.mask.or(preset.mask),
        window: o.window.or(preset.window).or(needed),
        backend: o.backend,
        seed,
        train,
        agent: preset.agent,
    })
}

/// Exit status of a command that failed (clap's usage errors are 2).
const EXIT_ERROR: u8 = 1;
/// Exit status of `check-env` when a trace does not match.
const EXIT_MISMATCH: u8 = 1;
/// Exit status of `check-env` when a trace file could not be read or parsed.
const EXIT_UNREADABLE_TRACE: u8 = 3;
/// Exit status after Ctrl-C or SIGTERM (the shell's 128 + SIGINT).
const EXIT_INTERRUPTED: u8 = 130;

/// A flag that SIGINT and SIGTERM set, so training stops after the current step with a
/// checkpoint; a second signal exits at once (the last complete checkpoint stays intact, as
/// every write is atomic). `None` if the handlers could not be installed.
fn stop_on_signals() -> Option<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered first, so it sees the flag as the previous signal left it.
        signal_hook::flag::register_conditional_shutdown(
            signal,
            i32::from(EXIT_INTERRUPTED),
            Arc::clone(&flag),
        )
        .ok()?;
        signal_hook::flag::register(signal, Arc::clone(&flag)).ok()?;
    }
    Some(flag)
}

fn run_name(path: &Path) -> String {
    path.parent()
        .and_then(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}
