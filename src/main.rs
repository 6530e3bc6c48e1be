//! The `cinder` command line: train, evaluate, inspect and export agents; list and check
//! environments; plot learning curves; run benchmarks. Each subcommand is a module of
//! [`cli`].

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    keep_freed_memory();
    let args = cli::Cli::parse();
    match cli::run(args.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(cli::EXIT_ERROR)
        }
    }
}

/// glibc hands freed memory back to the OS eagerly (a 128 KiB trim threshold that adapts
/// per arena), so the few-hundred-KiB tensors of every update are page-faulted and zeroed
/// anew; measured here as 0.5–2.5 s of system time per 1000 DDPG updates. Keeping the heap
/// removes that. The library does not do this: allocation policy is the program's choice.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    unsafe extern "C" {
        fn mallopt(param: i32, value: i32) -> i32;
    }
    const M_TRIM_THRESHOLD: i32 = -1;
    const M_TOP_PAD: i32 = -2;
    const M_MMAP_THRESHOLD: i32 = -3;
    // SAFETY: mallopt only changes allocator tunables; it is called before any thread starts.
    unsafe {
        mallopt(M_MMAP_THRESHOLD, 32 << 20);
        mallopt(M_TRIM_THRESHOLD, 1 << 30);
        mallopt(M_TOP_PAD, 64 << 20);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}
