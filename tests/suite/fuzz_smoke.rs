//! A few seconds of each fuzz target (examples/fuzz.rs runs them for as long as asked): no
//! input may panic, and the unmutated seeds must still be accepted.

#[allow(dead_code)]
#[path = "../../examples/fuzz.rs"]
mod harness;

use std::time::Duration;

fn smoke(target: &str) {
    let out = std::env::temp_dir().join(format!("cinder-fuzz-smoke-{}", std::process::id()));
    let summary = harness::fuzz(target, Duration::from_secs(3), 7, &out);
    assert_eq!(
        summary.findings,
        0,
        "{target}: inputs that panicked are in {}",
        out.display()
    );
    assert!(
        summary.executions >= 10,
        "{target}: only {} executions",
        summary.executions
    );
    assert!(
        summary.accepted > 0,
        "{target}: even the seeds were rejected"
    );
    assert!(
        summary.rejected > 0,
        "{target}: no mutation was rejected, the mutator is idle"
    );
}

// One test for all targets: the harness swaps the process-wide panic hook while it runs.
#[test]
fn parsers_survive_mutated_inputs() {
    for target in ["checkpoint", "preset", "golden", "obs"] {
        smoke(target);
    }
}
