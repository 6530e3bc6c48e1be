//! Environment semantics beyond the golden traces: typed errors, clipping, time limits,
//! seeding, registry kwargs, wrappers and the Burn adapter.

use cinder::env::toy::{LectureCell, lecture_grid};
use cinder::env::wrappers::{HistoryWindow, ObservationMask, TimeLimit};
use cinder::env::{Action, Env, EnvError, Space, make, make_tabular, make_with};
use rand::SeedableRng;

fn kwargs(json: &str) -> std::collections::BTreeMap<String, serde_json::Value> {
    serde_json::from_str(json).unwrap()
}

#[test]
fn invalid_actions_are_typed_errors_for_every_env() {
    for info in cinder::env::registered() {
        let mut env = make(info.id).unwrap();
        env.reset(Some(0));
        match env.action_space().clone() {
            Space::Discrete(n) => {
                assert_eq!(
                    env.step(&Action::Discrete(n)),
                    Err(EnvError::ActionOutOfRange { action: n, n }),
                    "{}",
                    info.id
                );
                assert!(matches!(
                    env.step(&Action::Continuous(vec![0.0])),
                    Err(EnvError::ActionKind {
                        got: "continuous",
                        ..
                    })
                ));
            }
            Space::Box { .. } => {
                let dim = env.action_space().flat_dim();
                assert_eq!(
                    env.step(&Action::Continuous(vec![0.0; dim + 1])),
                    Err(EnvError::ActionShape {
                        expected: dim,
                        got: dim + 1
                    })
                );
                let mut nan = vec![0.0; dim];
                nan[dim - 1] = f32::NAN;
                assert!(matches!(
                    env.step(&Action::Continuous(nan)),
                    Err(EnvError::NonFiniteAction { index, .. }) if index == dim - 1
                ));
                assert!(matches!(
                    env.step(&Action::Discrete(0)),
                    Err(EnvError::ActionKind {
                        got: "discrete",
                        ..
                    })
                ));
            }
        }
        // A rejected action leaves the episode usable.
        let ok = env
            .action_space()
            .sample(&mut rand::rngs::Xoshiro256PlusPlus::seed_from_u64(1));
        assert!(env.step(&ok).is_ok(), "{}", info.id);
    }
}

#[test]
fn stepping_before_reset_or_after_the_end_needs_a_reset() {
    let mut env = make("CartPole-v1").unwrap();
    assert_eq!(env.step(&Action::Discrete(0)), Err(EnvError::NeedsReset));
    env.reset(Some(3));
    loop {
        if env.step(&Action::Discrete(1)).unwrap().terminated {
            break;
        }
    }
    assert_eq!(env.step(&Action::Discrete(1)), Err(EnvError::NeedsReset));
    env.reset(None);
    assert!(env.step(&Action::Discrete(1)).is_ok());
}

#[test]
fn pendulum_only_truncates_at_its_time_limit() {
    let mut env = make("Pendulum-v1").unwrap();
    env.reset(Some(0));
    for t in 1..=200 {
        let step = env.step(&Action::Continuous(vec![0.5])).unwrap();
        assert!(!step.terminated);
        assert_eq!(step.truncated, t == 200, "step {t}");
    }
    assert_eq!(
        env.step(&Action::Continuous(vec![0.5])),
        Err(EnvError::NeedsReset)
    );
}

#[test]
fn pendulum_clips_torque_where_gymnasium_does() {
    let run = |a: f32| {
        let mut env = make("Pendulum-v1").unwrap();
        env.reset(Some(7));
        env.step(&Action::Continuous(vec![a])).unwrap()
    };
    assert_eq!(run(5.0), run(2.0));
    assert_eq!(run(-9.0), run(-2.0));
    assert_ne!(run(1.0), run(2.0));
}

#[test]
fn mountain_car_clips_the_force_but_charges_the_unclipped_action() {
    let run = |a: f32| {
        let mut env = make("MountainCarContinuous-v0").unwrap();
        env.reset(Some(7));
        env.step(&Action::Continuous(vec![a])).unwrap()
    };
    let (clipped, edge) = (run(3.0), run(1.0));
    assert_eq!(clipped.observation, edge.observation);
    assert!((clipped.reward - (-0.1 * 9.0)).abs() < 1e-9);
    assert!((edge.reward - (-0.1)).abs() < 1e-9);
}

#[test]
fn continuous_cartpole_is_cartpole_with_force_ten_a() {
    let mut discrete = make("CartPole-v1").unwrap();
    let mut continuous = make("ContinuousCartPole-v0").unwrap();
    assert_eq!(discrete.reset(Some(5)), continuous.reset(Some(5)));
    for (d, c) in [(1, 1.0), (0, -1.0), (1, 4.0), (0, -2.5)] {
        let a = discrete.step(&Action::Discrete(d)).unwrap();
        let b = continuous.step(&Action::Continuous(vec![c])).unwrap();
        assert_eq!(a, b);
    }
    let half = continuous.step(&Action::Continuous(vec![0.5])).unwrap();
    let full = discrete.step(&Action::Discrete(1)).unwrap();
    assert_ne!(half.observation, full.observation);
}

#[test]
fn the_same_seed_gives_the_same_episode() {
    for id in [
        "CartPole-v1",
        "Pendulum-v1",
        "Acrobot-v1",
        "FrozenLake-v1",
        "Taxi-v4",
    ] {
        let rollout = |seed: u64| {
            let mut env = make(id).unwrap();
            let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(9);
            let mut trace = vec![env.reset(Some(seed))];
            for _ in 0..50 {
                let a = env.action_space().sample(&mut rng);
                let step = env.step(&a).unwrap();
                trace.push(step.observation.clone());
                if step.done() {
                    trace.push(env.reset(None));
                }
            }
            trace
        };
        assert_eq!(rollout(11), rollout(11), "{id}");
        assert_ne!(rollout(11), rollout(12), "{id}");
    }
}

#[test]
fn reset_ranges_are_gymnasiums() {
    for seed in 0..200 {
        let mut cp = make("CartPole-v1").unwrap();
        assert!(cp.reset(Some(seed)).iter().all(|v| v.abs() <= 0.05));
        let mut p = make("Pendulum-v1").unwrap();
        let obs = p.reset(Some(seed));
        assert!((obs[0].powi(2) + obs[1].powi(2) - 1.0).abs() < 1e-5 && obs[2].abs() <= 1.0);
        let mut mc = make("MountainCarContinuous-v0").unwrap();
        let obs = mc.reset(Some(seed));
        assert!((-0.6..=-0.4).contains(&obs[0]) && obs[1] == 0.0);
        let mut ac = make("Acrobot-v1").unwrap();
        let obs = ac.reset(Some(seed));
        assert!(obs[4].abs() <= 0.1 && obs[5].abs() <= 0.1);
        let mut fl = make("FrozenLake-v1").unwrap();
        assert_eq!(fl.reset(Some(seed)), vec![0.0]);
        let mut taxi = make("Taxi-v4").unwrap();
        let (_, _, pass, dest) = cinder::env::toy::taxi_decode(taxi.reset(Some(seed))[0] as usize);
        assert!(pass < 4 && pass != dest);
    }
}

#[test]
fn registry_errors_name_the_problem() {
    match make("CartPole-v0") {
        Err(EnvError::UnknownEnv { id, known }) => {
            assert_eq!(id, "CartPole-v0");
            assert!(known.contains("CartPole-v1") && known.contains("Taxi-v4"));
        }
        other => panic!("expected UnknownEnv, got {:?}", other.map(|e| e.spec())),
    }
    assert!(matches!(
        make_with("Pendulum-v1", &kwargs(r#"{"gravity": 9.8}"#)),
        Err(EnvError::InvalidArgument { .. })
    ));
    assert!(matches!(
        make_with("FrozenLake-v1", &kwargs(r#"{"is_slippery": "no"}"#)),
        Err(EnvError::InvalidArgument { .. })
    ));
    assert!(matches!(
        make_tabular("CartPole-v1", &kwargs("{}")),
        Err(EnvError::Unsupported { .. })
    ));
}

#[test]
fn registry_kwargs_reach_the_env() {
    let det = make_tabular("FrozenLake-v1", &kwargs(r#"{"is_slippery": false}"#)).unwrap();
    assert_eq!(det.transitions(0, 2).len(), 1);
    let slippery = make_tabular("FrozenLake-v1", &kwargs("{}")).unwrap();
    assert_eq!(slippery.transitions(0, 2).len(), 3);
    let mut light = make_with("Pendulum-v1", &kwargs(r#"{"g": 1.0}"#)).unwrap();
    let mut heavy = make("Pendulum-v1").unwrap();
    light.reset(Some(1));
    heavy.reset(Some(1));
    let a = Action::Continuous(vec![0.0]);
    assert_ne!(light.step(&a).unwrap(), heavy.step(&a).unwrap());
    assert_eq!(light.spec().kwargs["g"], serde_json::json!(1.0));
    assert_eq!(make("Taxi-v4").unwrap().spec().max_episode_steps, Some(200));
}

#[test]
fn lecture_grid_reproduces_the_lectures_two_trajectories() {
    use LectureCell::*;
    let (right, down) = (Action::Discrete(0), Action::Discrete(1));
    let mut env = lecture_grid();
    assert_eq!(env.reset(Some(0)), vec![A as usize as f32]);
    let mut ret = 0.0;
    for (a, next) in [(&right, B), (&right, C)] {
        let s = env.step(a).unwrap();
        assert_eq!(s.observation, vec![next as usize as f32]);
        assert!(!s.terminated);
        ret += s.reward;
    }
    let exit = env.step(&down).unwrap();
    assert!(exit.terminated);
    assert_eq!(ret + exit.reward, -1.0 - 1.0 + 10.0);

    env.reset(None);
    let mut ret = 0.0;
    for (a, next) in [(&right, B), (&down, D), (&right, E)] {
        let s = env.step(a).unwrap();
        assert_eq!(s.observation, vec![next as usize as f32]);
        ret += s.reward;
    }
    let exit = env.step(&right).unwrap();
    assert!(exit.terminated);
    assert_eq!(ret + exit.reward, -1.0 - 1.0 - 1.0 - 10.0);
    // Off-grid moves stay put.
    env.reset(None);
    assert_eq!(
        env.step(&down).unwrap().observation,
        vec![A as usize as f32]
    );
}

#[test]
fn masked_pendulum_sees_cos_and_sin_only() {
    let mut full = make("Pendulum-v1").unwrap();
    let mut masked = make("PendulumNoVel-v1").unwrap();
    assert_eq!(masked.spec().id, "PendulumNoVel-v1");
    assert_eq!(masked.observation_space(), &Space::symmetric(&[1.0, 1.0]));
    let (f, m) = (full.reset(Some(4)), masked.reset(Some(4)));
    assert_eq!(&f[..2], &m[..]);
    for _ in 0..10 {
        let a = Action::Continuous(vec![1.5]);
        let (f, m) = (full.step(&a).unwrap(), masked.step(&a).unwrap());
        assert_eq!(&f.observation[..2], &m.observation[..]);
        assert_eq!(f.reward, m.reward);
    }
    let mut cp = make("CartPoleNoVel-v1").unwrap();
    let mut cp_full = make("CartPole-v1").unwrap();
    let (o, full) = (cp.reset(Some(2)), cp_full.reset(Some(2)));
    assert_eq!(o, vec![full[0], full[2]]);
    assert!(matches!(
        ObservationMask::new(cinder::env::classic::Pendulum::new(), vec![3]),
        Err(EnvError::InvalidArgument { .. })
    ));
    // A repeated index is not a subset, as the message says.
    assert!(matches!(
        ObservationMask::new(cinder::env::classic::Pendulum::new(), vec![0, 0]),
        Err(EnvError::InvalidArgument { .. })
    ));
}

#[test]
fn history_window_pads_masks_and_shifts() {
    let inner = TimeLimit::new(cinder::env::classic::CartPole::new(), 500);
    let mut env = HistoryWindow::new(inner, 3).unwrap();
    let layout = env.layout();
    assert_eq!(
        (layout.obs_dim, layout.act_dim, layout.token_dim()),
        (4, 2, 7)
    );
    assert_eq!(env.observation_space().flat_dim(), 21);
    let o0 = {
        let mut plain = make("CartPole-v1").unwrap();
        plain.reset(Some(8))
    };
    let w0 = env.reset(Some(8));
    assert_eq!(layout.valid(&w0), vec![false, false, true]);
    assert!(w0[..14].iter().all(|&v| v == 0.0), "padding is zeros");
    assert_eq!(&w0[14..18], &o0[..]);
    assert_eq!(&w0[18..20], &[0.0, 0.0], "no previous action at the start");
    let w1 = env.step(&Action::Discrete(1)).unwrap().observation;
    assert_eq!(layout.valid(&w1), vec![false, true, true]);
    assert_eq!(
        layout.token(&w1, 1),
        layout.token(&w0, 2),
        "tokens shift left"
    );
    assert_eq!(
        &layout.token(&w1, 2)[4..6],
        &[0.0, 1.0],
        "one-hot previous action"
    );
    env.step(&Action::Discrete(0)).unwrap();
    let w3 = env.step(&Action::Discrete(0)).unwrap().observation;
    assert_eq!(layout.valid(&w3), vec![true, true, true]);
    assert_eq!(&layout.token(&w3, 0)[4..6], &[0.0, 1.0]);
    assert!(env.observation_space().contains(&w3));
    let w = env.reset(Some(9));
    assert_eq!(
        layout.valid(&w),
        vec![false, false, true],
        "reset clears the history"
    );
    assert!(HistoryWindow::new(make("Pendulum-v1").unwrap(), 0).is_err());
}

#[test]
fn box_samples_stay_in_bounds() {
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(0);
    let space = Space::bounded(vec![-2.0, 0.0], vec![2.0, 0.5]);
    for _ in 0..1000 {
        let Action::Continuous(a) = space.sample(&mut rng) else {
            panic!("box samples are continuous")
        };
        assert!(space.contains(&a));
    }
    assert!(!space.contains(&[3.0, 0.1]));
    assert!(!space.contains(&[f32::NAN, 0.1]));
    assert_eq!(
        Action::from_slice(&Space::Discrete(3), &[1.5]),
        Err(EnvError::NotAnIndex { value: 1.5, n: 3 })
    );
}

#[test]
fn burn_adapter_steps_a_registered_env() {
    use burn::rl::Environment;
    use cinder::env::burn_adapter::{BurnEnv, ValidAction};
    let mut env = BurnEnv::<200>::new("Pendulum-v1", Some(0)).unwrap();
    assert!(ValidAction::new(env.action_space(), Action::Continuous(vec![f32::NAN])).is_err());
    let a = ValidAction::new(env.action_space(), Action::Continuous(vec![0.0])).unwrap();
    let mut truncated_at = None;
    for t in 1..=200 {
        let r = env.step(a.clone());
        assert!(!r.done);
        if r.truncated {
            truncated_at = Some(t);
        }
        assert_eq!(env.state(), r.next_state);
    }
    assert_eq!(truncated_at, Some(200));
    env.reset();
    assert_eq!(env.state().len(), 3);
    assert!(
        BurnEnv::<500>::new("Pendulum-v1", None).is_err(),
        "MAX_STEPS must match the limit"
    );
}

#[test]
fn spaces_round_trip_through_json_with_infinite_bounds() {
    for info in cinder::env::registered() {
        for space in [&info.observation_space, &info.action_space] {
            let json = serde_json::to_string(space).unwrap();
            let back: Space = serde_json::from_str(&json).unwrap();
            assert_eq!(&back, space, "{json}");
        }
    }
    let cartpole = make("CartPole-v1").unwrap();
    let json = serde_json::to_string(cartpole.observation_space()).unwrap();
    assert!(
        json.contains(r#""-inf""#) && json.contains(r#""inf""#),
        "{json}"
    );
}

#[test]
fn a_history_window_is_part_of_the_spec_and_rebuilt_from_it() {
    let env = HistoryWindow::new(make("PendulumNoVel-v1").unwrap(), 4).unwrap();
    let spec = env.spec();
    assert_eq!(spec.history_window, Some(4));
    assert_eq!(spec.id, "PendulumNoVel-v1");
    let json = serde_json::to_string(&spec).unwrap();
    let mut rebuilt = cinder::env::make_from_spec(&serde_json::from_str(&json).unwrap()).unwrap();
    assert_eq!(rebuilt.observation_space(), env.observation_space());
    assert_eq!(rebuilt.reset(Some(1)).len(), 4 * (2 + 1 + 1));
}

#[test]
fn acrobot_wraps_an_enormous_angle_without_looping_forever() {
    // Found by the golden-trace fuzzer: a trace whose state held ~1e300 made Acrobot's
    // one-period-at-a-time wrap loop for good.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut env = cinder::env::make("Acrobot-v1").unwrap();
        env.reset(Some(0));
        env.set_state(&[1e300, -1e300, 0.0, 0.0]).unwrap();
        let step = env.step(&cinder::env::Action::Discrete(1));
        let _ = tx.send(step.map(|s| s.observation));
    });
    let obs = rx
        .recv_timeout(std::time::Duration::from_secs(20))
        .expect("Acrobot's step did not return within 20 s")
        .unwrap();
    assert_eq!(obs.len(), 6);
}

#[test]
fn a_mask_in_the_spec_is_rebuilt_and_composes_with_registered_masks() {
    let mut spec = cinder::env::EnvSpec::new("Pendulum-v1");
    spec.observation_mask = Some(vec![2, 0]);
    spec.history_window = Some(3);
    let mut env = cinder::env::make_from_spec(&spec).unwrap();
    // The made env's spec fills in the registered time limit.
    spec.max_episode_steps = Some(200);
    assert_eq!(env.spec(), spec);
    let full = make("Pendulum-v1").unwrap().reset(Some(4));
    let window = env.reset(Some(4));
    // The newest of the 3 tokens [θ̇, cos θ, prev action, valid] is last.
    assert_eq!(
        &window[window.len() - 4..window.len() - 2],
        &[full[2], full[0]]
    );
    // A mask on a registered masked env (PendulumNoVel keeps cos θ, sin θ) records its
    // components in terms of that env's observation, which its id already stands for.
    let masked = ObservationMask::new(make("PendulumNoVel-v1").unwrap(), vec![1]).unwrap();
    assert_eq!(masked.spec().id, "PendulumNoVel-v1");
    assert_eq!(masked.spec().observation_mask, Some(vec![1]));
    let twice = ObservationMask::new(masked, vec![0]).unwrap();
    assert_eq!(twice.spec().observation_mask, Some(vec![1]));
}

#[cfg(not(feature = "gymnasium"))]
#[test]
fn gym_ids_without_the_feature_name_the_feature() {
    let error = make("gym:HalfCheetah-v5").err().unwrap();
    assert_eq!(
        error,
        EnvError::NeedsFeature {
            env: "gym:HalfCheetah-v5".into(),
            feature: "gymnasium"
        }
    );
    assert!(
        error.to_string().contains("--features gymnasium"),
        "{error}"
    );
}

/// Runs one episode of `policy(observation history) → action`; returns (return, steps).
fn episode(
    env: &mut dyn Env,
    seed: u64,
    policy: &mut dyn FnMut(&[Vec<f32>]) -> usize,
) -> (f64, usize) {
    let mut history = vec![env.reset(Some(seed))];
    let (mut total, mut steps) = (0.0, 0);
    loop {
        let step = env.step(&Action::Discrete(policy(&history))).unwrap();
        total += step.reward;
        steps += 1;
        assert!(!step.truncated, "the memory tasks end themselves");
        history.push(step.observation.clone());
        if step.terminated {
            return (total, steps);
        }
    }
}

fn argmax(v: &[f32]) -> usize {
    v.iter().position(|&x| x == 1.0).expect("one-hot")
}

#[test]
fn repeat_previous_pays_one_for_perfect_memory_and_about_nothing_for_none() {
    for (id, k, steps) in [
        ("RepeatPreviousEasy-v0", 4, 51),
        ("RepeatPreviousMedium-v0", 32, 103),
        ("RepeatPreviousHard-v0", 64, 155),
    ] {
        let mut env = make(id).unwrap();
        // The suit shown k − 1 steps before the current one (POPGym's hand[-k]).
        let mut remember = |h: &[Vec<f32>]| {
            if h.len() >= k {
                argmax(&h[h.len() - k])
            } else {
                0
            }
        };
        let (total, n) = episode(env.as_mut(), 3, &mut remember);
        assert_eq!(n, steps, "{id}");
        assert!((total - 1.0).abs() < 1e-9, "{id}: {total}");
        // Naming the current suit is right a quarter of the time: about −0.5.
        let mut memoryless = |h: &[Vec<f32>]| argmax(h.last().unwrap());
        let mean = (0..50)
            .map(|s| episode(env.as_mut(), s, &mut memoryless).0)
            .sum::<f64>()
            / 50.0;
        assert!((-0.65..-0.35).contains(&mean), "{id}: memoryless {mean}");
    }
}

#[test]
fn count_recall_pays_one_for_counting_from_the_observations() {
    let mut env = make("CountRecallEasy-v0").unwrap();
    assert_eq!(env.action_space(), &Space::Discrete(26));
    // A count of 26 (every card of a colour seen, possible near the end) has no action in the
    // paper era's Discrete(26): those steps are lost whatever the policy.
    let unanswerable = std::cell::Cell::new(0);
    let mut count = |h: &[Vec<f32>]| {
        let last = h.last().unwrap();
        let query = argmax(&last[2..]);
        let n = h.iter().filter(|o| argmax(&o[..2]) == query).count();
        if n > 25 {
            unanswerable.set(unanswerable.get() + 1);
        }
        n.min(25)
    };
    for seed in 0..5 {
        unanswerable.set(0);
        let (total, steps) = episode(env.as_mut(), seed, &mut count);
        assert_eq!(steps, 51);
        let expected = 1.0 - 2.0 * unanswerable.get() as f64 / 51.0;
        assert!(
            (total - expected).abs() < 1e-9,
            "seed {seed}: {total} vs {expected}"
        );
    }
}

#[test]
fn tmaze_pays_one_with_the_cue_remembered_and_half_without() {
    let mut env = make("TMazePassive-v0").unwrap();
    let mut remember = |h: &[Vec<f32>]| match h.len() {
        51 => {
            if h[0][1] > 0.0 {
                1
            } else {
                3
            }
        }
        _ => 0,
    };
    for seed in 0..10 {
        assert_eq!(episode(env.as_mut(), seed, &mut remember), (1.0, 51));
    }
    let mut always_up = |h: &[Vec<f32>]| if h.len() == 51 { 1 } else { 0 };
    let mean = (0..400)
        .map(|s| episode(env.as_mut(), s, &mut always_up).0)
        .sum::<f64>()
        / 400.0;
    assert!((0.42..0.58).contains(&mean), "memoryless {mean}");
    // Dawdling costs −1/corridor_len per step behind schedule.
    let mut wait_once = |h: &[Vec<f32>]| if h.len() == 1 { 2 } else { 0 };
    let (total, _) = episode(env.as_mut(), 0, &mut wait_once);
    assert!(total < 0.0, "{total}");
    assert!(make_with("TMazePassive-v0", &kwargs(r#"{"corridor_len": 0}"#)).is_err());
}

#[test]
fn memory_task_states_that_are_not_a_deck_or_a_side_are_errors() {
    for id in ["RepeatPreviousEasy-v0", "CountRecallEasy-v0"] {
        let mut env = make(id).unwrap();
        env.reset(Some(0));
        let n = if id.starts_with("Count") { 104 } else { 52 };
        let mut repeated: Vec<f64> = (0..n).map(|i| (i % 52) as f64).collect();
        repeated[1] = 0.0;
        for bad in [vec![], vec![0.0; 3], repeated, vec![f64::NAN; n]] {
            assert!(
                env.set_state(&bad).is_err(),
                "{id}: {} values accepted",
                bad.len()
            );
        }
    }
    let mut maze = make("TMazePassive-v0").unwrap();
    maze.reset(Some(0));
    for bad in [vec![], vec![0.0], vec![1.0, 1.0]] {
        assert!(maze.set_state(&bad).is_err());
    }
}
