//! Checkpoints: an agent's networks in one `.safetensors` file whose header metadata holds
//! everything needed to rebuild the agent (algorithm, env spec, spaces, config, step, version).
//!
//! Tensor names are Burn's field paths (`q.layers.0.weight`, …), so Python's
//! `safetensors.numpy.load_file` opens the file directly; [`Layout::PyTorch`] writes it
//! in PyTorch's layout (Linear weights `[out, in]`). Writes are atomic: the file is written to a
//! temporary sibling, synced, and renamed over the target, so a crash never leaves a torn
//! checkpoint and an existing one survives a failed save.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::{BurnToPyTorchAdapter, ModuleSnapshot, SafetensorsStore};
use safetensors::SafeTensors;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Format tag written to every checkpoint.
pub const FORMAT: &str = "cinder-checkpoint/1";

/// Metadata keys.
pub mod keys {
    /// Format tag ([`super::FORMAT`]).
    pub const FORMAT: &str = "cinder.format";
    /// The crate version that wrote the file.
    pub const VERSION: &str = "cinder.version";
    /// Algorithm id (`dqn`, `ddpg`, …).
    pub const ALGORITHM: &str = "cinder.algorithm";
    /// The env's [`EnvSpec`](crate::env::EnvSpec) as JSON.
    pub const ENV: &str = "cinder.env";
    /// Observation space as JSON.
    pub const OBSERVATION_SPACE: &str = "cinder.observation_space";
    /// Action space as JSON.
    pub const ACTION_SPACE: &str = "cinder.action_space";
    /// The agent's full config (network sizes and hyperparameters) as JSON.
    pub const CONFIG: &str = "cinder.config";
    /// Environment steps trained.
    pub const STEP: &str = "cinder.step";
    /// The training seed.
    pub const SEED: &str = "cinder.seed";
    /// Layout of the tensors: `burn` (Linear `[in, out]`) or `pytorch` (`[out, in]`).
    pub const LAYOUT: &str = "cinder.layout";
}

/// Errors reading or writing checkpoints.
#[derive(thiserror::Error, Debug)]
pub enum CheckpointError {
    /// The file could not be read or written.
    #[error("checkpoint I/O on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a valid safetensors file (truncated, corrupt, or another format).
    #[error("{path} is not a valid safetensors file: {message}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        message: String,
    },
    /// A safetensors file that was not written by cinder, or lacks a needed key.
    #[error("{path} has no `{key}` metadata: not a cinder checkpoint or an incomplete one")]
    MissingMetadata {
        /// The file.
        path: PathBuf,
        /// The missing key.
        key: String,
    },
    /// A metadata value that does not parse.
    #[error("{path}: metadata `{key}` is invalid: {message}")]
    BadMetadata {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A checkpoint of another algorithm than the one asked for.
    #[error("{path} holds a `{found}` agent, not `{expected}`")]
    WrongAlgorithm {
        /// The file.
        path: PathBuf,
        /// Algorithm asked for.
        expected: String,
        /// Algorithm in the file.
        found: String,
    },
    /// The tensors do not fit the network described by the metadata.
    #[error("{path}: tensors do not match the agent's architecture: {message}")]
    Architecture {
        /// The file.
        path: PathBuf,
        /// Missing, unexpected or mis-shaped tensors.
        message: String,
    },
    /// Serialising the networks failed.
    #[error("could not serialise the networks: {0}")]
    Serialize(String),
}

/// A checkpoint's metadata: string keys to string values (the safetensors header's
/// `__metadata__`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Metadata {
    entries: BTreeMap<String, String>,
    path: PathBuf,
}

impl Metadata {
    /// Fresh metadata for an agent of `algorithm`, with the format tag and crate version.
    pub fn new(algorithm: &str) -> Self {
        let mut m = Self::default();
        m.insert(keys::FORMAT, FORMAT);
        m.insert(keys::VERSION, env!("CARGO_PKG_VERSION"));
        m.insert(keys::ALGORITHM, algorithm);
        m.insert(keys::LAYOUT, "burn");
        m
    }

    /// Sets a string value.
    pub fn insert(&mut self, key: &str, value: impl Into<String>) {
        self.entries.insert(key.to_string(), value.into());
    }

    /// Sets a value serialised as JSON.
    pub fn insert_json<T: Serialize>(&mut self, key: &str, value: &T) {
        let json = serde_json::to_string(value).expect("metadata values serialise");
        self.insert(key, json);
    }

    /// A string value.
    pub fn get(&self, key: &str) -> Result<&str, CheckpointError> {
        self.entries
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| CheckpointError::MissingMetadata {
                path: self.path.clone(),
                key: key.to_string(),
            })
    }

    /// A value parsed from JSON.
    pub fn get_json<T: DeserializeOwned>(&self, key: &str) -> Result<T, CheckpointError> {
        serde_json::from_str(self.get(key)?).map_err(|e| CheckpointError::BadMetadata {
            path: self.path.clone(),
            key: key.to_string(),
            message: e.to_string(),
        })
    }

    /// The algorithm id.
    pub fn algorithm(&self) -> Result<&str, CheckpointError> {
        self.get(keys::ALGORITHM)
    }

    /// Fails unless the file holds an agent of `expected`.
    pub fn expect_algorithm(&self, expected: &str) -> Result<(), CheckpointError> {
        let found = self.algorithm()?;
        if found == expected {
            Ok(())
        } else {
            Err(CheckpointError::WrongAlgorithm {
                path: self.path.clone(),
                expected: expected.to_string(),
                found: found.to_string(),
            })
        }
    }

    /// All entries.
    pub fn entries(&self) -> &BTreeMap<String, String> {
        &self.entries
    }

    /// The file this metadata was read from (empty for fresh metadata).
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// A checkpoint read into memory: its metadata and its validated bytes.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// The header metadata.
    pub metadata: Metadata,
    /// Each stored tensor's shape, by name.
    shapes: BTreeMap<String, Vec<usize>>,
    /// Length and modification time of the file that was validated, so that `load_into` can
    /// refuse a file replaced in between.
    identity: FileIdentity,
}

/// What tells one version of a file from another, cheaply.
#[derive(Clone, Debug, PartialEq)]
struct FileIdentity {
    len: u64,
    modified: Option<std::time::SystemTime>,
}

impl FileIdentity {
    fn of(path: &Path) -> Result<Self, CheckpointError> {
        let meta = std::fs::metadata(path).map_err(io_err(path))?;
        Ok(Self {
            len: meta.len(),
            modified: meta.modified().ok(),
        })
    }
}

impl Checkpoint {
    /// Reads only the header metadata of `path` (the 8-byte length and the JSON after it), for
    /// when the tensors are read later or not at all; [`read`](Self::read) validates the rest.
    pub fn read_metadata(path: &Path) -> Result<Metadata, CheckpointError> {
        use std::io::Read;
        let corrupt = |message: String| CheckpointError::Corrupt {
            path: path.to_path_buf(),
            message,
        };
        let mut file = std::fs::File::open(path).map_err(io_err(path))?;
        let file_len = file.metadata().map_err(io_err(path))?.len();
        let mut prefix = [0u8; 8];
        file.read_exact(&mut prefix)
            .map_err(|_| corrupt("shorter than a safetensors header".into()))?;
        let header_len = u64::from_le_bytes(prefix);
        if header_len > file_len.saturating_sub(8) || header_len > MAX_HEADER_BYTES {
            return Err(corrupt(format!(
                "header of {header_len} bytes does not fit the file of {file_len}"
            )));
        }
        let mut header = vec![0u8; header_len as usize];
        file.read_exact(&mut header).map_err(io_err(path))?;
        // `__metadata__` is read; of the tensor entries only their extent is checked here (the
        // data must end where the file does), the rest by `read`.
        #[derive(serde::Deserialize)]
        struct Header {
            #[serde(rename = "__metadata__", default)]
            metadata: BTreeMap<String, String>,
            #[serde(flatten)]
            tensors: BTreeMap<String, TensorEntry>,
        }
        #[derive(serde::Deserialize)]
        struct TensorEntry {
            data_offsets: (u64, u64),
        }
        let header: Header = serde_json::from_slice(&header)
            .map_err(|e| corrupt(format!("the header is not valid: {e}")))?;
        let data_len = file_len - 8 - header_len;
        let end = header.tensors.values().map(|t| t.data_offsets.1).max();
        if end.unwrap_or(0) != data_len
            || header
                .tensors
                .values()
                .any(|t| t.data_offsets.0 > t.data_offsets.1)
        {
            return Err(corrupt(format!(
                "the header's tensors end at byte {} of {data_len} data bytes",
                end.unwrap_or(0)
            )));
        }
        let metadata = Metadata {
            entries: header.metadata,
            path: path.to_path_buf(),
        };
        check_tags(&metadata)?;
        Ok(metadata)
    }

    /// Reads and validates `path`: the whole safetensors structure is checked (so truncated
    /// and foreign files are reported here) and the cinder format tag must be present.
    pub fn read(path: &Path) -> Result<Self, CheckpointError> {
        let identity = FileIdentity::of(path)?;
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let corrupt = |e: safetensors::SafeTensorError| CheckpointError::Corrupt {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let tensors = SafeTensors::deserialize(&bytes).map_err(corrupt)?;
        // Every network cinder writes is f32; another dtype would be reinterpreted (or trip an
        // assertion in the backend) when loaded.
        if let Some((name, view)) = tensors
            .tensors()
            .into_iter()
            .find(|(_, v)| v.dtype() != safetensors::Dtype::F32)
        {
            return Err(CheckpointError::Architecture {
                path: path.to_path_buf(),
                message: format!(
                    "tensor `{name}` is stored as {:?}; cinder checkpoints hold F32 tensors \
                     (in NumPy: .astype(np.float32))",
                    view.dtype()
                ),
            });
        }
        // NaN or infinite weights (a diverged run) would act silently with NaN outputs.
        if let Some(name) = tensors.tensors().into_iter().find_map(|(name, v)| {
            let finite = v
                .data()
                .chunks_exact(4)
                .all(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite());
            (!finite).then_some(name)
        }) {
            return Err(CheckpointError::Architecture {
                path: path.to_path_buf(),
                message: format!(
                    "tensor `{name}` holds NaN or infinite values (the run diverged?)"
                ),
            });
        }
        let shapes = tensors
            .tensors()
            .into_iter()
            .map(|(name, view)| (name, view.shape().to_vec()))
            .collect();
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(corrupt)?;
        let entries: BTreeMap<String, String> = header
            .metadata()
            .clone()
            .unwrap_or_default()
            .into_iter()
            .collect();
        let metadata = Metadata {
            entries,
            path: path.to_path_buf(),
        };
        check_tags(&metadata)?;
        // The bytes are dropped here: `load_into` maps the file and copies one tensor at a
        // time, so a load never holds the file and the networks at once.
        if FileIdentity::of(path)? != identity {
            return Err(changed(path));
        }
        Ok(Self {
            metadata,
            shapes,
            identity,
        })
    }

    /// The shape of the stored tensor `name`, if the file has one (for sizes that metadata
    /// also records: a number in the header must agree with the tensor before it sizes
    /// anything).
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.shapes.get(name).map(Vec::as_slice)
    }

    /// Loads the tensors into `module`, which must have exactly the file's tensors (names,
    /// shapes); anything missing, extra or mis-shaped is an [`CheckpointError::Architecture`].
    /// The file is memory-mapped and read one tensor at a time (it was validated by
    /// [`read`](Self::read); shapes and names are checked again here).
    pub fn load_into<M: Module>(self, module: M) -> Result<M, CheckpointError> {
        let path = self.metadata.path.clone();
        let mut module = module;
        if FileIdentity::of(&path)? != self.identity {
            return Err(changed(&path));
        }
        let mut store = SafetensorsStore::from_file(&path);
        let arch = |message: String| CheckpointError::Architecture {
            path: path.clone(),
            message,
        };
        let result = module
            .load_from(&mut store)
            .map_err(|e| arch(e.to_string()))?;
        if !result.errors.is_empty() {
            let list: Vec<String> = result.errors.iter().map(|e| format!("{e:?}")).collect();
            return Err(arch(list.join("; ")));
        }
        if !result.missing.is_empty() {
            let list: Vec<&str> = result.missing.iter().map(|(p, _)| p.as_str()).collect();
            return Err(arch(format!("missing tensors: {}", list.join(", "))));
        }
        if !result.unused.is_empty() {
            return Err(arch(format!(
                "unexpected tensors: {}",
                result.unused.join(", ")
            )));
        }
        Ok(module)
    }
}

/// The file was replaced or rewritten while it was being read.
fn changed(path: &Path) -> CheckpointError {
    CheckpointError::Corrupt {
        path: path.to_path_buf(),
        message:
            "the file changed while it was being loaded (written by a running job?); try again"
                .into(),
    }
}

/// A cinder checkpoint in Burn's layout: the format tag present and current, not a PyTorch
/// export.
fn check_tags(metadata: &Metadata) -> Result<(), CheckpointError> {
    let path = metadata.path.clone();
    if metadata.get(keys::FORMAT)? != FORMAT {
        return Err(CheckpointError::BadMetadata {
            path,
            key: keys::FORMAT.into(),
            message: format!("expected `{FORMAT}`"),
        });
    }
    if metadata.get(keys::LAYOUT).unwrap_or("burn") != "burn" {
        return Err(CheckpointError::BadMetadata {
            path,
            key: keys::LAYOUT.into(),
            message: "a PyTorch-layout export is for Python; load the original checkpoint".into(),
        });
    }
    Ok(())
}

/// The largest header [`Checkpoint::read_metadata`] reads (safetensors' own limit).
const MAX_HEADER_BYTES: u64 = 100_000_000;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically: a temporary sibling, fsync, rename.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    atomic_write_with(path, |tmp| std::fs::write(tmp, bytes))
}

/// Writes `path` atomically with `write`, which creates and fills the temporary sibling it is
/// given (streaming, so a large file never needs a second copy in memory); then fsync and
/// rename. A failed write leaves `path` as it was and removes the temporary file.
pub fn atomic_write_with(
    path: &Path,
    write: impl FnOnce(&Path) -> std::io::Result<()>,
) -> Result<(), CheckpointError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkpoint".into());
    let tmp = dir.join(format!(".{file_name}.{}.tmp", std::process::id()));
    let result = (|| {
        write(&tmp)?;
        std::fs::File::open(&tmp)?.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io_err(path))
}

fn serialize_module<M: Module>(
    module: &M,
    metadata: &Metadata,
    torch_layout: bool,
) -> Result<Vec<u8>, CheckpointError> {
    let mut store = SafetensorsStore::from_bytes(None);
    for (k, v) in &metadata.entries {
        store = store.metadata(k.clone(), v.clone());
    }
    if torch_layout {
        store = store
            .with_to_adapter(BurnToPyTorchAdapter)
            .metadata(keys::LAYOUT, "pytorch");
    }
    module
        .save_into(&mut store)
        .map_err(|e| CheckpointError::Serialize(e.to_string()))?;
    store
        .get_bytes()
        .map_err(|e| CheckpointError::Serialize(e.to_string()))
}

/// How tensors are laid out in a written checkpoint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Layout {
    /// Burn's: Linear weights `[in, out]`; the form agents load.
    #[default]
    Burn,
    /// PyTorch's: Linear weights `[out, in]`, as `torch.nn.Linear.weight`; for Python users
    /// (marked `cinder.layout = pytorch`; agents refuse to load it).
    PyTorch,
}

/// Writes `module`'s parameters with `metadata` to `path` in `layout`, atomically.
pub fn write<M: Module>(
    module: &M,
    metadata: &Metadata,
    path: &Path,
    layout: Layout,
) -> Result<(), CheckpointError> {
    let bytes = serialize_module(module, metadata, layout == Layout::PyTorch)?;
    atomic_write(path, &bytes)
}

/// Writes a checkpoint that has metadata and no tensors (agents without networks).
pub fn write_metadata_only(
    metadata: &Metadata,
    path: &Path,
    layout: Layout,
) -> Result<(), CheckpointError> {
    let mut info: HashMap<String, String> = metadata.entries.clone().into_iter().collect();
    if layout == Layout::PyTorch {
        info.insert(keys::LAYOUT.into(), "pytorch".into());
    }
    let empty: Vec<(String, safetensors::tensor::TensorView<'_>)> = Vec::new();
    let bytes = safetensors::serialize(empty, Some(info))
        .map_err(|e| CheckpointError::Serialize(e.to_string()))?;
    atomic_write(path, &bytes)
}

/// Serde for a `HashMap` whose keys are not strings (JSON maps need string keys): a list of
/// `(key, value)` pairs sorted by key, so the same map always writes the same bytes. Use with
/// `#[serde(with = "crate::checkpoint::map_as_pairs")]`.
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
