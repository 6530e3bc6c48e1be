//! A training run's settings from what a user asks for: a preset (given, embedded for the
//! algorithm and env, or the defaults) with overrides. The CLI's `cinder train` and the Python
//! package's `cinder.train` both resolve their options here.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::resume::{RunLock, RunSettings, remove_run_files, run_files};
use super::{
    BEST_CHECKPOINT, FINAL_CHECKPOINT, METRICS_FILE, OnNan, TrainConfig, TrainReport, Trainer,
};
use crate::agent::{self, Agent};
use crate::config::{Backend, ConfigError, Preset};
use crate::env::make_from_spec;
use crate::error::Result;

/// What a user asks of a run; every field is optional (the preset's or the default value).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunRequest {
    /// Algorithm id (default dqn; taken from the preset when one is given).
    pub algo: Option<String>,
    /// Environment id (default CartPole-v1; overrides the preset's).
    pub env: Option<String>,
    /// The env's keyword arguments as a JSON object (replaces the preset's).
    pub env_kwargs: Option<String>,
    /// Observation components kept (replaces the preset's mask).
    pub mask: Option<Vec<usize>>,
    /// A preset TOML file.
    pub preset: Option<PathBuf>,
    /// Env steps to train.
    pub steps: Option<u64>,
    /// Seed (overrides the preset's agent seed).
    pub seed: Option<u64>,
    /// CPU backend name (default flex).
    pub backend: Option<String>,
    /// Evaluate every N steps (0: only at the end).
    pub eval_freq: Option<u64>,
    /// The history window the env is wrapped in.
    pub window: Option<usize>,
    /// Demonstrations for behaviour cloning (the agent's `demos`).
    pub demos: Option<PathBuf>,
    /// A resumable checkpoint every N env steps.
    pub checkpoint_freq: Option<u64>,
    /// Include the replay buffer in checkpoints.
    pub save_replay: bool,
    /// TensorBoard event files in this directory.
    pub tensorboard: Option<PathBuf>,
    /// End the run once an evaluation's mean return reaches this.
    pub stop_at_return: Option<f64>,
    /// End the run after this many evaluations in a row without a new best.
    pub stop_after_no_improvement: Option<usize>,
    /// What a NaN or infinite loss does.
    pub on_nan: Option<OnNan>,
    /// Film an evaluation episode every N env steps (`RUN_DIR/videos/`).
    pub video_every: Option<u64>,
}

/// Default checkpoint interval of `cinder train`, in env steps.
pub const DEFAULT_CHECKPOINT_FREQ: u64 = 10_000;

/// The run's settings from the preset (given, embedded or defaults) and the overrides.
pub fn resolve(o: RunRequest) -> Result<RunSettings> {
    let backend_name = o.backend.unwrap_or_else(|| "flex".into());
    backend_name.parse::<crate::config::Backend>()?;
    let env_kwargs = o
        .env_kwargs
        .map(|text| crate::config::kwargs_from_json(&text))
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
    if let Some(on_nan) = o.on_nan {
        train.on_nan = on_nan;
    }
    if let Some(every) = o.video_every {
        train.video_every = every;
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

/// Makes `out` ready for a new run: an earlier run's files there are an error, or removed
/// with `overwrite`.
pub fn claim_run_dir(out: &Path, overwrite: bool) -> Result<()> {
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
                "{} already holds a run ({}); pass --overwrite (overwrite=True) to replace it or \
                 `--resume {}` to continue it",
                out.display(),
                names.join(", "),
                out.display()
            ),
        }
        .into());
    }
    remove_run_files(out)
}

/// Builds the run's env and agent, takes the run directory's lock, claims the directory for a
/// new run (writing its `run.toml`) or keeps it for `resume`, and trains with the trainer
/// `configure` returns. The agent comes back beside the outcome: an interrupted run's current
/// policy is the caller's to save.
pub fn execute(
    settings: &RunSettings,
    out: &Path,
    resume: bool,
    overwrite: bool,
    configure: impl FnOnce(Trainer<'static>) -> Trainer<'static>,
) -> Result<(Box<dyn Agent>, Result<TrainReport>)> {
    let device = settings.backend.parse::<Backend>()?.device();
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
    let lock = RunLock::acquire(out)?;
    if !resume {
        claim_run_dir(out, overwrite)?;
        settings.write(out)?;
    }
    let trainer = configure(
        Trainer::new(settings.train.clone())
            .run_dir(out)
            .run_lock(lock),
    );
    let outcome = match resume {
        true => trainer.resume(agent.as_mut(), environment.as_mut()),
        false => trainer.run(agent.as_mut(), environment.as_mut()),
    };
    Ok((agent, outcome))
}

/// What a finished run reports (the CLI's one JSON line, `cinder.train`'s result): settings,
/// counts, timings, the final and best evaluations and the files written.
pub fn report_json(settings: &RunSettings, report: &TrainReport, out: &Path) -> serde_json::Value {
    let eval = report.final_eval.as_ref();
    serde_json::json!({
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
            "metrics": out.join(METRICS_FILE),
    })
}
