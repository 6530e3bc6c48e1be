//! `envs`, `algos` and `check-env`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use serde_json::json;

use super::{EXIT_MISMATCH, EXIT_UNREADABLE_TRACE};
use cinder::Error;
use cinder::agent::ALGORITHMS;
use cinder::env::{self, golden};

/// `cinder envs`.
#[derive(Args)]
pub struct EnvsArgs {
    /// One JSON object per line.
    #[arg(long)]
    pub json: bool,
}

/// `cinder check-env`.
#[derive(Args)]
pub struct CheckEnvArgs {
    /// Trace files (trajectory or transition-table format).
    #[arg(required = true)]
    pub traces: Vec<PathBuf>,
}

/// One line (or JSON object) per registered env.
pub fn list(a: EnvsArgs) -> Result<ExitCode, Error> {
    for info in env::registered() {
        if a.json {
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

/// One algorithm id per line.
pub fn algos() -> Result<ExitCode, Error> {
    for a in ALGORITHMS {
        println!("{a}");
    }
    Ok(ExitCode::SUCCESS)
}

/// One JSON line per trace file; exit 1 on a mismatch, 3 on an unreadable file.
pub fn check(a: CheckEnvArgs) -> Result<ExitCode, Error> {
    let (mut mismatch, mut unreadable) = (false, false);
    for path in &a.traces {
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
