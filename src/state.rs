//! The training state of a resumable run: named pieces (Burn module and optimiser records,
//! f32 arrays, JSON values) that agents, buffers and the training loop fill and read back, and
//! their safetensors files. The run-directory side (checkpoint directories, `resume.json`) is
//! [`train::resume`](crate::train::resume).

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use safetensors::SafeTensors;
use safetensors::tensor::{Dtype, View};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::checkpoint::{CheckpointError, atomic_write_with};
use crate::error::{Error, Result};

/// Key prefix of the entries written to `replay.safetensors` rather than
/// `state.safetensors`.
pub const REPLAY_PREFIX: &str = "replay/";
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
    pub(crate) fn write_safetensors(
        &self,
        path: &Path,
        select: impl Fn(&str) -> bool,
    ) -> Result<()> {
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
    pub(crate) fn merge_file(&mut self, path: &Path) -> Result<()> {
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
