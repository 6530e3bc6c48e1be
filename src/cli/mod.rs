//! The `cinder` subcommands, one module each; this module parses and dispatches.

mod bench;
mod checkpoint;
mod envs;
mod plot;
mod report;
mod train;

use std::path::Path;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use cinder::Error;
use cinder::config::{Backend, ConfigError, MAX_EVAL_EPISODES};

/// The command line.
#[derive(Parser)]
#[command(
    name = "cinder",
    version,
    about = "Deep reinforcement learning on Burn, CPU-first"
)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Subcommand)]
pub enum Command {
    /// Train an agent (default: DQN on CartPole-v1 with its preset) and write metrics.csv and
    /// model.safetensors to the run directory.
    Train(Box<train::TrainArgs>),
    /// Evaluate a checkpoint on its env; prints one JSON line.
    Eval(checkpoint::EvalArgs),
    /// Roll out a checkpoint on its env and write the transitions as demonstrations (for
    /// `train --algo bc`); prints one JSON line.
    Record(checkpoint::RecordArgs),
    /// The deterministic action of a checkpoint for one observation; prints one JSON line.
    Act(checkpoint::ActArgs),
    /// Rewrite a checkpoint (e.g. in PyTorch's layout for torch.nn.Linear).
    Export(checkpoint::ExportArgs),
    /// List the registered environments with their spaces.
    Envs(envs::EnvsArgs),
    /// List the algorithm ids.
    Algos,
    /// Replay Gymnasium reference traces against our envs; one JSON line per file, exit 1 on
    /// any mismatch.
    CheckEnv(envs::CheckEnvArgs),
    /// Plot learning curves (return vs env steps) of one or more runs' metrics.csv.
    Plot(plot::PlotArgs),
    /// Aggregate runs over seeds: mean, median, interquartile mean with a stratified-bootstrap
    /// interval, probability of improvement, IQM learning curves (Agarwal et al. 2021).
    Report(report::ReportArgs),
    /// Benchmarks that print figures.
    Bench {
        /// Which benchmark.
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

/// Runs a subcommand; its exit status.
pub fn run(command: Command) -> Result<ExitCode, Error> {
    match command {
        Command::Train(args) => train::run(*args),
        Command::Eval(args) => checkpoint::eval(args),
        Command::Record(args) => checkpoint::record(args),
        Command::Act(args) => checkpoint::act(args),
        Command::Export(args) => checkpoint::export(args),
        Command::Envs(args) => envs::list(args),
        Command::Algos => envs::algos(),
        Command::CheckEnv(args) => envs::check(args),
        Command::Plot(args) => plot::run(args),
        Command::Report(args) => report::run(args),
        Command::Bench { what } => bench::run(what),
    }
}

/// Exit status of a command that failed (clap's usage errors are 2).
pub const EXIT_ERROR: u8 = 1;
/// Exit status of `check-env` when a trace does not match.
const EXIT_MISMATCH: u8 = 1;
/// Exit status of `check-env` when a trace file could not be read or parsed.
const EXIT_UNREADABLE_TRACE: u8 = 3;
/// Exit status after Ctrl-C or SIGTERM (the shell's 128 + SIGINT).
const EXIT_INTERRUPTED: u8 = 130;

fn backend(name: &str) -> Result<Backend, Error> {
    Ok(name.parse::<Backend>()?)
}

/// An `--episodes` count in `1..=MAX_EVAL_EPISODES`.
fn check_episodes(episodes: usize) -> Result<(), Error> {
    if !(1..=MAX_EVAL_EPISODES).contains(&episodes) {
        return Err(ConfigError::Invalid {
            field: "episodes".into(),
            message: format!("{episodes} is not in 1..={MAX_EVAL_EPISODES}"),
        }
        .into());
    }
    Ok(())
}

/// Whether two paths name the same existing file.
fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}
