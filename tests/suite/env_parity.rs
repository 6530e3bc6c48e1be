//! Our environments against Gymnasium 1.4 reference traces (tests/golden, copied from the
//! project's shared golden set).

use std::path::PathBuf;

use cinder::env::golden::{OBS_TOLERANCE, check_file};

fn golden(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(name)
}

fn assert_trace_matches(name: &str, min_steps: usize) {
    let report = check_file(&golden(name)).unwrap();
    println!("{}", serde_json::to_string(&report).unwrap());
    assert!(
        report.steps >= min_steps,
        "{name}: only {} steps compared",
        report.steps
    );
    assert!(
        report.max_obs_abs_err <= OBS_TOLERANCE,
        "{name}: max obs error {}",
        report.max_obs_abs_err
    );
    assert_eq!(report.obs_mismatches, 0, "{name}");
    assert_eq!(report.reward_mismatches, 0, "{name}");
    assert_eq!(report.flag_mismatches, 0, "{name}");
    assert_eq!(report.transition_mismatches, 0, "{name}");
    assert!(report.passed());
}

#[test]
fn cartpole_matches_gymnasium() {
    assert_trace_matches("CartPole-v1.json", 90);
}

#[test]
fn pendulum_matches_gymnasium() {
    assert_trace_matches("Pendulum-v1.json", 800);
}

#[test]
fn mountain_car_continuous_matches_gymnasium() {
    assert_trace_matches("MountainCarContinuous-v0.json", 3996);
}

#[test]
fn mountain_car_discrete_matches_gymnasium() {
    // Two random-action trajectories run to the 200-step limit; two push along the velocity
    // and terminate at the goal.
    assert_trace_matches("MountainCar-v0.json", 637);
}

#[test]
fn acrobot_matches_gymnasium() {
    assert_trace_matches("Acrobot-v1.json", 2000);
}

#[test]
fn frozen_lake_slippery_table_matches_gymnasium() {
    assert_trace_matches("FrozenLake-v1-slippery.json", 16 * 4);
}

#[test]
fn frozen_lake_deterministic_table_matches_gymnasium() {
    assert_trace_matches("FrozenLake-v1-deterministic.json", 16 * 4);
}

#[test]
fn taxi_table_matches_gymnasium() {
    assert_trace_matches("Taxi-v4.json", 500 * 6);
}

#[test]
fn repeat_previous_matches_popgym() {
    assert_trace_matches("RepeatPreviousEasy-v0.json", 300);
    assert_trace_matches("RepeatPreviousMedium-v0.json", 300);
    assert_trace_matches("RepeatPreviousHard-v0.json", 300);
}

#[test]
fn count_recall_matches_popgym() {
    assert_trace_matches("CountRecallEasy-v0.json", 300);
}

#[test]
fn tmaze_matches_memory_rl() {
    assert_trace_matches("TMazePassive-v0.json", 400);
    assert_trace_matches("TMazePassive-v0-corridor5.json", 100);
}
