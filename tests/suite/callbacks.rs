//! Callbacks in the training loop: each event reaches them as metrics.csv records it, a
//! callback can end the run (which then ends as a finished one), and callbacks that never stop
//! leave the run's numbers unchanged.

use std::cell::RefCell;
use std::path::Path;
use std::rc::Rc;

use cinder::agent::{Dqn, DqnConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::train::callback::{Callback, Control, EvaluationView};
use cinder::train::{MetricsRow, MetricsTable, TrainConfig, Trainer};

#[derive(Default)]
struct Seen {
    episodes: Vec<(u64, f64)>,
    evaluations: Vec<(u64, f64, Option<f64>)>,
    checkpoints: Vec<u64>,
}

/// Records what it is shown; stops at the evaluation of `stop_at_step`, if given.
struct Recorder(Rc<RefCell<Seen>>, Option<u64>);

impl Callback for Recorder {
    fn on_episode_end(&mut self, row: &MetricsRow) -> Control {
        self.0
            .borrow_mut()
            .episodes
            .push((row.step, row.episode_return));
        Control::Continue
    }
    fn on_evaluation(&mut self, e: &EvaluationView<'_>) -> Control {
        self.0
            .borrow_mut()
            .evaluations
            .push((e.step, e.result.mean, e.previous_best));
        match self.1 {
            Some(step) if e.step == step => Control::Stop(format!("asked to at {step}")),
            _ => Control::Continue,
        }
    }
    fn on_checkpoint(&mut self, step: u64, dir: &Path) -> Control {
        assert!(dir.join(format!("resume-{step}")).is_dir());
        self.0.borrow_mut().checkpoints.push(step);
        Control::Continue
    }
}

fn dqn_run(
    dir: &Path,
    config: TrainConfig,
    callback: Option<Recorder>,
) -> cinder::train::TrainReport {
    let _ = std::fs::remove_dir_all(dir);
    let mut env = make("CartPole-v1").unwrap();
    let agent_config = DqnConfig {
        learning_starts: 200,
        target_update_interval: 200,
        ..DqnConfig::default()
    };
    let mut agent = Dqn::new(agent_config, env.as_ref(), &Backend::Flex.device()).unwrap();
    let mut trainer = Trainer::new(config).run_dir(dir);
    if let Some(c) = callback {
        trainer = trainer.callback(c);
    }
    trainer.run(&mut agent, env.as_mut()).unwrap()
}

fn config() -> TrainConfig {
    TrainConfig {
        total_steps: 2000,
        eval_freq: 500,
        eval_episodes: 2,
        checkpoint_freq: 1000,
        ..TrainConfig::default()
    }
}

fn tmp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("cinder-callbacks-{name}-{}", std::process::id()))
}

#[test]
fn callbacks_see_every_episode_evaluation_and_checkpoint_and_change_nothing() {
    let seen = Rc::new(RefCell::new(Seen::default()));
    let (with, without) = (tmp("with"), tmp("without"));
    let report = dqn_run(&with, config(), Some(Recorder(seen.clone(), None)));
    dqn_run(&without, config(), None);
    assert_eq!(report.steps, 2000);
    assert_eq!(report.stopped_by, None);
    let table = MetricsTable::read(&with.join("metrics.csv")).unwrap();
    let seen = seen.borrow();
    assert_eq!(seen.episodes, table.series("train"));
    let evals: Vec<(u64, f64)> = seen.evaluations.iter().map(|e| (e.0, e.1)).collect();
    assert_eq!(evals, table.series("eval"));
    // Each evaluation is shown the best before it.
    let mut best: Option<f64> = None;
    for &(_, mean, previous_best) in &seen.evaluations {
        assert_eq!(previous_best, best);
        best = Some(best.map_or(mean, |b: f64| b.max(mean)));
    }
    // Checkpoints before the last step (the end writes model.safetensors instead).
    assert_eq!(seen.checkpoints, vec![1000]);
    let other = MetricsTable::read(&without.join("metrics.csv")).unwrap();
    assert_eq!(table.series("train"), other.series("train"));
    assert_eq!(table.series("eval"), other.series("eval"));
}

#[test]
fn a_callback_ends_the_run_as_a_finished_one() {
    let seen = Rc::new(RefCell::new(Seen::default()));
    let dir = tmp("stop");
    let report = dqn_run(&dir, config(), Some(Recorder(seen.clone(), Some(1000))));
    assert_eq!(report.steps, 1000);
    assert_eq!(report.stopped_by.as_deref(), Some("asked to at 1000"));
    let evals = MetricsTable::read(&dir.join("metrics.csv"))
        .unwrap()
        .series("eval");
    assert_eq!(
        evals.iter().map(|e| e.0).collect::<Vec<_>>(),
        vec![500, 1000]
    );
    assert!(dir.join("model.safetensors").is_file());
    let latest = std::fs::read_to_string(dir.join("resume.json")).unwrap();
    assert!(latest.contains("finished"), "{latest}");
}

#[test]
fn stop_at_return_and_no_improvement_end_the_run_at_the_evaluation_that_meets_them() {
    let dir = tmp("threshold");
    // Every return of CartPole is at least 8: the first evaluation meets it.
    let report = dqn_run(
        &dir,
        TrainConfig {
            stop_at_return: Some(1.0),
            ..config()
        },
        None,
    );
    assert_eq!(report.steps, 500);
    assert!(report.stopped_by.unwrap().contains("stop_at_return"));
    // No return reaches 10⁶: the run goes to its budget.
    let report = dqn_run(
        &dir,
        TrainConfig {
            stop_at_return: Some(1e6),
            ..config()
        },
        None,
    );
    assert_eq!((report.steps, report.stopped_by), (2000, None));
    // Patience 1 stops at the first evaluation that is no new best (ties are none).
    let report = dqn_run(
        &dir,
        TrainConfig {
            stop_after_no_improvement: Some(1),
            ..config()
        },
        None,
    );
    let evals = MetricsTable::read(&dir.join("metrics.csv"))
        .unwrap()
        .series("eval");
    let first_miss = (1..evals.len()).find(|&i| {
        let best_before = evals[..i].iter().map(|p| p.1).fold(f64::MIN, f64::max);
        evals[i].1 <= best_before
    });
    assert_eq!(report.steps, first_miss.map_or(2000, |i| evals[i].0));
    assert_eq!(report.stopped_by.is_some(), first_miss.is_some());
    let bad = TrainConfig {
        stop_after_no_improvement: Some(0),
        ..config()
    };
    assert!(bad.validate().is_err());
    assert!(
        TrainConfig {
            stop_at_return: Some(f64::NAN),
            ..config()
        }
        .validate()
        .is_err()
    );
}
