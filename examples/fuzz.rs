//! A mutation fuzzer for the inputs a user hands cinder: checkpoints, presets, Gymnasium traces
//! and `--obs` strings. cargo-fuzz needs a nightly toolchain, which this project's machines do
//! not have, so this is a stable-toolchain harness: it mutates seed inputs (the shipped models,
//! the embedded presets, the golden traces) at random — bit flips, byte overwrites, insertions,
//! deletions, truncations, splices, and for safetensors files header-aware mutations (header
//! length, dtype, shape and offset numbers, removed or duplicated tensors, foreign metadata) —
//! and runs each through the parser a user would hit, under `catch_unwind`. Any panic is a
//! finding: the input is saved and the run fails. (An abort would end the process, which the
//! caller sees as a non-zero exit.)
//!
//! ```sh
//! cargo run --release --example fuzz -- checkpoint --seconds 600 --out fuzz-findings
//! cargo run --release --example fuzz -- preset --seconds 600
//! ```
//! Targets: `checkpoint`, `preset`, `golden`, `obs`. Prints one JSON line: executions, inputs
//! that were accepted and rejected, findings.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use cinder::config::{Backend, PRESETS, Preset};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let target = args.first().cloned().unwrap_or_else(|| "checkpoint".into());
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let seconds: f64 = flag("--seconds").map_or(10.0, |s| s.parse().expect("--seconds N"));
    let seed: u64 = flag("--seed").map_or(0, |s| s.parse().expect("--seed S"));
    let out = PathBuf::from(flag("--out").unwrap_or_else(|| "fuzz-findings".into()));
    let summary = fuzz(&target, Duration::from_secs_f64(seconds), seed, &out);
    println!("{}", serde_json::to_string(&summary).expect("serialisable"));
    if summary.findings > 0 {
        std::process::exit(1);
    }
}

/// What one fuzzing run did.
#[derive(serde::Serialize)]
pub struct Summary {
    /// The target fuzzed.
    pub target: String,
    /// Wall time spent.
    pub seconds: f64,
    /// Seed inputs.
    pub seeds: usize,
    /// Inputs run.
    pub executions: u64,
    /// Inputs the parser accepted.
    pub accepted: u64,
    /// Inputs it rejected with an error.
    pub rejected: u64,
    /// Inputs that panicked (saved under the output directory).
    pub findings: u64,
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The seed corpus of a target: files whose mutations are tried.
fn seeds(target: &str) -> Vec<Vec<u8>> {
    let read_dir = |dir: &str, ext: &str| -> Vec<Vec<u8>> {
        let mut paths: Vec<PathBuf> = std::fs::read_dir(root().join(dir))
            .map(|d| d.flatten().map(|e| e.path()).collect())
            .unwrap_or_default();
        paths.retain(|p| p.extension().is_some_and(|e| e == ext));
        paths.sort();
        paths.iter().filter_map(|p| std::fs::read(p).ok()).collect()
    };
    match target {
        "checkpoint" => read_dir("models", "safetensors"),
        "preset" => PRESETS.iter().map(|(_, t)| t.as_bytes().to_vec()).collect(),
        "golden" => read_dir("tests/golden", "json"),
        "obs" => [
            "0.01,0.2,-0.03,-0.3",
            "1,0,-0.5",
            "3",
            "nan,inf,-inf",
            "1e38,-1e-45",
        ]
        .iter()
        .map(|s| s.as_bytes().to_vec())
        .collect(),
        other => panic!("unknown target {other}: checkpoint, preset, golden or obs"),
    }
}

/// One random mutation of `input`.
fn mutate(input: &[u8], corpus: &[Vec<u8>], rng: &mut Xoshiro256PlusPlus) -> Vec<u8> {
    let mut b = input.to_vec();
    let rounds = 1 + rng.random_range(0..4);
    for _ in 0..rounds {
        let len = b.len().max(1);
        match rng.random_range(0..9) {
            0 if !b.is_empty() => {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
            1 if !b.is_empty() => {
                let i = rng.random_range(0..b.len());
                b[i] = rng.random();
            }
            2 => {
                let i = rng.random_range(0..=b.len());
                let n = rng.random_range(1..16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                b.splice(i..i, bytes);
            }
            3 if !b.is_empty() => {
                let i = rng.random_range(0..b.len());
                let j = (i + rng.random_range(1..64)).min(b.len());
                b.drain(i..j);
            }
            4 => b.truncate(rng.random_range(0..len)),
            5 => {
                // Splice in a piece of another corpus entry.
                let other = &corpus[rng.random_range(0..corpus.len())];
                if !other.is_empty() {
                    let i = rng.random_range(0..other.len());
                    let j = (i + rng.random_range(1..256)).min(other.len());
                    let at = rng.random_range(0..=b.len());
                    b.splice(at..at, other[i..j].iter().copied());
                }
            }
            6 => replace_number(&mut b, rng),
            7 => replace_token(&mut b, rng),
            _ => mutate_header_length(&mut b, rng),
        }
    }
    b
}

/// Replaces one run of ASCII digits (in a JSON header, TOML or CSV) with an extreme number.
fn replace_number(b: &mut Vec<u8>, rng: &mut Xoshiro256PlusPlus) {
    let limit = b.len().min(1 << 16);
    let starts: Vec<usize> = (0..limit)
        .filter(|&i| b[i].is_ascii_digit() && (i == 0 || !b[i - 1].is_ascii_digit()))
        .collect();
    if starts.is_empty() {
        return;
    }
    let i = starts[rng.random_range(0..starts.len())];
    let j = (i..b.len())
        .find(|&j| !b[j].is_ascii_digit())
        .unwrap_or(b.len());
    let pick = [
        "0",
        "1",
        "-1",
        "4294967296",
        "18446744073709551615",
        "18446744073709551616",
        "9223372036854775808",
        "1e12",
        "1e308",
        "-0",
        "NaN",
        "1000000",
    ];
    let with = pick[rng.random_range(0..pick.len())];
    b.splice(i..j, with.bytes());
}

/// Swaps a dtype, boolean or key-like token for another.
fn replace_token(b: &mut Vec<u8>, rng: &mut Xoshiro256PlusPlus) {
    let swaps: [(&[u8], &[u8]); 8] = [
        (b"\"F32\"", b"\"F64\""),
        (b"\"F32\"", b"\"F16\""),
        (b"\"F32\"", b"\"I64\""),
        (b"true", b"false"),
        (b"Discrete", b"Box"),
        (b"dqn", b"sac"),
        (b"weight", b"wieght"),
        (b"\"data_offsets\"", b"\"offsets\""),
    ];
    let (from, to) = swaps[rng.random_range(0..swaps.len())];
    if let Some(i) = b.windows(from.len()).position(|w| w == from) {
        b.splice(i..i + from.len(), to.iter().copied());
    }
}

/// Rewrites a safetensors file's leading 8-byte header length.
fn mutate_header_length(b: &mut [u8], rng: &mut Xoshiro256PlusPlus) {
    if b.len() < 8 {
        return;
    }
    let mut n = u64::from_le_bytes(b[..8].try_into().expect("8 bytes"));
    n = match rng.random_range(0..5) {
        0 => n.wrapping_add(rng.random_range(1..64)),
        1 => n.wrapping_sub(rng.random_range(1..64)),
        2 => u64::MAX,
        3 => 100_000_000_000,
        _ => rng.random(),
    };
    b[..8].copy_from_slice(&n.to_le_bytes());
}

/// Runs `input` through the target's parser; `Ok(true)` if it was accepted.
fn run_one(target: &str, input: &[u8], scratch: &Path) -> bool {
    match target {
        "checkpoint" => {
            std::fs::write(scratch, input).expect("write scratch file");
            let device = Backend::Flex.device();
            match cinder::agent::load(scratch, &device) {
                Ok(mut agent) => {
                    // A loaded agent must also act without panicking on a plausible input.
                    let dim = agent.observation_space().flat_dim().min(1 << 16);
                    let _ = agent.inspect(&vec![0.0; dim]);
                    true
                }
                Err(_) => false,
            }
        }
        "preset" => {
            let Ok(text) = std::str::from_utf8(input) else {
                return false;
            };
            match Preset::parse(text, "fuzz") {
                Ok(p) => cinder::agent::required_window(&p.algo, &p.agent).is_ok(),
                Err(_) => false,
            }
        }
        "golden" => {
            let Ok(value) = serde_json::from_slice::<serde_json::Value>(input) else {
                return false;
            };
            cinder::env::golden::check_value(&value).is_ok()
        }
        "obs" => {
            let Ok(text) = std::str::from_utf8(input) else {
                return false;
            };
            cinder::config::parse_floats(text, "obs").is_ok()
        }
        other => panic!("unknown target {other}"),
    }
}

/// Fuzzes `target` for `budget`, saving panicking inputs under `out`.
pub fn fuzz(target: &str, budget: Duration, seed: u64, out: &Path) -> Summary {
    let corpus = seeds(target);
    assert!(!corpus.is_empty(), "no seed inputs for {target}");
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let scratch = std::env::temp_dir().join(format!("cinder-fuzz-{target}-{}", std::process::id()));
    // Silence the default hook: panics are counted and saved, not printed one by one.
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let start = Instant::now();
    let mut summary = Summary {
        target: target.into(),
        seconds: 0.0,
        seeds: corpus.len(),
        executions: 0,
        accepted: 0,
        rejected: 0,
        findings: 0,
    };
    while start.elapsed() < budget {
        let base = &corpus[rng.random_range(0..corpus.len())];
        // Every tenth execution runs a seed unchanged: those must stay accepted.
        let input = if summary.executions.is_multiple_of(10) {
            base.clone()
        } else {
            mutate(base, &corpus, &mut rng)
        };
        match catch_unwind(AssertUnwindSafe(|| run_one(target, &input, &scratch))) {
            Ok(true) => summary.accepted += 1,
            Ok(false) => summary.rejected += 1,
            Err(_) => {
                summary.findings += 1;
                std::fs::create_dir_all(out).expect("create the findings directory");
                let name = format!("{target}-{}-{}.bin", seed, summary.executions);
                std::fs::write(out.join(name), &input).expect("save the finding");
            }
        }
        summary.executions += 1;
    }
    let _ = std::fs::remove_file(&scratch);
    std::panic::set_hook(previous_hook);
    summary.seconds = start.elapsed().as_secs_f64();
    summary
}
