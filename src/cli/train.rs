//! `train`: resolve the run's settings (preset, overrides or a run directory to resume), lock
//! in the run directory, train, and print one JSON line.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use clap::{Args, ValueEnum};
use serde_json::json;

use super::EXIT_INTERRUPTED;
use cinder::Error;
use cinder::train::callback::{Callback, Control, EvaluationView};
use cinder::train::resume::RunSettings;
use cinder::train::run::{self, RunRequest};
use cinder::train::{FINAL_CHECKPOINT, OnNan};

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
    /// Film one deterministic evaluation episode every N env steps, as
    /// RUN_DIR/videos/step-<N>.gif (envs that draw themselves).
    #[arg(long)]
    pub video_every: Option<u64>,
    /// Continue the run in this directory from its last checkpoint; its settings are in the
    /// directory, so no other option is needed.
    #[arg(long, conflicts_with_all = [
        "algo", "env", "env_kwargs", "mask", "preset", "steps", "seed", "out", "backend",
        "eval_freq", "window", "demos", "checkpoint_freq", "save_replay", "overwrite",
        "on_nan", "tensorboard", "stop_at_return", "stop_after_no_improvement", "video_every",
    ])]
    pub resume: Option<PathBuf>,
}

impl TrainArgs {
    /// The options as the library's run request (resolved by [`run::resolve`]).
    fn request(self) -> RunRequest {
        RunRequest {
            algo: self.algo,
            env: self.env,
            env_kwargs: self.env_kwargs,
            mask: self.mask,
            preset: self.preset,
            steps: self.steps,
            seed: self.seed,
            backend: self.backend,
            eval_freq: self.eval_freq,
            window: self.window,
            demos: self.demos,
            checkpoint_freq: self.checkpoint_freq,
            save_replay: self.save_replay,
            tensorboard: self.tensorboard,
            stop_at_return: self.stop_at_return,
            stop_after_no_improvement: self.stop_after_no_improvement,
            video_every: self.video_every,
            on_nan: self.on_nan.map(|choice| match choice {
                NanChoice::Stop => OnNan::Stop,
                NanChoice::Continue => OnNan::Continue,
            }),
        }
    }
}

/// Trains: a new run, or the run in `--resume DIR` from its last checkpoint.
pub fn run(args: TrainArgs) -> Result<ExitCode, Error> {
    let (resume, no_progress, overwrite) = (args.resume.clone(), args.no_progress, args.overwrite);
    let log_format = args.log_format;
    let out_given = args.out.clone();
    let settings = match &resume {
        Some(dir) => RunSettings::read(dir)?,
        None => run::resolve(args.request())?,
    };
    let out = match &resume {
        Some(dir) => dir.clone(),
        None => out_given.unwrap_or_else(|| default_run_dir(&settings)),
    };
    let (agent, outcome) = run::execute(&settings, &out, resume.is_some(), overwrite, |t| {
        let mut trainer = t.progress(!no_progress);
        if log_format == LogFormat::Jsonl {
            trainer = trainer.callback(JsonLines);
        }
        match stop_on_signals() {
            Some(flag) => trainer.stop_flag(flag),
            None => trainer,
        }
    })?;
    match outcome {
        Ok(report) => {
            println!("{}", run::report_json(&settings, &report, &out));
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
