use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::resume::io_error as io;
use super::tensorboard::TensorBoardWriter;
use crate::error::{Error, Result};

/// The fixed leading columns of `metrics.csv`; loss columns follow, one per loss name.
pub const COLUMNS: [&str; 8] = [
    "kind",
    "step",
    "episode",
    "return",
    "length",
    "eval_std",
    "time_s",
    "steps_per_s",
];

/// One row of `metrics.csv`: a finished training episode (`kind = train`) or a
/// deterministic evaluation (`kind = eval`, `return` = mean over its episodes).
#[derive(Clone, Debug, PartialEq)]
pub struct MetricsRow {
    /// `"train"` or `"eval"`.
    pub kind: &'static str,
    /// Env steps so far.
    pub step: u64,
    /// Training episodes finished so far.
    pub episode: u64,
    /// Episode return, or the evaluation mean.
    pub episode_return: f64,
    /// Episode length, or the evaluation's mean length.
    pub length: f64,
    /// Evaluation standard deviation (empty for train rows).
    pub eval_std: Option<f64>,
    /// Wall time since training started.
    pub time_s: f64,
    /// Env steps per second since training started.
    pub steps_per_s: f64,
    /// Mean of each loss since the previous train row (empty when no update ran).
    pub losses: Vec<Option<f64>>,
}

/// Writes `metrics.csv` rows as training goes, flushing each so a stopped run keeps them.
pub struct MetricsWriter {
    out: BufWriter<File>,
    path: PathBuf,
    bytes: u64,
    /// Event files the same rows go to as TensorBoard scalars, with the loss names.
    tensorboard: Option<(TensorBoardWriter, Vec<String>)>,
}

impl MetricsWriter {
    /// Creates `path` with the header for these loss names.
    pub fn create(path: &Path, loss_names: &[&str]) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io(dir))?;
        }
        let file = File::create(path).map_err(io(path))?;
        let mut out = BufWriter::new(file);
        let mut header: Vec<String> = COLUMNS.iter().map(|c| c.to_string()).collect();
        header.extend(loss_names.iter().map(|n| format!("loss_{n}")));
        let line = format!("{}\n", header.join(","));
        out.write_all(line.as_bytes()).map_err(io(path))?;
        out.flush().map_err(io(path))?;
        Ok(Self {
            out,
            path: path.to_path_buf(),
            bytes: line.len() as u64,
            tensorboard: None,
        })
    }

    /// Continues `path` after its first `bytes` bytes (what a checkpoint recorded), dropping
    /// rows a stopped run wrote after its last checkpoint.
    pub fn append(path: &Path, bytes: u64) -> Result<Self> {
        let file = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(io(path))?;
        let len = file.metadata().map_err(io(path))?.len();
        if len < bytes {
            return Err(Error::Resume(format!(
                "{} has {len} bytes but the checkpoint recorded {bytes}: it was truncated or \
                 replaced",
                path.display()
            )));
        }
        file.set_len(bytes).map_err(io(path))?;
        check_kept_rows(path)?;
        let mut out = BufWriter::new(file);
        use std::io::Seek;
        out.seek(std::io::SeekFrom::End(0)).map_err(io(path))?;
        Ok(Self {
            out,
            path: path.to_path_buf(),
            bytes,
            tensorboard: None,
        })
    }

    /// Also writes every row as TensorBoard scalars to a new event file in `dir`, grouped as
    /// Stable-Baselines3 groups them: `rollout/episode_return` and `rollout/episode_length`
    /// per training episode, `eval/mean_reward`, `eval/std_reward` and `eval/mean_ep_length`
    /// per evaluation, `fit/return` per offline round, `train/<loss>` for each loss a row has
    /// and `time/fps`; the step is the row's env step (round, for `fit` rows).
    pub fn with_tensorboard(mut self, dir: &Path, loss_names: &[&str]) -> Result<Self> {
        let names = loss_names.iter().map(|n| n.to_string()).collect();
        self.tensorboard = Some((TensorBoardWriter::create(dir)?, names));
        Ok(self)
    }

    /// Bytes written to the file so far, header included.
    pub fn bytes_written(&self) -> u64 {
        self.bytes
    }

    /// Appends a row.
    pub fn write(&mut self, row: &MetricsRow) -> Result<()> {
        let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
        let mut fields = vec![
            row.kind.to_string(),
            row.step.to_string(),
            row.episode.to_string(),
            format!("{}", row.episode_return),
            format!("{}", row.length),
            opt(row.eval_std),
            format!("{:.3}", row.time_s),
            format!("{:.1}", row.steps_per_s),
        ];
        fields.extend(row.losses.iter().map(|l| opt(*l)));
        let line = format!("{}\n", fields.join(","));
        self.out
            .write_all(line.as_bytes())
            .map_err(io(&self.path))?;
        self.bytes += line.len() as u64;
        self.out.flush().map_err(io(&self.path))?;
        if let Some((tensorboard, loss_names)) = &mut self.tensorboard {
            tensorboard.scalars(row.step, &scalars(row, loss_names))?;
            tensorboard.flush()?;
        }
        Ok(())
    }
}

/// Reads back what a resume keeps of `metrics.csv`: a header of the fixed columns and then
/// loss columns, and whole rows of as many fields, each with a known kind and a step no
/// earlier than the row before. A file edited since the checkpoint (line ends converted, bytes
/// replaced) would otherwise leave a merged or torn row for the resumed run to append to.
fn check_kept_rows(path: &Path) -> Result<()> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let bad = |message: String| {
        Error::Resume(format!(
            "{} does not read back as the checkpoint left it: {message}; restore it, or train \
             again",
            path.display()
        ))
    };
    let text = std::str::from_utf8(&bytes).map_err(|e| bad(format!("not UTF-8 ({e})")))?;
    if !text.ends_with('\n') || text.contains('\r') {
        return Err(bad("its rows do not end where the checkpoint's did".into()));
    }
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let fixed = header.len() >= COLUMNS.len() && header[..COLUMNS.len()] == COLUMNS;
    if !fixed
        || !header[COLUMNS.len()..]
            .iter()
            .all(|c| c.starts_with("loss_"))
    {
        return Err(bad("its header is not a metrics.csv header".into()));
    }
    let mut last_step = 0u64;
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let step = fields.get(1).and_then(|s| s.parse::<u64>().ok());
        let known = matches!(fields[0], "train" | "eval" | "fit");
        match step {
            Some(step) if fields.len() == header.len() && known && step >= last_step => {
                last_step = step;
            }
            _ => return Err(bad(format!("row {} is {line:?}", i + 1))),
        }
    }
    Ok(())
}

/// A row's TensorBoard scalars (see [`MetricsWriter::with_tensorboard`]).
fn scalars(row: &MetricsRow, loss_names: &[String]) -> Vec<(String, f64)> {
    let mut values: Vec<(String, f64)> = match row.kind {
        "eval" => vec![
            ("eval/mean_reward".into(), row.episode_return),
            ("eval/std_reward".into(), row.eval_std.unwrap_or(0.0)),
            ("eval/mean_ep_length".into(), row.length),
        ],
        "train" => vec![
            ("rollout/episode_return".into(), row.episode_return),
            ("rollout/episode_length".into(), row.length),
        ],
        kind => vec![(format!("{kind}/return"), row.episode_return)],
    };
    for (name, loss) in loss_names.iter().zip(&row.losses) {
        if let Some(value) = loss {
            values.push((format!("train/{name}"), *value));
        }
    }
    values.push(("time/fps".into(), row.steps_per_s));
    values
}

/// A `metrics.csv` read back: its rows as (kind, step, return) plus the loss columns' names.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricsTable {
    /// `(kind, step, return)` per row.
    pub rows: Vec<(String, u64, f64)>,
}

impl MetricsTable {
    /// Reads a `metrics.csv` written by [`MetricsWriter`].
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(io(path))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name);
        let (Some(kind), Some(step), Some(ret)) = (col("kind"), col("step"), col("return")) else {
            return Err(Error::Plot(format!(
                "{} is not a cinder metrics.csv (no kind/step/return columns)",
                path.display()
            )));
        };
        let mut rows = Vec::new();
        for (n, line) in lines.enumerate() {
            let f: Vec<&str> = line.split(',').collect();
            let parsed = (|| {
                Some((
                    f.get(kind)?.to_string(),
                    f.get(step)?.parse().ok()?,
                    f.get(ret)?.parse().ok()?,
                ))
            })();
            match parsed {
                Some(row) => rows.push(row),
                None => {
                    return Err(Error::Plot(format!(
                        "{}: line {} is malformed",
                        path.display(),
                        n + 2
                    )));
                }
            }
        }
        Ok(Self { rows })
    }

    /// `(step, value)` points of one kind of row.
    pub fn series(&self, kind: &str) -> Vec<(u64, f64)> {
        self.rows
            .iter()
            .filter(|(k, _, _)| k == kind)
            .map(|(_, s, r)| (*s, *r))
            .collect()
    }
}
