//! TensorBoard event files, written as a run goes (`cinder train --tensorboard DIR`).
//!
//! The format is TensorFlow's record file (`events.out.tfevents.<time>.<host>`), which
//! TensorBoard reads without TensorFlow: each record is
//!
//! ```text
//!   u64 length (LE) | u32 masked_crc32c(length bytes) | data | u32 masked_crc32c(data)
//!   masked_crc32c(x) = ((c >> 15) | (c << 17)) + 0xa282ead8,   c = CRC-32C (Castagnoli) of x
//! ```
//!
//! and each `data` a protobuf `Event { double wall_time = 1; int64 step = 2; oneof { string
//! file_version = 3; Summary summary = 5; } }` with `Summary { repeated Value value = 1; }` and
//! `Value { string tag = 1; float simple_value = 2; }`: the few fields a scalar needs, encoded
//! here by hand rather than through a protobuf crate. The first record is the file version
//! `brain.Event:2`, as TensorFlow's writer starts every file.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use super::resume::io_error;
use crate::error::Result;

/// Appends scalar summaries to one event file.
pub struct TensorBoardWriter {
    out: BufWriter<File>,
    path: PathBuf,
}

fn wall_time() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl TensorBoardWriter {
    /// Creates a new event file in `dir` (made if missing). Each run, or each resumed part of
    /// one, writes its own file; TensorBoard reads all the files of a directory as one run.
    pub fn create(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(io_error(dir))?;
        let seconds = wall_time() as u64;
        let path = dir.join(format!(
            "events.out.tfevents.{seconds}.cinder.{}",
            std::process::id()
        ));
        let file = File::create_new(&path).map_err(io_error(&path))?;
        let mut writer = Self {
            out: BufWriter::new(file),
            path,
        };
        let mut version = event_header(wall_time(), 0);
        field_bytes(&mut version, 3, b"brain.Event:2");
        writer.record(&version)?;
        writer.flush()?;
        Ok(writer)
    }

    /// The event file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the scalars `(tag, value)` at `step` as one event (flushed by [`Self::flush`]).
    pub fn scalars(&mut self, step: u64, values: &[(String, f64)]) -> Result<()> {
        let mut summary = Vec::new();
        for (tag, value) in values {
            let mut entry = Vec::new();
            field_bytes(&mut entry, 1, tag.as_bytes());
            key(&mut entry, 2, 5);
            entry.extend_from_slice(&(*value as f32).to_le_bytes());
            field_bytes(&mut summary, 1, &entry);
        }
        let mut event = event_header(wall_time(), step);
        field_bytes(&mut event, 5, &summary);
        self.record(&event)
    }

    /// Flushes to the file, so that TensorBoard sees what is written.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(io_error(&self.path))
    }

    fn record(&mut self, data: &[u8]) -> Result<()> {
        let length = (data.len() as u64).to_le_bytes();
        let mut bytes = Vec::with_capacity(data.len() + 16);
        bytes.extend_from_slice(&length);
        bytes.extend_from_slice(&masked_crc32c(&length).to_le_bytes());
        bytes.extend_from_slice(data);
        bytes.extend_from_slice(&masked_crc32c(data).to_le_bytes());
        self.out.write_all(&bytes).map_err(io_error(&self.path))
    }
}

/// `wall_time` (field 1, 64-bit) and `step` (field 2, varint) of an `Event`.
fn event_header(wall_time: f64, step: u64) -> Vec<u8> {
    let mut event = Vec::new();
    key(&mut event, 1, 1);
    event.extend_from_slice(&wall_time.to_le_bytes());
    key(&mut event, 2, 0);
    varint(&mut event, step);
    event
}

fn varint(out: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        out.push((value as u8) | 0x80);
        value >>= 7;
    }
    out.push(value as u8);
}

fn key(out: &mut Vec<u8>, field: u64, wire_type: u64) {
    varint(out, (field << 3) | wire_type);
}

/// A length-delimited field (wire type 2): a string, bytes or a nested message.
fn field_bytes(out: &mut Vec<u8>, field: u64, bytes: &[u8]) {
    key(out, field, 2);
    varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), bit by bit: event files are small
/// and written a record at a time.
fn crc32c(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = (crc >> 1) ^ (0x82F6_3B78 & (crc & 1).wrapping_neg());
        }
    }
    !crc
}

fn masked_crc32c(bytes: &[u8]) -> u32 {
    let crc = crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_is_castagnolis() {
        // The check value of CRC-32C (RFC 3720, appendix B.4).
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
    }

    #[test]
    fn varints_are_little_endian_base_128() {
        let mut out = Vec::new();
        varint(&mut out, 300);
        assert_eq!(out, [0xAC, 0x02]);
    }
}
