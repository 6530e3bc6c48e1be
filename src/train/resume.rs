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

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use safetensors::SafeTensors;
use safetensors::tensor::{Dtype, View};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{CheckpointError, atomic_write, atomic_write_with};
use crate::error::{Error, Result};

/// Key prefix of the entries written to `replay.safetensors` rather than
/// `state.safetensors`.
pub const REPLAY_PREFIX: &str = "replay/";
/// File name of the training state inside a checkpoint directory.
pub const STATE_FILE: &str = "state.safetensors";
/// File name of the replay buffer inside a checkpoint directory.
pub const REPLAY_FILE: &str = "replay.safetensors";
/// The pointer to the latest complete checkpoint directory, in the run directory.
pub const LATEST_FILE: &str = "resume.json";
/// Format tag of training-state files.
pub const STATE_FORMAT: &str = "cinder-training-state/1";
const FORMAT_KEY: &str = "cinder.format";

#[derive(Clone, Debug)]
enum Entry {
    /// A byte blob (a Burn module or optimiser record).
    Bytes(Vec<u8>),
    /// An f32 array with its shape.
    F32 { shape: Vec<usize>, data: Vec<f32> },
}

/// An [`Entry`] as safetensors sees it, borrowing its bytes.
struct EntryView<'a> {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Cow<'a, [u8]>,
}

impl<'a> EntryView<'a> {
    fn of(entry: &'a Entry) -> Self {
        match entry {
            Entry::Bytes(b) => Self {
                dtype: Dtype::U8,
                shape: vec![b.len()],
                data: Cow::Borrowed(b),
            },
            Entry::F32 { shape, data } => Self {
                dtype: Dtype::F32,
                shape: shape.clone(),
                data: f32_le_bytes(data),
            },
        }
    }
}

/// The little-endian bytes of `values` (safetensors' byte order): a view on little-endian
/// machines, a copy elsewhere.
fn f32_le_bytes(values: &[f32]) -> Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        Cow::Borrowed(bytemuck::cast_slice(values))
    } else {
        Cow::Owned(values.iter().flat_map(|x| x.to_le_bytes()).collect())
    }
}

impl View for EntryView<'_> {
    fn dtype(&self) -> Dtype {
        self.dtype
    }

    fn shape(&self) -> &[usize] {
        &self.shape
    }

    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }

    fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// Named pieces of a run's training state: byte blobs (Burn's module and optimiser records,
/// which keep parameter ids so the optimiser moments find their parameters again), f32 arrays
/// (buffers) and JSON values (random streams, counters, schedules).
#[derive(Clone, Debug, Default)]
pub struct TrainingState {
    values: BTreeMap<String, String>,
    entries: BTreeMap<String, Entry>,
    include_replay: bool,
}

fn missing(key: &str) -> Error {
    Error::Resume(format!(
        "the training state has no `{key}`: it was written by another agent or version"
    ))
}

impl TrainingState {
    /// An empty state; replay buffers add their contents only if `include_replay`.
    pub fn new(include_replay: bool) -> Self {
        Self {
            include_replay,
            ..Self::default()
        }
    }

    /// Whether replay buffers should write their contents (they always write their random
    /// stream).
    pub fn includes_replay(&self) -> bool {
        self.include_replay
    }

    /// Whether `key` is present (as a value or an array).
    pub fn contains(&self, key: &str) -> bool {
        self.values.contains_key(key) || self.entries.contains_key(key)
    }

    /// Stores a value as JSON (floats round-trip exactly).
    pub fn put_value<T: Serialize + ?Sized>(&mut self, key: &str, value: &T) {
        let json = serde_json::to_string(value).expect("state values serialise to JSON");
        self.values.insert(key.to_string(), json);
    }

    /// Reads a value stored by [`put_value`](Self::put_value).
    pub fn value<T: DeserializeOwned>(&self, key: &str) -> Result<T> {
        let json = self.values.get(key).ok_or_else(|| missing(key))?;
        serde_json::from_str(json)
            .map_err(|e| Error::Resume(format!("training state `{key}` is invalid: {e}")))
    }

    /// Stores a module's parameters with their ids (Burn's record format).
    pub fn put_module<M: Module>(&mut self, key: &str, module: &M) -> Result<()> {
        let bytes = module
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| Error::Resume(format!("could not record `{key}`: {e}")))?;
        self.entries
            .insert(key.to_string(), Entry::Bytes(bytes.to_vec()));
        Ok(())
    }

    /// Loads the module stored under `key` into `skeleton` (same architecture); parameter
    /// ids are restored, so a matching optimiser state applies to it.
    pub fn module<M: Module>(&self, key: &str, skeleton: M) -> Result<M> {
        let bytes = self.bytes(key)?;
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
            .map_err(|e| Error::Resume(format!("training state `{key}` is corrupt: {e}")))?;
        skeleton.try_load_record(record).map_err(|e| {
            Error::Resume(format!(
                "training state `{key}` does not fit the agent's networks: {e}"
            ))
        })
    }

    /// Stores an optimiser's state (step counts and moments, keyed by parameter id).
    pub fn put_optimizer(&mut self, key: &str, optimizer: &ModuleOptimizer) -> Result<()> {
        let bytes = optimizer
            .into_bytes()
            .map_err(|e| Error::Resume(format!("could not record `{key}`: {e}")))?;
        self.entries
            .insert(key.to_string(), Entry::Bytes(bytes.to_vec()));
        Ok(())
    }

    /// Loads the optimiser state stored under `key` into `fresh` (an optimiser of the same
    /// kind).
    pub fn optimizer(&self, key: &str, fresh: ModuleOptimizer) -> Result<ModuleOptimizer> {
        let bytes = self.bytes(key)?;
        fresh
            .from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
            .map_err(|e| Error::Resume(format!("training state `{key}` is corrupt: {e}")))
    }

    /// Stores an f32 array of `shape` (row-major).
    pub fn put_f32(&mut self, key: &str, shape: Vec<usize>, data: Vec<f32>) {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        self.entries
            .insert(key.to_string(), Entry::F32 { shape, data });
    }

    /// The f32 array under `key` and its shape.
    pub fn f32(&self, key: &str) -> Result<(&[usize], &[f32])> {
        match self.entries.get(key) {
            Some(Entry::F32 { shape, data }) => Ok((shape, data)),
            Some(Entry::Bytes(_)) => Err(Error::Resume(format!(
                "training state `{key}` is not an f32 array"
            ))),
            None => Err(missing(key)),
        }
    }

    /// Stores a byte blob.
    pub fn put_bytes(&mut self, key: &str, bytes: Vec<u8>) {
        self.entries.insert(key.to_string(), Entry::Bytes(bytes));
    }

    /// The byte blob under `key`.
    pub fn stored_bytes(&self, key: &str) -> Result<&[u8]> {
        self.bytes(key)
    }

    fn bytes(&self, key: &str) -> Result<&[u8]> {
        match self.entries.get(key) {
            Some(Entry::Bytes(b)) => Ok(b),
            Some(Entry::F32 { .. }) => Err(Error::Resume(format!(
                "training state `{key}` is not a byte record"
            ))),
            None => Err(missing(key)),
        }
    }

    /// Writes the entries whose key satisfies `select` as one safetensors file at `path`
    /// (atomically), streaming each entry from where it lies: a checkpoint of a replay buffer
    /// of several GB needs no second copy of it in memory.
    fn write_safetensors(&self, path: &Path, select: impl Fn(&str) -> bool) -> Result<()> {
        let views: Vec<(&str, EntryView)> = self
            .entries
            .iter()
            .filter(|(k, _)| select(k))
            .map(|(k, entry)| (k.as_str(), EntryView::of(entry)))
            .collect();
        let mut metadata: HashMap<String, String> = self
            .values
            .iter()
            .filter(|(k, _)| select(k))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        metadata.insert(FORMAT_KEY.into(), STATE_FORMAT.into());
        atomic_write_with(path, |tmp| {
            // safetensors writes through a private temporary file (mode 0600) that it renames
            // onto `tmp`: give the result the permissions a plainly created file gets, as every
            // other file of the run has.
            let permissions = std::fs::File::create(tmp)?.metadata()?.permissions();
            safetensors::serialize_to_file(views, Some(metadata), tmp)
                .map_err(std::io::Error::other)?;
            std::fs::set_permissions(tmp, permissions)
        })?;
        Ok(())
    }

    /// Adds the entries of a file written by [`write_safetensors`](Self::write_safetensors).
    fn merge_file(&mut self, path: &Path) -> Result<()> {
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let corrupt = |message: String| {
            Error::Checkpoint(CheckpointError::Corrupt {
                path: path.to_path_buf(),
                message,
            })
        };
        let tensors = SafeTensors::deserialize(&bytes).map_err(|e| corrupt(e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| corrupt(e.to_string()))?;
        let mut metadata = header.metadata().clone().unwrap_or_default();
        if metadata.remove(FORMAT_KEY).as_deref() != Some(STATE_FORMAT) {
            return Err(corrupt(format!("not a {STATE_FORMAT} file")));
        }
        self.values.extend(metadata);
        for (name, view) in tensors.tensors() {
            let entry = match view.dtype() {
                Dtype::U8 => Entry::Bytes(view.data().to_vec()),
                Dtype::F32 => Entry::F32 {
                    shape: view.shape().to_vec(),
                    data: view
                        .data()
                        .chunks_exact(4)
                        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect(),
                },
                other => return Err(corrupt(format!("`{name}` has unexpected dtype {other:?}"))),
            };
            self.entries.insert(name, entry);
        }
        Ok(())
    }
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

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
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

/// Serde for a `HashMap` whose keys are not strings (JSON maps need string keys): a list of
/// `(key, value)` pairs sorted by key, so the same map always writes the same bytes. Use with
/// `#[serde(with = "crate::train::resume::map_as_pairs")]`.
pub mod map_as_pairs {
    use std::collections::HashMap;
    use std::hash::Hash;

    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Writes the pairs in key order.
    pub fn serialize<K, V, S>(map: &HashMap<K, V>, serializer: S) -> Result<S::Ok, S::Error>
    where
        K: Serialize + Ord,
        V: Serialize,
        S: Serializer,
    {
        let mut pairs: Vec<(&K, &V)> = map.iter().collect();
        pairs.sort_by(|a, b| a.0.cmp(b.0));
        serializer.collect_seq(pairs)
    }

    /// Reads the pairs back into a map.
    pub fn deserialize<'de, K, V, D>(deserializer: D) -> Result<HashMap<K, V>, D::Error>
    where
        K: Deserialize<'de> + Eq + Hash,
        V: Deserialize<'de>,
        D: Deserializer<'de>,
    {
        Ok(Vec::<(K, V)>::deserialize(deserializer)?
            .into_iter()
            .collect())
    }
}
