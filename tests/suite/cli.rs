//! The `cinder` binary end to end.

use std::path::PathBuf;
use std::process::{Command, Output};

fn cinder(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cinder"))
        .args(args)
        .output()
        .unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn json_line(o: &Output) -> serde_json::Value {
    let text = stdout(o);
    let line = text.lines().last().unwrap_or_default();
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {text:?}"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cinder-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn golden() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

#[test]
fn check_env_passes_every_golden_trace() {
    let files: Vec<PathBuf> = std::fs::read_dir(golden())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    // The 8 Gymnasium ports, the 4 POPGym deck games and 2 T-Mazes.
    assert_eq!(files.len(), 14);
    let args: Vec<&str> = files.iter().map(|p| p.to_str().unwrap()).collect();
    let mut full = vec!["check-env"];
    full.extend(args);
    let out = cinder(&full);
    assert!(out.status.success(), "{}", stdout(&out));
    let lines: Vec<serde_json::Value> = stdout(&out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 14);
    for l in &lines {
        for key in [
            "env",
            "trajectories",
            "steps",
            "max_obs_abs_err",
            "reward_mismatches",
            "flag_mismatches",
        ] {
            assert!(l.get(key).is_some(), "{key} missing in {l}");
        }
        assert_eq!(l["reward_mismatches"], 0);
        assert_eq!(l["flag_mismatches"], 0);
    }
}

#[test]
fn check_env_fails_on_a_tampered_trace() {
    let d = tmp("tamper");
    let text = std::fs::read_to_string(golden().join("CartPole-v1.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["trajectories"][0]["steps"][3]["obs"][1] = serde_json::json!(5.0);
    v["trajectories"][1]["steps"][0]["reward"] = serde_json::json!(0.0);
    let path = d.join("bad.json");
    std::fs::write(&path, v.to_string()).unwrap();
    let out = cinder(&["check-env", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let report = json_line(&out);
    assert_eq!(report["reward_mismatches"], 1);
    assert!(report["max_obs_abs_err"].as_f64().unwrap() > 4.0);
    assert_eq!(report["obs_mismatches"], 1);
    std::fs::write(&path, "{}").unwrap();
    assert_eq!(
        cinder(&["check-env", path.to_str().unwrap()]).status.code(),
        Some(3)
    );
}

#[test]
fn random_agent_trains_evaluates_and_acts_end_to_end() {
    let d = tmp("random");
    let out = cinder(&[
        "train",
        "--algo",
        "random",
        "--env",
        "Pendulum-v1",
        "--steps",
        "2000",
        "--out",
        d.to_str().unwrap(),
        "--no-progress",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = json_line(&out);
    assert_eq!(summary["steps"], 2000);
    let metrics = std::fs::read_to_string(d.join("metrics.csv")).unwrap();
    assert!(metrics.starts_with("kind,step,episode,return"));
    assert_eq!(
        metrics.lines().filter(|l| l.starts_with("train,")).count(),
        10
    );
    let ckpt = d.join("model.safetensors");
    let out = cinder(&["eval", ckpt.to_str().unwrap(), "--episodes", "3"]);
    assert!(out.status.success());
    let eval = json_line(&out);
    assert_eq!(eval["env"], "Pendulum-v1");
    assert_eq!(eval["episodes"], 3);
    assert!(
        eval["mean"].as_f64().unwrap() < -300.0,
        "random Pendulum is poor: {eval}"
    );
    let out = cinder(&["act", ckpt.to_str().unwrap(), "--obs", "1,0,-0.5"]);
    assert!(out.status.success());
    let act = json_line(&out);
    let a = act["action"][0].as_f64().unwrap();
    assert!((-2.0..=2.0).contains(&a));
    let out = cinder(&["act", ckpt.to_str().unwrap(), "--obs", "1,0"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("expects 3"));
}

#[test]
fn dqn_act_reports_q_values_and_export_writes_torch_layout() {
    let d = tmp("dqnact");
    let out = cinder(&[
        "train",
        "--algo",
        "dqn",
        "--env",
        "CartPole-v1",
        "--steps",
        "300",
        "--out",
        d.to_str().unwrap(),
        "--no-progress",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ckpt = d.join("model.safetensors");
    let act = json_line(&cinder(&[
        "act",
        ckpt.to_str().unwrap(),
        "--obs",
        "0,0,0.05,0",
    ]));
    let q: Vec<f64> = act["q_values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(q.len(), 2);
    let best = if q[1] > q[0] { 1.0 } else { 0.0 };
    assert_eq!(act["action"][0].as_f64().unwrap(), best);
    let exported = d.join("torch.safetensors");
    let out = cinder(&[
        "export",
        ckpt.to_str().unwrap(),
        "--torch-layout",
        "-o",
        exported.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let bytes = std::fs::read(exported).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(
        st.tensor("q_net.layers.0.weight").unwrap().shape(),
        &[256, 4]
    );
}

#[test]
fn unknown_ids_list_the_valid_ones() {
    let out = cinder(&[
        "train",
        "--algo",
        "trpo",
        "--env",
        "CartPole-v1",
        "--steps",
        "10",
        "--no-progress",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown algorithm `trpo`") && err.contains("dqn") && err.contains("random"),
        "{err}"
    );
    let out = cinder(&[
        "train",
        "--algo",
        "random",
        "--env",
        "Hopper-v5",
        "--steps",
        "10",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("Hopper-v5") && err.contains("CartPole-v1"),
        "{err}"
    );
    let out = cinder(&["train", "--backend", "cuda", "--steps", "10"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("flex or ndarray"));
    let out = cinder(&["eval", "/nonexistent.safetensors"]);
    assert_eq!(out.status.code(), Some(1));
}

#[test]
fn envs_lists_every_id_with_spaces() {
    let out = cinder(&["envs", "--json"]);
    assert!(out.status.success());
    let ids: Vec<String> = stdout(&out)
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["id"]
                .as_str()
                .unwrap()
                .to_string()
        })
        .collect();
    for id in [
        "CartPole-v1",
        "Pendulum-v1",
        "PendulumNoVel-v1",
        "Taxi-v4",
        "LectureGrid-v0",
    ] {
        assert!(ids.iter().any(|i| i == id), "{id}");
    }
}

#[test]
fn plot_draws_svg_and_png() {
    let d = tmp("plot");
    for s in ["1", "2"] {
        let run = d.join(format!("run{s}"));
        let out = cinder(&[
            "train",
            "--algo",
            "random",
            "--env",
            "CartPole-v1",
            "--steps",
            "2000",
            "--seed",
            s,
            "--eval-freq",
            "500",
            "--out",
            run.to_str().unwrap(),
            "--no-progress",
        ]);
        assert!(out.status.success());
    }
    let m1 = d.join("run1/metrics.csv");
    let m2 = d.join("run2/metrics.csv");
    for ext in ["svg", "png"] {
        let img = d.join(format!("curve.{ext}"));
        let out = cinder(&[
            "plot",
            m1.to_str().unwrap(),
            m2.to_str().unwrap(),
            "-o",
            img.to_str().unwrap(),
            "--reference",
            "475",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let bytes = std::fs::read(&img).unwrap();
        assert!(bytes.len() > 1000);
        if ext == "png" {
            assert_eq!(&bytes[1..4], b"PNG");
        } else {
            let text = String::from_utf8(bytes).unwrap();
            assert!(text.contains("<svg") && text.contains("run1") && text.contains("run2"));
        }
    }
    let out = cinder(&[
        "plot",
        m1.to_str().unwrap(),
        "-o",
        d.join("x.gif").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
}

#[test]
fn qlearning_trains_and_evaluates_taxi_from_the_cli() {
    let d = tmp("taxi");
    let out = cinder(&[
        "train",
        "--algo",
        "qlearning",
        "--env",
        "Taxi-v4",
        "--out",
        d.to_str().unwrap(),
        "--no-progress",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ckpt = d.join("model.safetensors");
    let eval = json_line(&cinder(&[
        "eval",
        ckpt.to_str().unwrap(),
        "--episodes",
        "200",
    ]));
    assert_eq!(eval["env"], "Taxi-v4");
    // The optimal policy's expected return is 7.93; random is about −770.
    assert!(eval["mean"].as_f64().unwrap() > 7.0, "{eval}");
    let act = json_line(&cinder(&["act", ckpt.to_str().unwrap(), "--obs", "328"]));
    assert_eq!(act["q_values"].as_array().unwrap().len(), 6);
}

#[test]
fn record_then_clone_the_shipped_dqn_from_the_cli() {
    let d = tmp("bc");
    let demos = d.join("demos.safetensors");
    let expert =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/dqn-CartPole-v1.safetensors");
    let rec = json_line(&cinder(&[
        "record",
        expert.to_str().unwrap(),
        "--episodes",
        "10",
        "--out",
        demos.to_str().unwrap(),
    ]));
    assert_eq!(rec["episodes"], 10);
    assert!(rec["return_mean"].as_f64().unwrap() >= 475.0, "{rec}");
    let run = d.join("run");
    let out = cinder(&[
        "train",
        "--algo",
        "bc",
        "--env",
        "CartPole-v1",
        "--demos",
        demos.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--no-progress",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = json_line(&out);
    assert_eq!(summary["steps"], 0, "{summary}");
    let eval = json_line(&cinder(&[
        "eval",
        run.join("model.safetensors").to_str().unwrap(),
        "--episodes",
        "20",
    ]));
    assert!(eval["mean"].as_f64().unwrap() >= 475.0, "{eval}");
    // Demonstrations of another env are refused with the reason.
    let out = cinder(&[
        "train",
        "--algo",
        "bc",
        "--env",
        "Acrobot-v1",
        "--demos",
        demos.to_str().unwrap(),
        "--out",
        d.join("wrong").to_str().unwrap(),
        "--no-progress",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("observation space"), "{err}");
}

#[test]
fn lqr_trains_without_env_steps_and_evaluates_from_the_cli() {
    let d = tmp("lqr");
    let out = cinder(&[
        "train",
        "--algo",
        "lqr",
        "--env",
        "ContinuousCartPole-v0",
        "--out",
        d.to_str().unwrap(),
        "--no-progress",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = json_line(&out);
    assert_eq!(report["steps"], 0);
    assert_eq!(report["eval_mean"], 500.0);
    let ckpt = d.join("model.safetensors");
    let eval = json_line(&cinder(&[
        "eval",
        ckpt.to_str().unwrap(),
        "--episodes",
        "20",
    ]));
    assert_eq!(eval["mean"], 500.0, "{eval}");
    // Upright and at rest: no force; tilted right: push right.
    let act = json_line(&cinder(&[
        "act",
        ckpt.to_str().unwrap(),
        "--obs",
        "0,0,0,0",
    ]));
    assert_eq!(act["action"][0], 0.0, "{act}");
    let act = json_line(&cinder(&[
        "act",
        ckpt.to_str().unwrap(),
        "--obs",
        "0,0,0.05,0",
    ]));
    assert!(act["action"][0].as_f64().unwrap() > 0.0, "{act}");
    // An env it cannot linearise is a clear error, not a panic.
    let out = cinder(&[
        "train",
        "--algo",
        "lqr",
        "--env",
        "CartPole-v1",
        "--no-progress",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("LQR cannot linearise CartPole-v1") && err.contains("ContinuousCartPole-v0"),
        "{err}"
    );
}

/// Starts `cinder train` into `out` and waits until `ready(out)` holds (or panics after 120 s).
fn start_training(args: &[&str], ready: impl Fn() -> bool) -> std::process::Child {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cinder"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while !ready() {
        if let Ok(Some(status)) = child.try_wait() {
            panic!("training ended before the signal: {status}");
        }
        assert!(
            start.elapsed().as_secs() < 120,
            "training never became ready"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child
}

fn signal(child: &std::process::Child, name: &str) {
    let status = Command::new("kill")
        .args([format!("-{name}"), child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

fn latest_step(run: &std::path::Path) -> u64 {
    let text = std::fs::read_to_string(run.join("resume.json")).unwrap();
    serde_json::from_str::<serde_json::Value>(&text).unwrap()["step"]
        .as_u64()
        .unwrap()
}

#[test]
fn sigint_checkpoints_and_resume_finishes_the_run() {
    let d = tmp("sigint");
    let run = d.join("run");
    let metrics = run.join("metrics.csv");
    let has_rows = || std::fs::read_to_string(&metrics).is_ok_and(|t| t.lines().count() > 20);
    let args = [
        "train",
        "--steps",
        "30000",
        "--out",
        run.to_str().unwrap(),
        "--no-progress",
        "--checkpoint-freq",
        "0",
    ];
    let child = start_training(&args, has_rows);
    signal(&child, "INT");
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--resume") && err.contains("interrupted at step"),
        "{err}"
    );
    let stopped_at = latest_step(&run);
    assert!((1..30000).contains(&stopped_at), "{stopped_at}");
    assert!(run.join("model.safetensors").exists());

    // Training into the same directory again is refused: it would overwrite the run.
    let again = cinder(&args);
    assert_eq!(again.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&again.stderr).contains("--overwrite"));

    let out = cinder(&["train", "--resume", run.to_str().unwrap(), "--no-progress"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(json_line(&out)["steps"], 30000);
    let steps: Vec<u64> = std::fs::read_to_string(&metrics)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert!(
        steps.windows(2).all(|w| w[0] <= w[1]),
        "metrics rows out of order"
    );
    assert_eq!(*steps.last().unwrap(), 30000);
}

#[test]
fn a_second_sigint_exits_at_once_and_leaves_the_last_checkpoint_readable() {
    let d = tmp("sigint2");
    let run = d.join("run");
    let has_checkpoint = || run.join("resume.json").exists();
    let args = [
        "train",
        "--steps",
        "50000",
        "--out",
        run.to_str().unwrap(),
        "--no-progress",
        "--checkpoint-freq",
        "2000",
        "--save-replay",
    ];
    let child = start_training(&args, has_checkpoint);
    signal(&child, "INT");
    signal(&child, "INT");
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130));
    let out = cinder(&["train", "--resume", run.to_str().unwrap(), "--no-progress"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn sigterm_stops_like_sigint() {
    let d = tmp("sigterm");
    let run = d.join("run");
    let metrics = run.join("metrics.csv");
    let has_rows = || std::fs::read_to_string(&metrics).is_ok_and(|t| t.lines().count() > 5);
    let child = start_training(
        &[
            "train",
            "--algo",
            "td3",
            "--env",
            "Pendulum-v1",
            "--steps",
            "20000",
            "--out",
            run.to_str().unwrap(),
            "--no-progress",
        ],
        has_rows,
    );
    signal(&child, "TERM");
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130));
    assert!(latest_step(&run) < 20000);
}

#[test]
fn train_with_a_mask_and_kwargs_records_them_and_eval_rebuilds_the_env() {
    let dir = tmp("mask");
    let out_dir = dir.join("run");
    let out = cinder(&[
        "train",
        "--algo",
        "dqn",
        "--env",
        "CartPole-v1",
        "--mask",
        "0,2",
        "--steps",
        "300",
        "--eval-freq",
        "0",
        "--no-progress",
        "--env-kwargs",
        r#"{"sutton_barto_reward": true}"#,
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let settings = std::fs::read_to_string(out_dir.join("run.toml")).unwrap();
    assert!(settings.contains("mask = [0, 2]"), "{settings}");
    assert!(
        settings.contains("sutton_barto_reward = true"),
        "{settings}"
    );
    let checkpoint = out_dir.join("model.safetensors");
    let out = cinder(&["eval", checkpoint.to_str().unwrap(), "--episodes", "2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The agent sees 2 components: `act` refuses the full 4.
    let out = cinder(&["act", checkpoint.to_str().unwrap(), "--obs", "0.0,0.0"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = cinder(&[
        "act",
        checkpoint.to_str().unwrap(),
        "--obs",
        "0.0,0.0,0.0,0.0",
    ]);
    assert_eq!(out.status.code(), Some(1));
    // Bad masks and kwargs are errors before anything is written.
    for bad in [
        vec!["--mask", "0,9"],
        vec!["--env-kwargs", "[1, 2]"],
        vec!["--env-kwargs", r#"{"no_such": 1}"#],
    ] {
        let run = dir.join("bad");
        let mut args = vec![
            "train",
            "--env",
            "CartPole-v1",
            "--steps",
            "10",
            "--no-progress",
        ];
        args.extend(bad.iter().copied());
        args.extend(["--out", run.to_str().unwrap()]);
        let out = cinder(&args);
        assert_eq!(out.status.code(), Some(1), "{bad:?}");
        assert!(!run.exists(), "{bad:?} wrote a run directory");
    }
}

#[cfg(not(feature = "gymnasium"))]
#[test]
fn a_gym_env_without_the_feature_is_a_clear_error() {
    let run = tmp("gym-no-feature").join("run");
    let out = cinder(&[
        "train",
        "--algo",
        "sac",
        "--env",
        "gym:HalfCheetah-v5",
        "--steps",
        "10",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--features gymnasium"), "{stderr}");
    assert!(!run.exists());
}

#[cfg(not(feature = "gymnasium"))]
#[test]
fn a_gym_checkpoint_without_the_feature_says_which_feature_eval_needs() {
    let model =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/sac-HalfCheetah-v5.safetensors");
    let out = cinder(&["eval", model.to_str().unwrap(), "--episodes", "1"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("gym:HalfCheetah-v5") && stderr.contains("--features gymnasium"),
        "{stderr}"
    );
    // Acting needs no env: the policy runs on a given observation.
    let obs = vec!["0.0"; 17].join(",");
    let out = cinder(&["act", model.to_str().unwrap(), "--obs", &obs]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `record` writes demonstrations; naming the checkpoint itself as `--out` would replace the
/// model with them, so it is refused and the model is left as it was.
#[test]
fn record_refuses_to_overwrite_its_checkpoint() {
    let d = tmp("record-self");
    let model = d.join("dqn.safetensors");
    let shipped =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/dqn-CartPole-v1.safetensors");
    std::fs::copy(&shipped, &model).unwrap();
    let before = std::fs::read(&model).unwrap();
    let p = model.to_str().unwrap();
    let out = cinder(&["record", p, "--episodes", "1", "--out", p]);
    assert!(
        !out.status.success(),
        "record over its own checkpoint exited 0"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("the checkpoint itself"), "{stderr}");
    assert_eq!(
        std::fs::read(&model).unwrap(),
        before,
        "the model was changed"
    );
    // Another --out is fine.
    let demos = d.join("demos.safetensors");
    let ok = cinder(&[
        "record",
        p,
        "--episodes",
        "1",
        "--out",
        demos.to_str().unwrap(),
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}

/// A run directory is locked for the life of its run: a second `train` into it (even with
/// `--overwrite`, which would remove the first run's files under it) fails at once with a
/// clear error, and the first run's metrics stay whole.
#[test]
fn a_second_run_in_a_locked_run_directory_is_refused() {
    let d = tmp("locked");
    let run = d.join("run");
    let metrics = run.join("metrics.csv");
    let has_rows = || std::fs::read_to_string(&metrics).is_ok_and(|t| t.lines().count() > 5);
    let first = [
        "train",
        "--steps",
        "200000",
        "--out",
        run.to_str().unwrap(),
        "--no-progress",
        "--checkpoint-freq",
        "0",
    ];
    let child = start_training(&first, has_rows);
    let second = cinder(&[
        "train",
        "--steps",
        "1000",
        "--out",
        run.to_str().unwrap(),
        "--no-progress",
        "--overwrite",
    ]);
    let still_running = std::fs::read_to_string(&metrics).unwrap();
    signal(&child, "INT");
    let first_out = child.wait_with_output().unwrap();
    assert_eq!(second.status.code(), Some(1));
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains("another process is training in"), "{err}");
    assert_eq!(first_out.status.code(), Some(130));
    // The first run's metrics were neither removed nor interleaved: what the second process
    // saw is a prefix of the final file, every row of it whole.
    let after = std::fs::read_to_string(&metrics).unwrap();
    assert!(after.starts_with(&still_running));
    let columns = after.lines().next().unwrap().split(',').count();
    assert!(after.lines().all(|l| l.split(',').count() == columns));
    // Once the first run has ended, the directory is free again.
    let third = cinder(&[
        "train",
        "--steps",
        "300",
        "--out",
        run.to_str().unwrap(),
        "--no-progress",
        "--overwrite",
    ]);
    assert!(
        third.status.success(),
        "{}",
        String::from_utf8_lossy(&third.stderr)
    );
}

#[test]
fn log_format_jsonl_prints_each_evaluation_as_it_happens_and_stop_at_return_ends_the_run() {
    let d = tmp("jsonl");
    let out = cinder(&[
        "train",
        "--algo",
        "random",
        "--env",
        "CartPole-v1",
        "--steps",
        "3000",
        "--eval-freq",
        "1000",
        "--log-format",
        "jsonl",
        "--stop-at-return",
        "1e6",
        "--out",
        d.to_str().unwrap(),
        "--no-progress",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let evals: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|l| l["event"] == "evaluation")
        .collect();
    let metrics = std::fs::read_to_string(d.join("metrics.csv")).unwrap();
    let rows: Vec<Vec<&str>> = metrics
        .lines()
        .filter(|l| l.starts_with("eval,"))
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(evals.len(), 3);
    for (e, row) in evals.iter().zip(&rows) {
        assert_eq!(e["step"].to_string(), row[1]);
        assert_eq!(e["mean"].as_f64().unwrap(), row[3].parse::<f64>().unwrap());
    }
    // The summary comes last; 10⁶ is never reached, so the run used its whole budget.
    assert_eq!(lines.last().unwrap()["steps"], 3000);
    assert!(lines.last().unwrap()["stopped_by"].is_null());
    // A threshold every evaluation meets ends the run at the first one, as a finished run.
    let out = cinder(&[
        "train",
        "--algo",
        "random",
        "--env",
        "CartPole-v1",
        "--steps",
        "3000",
        "--eval-freq",
        "1000",
        "--stop-at-return",
        "-5",
        "--out",
        d.to_str().unwrap(),
        "--overwrite",
        "--no-progress",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = json_line(&out);
    assert_eq!(summary["steps"], 1000);
    assert!(
        summary["stopped_by"]
            .as_str()
            .unwrap()
            .contains("stop_at_return")
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn the_filesystem_root_is_refused_as_a_run_directory() {
    for args in [
        vec![
            "train",
            "--algo",
            "random",
            "--steps",
            "10",
            "--out",
            "/",
            "--no-progress",
        ],
        vec![
            "train",
            "--algo",
            "random",
            "--steps",
            "10",
            "--out",
            "/.",
            "--overwrite",
        ],
    ] {
        let out = cinder(&args);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("filesystem root"), "{err}");
    }
    assert!(!std::path::Path::new("/metrics.csv").exists());
    assert!(!std::path::Path::new("/.lock").exists());
}
