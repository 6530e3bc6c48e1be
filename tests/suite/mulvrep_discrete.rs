//! μLV-Rep with discrete actions: the Double-DQN target on a hand-made batch, which parameters
//! each step moves, checkpoints and bad actions, and a short run on a memory task against the
//! memoryless DQN.

use burn::tensor::Device;
use cinder::agent::{Agent, DiscreteHead, MuLvRepConfig, MuLvRepDiscrete};
use cinder::buffer::SequenceBatch;
use cinder::config::Backend;
use cinder::env::wrappers::HistoryWindow;
use cinder::env::{Action, Env, make};
use cinder::train::Learn;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

fn quick(seed: u64) -> MuLvRepConfig {
    MuLvRepConfig {
        seed,
        window_len: 5,
        future_len: 1,
        d_model: 16,
        d_ff: 32,
        n_heads: 2,
        latent_dim: 8,
        repr_hidden: vec![32],
        num_noise: 4,
        critic_arch: vec![32],
        learning_starts: 100,
        batch_size: 16,
        ..MuLvRepConfig::default()
    }
}

fn windowed() -> Box<dyn Env> {
    Box::new(HistoryWindow::new(make("RepeatPreviousEasy-v0").unwrap(), 5).unwrap())
}

fn agent(config: MuLvRepConfig, device: &Device) -> (MuLvRepDiscrete, Box<dyn Env>) {
    let mut env = windowed();
    let mut agent = MuLvRepDiscrete::new(config, env.as_ref(), device).unwrap();
    agent.learn(env.as_mut(), 150).unwrap();
    (agent, env)
}

/// Windows seen by acting randomly in the env.
fn some_windows(env: &mut dyn Env, n: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut obs = env.reset(Some(seed));
    let mut out = Vec::new();
    while out.len() < n {
        out.push(obs.clone());
        let step = env.step(&env.action_space().sample(&mut rng)).unwrap();
        obs = if step.done() {
            env.reset(None)
        } else {
            step.observation
        };
    }
    out
}

#[test]
fn the_target_is_reward_plus_discounted_min_of_the_target_critics_at_the_online_argmax() {
    let device = Backend::Flex.device();
    for (double_q, joint) in [(true, false), (false, false), (true, true)] {
        let config = MuLvRepConfig {
            discrete: Some(DiscreteHead {
                double_q,
                ..DiscreteHead::default()
            }),
            critic_trains_representation: joint,
            // Before any update the targets equal the online networks; train a little so that
            // the two critics (and online and target) differ.
            ..quick(3)
        };
        let (agent, mut env) = agent(config, &device);
        let windows = some_windows(env.as_mut(), 6, 11);
        let layout = agent.layout();
        let batch = SequenceBatch {
            size: 3,
            layout,
            future_len: 1,
            windows: windows[0..3].concat(),
            actions: vec![0.0, 2.0, 3.0],
            rewards: vec![0.5, -0.25, 1.0],
            terminated: vec![0.0, 1.0, 0.0],
            future: vec![0.0; 3 * layout.obs_dim],
            future_mask: vec![1.0; 3],
            next_windows: windows[3..6].concat(),
        };
        let y = cinder::nn::to_vec(agent.td_target(&batch));
        let gamma = agent.config().gamma as f32;
        for i in 0..3 {
            // q_values reads the online critics on the representation they train on (the EMA
            // copy, or the online model in the joint mode), target_q_values the targets on
            // the EMA copy: what the target's two roles read.
            let online = agent.q_values(&windows[3 + i]).unwrap();
            let target = agent.target_q_values(&windows[3 + i]).unwrap();
            let min: Vec<f32> = target[0]
                .iter()
                .zip(&target[1])
                .map(|(a, b)| a.min(*b))
                .collect();
            let chooser = if double_q { &online[0] } else { &min };
            let best = (0..chooser.len())
                .max_by(|&a, &b| chooser[a].total_cmp(&chooser[b]))
                .unwrap();
            let want = batch.rewards[i] + gamma * (1.0 - batch.terminated[i]) * min[best];
            assert!(
                (y[i] - want).abs() < 1e-5,
                "double_q {double_q}, row {i}: {} vs {want}",
                y[i]
            );
        }
        assert!(
            (y[1] - batch.rewards[1]).abs() < 1e-7,
            "a terminal row is its reward"
        );
    }
}

#[test]
fn the_critic_step_leaves_the_representation_and_the_elbo_step_the_critics() {
    let device = Backend::Flex.device();
    let (mut agent, _) = agent(quick(5), &device);
    let batch = sample_batch(windowed().as_mut(), &agent);
    let (model, critics) = (
        crate::common::values(agent.model()),
        crate::common::values(agent.critics()),
    );
    agent.critic_step(&batch);
    assert_eq!(
        crate::common::values(agent.model()),
        model,
        "a critic step does not move the representation"
    );
    assert_ne!(
        crate::common::values(agent.critics()),
        critics,
        "it moves the critics"
    );
    let critics = crate::common::values(agent.critics());
    agent.representation_step(&batch);
    assert_ne!(
        crate::common::values(agent.model()),
        model,
        "the ELBO step moves it"
    );
    assert_eq!(
        crate::common::values(agent.critics()),
        critics,
        "and leaves the critics alone"
    );
}

/// A batch cut from a fresh buffer of random steps with the agent's layout.
fn sample_batch(env: &mut dyn Env, agent: &MuLvRepDiscrete) -> SequenceBatch {
    let layout = agent.layout();
    let mut buffer = cinder::buffer::SequenceBuffer::new(
        1000,
        layout.len,
        &cinder::env::Space::bounded(
            vec![f32::NEG_INFINITY; layout.obs_dim],
            vec![f32::INFINITY; layout.obs_dim],
        ),
        env.action_space(),
        9,
    );
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
    let mut obs = env.reset(Some(4));
    for _ in 0..300 {
        let action = env.action_space().sample(&mut rng);
        let step = env.step(&action).unwrap();
        buffer.push(
            layout.current_observation(&obs),
            &action,
            step.reward as f32,
            layout.current_observation(&step.observation),
            step.terminated,
            step.truncated,
        );
        obs = if step.done() {
            env.reset(None)
        } else {
            step.observation
        };
    }
    buffer.sample(32, 1)
}

#[test]
fn checkpoints_rebuild_the_discrete_agent_and_bad_actions_are_errors() {
    let device = Backend::Flex.device();
    let config = MuLvRepConfig {
        critic_trains_representation: true,
        ..quick(8)
    };
    let (mut agent, mut env) = agent(config, &device);
    let windows = some_windows(env.as_mut(), 5, 3);
    let path = std::env::temp_dir().join(format!(
        "cinder-mulvrep-discrete-{}.safetensors",
        std::process::id()
    ));
    agent.save(&path).unwrap();
    let mut loaded = cinder::agent::load(&path, &device).unwrap();
    assert_eq!(loaded.algorithm(), "mulvrep");
    for w in &windows {
        assert_eq!(loaded.act(w, true).unwrap(), agent.act(w, true).unwrap());
        assert_eq!(
            loaded.inspect(w).unwrap().q_values,
            agent.inspect(w).unwrap().q_values
        );
    }
    let direct = MuLvRepDiscrete::load(&path, &device).unwrap();
    assert!(direct.config().critic_trains_representation);
    std::fs::remove_file(&path).ok();

    let n = env.action_space().n().unwrap();
    let bad = cinder::agent::Experience {
        observation: &windows[0],
        action: &Action::Discrete(n),
        reward: 0.0,
        next_observation: &windows[1],
        terminated: false,
        truncated: false,
    };
    assert!(agent.observe(&bad).is_err(), "an action index out of range");
    let continuous = cinder::agent::Experience {
        action: &Action::Continuous(vec![0.5]),
        ..bad
    };
    assert!(agent.observe(&continuous).is_err());
    assert!(
        agent.act(&windows[0][1..], true).is_err(),
        "a window of the wrong length"
    );
    // The UCB bonus is a Box-action option: asked for here, a typed error names it (α = 0,
    // the bonus off, is accepted whatever its other settings).
    let with_bonus = MuLvRepConfig {
        ucb: cinder::agent::actor_critic::features::UcbConfig {
            alpha: 1.0,
            ..Default::default()
        },
        ..quick(8)
    };
    let err = MuLvRepDiscrete::new(with_bonus, windowed().as_ref(), &device)
        .err()
        .expect("the bonus is refused");
    assert!(err.to_string().contains("ucb"), "{err}");
    let off = MuLvRepConfig {
        ucb: cinder::agent::actor_critic::features::UcbConfig {
            alpha: 0.0,
            lambda: 2.0,
            ..Default::default()
        },
        ..quick(8)
    };
    assert!(MuLvRepDiscrete::new(off, windowed().as_ref(), &device).is_ok());
}

#[test]
fn update_every_spaces_the_update_rounds() {
    let device = Backend::Flex.device();
    let fresh = MuLvRepDiscrete::new(quick(2), windowed().as_ref(), &device).unwrap();
    let initial = crate::common::values(fresh.model());
    let trained = |every| {
        let config = MuLvRepConfig {
            update_every: every,
            ..quick(2)
        };
        crate::common::values(agent(config, &device).0.model())
    };
    // 150 steps, learning from step 101: no multiple of 1,000 in 101..=150, five of 10.
    assert_eq!(trained(1000), initial, "no update round yet");
    assert_ne!(trained(10), initial);
    assert_ne!(trained(10), trained(1), "fewer rounds, other parameters");
}

/// The memory issue's smoke test: on RepeatPreviousEasy-v0 (name the suit shown 4 cards ago) a
/// short seeded run of μLV-Rep over 5-step windows learns the task, where DQN on the single
/// observation can only guess (about −0.5).
#[test]
fn a_short_run_on_repeat_previous_easy_beats_the_memoryless_dqn() {
    use cinder::agent::{Dqn, DqnConfig};
    use cinder::train::evaluate;
    let device = Backend::Flex.device();
    let steps = 5000;
    let config = MuLvRepConfig {
        seed: 0,
        window_len: 5,
        future_len: 1,
        d_model: 32,
        d_ff: 64,
        n_heads: 2,
        n_layers: 1,
        latent_dim: 16,
        repr_hidden: vec![64],
        num_noise: 4,
        critic_noise_scale: 0.1,
        critic_trains_representation: true,
        learning_rate: 1e-3,
        repr_learning_rate: 1e-3,
        critic_arch: vec![64],
        learning_starts: 500,
        batch_size: 64,
        gamma: 0.9,
        discrete: Some(DiscreteHead {
            exploration_fraction: 0.2,
            ..DiscreteHead::default()
        }),
        ..MuLvRepConfig::default()
    };
    let mut env = windowed();
    let mut mulvrep = MuLvRepDiscrete::new(config, env.as_ref(), &device).unwrap();
    mulvrep.learn(env.as_mut(), steps).unwrap();
    let with_memory = evaluate(&mut mulvrep, env.as_mut(), 20, 0, true)
        .unwrap()
        .mean;

    let mut plain_env = make("RepeatPreviousEasy-v0").unwrap();
    let dqn_config = DqnConfig {
        learning_starts: 500,
        ..DqnConfig::from_preset("RepeatPreviousEasy-v0").unwrap()
    };
    let mut dqn = Dqn::new(dqn_config, plain_env.as_ref(), &device).unwrap();
    dqn.learn(plain_env.as_mut(), steps).unwrap();
    let memoryless = evaluate(&mut dqn, plain_env.as_mut(), 20, 0, true)
        .unwrap()
        .mean;
    assert!(
        with_memory >= 0.5 && memoryless <= -0.3,
        "μLV-Rep {with_memory}, memoryless DQN {memoryless}"
    );
}

/// Evaluates a shipped memory-task model over `episodes` after checking its window.
fn shipped_model_score(env_id: &str, window_len: usize, episodes: usize) -> f64 {
    use cinder::train::evaluate;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(format!("models/mulvrep-{env_id}.safetensors"));
    let mut agent = MuLvRepDiscrete::load(&path, &Backend::Flex.device()).unwrap();
    assert_eq!(agent.config().window_len, window_len);
    let mut env = HistoryWindow::new(make(env_id).unwrap(), window_len).unwrap();
    evaluate(&mut agent, &mut env, episodes, 0, true)
        .unwrap()
        .mean
}

/// The shipped RepeatPreviousMedium-v0 model (1.000 ± 0.000 on 20 episodes in models/README.md)
/// still names the suit shown 32 cards earlier.
#[test]
fn the_shipped_model_names_the_suit_32_cards_back() {
    let score = shipped_model_score("RepeatPreviousMedium-v0", 33, 5);
    assert!(score >= 0.9, "{score}");
}

/// The shipped RepeatPreviousHard-v0 model (models/README.md) names the suit shown 64 cards
/// earlier.
#[test]
fn the_shipped_model_names_the_suit_64_cards_back() {
    let score = shipped_model_score("RepeatPreviousHard-v0", 65, 5);
    assert!(score >= 0.5, "{score}");
}

/// The shipped TMazePassive-v0 model (corridor 50; models/README.md) walks the corridor and
/// turns to the side shown at the first of its 51 steps, on 20 episodes (a memoryless policy
/// turns to one side whatever the cue and is right about half the time).
#[test]
fn the_shipped_model_remembers_the_t_maze_cue_for_50_steps() {
    let score = shipped_model_score("TMazePassive-v0", 51, 20);
    assert!(score >= 0.99, "{score}");
}
