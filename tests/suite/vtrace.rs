//! IMPALA's V-trace: the on-policy reduction to n-step returns, a hand-computed off-policy
//! example with truncated weights, termination, and REINFORCE's use of it.

use cinder::agent::reinforce::OffPolicyCorrection;
use cinder::agent::{Agent, Reinforce, ReinforceConfig};
use cinder::buffer::{Episode, EpisodeStep};
use cinder::config::Backend;
use cinder::env::make;
use cinder::estimate::vtrace;
use cinder::train::Learn;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12 * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn on_policy_targets_are_the_n_step_returns_whatever_the_values() {
    let rewards = [1.0, -0.5, 2.0, 0.25, 3.0];
    let values = [0.3, -1.2, 4.0, 0.0, 2.5];
    let (gamma, bootstrap) = (0.9, 1.7);
    let discounts = [gamma; 5];
    let vt = vtrace(
        &rewards, &values, bootstrap, &discounts, &[0.0; 5], 1.0, 1.0,
    );
    for s in 0..5 {
        let mut g = 0.0;
        for (k, r) in rewards[s..].iter().enumerate() {
            g += gamma.powi(k as i32) * r;
        }
        g += gamma.powi((5 - s) as i32) * bootstrap;
        assert!(close(vt.targets[s], g), "v_{s} = {} vs {g}", vt.targets[s]);
        // On-policy, A_s = r_s + γ v_{s+1} − V(x_s) = v_s − V(x_s).
        assert!(close(vt.advantages[s], g - values[s]), "A_{s}");
    }
}

#[test]
fn truncated_importance_weights_match_the_hand_computed_example() {
    // π/μ = 2 at step 0 (ρ̄ = c̄ = 1 truncate it to 1), 0.5 at step 1; γ = 0.5.
    //   δ_1 = 0.5 (2 + 0.5·2 − 1) = 1,            v_1 = 1 + 1 = 2
    //   δ_0 = 1 (1 + 0.5·1 − 0.5) = 1,            v_0 = 0.5 + 1 + 0.5·1·1 = 2
    //   A_0 = 1 (1 + 0.5·2 − 0.5) = 1.5,          A_1 = 0.5 (2 + 0.5·2 − 1) = 1
    let vt = vtrace(
        &[1.0, 2.0],
        &[0.5, 1.0],
        2.0,
        &[0.5, 0.5],
        &[2f64.ln(), 0.5f64.ln()],
        1.0,
        1.0,
    );
    assert!(
        close(vt.targets[0], 2.0) && close(vt.targets[1], 2.0),
        "{vt:?}"
    );
    assert!(
        close(vt.advantages[0], 1.5) && close(vt.advantages[1], 1.0),
        "{vt:?}"
    );
    // Untruncated (ρ̄ = c̄ = 10): ρ_0 = c_0 = 2, so v_0 = 0.5 + 2·1 + 0.5·2·1 = 3.5.
    let wide = vtrace(
        &[1.0, 2.0],
        &[0.5, 1.0],
        2.0,
        &[0.5, 0.5],
        &[2f64.ln(), 0.5f64.ln()],
        10.0,
        10.0,
    );
    assert!(close(wide.targets[0], 3.5), "{wide:?}");
}

#[test]
fn a_terminal_step_cuts_the_trace() {
    // Discount 0 after step 0: v_0 = r_0 whatever follows.
    let vt = vtrace(
        &[1.0, 5.0],
        &[0.2, 0.7],
        9.0,
        &[0.0, 0.9],
        &[0.0, 0.0],
        1.0,
        1.0,
    );
    assert!(close(vt.targets[0], 1.0), "{vt:?}");
    assert!(close(vt.targets[1], 5.0 + 0.9 * 9.0), "{vt:?}");
}

fn episode(rewards: &[f64], terminated: bool, log_prob: Option<f64>) -> Episode {
    Episode {
        steps: rewards
            .iter()
            .enumerate()
            .map(|(i, &r)| EpisodeStep {
                observation: vec![0.01 * i as f32, 0.0, 0.02, 0.0],
                action: vec![(i % 2) as f32],
                reward: r,
                behaviour_log_prob: log_prob,
            })
            .collect(),
        terminated,
        final_observation: vec![0.5, 0.0, 0.02, 0.0],
    }
}

fn reinforce(correction: OffPolicyCorrection, lag: usize) -> Reinforce {
    let env = make("CartPole-v1").unwrap();
    let config = ReinforceConfig {
        normalize_advantages: false,
        off_policy_correction: correction,
        policy_lag: lag,
        ..ReinforceConfig::default()
    };
    Reinforce::new(config, env.as_ref(), &Backend::Flex.device()).unwrap()
}

#[test]
fn reinforce_on_policy_v_trace_weights_equal_the_baseline_advantages() {
    let episodes = [
        episode(&[1.0; 6], true, None),
        episode(&[1.0, 0.5, 2.0], false, None),
    ];
    let (w_base, g_base) = reinforce(OffPolicyCorrection::None, 0)
        .weights(&episodes)
        .unwrap();
    let (w_vt, g_vt) = reinforce(OffPolicyCorrection::Vtrace, 0)
        .weights(&episodes)
        .unwrap();
    for i in 0..w_base.len() {
        assert!(
            (w_base[i] - w_vt[i]).abs() < 1e-5,
            "weight {i}: {w_base:?} vs {w_vt:?}"
        );
        assert!(
            (g_base[i] - g_vt[i]).abs() < 1e-5,
            "target {i}: {g_base:?} vs {g_vt:?}"
        );
    }
}

#[test]
fn stale_log_probabilities_change_the_v_trace_weights() {
    // A behaviour policy that gave the taken actions probability 0.9 where the current one
    // gives about 0.5: ρ = min(1, 0.5/0.9) < 1 scales every advantage down.
    let on = [episode(&[1.0; 5], true, None)];
    let off = [episode(&[1.0; 5], true, Some(0.9f64.ln()))];
    let agent = reinforce(OffPolicyCorrection::Vtrace, 2);
    let (w_on, _) = agent.weights(&on).unwrap();
    let (w_off, _) = agent.weights(&off).unwrap();
    assert!(
        w_on.iter().zip(&w_off).all(|(a, b)| (a - b).abs() > 1e-3),
        "{w_on:?} vs {w_off:?}"
    );
}

#[test]
fn v_trace_without_a_value_net_is_refused() {
    let env = make("CartPole-v1").unwrap();
    let config = ReinforceConfig {
        baseline: false,
        off_policy_correction: OffPolicyCorrection::Vtrace,
        ..ReinforceConfig::default()
    };
    let err = Reinforce::new(config, env.as_ref(), &Backend::Flex.device())
        .err()
        .expect("refused");
    assert!(err.to_string().contains("V-trace"), "{err}");
}

#[test]
fn a_stale_actor_run_is_deterministic_and_learns_something() {
    let run = || {
        let mut env = make("CartPole-v1").unwrap();
        let config = ReinforceConfig {
            policy_lag: 3,
            off_policy_correction: OffPolicyCorrection::Vtrace,
            seed: 4,
            ..ReinforceConfig::default()
        };
        let mut agent = Reinforce::new(config, env.as_ref(), &Backend::Flex.device()).unwrap();
        agent
            .learn(env.as_mut(), 20_000)
            .unwrap()
            .last_returns_mean
            .unwrap()
    };
    let (a, b) = (run(), run());
    assert_eq!(a.to_bits(), b.to_bits());
    // A uniform-random CartPole policy averages about 22.
    assert!(a > 40.0, "mean of the last 100 training returns: {a}");
}

fn actor_learner_run(
    actors: usize,
    lag: usize,
    correction: OffPolicyCorrection,
    steps: u64,
) -> Vec<f64> {
    use cinder::train::actor_learner::{ActorLearnerConfig, run};
    let env = make("CartPole-v1").unwrap();
    let config = ReinforceConfig {
        seed: 5,
        policy_lag: lag,
        off_policy_correction: correction,
        ..ReinforceConfig::default()
    };
    let mut agent = Reinforce::new(config, env.as_ref(), &Backend::Flex.device()).unwrap();
    let mut eval_env = make("CartPole-v1").unwrap();
    let report = run(
        &mut agent,
        &|| make("CartPole-v1").map_err(Into::into),
        eval_env.as_mut(),
        &ActorLearnerConfig {
            actors,
            lag,
            total_steps: steps,
            eval_freq: 5_000,
            eval_episodes: 3,
        },
    )
    .unwrap();
    assert!(report.steps >= steps && report.updates > 0);
    assert_eq!(agent.steps_trained(), report.steps);
    report.evaluations.iter().map(|(_, e)| e.mean).collect()
}

#[test]
fn actor_threads_give_the_same_run_whatever_their_number() {
    let one = actor_learner_run(1, 2, OffPolicyCorrection::Vtrace, 15_000);
    let three = actor_learner_run(3, 2, OffPolicyCorrection::Vtrace, 15_000);
    assert_eq!(one, three, "the thread count changed the run");
    assert!(one.len() >= 3);
    // It learns: a uniform-random policy scores about 22.
    assert!(one.iter().any(|&r| r > 60.0), "{one:?}");
}
