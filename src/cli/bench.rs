//! `bench`: benchmarks that print one JSON line per case (the cases live in
//! [`cinder::bench`]).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Subcommand;

use cinder::Error;
use cinder::bench::{Operands, ScalingPoint};
use cinder::config::{Backend, ConfigError};
use cinder::plot::{self, PlotOptions};

/// `cinder bench` cases.
#[derive(Subcommand)]
pub enum BenchCommand {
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
    /// A vector env's steps per second (over all copies) with random actions: one JSON line.
    Vecenv {
        /// Env id.
        #[arg(long, default_value = "CartPole-v1")]
        env: String,
        /// Copies N.
        #[arg(long, default_value_t = 8)]
        envs: usize,
        /// Env steps over all copies.
        #[arg(long, default_value_t = 1_000_000)]
        steps: u64,
        /// Threads the copies are stepped on (1: the caller's thread).
        #[arg(long, default_value_t = 1)]
        threads: usize,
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

/// Env steps of `bench envs` at most (≈ 10 s per env at the fastest env's rate).
const MAX_ENV_STEPS: u64 = 100_000_000;
/// Timed steps of `bench updates`, `backends` and `scaling` at most.
const MAX_TIMED_STEPS: u64 = 1_000_000;
/// Transitions of `bench replay` at most (the flat CountRecall case holds 6.4 GB at 10⁶).
const MAX_REPLAY_TRANSITIONS: usize = 1_000_000;

/// Refuses `value` above `max` for `field`, with a message instead of a run that aborts or
/// does not end.
fn at_most(field: &str, value: u64, max: u64) -> Result<(), Error> {
    if value > max {
        return Err(ConfigError::Invalid {
            field: field.into(),
            message: format!("{value} is more than {max}"),
        }
        .into());
    }
    Ok(())
}

fn print(value: &impl serde::Serialize) {
    println!("{}", serde_json::to_string(value).expect("serialisable"));
}

/// Runs one benchmark.
pub fn run(what: BenchCommand) -> Result<ExitCode, Error> {
    match what {
        BenchCommand::Backends { steps } => {
            at_most("steps", steps as u64, MAX_TIMED_STEPS)?;
            backends(steps)
        }
        BenchCommand::Updates { steps, only } => {
            at_most("steps", steps, MAX_TIMED_STEPS)?;
            let device = Backend::Flex.device();
            let cases = cinder::bench::update_cases(only.as_deref())?;
            if cases.is_empty() {
                return Err(ConfigError::Invalid {
                    field: "only".into(),
                    message: format!(
                        "no case's label contains {:?} (`cinder bench updates` lists them)",
                        only.unwrap_or_default()
                    ),
                }
                .into());
            }
            for (label, preset, overrides) in cases {
                print(&cinder::bench::bench_updates(
                    &label, &preset, &overrides, 1_000, steps, &device,
                )?);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Scaling {
            steps,
            window_steps,
            plot_dir,
        } => {
            at_most("steps", steps, MAX_TIMED_STEPS)?;
            at_most("window-steps", window_steps, MAX_TIMED_STEPS)?;
            let points = cinder::bench::bench_scaling(
                &[64, 128, 256, 512, 1024],
                &[4, 8, 16, 33, 65, 128],
                steps,
                window_steps,
                &Backend::Flex.device(),
            )?;
            points.iter().for_each(print);
            if let Some(dir) = plot_dir {
                plot_scaling(&points, &dir)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Replay { transitions, batch } => {
            at_most(
                "transitions",
                transitions as u64,
                MAX_REPLAY_TRANSITIONS as u64,
            )?;
            at_most("batch", batch as u64, transitions as u64)?;
            for (env, window_len) in [
                ("CountRecallEasy-v0", 52),
                ("RepeatPreviousHard-v0", 65),
                ("TMazePassive-v0", 51),
                ("PendulumNoVel-v1", 4),
            ] {
                print(&cinder::bench::bench_replay(
                    env,
                    window_len,
                    transitions,
                    batch,
                    2_000,
                )?);
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Vecenv {
            env,
            envs,
            steps,
            threads,
        } => {
            at_most("steps", steps, MAX_ENV_STEPS)?;
            print(&cinder::bench::bench_vec_env(
                &env, envs, threads, steps, 0,
            )?);
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Envs { steps, gym } => {
            at_most("steps", steps, MAX_ENV_STEPS)?;
            if gym {
                return gym_bridge(steps);
            }
            cinder::bench::bench_all_envs(steps, 0)?
                .iter()
                .for_each(print);
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `bench backends`: MLP steps on both CPU backends, then the raw products.
fn backends(steps: usize) -> Result<ExitCode, Error> {
    for (widths, batch) in [
        (&[4usize, 256, 256, 2][..], 64),
        (&[4, 400, 300, 1][..], 256),
    ] {
        for b in [Backend::Flex, Backend::Ndarray] {
            print(&cinder::bench::bench_backend(b, widths, batch, steps));
        }
    }
    // The raw product on the shapes the updates spend their time in, in the three layouts a
    // linear layer's forward and backward passes use.
    let device = Backend::Flex.device();
    for (case, shape) in cinder::bench::kernel_cases() {
        let flop = 2.0 * shape.iter().product::<usize>() as f64;
        // About 0.2 GFLOP per block, at least 3 products.
        let reps = ((2e8 / flop) as usize).clamp(3, steps.max(3));
        for operands in [Operands::Nn, Operands::Nt, Operands::Tn] {
            print(&cinder::bench::bench_kernel(
                case, operands, shape, reps, &device,
            ));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// One picture per scan of `cinder bench scaling`: each case's measured cost (CPU ms where
/// measured) and its GEMM floor.
fn plot_scaling(points: &[ScalingPoint], dir: &Path) -> Result<(), Error> {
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
fn gym_bridge(steps: u64) -> Result<ExitCode, Error> {
    for id in ["Pendulum-v1", "HalfCheetah-v5"] {
        print(&cinder::bench::bench_gym_bridge(id, steps, 0)?);
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(feature = "gymnasium"))]
fn gym_bridge(_steps: u64) -> Result<ExitCode, Error> {
    Err(cinder::env::EnvError::NeedsFeature {
        env: "gym:Pendulum-v1".into(),
        feature: "gymnasium",
    }
    .into())
}
