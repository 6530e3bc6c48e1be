//! Resumable runs: the whole training state in a checkpoint directory, so a stopped run
//! continues to the same curve.
//!
//! A checkpoint is a directory `RUN_DIR/resume-<step>/` holding `state.safetensors` — the
//! agent's networks, target networks, optimiser moments, random streams and counters, the
//! loop's own state, and the log of every env action — and, when the replay buffer is saved,
//! `replay.safetensors`. The directory is written completely and synced before
//! `RUN_DIR/resume.json` is atomically pointed at it, and only then is the previous directory
//! removed: a kill at any moment leaves the last complete checkpoint readable.
//!
//! The training env is restored by replaying the logged actions from `reset(Some(seed))`.
//! Every env here is deterministic given its seed and actions, so this reproduces its internal
//! state (physics, random stream, time-limit counter) without each env serialising itself; the
//! replayed observation is checked against the saved one.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::checkpoint::atomic_write;
use crate::error::{Error, Result};
pub use crate::state::{REPLAY_PREFIX, STATE_FORMAT, TrainingState};

/// File name of the training state inside a checkpoint directory.
pub const STATE_FILE: &str = "state.safetensors";
/// File name of the replay buffer inside a checkpoint directory.
pub const REPLAY_FILE: &str = "replay.safetensors";
/// The pointer to the latest complete checkpoint directory, in the run directory.
pub const LATEST_FILE: &str = "resume.json";

/// File name of a run directory's lock (held for the life of a run).
pub const LOCK_FILE: &str = ".lock";

/// A run directory's lock: an advisory lock on `RUN_DIR/.lock`, held until dropped, so that a
/// second process training in the same directory gets [`Error::RunLocked`] instead of
/// interleaving its metrics and checkpoints with the first one's. The operating system
/// releases it when the process ends, however it ends, so a killed run leaves nothing stale.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

impl RunLock {
    /// Takes the lock of `run_dir` (creating the directory), or fails at once if another
    /// process holds it.
    ///
    /// The filesystem root is refused: a run's files and this lock would be written (and with
    /// `--overwrite` removed) at the top of the system.
    pub fn acquire(run_dir: &Path) -> Result<Self> {
        let resolved = std::fs::canonicalize(run_dir).unwrap_or_else(|_| run_dir.to_path_buf());
        if resolved.parent().is_none() {
            return Err(crate::config::ConfigError::Invalid {
                field: "out".into(),
                message: format!(
                    "{} is the filesystem root; give the run a directory of its own",
                    run_dir.display()
                ),
            }
            .into());
        }
        std::fs::create_dir_all(run_dir).map_err(io_error(run_dir))?;
        let path = run_dir.join(LOCK_FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(io_error(&path))?;
        match file.try_lock() {
            Ok(()) => Ok(Self { _file: file }),
            Err(std::fs::TryLockError::WouldBlock) => Err(Error::RunLocked {
                run_dir: run_dir.to_path_buf(),
            }),
            Err(std::fs::TryLockError::Error(source)) => Err(io_error(&path)(source)),
        }
    }
}

/// Removes the temporaries an atomic write leaves when its process is killed between writing
/// and renaming (`.<name>.<pid>.tmp`, in the run directory and its checkpoint directories).
/// Called with the run's lock held, so no other process is writing them.
pub fn remove_stale_temporaries(run_dir: &Path) -> Result<()> {
    let is_temporary = |name: &str| name.starts_with('.') && name.ends_with(".tmp");
    let mut dirs = vec![run_dir.to_path_buf()];
    dirs.extend(run_files(run_dir).into_iter().filter(|p| p.is_dir()));
    for dir in dirs {
        let Ok(listing) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in listing.flatten() {
            if is_temporary(&entry.file_name().to_string_lossy()) && entry.path().is_file() {
                std::fs::remove_file(entry.path()).map_err(io_error(&entry.path()))?;
            }
        }
    }
    Ok(())
}

/// Where the latest complete checkpoint of a run is (`RUN_DIR/resume.json`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LatestCheckpoint {
    /// The checkpoint directory's name inside the run directory.
    pub dir: String,
    /// The env step it was taken at.
    pub step: u64,
    /// Whether it holds the replay buffer.
    pub replay: bool,
    /// Whether the run went on to its last step after this checkpoint (nothing to resume).
    #[serde(default)]
    pub finished: bool,
}

/// The `Error::Io` of an I/O failure on `path` (for `map_err`).
pub(super) fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn sync_dir(dir: &Path) {
    // Durability of the rename on Linux; harmless to skip where directories cannot be opened.
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Writes `state` as checkpoint `step` of `run_dir` and points `resume.json` at it, then
/// removes older checkpoint directories. Returns the checkpoint directory.
pub fn write_checkpoint(run_dir: &Path, step: u64, state: &TrainingState) -> Result<PathBuf> {
    let name = format!("resume-{step}");
    let dir = run_dir.join(&name);
    std::fs::create_dir_all(&dir).map_err(io_error(&dir))?;
    state.write_safetensors(&dir.join(STATE_FILE), |k| !k.starts_with(REPLAY_PREFIX))?;
    let replay_path = dir.join(REPLAY_FILE);
    if state.includes_replay() {
        state.write_safetensors(&replay_path, |k| k.starts_with(REPLAY_PREFIX))?;
    } else if replay_path.exists() {
        std::fs::remove_file(&replay_path).map_err(io_error(&replay_path))?;
    }
    sync_dir(&dir);
    let latest = LatestCheckpoint {
        dir: name.clone(),
        step,
        replay: state.includes_replay(),
        finished: false,
    };
    let json = serde_json::to_vec_pretty(&latest).expect("serialisable");
    atomic_write(&run_dir.join(LATEST_FILE), &json)?;
    sync_dir(run_dir);
    // Only now is the previous checkpoint superseded.
    if let Ok(listing) = std::fs::read_dir(run_dir) {
        for entry in listing.flatten() {
            let file_name = entry.file_name().to_string_lossy().into_owned();
            if file_name.starts_with("resume-") && file_name != name {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
    }
    Ok(dir)
}

/// Marks the run in `run_dir` as finished, so that resuming it says so instead of training its
/// last stretch again.
pub fn mark_finished(run_dir: &Path) -> Result<()> {
    if let Some(mut latest) = latest_checkpoint(run_dir)? {
        latest.finished = true;
        let json = serde_json::to_vec_pretty(&latest).expect("serialisable");
        atomic_write(&run_dir.join(LATEST_FILE), &json)?;
    }
    Ok(())
}

/// The latest complete checkpoint of `run_dir`, if it has one.
pub fn latest_checkpoint(run_dir: &Path) -> Result<Option<LatestCheckpoint>> {
    let path = run_dir.join(LATEST_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(io_error(&path))?;
    let latest: LatestCheckpoint = serde_json::from_str(&text)
        .map_err(|e| Error::Resume(format!("{} is invalid: {e}", path.display())))?;
    if latest.dir.contains(['/', '\\']) || latest.dir.starts_with('.') {
        return Err(Error::Resume(format!(
            "{} names `{}`, which is not a checkpoint directory",
            path.display(),
            latest.dir
        )));
    }
    Ok(Some(latest))
}

/// Reads checkpoint `latest` of `run_dir` (and its replay buffer, if it has one).
pub fn read_checkpoint(run_dir: &Path, latest: &LatestCheckpoint) -> Result<TrainingState> {
    let dir = run_dir.join(&latest.dir);
    let mut state = TrainingState::new(latest.replay);
    state.merge_file(&dir.join(STATE_FILE))?;
    if latest.replay {
        state.merge_file(&dir.join(REPLAY_FILE))?;
    }
    Ok(state)
}

/// File name of a run's settings in its run directory.
pub const SETTINGS_FILE: &str = "run.toml";

/// A run's settings as `cinder train` resolved them (preset, command-line overrides, seed),
/// written to `RUN_DIR/run.toml` so that `cinder train --resume RUN_DIR` needs nothing else.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    /// Algorithm id.
    pub algo: String,
    /// Env id.
    pub env: String,
    /// The env's keyword arguments.
    #[serde(default, skip_serializing_if = "toml::Table::is_empty")]
    pub env_kwargs: toml::Table,
    /// Observation components kept, if the env is masked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<Vec<usize>>,
    /// History window length the env is wrapped in, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<usize>,
    /// CPU backend name.
    pub backend: String,
    /// The agent's seed.
    pub seed: u64,
    /// Loop settings.
    pub train: super::TrainConfig,
    /// The algorithm's config table.
    pub agent: toml::Table,
}

impl RunSettings {
    /// The spec of the env this run trains on (its registered time limit).
    pub fn env_spec(&self) -> Result<crate::env::EnvSpec> {
        let mut spec = crate::env::EnvSpec::new(self.env.clone());
        spec.kwargs = crate::config::json_kwargs(&self.env_kwargs)?;
        spec.history_window = self.window;
        spec.observation_mask = self.mask.clone();
        Ok(spec)
    }

    /// Writes `run_dir/run.toml` atomically.
    pub fn write(&self, run_dir: &Path) -> Result<()> {
        let text = toml::to_string(self)
            .map_err(|e| Error::Resume(format!("could not write the run settings: {e}")))?;
        std::fs::create_dir_all(run_dir).map_err(io_error(run_dir))?;
        atomic_write(&run_dir.join(SETTINGS_FILE), text.as_bytes())?;
        Ok(())
    }

    /// Reads `run_dir/run.toml`.
    pub fn read(run_dir: &Path) -> Result<Self> {
        let path = run_dir.join(SETTINGS_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| {
            Error::Resume(format!(
                "{} has no readable {SETTINGS_FILE} ({source}): is it a cinder run directory?",
                run_dir.display()
            ))
        })?;
        toml::from_str(&text)
            .map_err(|e| Error::Resume(format!("{} is invalid: {e}", path.display())))
    }
}

/// The files a run writes into its directory: what `--overwrite` removes and what makes a
/// directory count as holding a run.
pub fn run_files(run_dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = [
        super::METRICS_FILE,
        super::FINAL_CHECKPOINT,
        super::BEST_CHECKPOINT,
        super::DIVERGED_CHECKPOINT,
        SETTINGS_FILE,
        LATEST_FILE,
    ]
    .iter()
    .map(|f| run_dir.join(f))
    .filter(|p| p.exists())
    .collect();
    if let Ok(listing) = std::fs::read_dir(run_dir) {
        for entry in listing.flatten() {
            if entry.file_name().to_string_lossy().starts_with("resume-") {
                files.push(entry.path());
            }
        }
    }
    files
}

/// Removes the files of an earlier run from `run_dir` (the user asked to overwrite it).
pub fn remove_run_files(run_dir: &Path) -> Result<()> {
    for path in run_files(run_dir) {
        let result = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        result.map_err(io_error(&path))?;
    }
    Ok(())
}
