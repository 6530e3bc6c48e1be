//! `train`: resolve the run's settings (preset, overrides or a run directory to resume), lock
//! in the run directory, train, and print one JSON line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use clap::{Args, ValueEnum};
use serde_json::json;

use super::{EXIT_INTERRUPTED, backend};
use cinder::Error;
use cinder::agent;
use cinder::config::{ConfigError, Preset};
use cinder::env::make_from_spec;
use cinder::train::callback::{Callback, Control, EvaluationView};
use cinder::train::resume::{RunLock, RunSettings, remove_run_files, run_files};
use cinder::train::{BEST_CHECKPOINT, FINAL_CHECKPOINT, OnNan, TrainConfig, TrainReport, Trainer};

/// What a NaN or infinite loss does.
#[derive(Clone, Copy, ValueEnum)]
pub enum NanChoice {
    /// Stop the run after writing diverged.safetensors.
    Stop,
    /// Skip that update and count it.
    Continue,
}

/// How the run reports as it goes.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    /// A progress bar on stderr (where it is a terminal), one JSON line at the end.
    Text,
    /// Also one JSON object per evaluation on stdout, as it happens (for scripts).
    Jsonl,
}

/// Prints each evaluation as one JSON line on stdout (`--log-format jsonl`).
struct JsonLines;

impl Callback for JsonLines {
    fn on_evaluation(&mut self, e: &EvaluationView<'_>) -> Control {
        println!(
            "{}",
            json!({
                "event": "evaluation",
                "step": e.step,
                "mean": e.result.mean,
                "std": e.result.std,
                "episodes": e.result.returns.len(),
                "mean_length": e.result.mean_length(),
                "previous_best": e.previous_best,
            })
        );
        // A script reading the pipe sees each line when it is written.
        let _ = std::io::Write::flush(&mut std::io::stdout());
        Control::Continue
    }
}

/// `cinder train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Algorithm id (default dqn; taken from --preset when given).
    #[arg(long)]
    pub algo: Option<String>,
    /// Environment id (default CartPole-v1; overrides the preset's env when given);
    /// `gym:<id>` for any Gymnasium env (feature `gymnasium`).
    #[arg(long)]
    pub env: Option<String>,
    /// The env's keyword arguments as a JSON object, e.g. '{"ctrl_cost_weight": 0.1}'
    /// (replaces the preset's env_kwargs).
    #[arg(long)]
    pub env_kwargs: Option<String>,
    /// Keep only these observation components, e.g. 0,1,2,3,4,5,6,7 (replaces the
    /// preset's mask).
    #[arg(long, value_delimiter = ',')]
    pub mask: Option<Vec<usize>>,
    /// A preset TOML file (default: the embedded preset for algo and env, if any).
    #[arg(long)]
    pub preset: Option<PathBuf>,
    /// Env steps to train (overrides the preset).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seed (overrides the preset's agent seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run directory (default: runs/<algo>-<env>-s<seed>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// CPU backend (default flex).
    #[arg(long)]
    pub backend: Option<String>,
    /// Evaluate every N steps (overrides the preset; 0 = only at the end).
    #[arg(long)]
    pub eval_freq: Option<u64>,
    /// Present the last L (observation, previous action) pairs as the observation
    /// (HistoryWindow; the frame-stack input for POMDPs).
    #[arg(long)]
    pub window: Option<usize>,
    /// Demonstrations for behaviour cloning (`cinder record`; sets the agent's `demos`).
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// Hide the progress bar.
    #[arg(long)]
    pub no_progress: bool,
    /// Write a resumable checkpoint every N env steps (0: only when stopped by Ctrl-C or
    /// SIGTERM; default 10000, or the preset's).
    #[arg(long)]
    pub checkpoint_freq: Option<u64>,
    /// Include the replay buffer in checkpoints (replay.safetensors): a resumed run is then
    /// bit-identical to an uninterrupted one.
    #[arg(long)]
    pub save_replay: bool,
    /// Replace an earlier run in the run directory.
    #[arg(long)]
    pub overwrite: bool,
    /// Also write the metrics as TensorBoard event files in this directory (`tensorboard
    /// --logdir DIR`); a resumed run adds a file there.
    #[arg(long)]
    pub tensorboard: Option<PathBuf>,
    /// End the run once an evaluation's mean return reaches R (it ends as a finished run).
    #[arg(long, allow_hyphen_values = true)]
    pub stop_at_return: Option<f64>,
    /// End the run after N evaluations in a row without a new best.
    #[arg(long)]
    pub stop_after_no_improvement: Option<usize>,
    /// `jsonl`: also print one JSON object per evaluation on stdout as the run goes.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    /// What a NaN or infinite loss does: stop the run (after writing diverged.safetensors)
    /// or skip that update and count it.
    #[arg(long, value_enum)]
    pub on_nan: Option<NanChoice>,
    /// Continue the run in this directory from its last checkpoint; its settings are in the
    /// directory, so no other option is needed.
    #[arg(long, conflicts_with_all = [
        "algo", "env", "env_kwargs", "mask", "preset", "steps", "seed", "out", "backend",
        "eval_freq", "window", "demos", "checkpoint_freq", "save_replay", "overwrite",
        "on_nan", "tensorboard", "stop_at_return", "stop_after_no_improvement",
    ])]
    pub resume: Option<PathBuf>,
}

/// Trains: a new run, or the run in `--resume DIR` from its last checkpoint.
pub fn run(args: TrainArgs) -> Result<ExitCode, Error> {
    let (resume, no_progress, overwrite) = (args.resume.clone(), args.no_progress, args.overwrite);
    let log_format = args.log_format;
    let out_given = args.out.clone();
    let settings = match &resume {
        Some(dir) => RunSettings::read(dir)?,
        None => resolve_run(args)?,
    };
    let out = match &resume {
        Some(dir) => dir.clone(),
        None => out_given.unwrap_or_else(|| default_run_dir(&settings)),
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
    // Taken before the directory is checked or cleared, and held for the whole run.
    let lock = RunLock::acquire(&out)?;
    if resume.is_none() {
        claim_run_dir(&out, overwrite)?;
        settings.write(&out)?;
    }
    let mut train = settings.train.clone();
    train.progress = !no_progress;
    let mut trainer = Trainer::new(train).run_dir(&out).run_lock(lock);
    if log_format == LogFormat::Jsonl {
        trainer = trainer.callback(JsonLines);
    }
    if let Some(flag) = stop_on_signals() {
        trainer = trainer.stop_flag(flag);
    }
    let outcome = match resume {
        Some(_) => trainer.resume(agent.as_mut(), environment.as_mut()),
        None => trainer.run(agent.as_mut(), environment.as_mut()),
    };
    match outcome {
        Ok(report) => {
            print_report(&settings, &report, &out);
            Ok(ExitCode::SUCCESS)
        }
        Err(e @ Error::Interrupted { .. }) => {
            // Keep the current policy beside the resumable checkpoint.
            agent.save(&out.join(FINAL_CHECKPOINT))?;
            eprintln!("{e}");
            Ok(ExitCode::from(EXIT_INTERRUPTED))
        }
        Err(e) => Err(e),
    }
}

/// `runs/<algo>-<env>-s<seed>`.
fn default_run_dir(settings: &RunSettings) -> PathBuf {
    PathBuf::from("runs").join(format!(
        "{}-{}-s{}",
        settings.algo,
        settings.env.replace([':', '/'], "-"),
        settings.seed
    ))
}

/// Makes `out` ready for a new run: an earlier run's files there are an error, or removed
/// with `overwrite`.
fn claim_run_dir(out: &Path, overwrite: bool) -> Result<(), Error> {
    let existing = run_files(out);
    if existing.is_empty() {
        return Ok(());
    }
    if !overwrite {
        let names: Vec<String> = existing
            .iter()
            .filter_map(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .collect();
        return Err(ConfigError::Invalid {
            field: "out".into(),
            message: format!(
                "{} already holds a run ({}); pass --overwrite to replace it or `--resume {}` \
                 to continue it",
                out.display(),
                names.join(", "),
                out.display()
            ),
        }
        .into());
    }
    remove_run_files(out)
}

/// The run's one JSON line.
fn print_report(settings: &RunSettings, report: &TrainReport, out: &Path) {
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
            "stopped_by": report.stopped_by,
            "checkpoint": out.join(FINAL_CHECKPOINT),
            // Only where one was written (no evaluation, no best checkpoint).
            "best_checkpoint": report.best_eval.as_ref().map(|_| out.join(BEST_CHECKPOINT)),
            "metrics": out.join("metrics.csv"),
        })
    );
}

/// Default checkpoint interval of `cinder train`, in env steps.
const DEFAULT_CHECKPOINT_FREQ: u64 = 10_000;

/// The run's settings from the preset (given, embedded or defaults) and the overrides.
fn resolve_run(o: TrainArgs) -> Result<RunSettings, Error> {
    let backend_name = o.backend.unwrap_or_else(|| "flex".into());
    backend(&backend_name)?;
    let env_kwargs = o
        .env_kwargs
        .map(|text| cinder::config::kwargs_from_json(&text))
        .transpose()?;
    let preset = match o.preset {
        Some(path) => {
            let mut p = Preset::from_file(&path)?;
            if let Some(a) = o.algo.filter(|a| *a != p.algo) {
                return Err(ConfigError::Invalid {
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
                Err(ConfigError::NoPreset { .. }) => {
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
        return Err(ConfigError::Invalid {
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
    if let Some(dir) = o.tensorboard {
        train.tensorboard = Some(dir);
    }
    if o.stop_at_return.is_some() {
        train.stop_at_return = o.stop_at_return;
    }
    if o.stop_after_no_improvement.is_some() {
        train.stop_after_no_improvement = o.stop_after_no_improvement;
    }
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
        return Err(ConfigError::Invalid {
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
                u64::try_from(*s).map_err(|_| ConfigError::Invalid {
                    field: "seed".into(),
                    message: format!("{s} is negative"),
                })?
            }
            Some(other) => {
                return Err(ConfigError::Invalid {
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
        env_kwargs: env_kwargs.unwrap_or(preset.env_kwargs),
        mask: o.mask.or(preset.mask),
        window: o.window.or(preset.window).or(needed),
        backend: backend_name,
        seed,
        train,
        agent: preset.agent,
    })
}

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
