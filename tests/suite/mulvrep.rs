//! μLV-Rep: the diagonal-Gaussian KL, what the prior and encoder may see, the ELBO on a
//! synthetic linear-Gaussian POMDP, checkpoints, determinism, LV-Rep (L = 1) and the shipped
//! model.

use crate::common::t2;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Device;
use cinder::agent::{Agent, MuLvRep, MuLvRepConfig};
use cinder::buffer::SequenceBuffer;
use cinder::config::Backend;
use cinder::env::wrappers::{HistoryLayout, HistoryWindow};
use cinder::env::{Action, Env, Space, make};
use cinder::nn::{Activation, WindowEncoderConfig, to_vec};
use cinder::repr::elbo::{
    DiagGaussian, LatentModel, LatentModelConfig, SequenceTensors, gaussian_kl,
};
use cinder::train::{Learn, evaluate};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

#[test]
fn diagonal_gaussian_kl_matches_the_closed_form_and_monte_carlo() {
    let d = Backend::Flex.device();
    let (mq, lq, mp, lp) = (
        [0.3f32, -1.0],
        [-0.5f32, 0.2],
        [0.0f32, 0.5],
        [0.1f32, -0.3],
    );
    let q = DiagGaussian {
        mean: t2(&mq, 2, &d),
        log_std: t2(&lq, 2, &d),
    };
    let p = DiagGaussian {
        mean: t2(&mp, 2, &d),
        log_std: t2(&lp, 2, &d),
    };
    let kl = to_vec(gaussian_kl(&q, &p))[0] as f64;
    let mut closed = 0.0;
    for i in 0..2 {
        let (sq, sp) = ((lq[i] as f64).exp(), (lp[i] as f64).exp());
        closed += (sp / sq).ln()
            + (sq * sq + (mq[i] - mp[i]) as f64 * (mq[i] - mp[i]) as f64) / (2.0 * sp * sp)
            - 0.5;
    }
    assert!((kl - closed).abs() < 1e-5, "{kl} vs {closed}");
    // Monte-Carlo: E_q[log q(z) − log p(z)].
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let n = 200_000;
    let log_n = |z: f64, m: f64, ls: f64| -0.5 * ((z - m) / ls.exp()).powi(2) - ls;
    let mut acc = 0.0;
    for _ in 0..n {
        for i in 0..2 {
            let z = mq[i] as f64 + (lq[i] as f64).exp() * cinder::env::standard_normal(&mut rng);
            acc += log_n(z, mq[i] as f64, lq[i] as f64) - log_n(z, mp[i] as f64, lp[i] as f64);
        }
    }
    let mc = acc / n as f64;
    assert!((mc - closed).abs() < 0.02, "Monte-Carlo {mc} vs {closed}");
    assert!(to_vec(gaussian_kl(&q, &q))[0].abs() < 1e-6, "KL(q‖q) = 0");
}

fn small_config() -> LatentModelConfig {
    LatentModelConfig {
        encoder: WindowEncoderConfig {
            d_model: 16,
            d_ff: 32,
            n_heads: 2,
            n_layers: 2,
            dropout: 0.0,
        },
        future_len: 3,
        latent_dim: 8,
        hidden: vec![32],
        activation: Activation::Elu,
        kl_coef: 1.0,
        kl_balance: None,
        reward_coef: 1.0,
        log_std_min: -10.0,
        log_std_max: 2.0,
        bounded_heads: false,
    }
}

fn model(layout: HistoryLayout, device: &Device) -> LatentModel {
    device.seed(1);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    LatentModel::new(&small_config(), layout, 1, &mut rng, device)
}

#[test]
fn the_prior_never_sees_the_future_and_padding_changes_nothing() {
    let d = Backend::Flex.device();
    let layout = HistoryLayout {
        len: 4,
        obs_dim: 2,
        act_dim: 1,
    };
    let m = model(layout, &d);
    // One window: slots 0 and 1 padded, slots 2 and 3 valid.
    let mut w = vec![0.0f32; layout.flat_dim()];
    for (slot, obs) in [(2, [0.5, -0.2]), (3, [0.1, 0.9])] {
        let t = slot * layout.token_dim();
        w[t..t + 2].copy_from_slice(&obs);
        w[t + 2] = 0.3;
        w[t + 3] = 1.0;
    }
    let h = |w: &[f32]| to_vec(m.embed(t2(w, layout.flat_dim(), &d)));
    let base = h(&w);
    let mut padded = w.clone();
    padded[0] = 7.0;
    padded[1] = -3.0;
    padded[2] = 0.9; // garbage in a padded slot (its valid flag stays 0)
    assert_eq!(h(&padded), base, "a padded step changes nothing");
    let mut older = w.clone();
    older[2 * layout.token_dim()] = -0.5;
    assert_ne!(h(&older), base, "a valid older step does change h(x)");
    // The newest step counts as real whatever its flag says: a hand-made window with every
    // flag 0 gets an answer (no attention row without a key to weigh), the same as with it set.
    let mut unflagged = w.clone();
    unflagged[3 * layout.token_dim() + 3] = 0.0;
    assert_eq!(h(&unflagged), base, "the newest step's flag is not read");
    let blank = h(&vec![0.0; layout.flat_dim()]);
    assert!(blank.iter().all(|v| v.is_finite()), "{blank:?}");

    let hx = m.embed(t2(&w, layout.flat_dim(), &d));
    let a = t2(&[0.4], 1, &d);
    let prior = to_vec(m.prior(hx.clone(), a.clone()).mean);
    let post = |future: &[f32]| {
        to_vec(
            m.posterior(
                hx.clone(),
                a.clone(),
                t2(future, 6, &d),
                t2(&[1.0, 1.0, 1.0], 3, &d),
            )
            .mean,
        )
    };
    let (f1, f2) = (
        [0.1f32, 0.2, 0.3, 0.4, 0.5, 0.6],
        [0.9f32, -0.2, 0.3, 0.0, -0.5, 0.6],
    );
    assert_ne!(post(&f1), post(&f2), "the posterior reads the future");
    assert_eq!(
        to_vec(m.prior(hx, a).mean),
        prior,
        "the prior's inputs contain no future"
    );
}

/// Every parameter's gradient that `grads` holds, in visiting order.
struct Grads<'a>(&'a GradientsParams, Vec<Vec<f32>>);

impl burn::module::ModuleVisitor for Grads<'_> {
    fn visit_float<const D: usize>(
        &mut self,
        param: &burn::module::Param<burn::tensor::Tensor<D>>,
    ) {
        if let Some(g) = self.0.get::<D>(param.id) {
            self.1.push(to_vec(g));
        }
    }
}

#[test]
fn the_newest_token_encoder_equals_the_full_transformer_in_values_and_gradients() {
    // `h(x)` runs cinder's own layers (linear maps per token) and evaluates the last at the
    // newest position only; it must be Burn's full transformer's output there, and train the
    // same parameters by the same gradients. At L = 33 Burn runs its linear maps as batched
    // products, at L = 6 as one product: both paths are compared.
    for len in [6, 33] {
        newest_token_encoder_matches_the_full_transformer(len);
    }
}

fn newest_token_encoder_matches_the_full_transformer(len: usize) {
    let ad = Backend::Flex.device().autodiff();
    let layout = HistoryLayout {
        len,
        obs_dim: 3,
        act_dim: 2,
    };
    let m = model(layout, &ad);
    let batch = 5;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
    let mut w: Vec<f32> = (0..batch * layout.flat_dim())
        .map(|_| cinder::env::standard_normal(&mut rng) as f32)
        .collect();
    for (row, valid_from) in [0, 2, 5, 1, 3].into_iter().enumerate() {
        for slot in 0..layout.len {
            w[row * layout.flat_dim() + slot * layout.token_dim() + layout.token_dim() - 1] =
                if slot >= valid_from { 1.0 } else { 0.0 };
        }
    }
    let weights: Vec<f32> = (0..batch * 16)
        .map(|_| cinder::env::standard_normal(&mut rng) as f32)
        .collect();
    let run = |full: bool| {
        let x = t2(&w, layout.flat_dim(), &ad);
        let h = if full {
            let all = m.encoder.forward_all_positions(x);
            let [b, l, d] = all.dims();
            all.slice([0..b, l - 1..l, 0..d]).reshape([b, d])
        } else {
            m.encoder.forward(x)
        };
        let value = to_vec(h.clone());
        let grads =
            GradientsParams::from_grads((h * t2(&weights, 16, &ad)).sum().backward(), &m.encoder);
        let mut collected = Grads(&grads, Vec::new());
        m.encoder.visit(&mut collected);
        (value, collected.1)
    };
    let (newest, newest_grads) = run(false);
    let (full, full_grads) = run(true);
    assert_eq!(newest.len(), batch * 16);
    for (a, b) in newest.iter().zip(&full) {
        assert!(
            (a - b).abs() < 1e-5,
            "L = {len}: h(x) {a} vs the full transformer's {b}"
        );
    }
    assert_eq!(
        newest_grads.len(),
        full_grads.len(),
        "the same parameters train"
    );
    assert!(
        newest_grads.len() > 10,
        "every layer's parameters have gradients"
    );
    for (ga, gb) in newest_grads.iter().zip(&full_grads) {
        for (a, b) in ga.iter().zip(gb) {
            assert!(
                (a - b).abs() < 1e-4 * (1.0 + b.abs()),
                "L = {len}: gradient {a} vs {b}"
            );
        }
    }
}

/// A linear-Gaussian POMDP: s = (position, velocity), s' = A s + B a + 0.02 ξ, the agent
/// observes the position only.
fn fill_linear_gaussian(buffer: &mut SequenceBuffer, steps: usize, seed: u64) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut n = || cinder::env::standard_normal(&mut rng) as f32;
    let mut s = [0.0f32, 0.0];
    for t in 0..steps {
        if t % 50 == 0 {
            s = [0.5 * n(), 0.5 * n()];
        }
        let a = (0.5 * n()).clamp(-1.0, 1.0);
        let next = [s[0] + 0.1 * s[1], 0.95 * s[1] + 0.1 * a];
        let next = [next[0] + 0.02 * n(), next[1] + 0.02 * n()];
        let reward = -next[0] * next[0];
        buffer.push(
            &[s[0]],
            &Action::Continuous(vec![a]),
            reward,
            &[next[0]],
            false,
            t % 50 == 49,
        );
        s = next;
    }
}

/// A sampled batch as the model's tensors on `device` (actions of one component, the
/// `small_config` future length).
fn batch_tensors(
    b: &cinder::buffer::SequenceBatch,
    layout: HistoryLayout,
    device: &Device,
) -> SequenceTensors {
    let l = small_config().future_len;
    SequenceTensors {
        windows: t2(&b.windows, layout.flat_dim(), device),
        actions: t2(&b.actions, 1, device),
        rewards: t2(&b.rewards, 1, device),
        future: t2(&b.future, l * layout.obs_dim, device),
        future_mask: t2(&b.future_mask, l, device),
    }
}

#[test]
fn the_elbo_learns_a_linear_gaussian_pomdp() {
    let d = Backend::Flex.device();
    let ad = d.clone().autodiff();
    let layout = HistoryLayout {
        len: 4,
        obs_dim: 1,
        act_dim: 1,
    };
    let mut buffer = SequenceBuffer::new(
        10_000,
        4,
        &Space::symmetric(&[10.0]),
        &Space::symmetric(&[1.0]),
        0,
    );
    fill_linear_gaussian(&mut buffer, 10_000, 3);
    let mut m = {
        ad.seed(2);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
        LatentModel::new(&small_config(), layout, 1, &mut rng, &ad)
    };
    let mut opt = AdamConfig::new().with_epsilon(1e-8).init();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
    // Held-out batch: prediction error of the decoded *prior* mean (no future seen).
    let held = buffer.sample(512, 3);
    let predict_error = |m: &LatentModel| {
        let v = m.valid();
        let t = batch_tensors(&held, layout, &d);
        let prior = v.prior(v.embed(t.windows), t.actions);
        let (pred, _) = v.decode(prior.mean);
        let diff = (pred - t.future).powi_scalar(2) * t.future_mask.clone();
        (diff.sum() / t.future_mask.sum()).into_scalar::<f32>()
    };
    let (mut first, mut last) = (None, 0.0);
    let before = predict_error(&m);
    for step in 0..1500 {
        let b = buffer.sample(128, 3);
        let eps: Vec<f32> = (0..128 * 8)
            .map(|_| cinder::env::standard_normal(&mut rng) as f32)
            .collect();
        let terms = m.elbo(&batch_tensors(&b, layout, &ad), t2(&eps, 8, &ad));
        let loss: f32 = terms.loss.clone().into_scalar();
        if step < 50 {
            first = Some(first.unwrap_or(0.0) + loss / 50.0);
        }
        if step >= 1450 {
            last += loss / 50.0;
        }
        let grads = GradientsParams::from_grads(terms.loss.backward(), &m);
        m = opt.step(1e-3, m, grads);
    }
    let after = predict_error(&m);
    let first = first.unwrap();
    assert!(last < 0.5 * first, "negative ELBO {first} → {last}");
    // The untrained model errs by about 1 here; the noise floor of a 3-step prediction is
    // about 0.001.
    assert!(before > 0.05, "{before}");
    assert!(after < 0.01, "future-observation error {before} → {after}");
}

fn quick(seed: u64) -> MuLvRepConfig {
    MuLvRepConfig {
        seed,
        d_model: 16,
        d_ff: 32,
        n_heads: 2,
        latent_dim: 8,
        repr_hidden: vec![32],
        num_noise: 4,
        actor_arch: vec![32],
        critic_arch: vec![32],
        learning_starts: 200,
        batch_size: 32,
        ..MuLvRepConfig::default()
    }
}

fn windowed(id: &str, len: usize) -> Box<dyn Env> {
    Box::new(HistoryWindow::new(make(id).unwrap(), len).unwrap())
}

#[test]
fn checkpoints_round_trip_and_seeds_repeat() {
    let device = Backend::Flex.device();
    let run = |seed| {
        let mut env = windowed("PendulumNoVel-v1", 4);
        let mut agent = MuLvRep::new(quick(seed), env.as_ref(), &device).unwrap();
        agent.learn(env.as_mut(), 400).unwrap();
        agent
    };
    let agent = run(5);
    let mut env = windowed("PendulumNoVel-v1", 4);
    let window = env.reset(Some(3));
    let again = run(5);
    assert_eq!(
        agent.policy(&window).unwrap(),
        again.policy(&window).unwrap()
    );
    assert_eq!(
        agent.q_values(&window, &[0.5]).unwrap(),
        again.q_values(&window, &[0.5]).unwrap()
    );
    assert_ne!(
        agent.policy(&window).unwrap(),
        run(6).policy(&window).unwrap()
    );

    let path =
        std::env::temp_dir().join(format!("cinder-mulvrep-{}.safetensors", std::process::id()));
    agent.save(&path).unwrap();
    let loaded = MuLvRep::load(&path, &device).unwrap();
    assert_eq!(
        loaded.policy(&window).unwrap(),
        agent.policy(&window).unwrap()
    );
    assert_eq!(
        loaded.q_values(&window, &[0.5]).unwrap(),
        agent.q_values(&window, &[0.5]).unwrap()
    );
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert!(
        st.names().iter().any(|n| n.contains("transformer")),
        "the transformer is saved"
    );
    // The generic loader rebuilds it, and its env spec re-applies the window.
    let mut any = cinder::agent::load(&path, &device).unwrap();
    let spec: cinder::env::EnvSpec = cinder::checkpoint::Checkpoint::read(&path)
        .unwrap()
        .metadata
        .get_json("cinder.env")
        .unwrap();
    assert_eq!(spec.history_window, Some(4));
    assert!(any.act(&window, true).is_ok());
    assert!(
        MuLvRep::new(
            quick(0),
            make("PendulumNoVel-v1").unwrap().as_ref(),
            &device
        )
        .is_err(),
        "needs windows"
    );
}

#[test]
fn the_shipped_model_swings_up_the_masked_pendulum() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/mulvrep-PendulumNoVel-v1.safetensors");
    let mut agent = MuLvRep::load(&path, &Backend::Flex.device()).unwrap();
    let mut env = windowed("PendulumNoVel-v1", agent.config().window_len);
    let result = evaluate(&mut agent, env.as_mut(), 10, 0, true).unwrap();
    assert!(result.mean >= -250.0, "{}", result.mean);
}

#[test]
fn window_length_one_is_lv_rep_on_the_mdp() {
    let device = Backend::Flex.device();
    // As the LV-Rep preset: the actor with a LayerNorm in its hidden layers.
    let config = MuLvRepConfig {
        window_len: 1,
        actor_layer_norm: true,
        ..quick(2)
    };
    let mut env = windowed("Pendulum-v1", 1);
    let mut agent = MuLvRep::new(config, env.as_ref(), &device).unwrap();
    assert_eq!(agent.layout().len, 1);
    assert_eq!(agent.layout().obs_dim, 3);
    let report = agent.learn(env.as_mut(), 300).unwrap();
    assert_eq!(report.steps, 300);
    let window = env.reset(Some(0));
    assert_eq!(window.len(), 3 + 1 + 1);
    let q = agent.q_values(&window, &[0.0]).unwrap();
    assert_eq!(q.len(), 2);
    assert!(q.iter().all(|v| v.is_finite()));

    // The LayerNorm actor's parameters are saved and rebuilt with it.
    let path =
        std::env::temp_dir().join(format!("cinder-lvrep-{}.safetensors", std::process::id()));
    agent.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let names = safetensors::SafeTensors::deserialize(&bytes)
        .unwrap()
        .names()
        .iter()
        .map(|n| n.to_string())
        .collect::<Vec<_>>();
    assert!(
        names
            .iter()
            .any(|n| n.contains("actor") && n.contains("norms")),
        "{names:?}"
    );
    let loaded = MuLvRep::load(&path, &device).unwrap();
    assert!(loaded.config().actor_layer_norm);
    assert_eq!(
        loaded.policy(&window).unwrap(),
        agent.policy(&window).unwrap()
    );
    std::fs::remove_file(&path).ok();
}

/// LV-Rep with `ucb.alpha > 0`: the TD target's bonus is `α sqrt(φᵀ Σ⁻¹ φ)` on the EMA
/// prior's mean, equal to the direct formula over the buffer after incremental updates and
/// after a rebuild; off (α = 0) the agent is exactly the agent without a bonus.
#[test]
fn lv_rep_ucb_bonus_is_the_closed_form_on_the_prior_mean() {
    use cinder::agent::actor_critic::features::UcbConfig;
    let device = Backend::Flex.device();
    let (alpha, lambda) = (2.0, 0.5);
    let with_bonus = |alpha, rebuild_every, learning_starts| MuLvRepConfig {
        window_len: 1,
        ucb: UcbConfig {
            alpha,
            lambda,
            refresh: 0,
            rebuild_every,
        },
        learning_starts,
        ..quick(1)
    };
    let mut probe_env = windowed("Pendulum-v1", 1);
    let window = probe_env.reset(Some(4));
    // (buffer size, steps before the first update, steps before a second one): a buffer that
    // has wrapped before the first update (more steps pending than stored), and a second
    // update that adds only the steps stored since the first.
    let cases = [(100, 150, 0), (400, 150, 30)];
    for ((buffer_size, first, second), rebuild_every) in
        cases.into_iter().flat_map(|case| [0, 1].map(|r| (case, r)))
    {
        let label = format!(
            "buffer {buffer_size}, {first} + {second} steps, rebuild_every {rebuild_every}"
        );
        let mut env = windowed("Pendulum-v1", 1);
        // No update while learning (warm-up), so every stored step's features are the EMA's
        // now: the ELBO-only mode's TD3 step does not move the EMA copy.
        let config = MuLvRepConfig {
            buffer_size,
            ..with_bonus(alpha, rebuild_every, 1000)
        };
        let mut agent = MuLvRep::new(config, env.as_ref(), &device).unwrap();
        for steps in [first, second].into_iter().filter(|&n| n > 0) {
            agent.learn(env.as_mut(), steps).unwrap();
            let buffer = agent.buffer().clone();
            let batch = buffer.clone().sample(32, agent.config().future_len);
            let losses = agent.actor_critic_step(&buffer, &batch).unwrap();
            let mean_bonus = losses.iter().find(|(n, _)| *n == "ucb_bonus").unwrap().1;
            assert!(mean_bonus > 0.0 && mean_bonus.is_finite(), "{label}");
        }

        let stored: Vec<u64> = agent.buffer().stored_steps().collect();
        assert_eq!(
            stored.len(),
            buffer_size.min((first + second) as usize),
            "{label}"
        );
        let rows = agent.buffer().gather(&stored, 0);
        let phi = |w: &[f32], a: &[f32]| -> Vec<f64> {
            let f = agent.bonus_features(w, a).unwrap();
            assert_eq!(f.len(), agent.config().latent_dim);
            f.into_iter().map(f64::from).collect()
        };
        let w = agent.layout().flat_dim();
        let features: Vec<Vec<f64>> = (0..stored.len())
            .map(|i| phi(&rows.windows[i * w..(i + 1) * w], &rows.actions[i..i + 1]))
            .collect();
        let expected =
            crate::common::closed_form_bonus(&features, &phi(&window, &[0.5]), alpha, lambda);
        let got = agent.exploration_bonus(&window, &[0.5]).unwrap().unwrap();
        assert!(
            (got - expected).abs() <= 1e-4 * expected,
            "{label}: bonus {got}, closed form {expected}"
        );
        // A stored step has a smaller bonus than a state-action far from the data.
        let near = agent
            .exploration_bonus(&rows.windows[..w], &rows.actions[..1])
            .unwrap()
            .unwrap();
        let mut far_window = window.clone();
        far_window[2] = 8.0; // θ̇ far beyond the warm-up's
        let far = agent
            .exploration_bonus(&far_window, &[-2.0])
            .unwrap()
            .unwrap();
        assert!(near < far, "{label}: stored {near} vs far {far}");
        assert!(agent.exploration_bonus(&window, &[0.5, 0.1]).is_err());
        assert!(agent.exploration_bonus(&window, &[f32::NAN]).is_err());
    }
    // Off: the same numbers as the default config; on: the critics learn another target.
    let q_after = |config: MuLvRepConfig| {
        let mut env = windowed("Pendulum-v1", 1);
        let mut agent = MuLvRep::new(config, env.as_ref(), &device).unwrap();
        agent.learn(env.as_mut(), 300).unwrap();
        agent.q_values(&window, &[0.5]).unwrap()
    };
    let default = MuLvRepConfig {
        window_len: 1,
        learning_starts: 200,
        ..quick(1)
    };
    assert_eq!(
        q_after(with_bonus(0.0, 5000, 200)),
        q_after(default.clone())
    );
    assert_ne!(q_after(with_bonus(alpha, 50, 200)), q_after(default));
}

#[test]
fn the_actor_can_have_its_own_learning_rate() {
    let device = Backend::Flex.device();
    let policy_after = |actor_learning_rate| {
        let mut env = windowed("PendulumNoVel-v1", 4);
        let config = MuLvRepConfig {
            actor_learning_rate,
            ..quick(2)
        };
        let mut agent = MuLvRep::new(config, env.as_ref(), &device).unwrap();
        agent.learn(env.as_mut(), 300).unwrap();
        let window = env.reset(Some(3));
        agent.policy(&window).unwrap()
    };
    let shared = policy_after(None);
    let lr = quick(2).learning_rate;
    assert_eq!(policy_after(Some(lr)), shared, "unset means learning_rate");
    assert_ne!(policy_after(Some(lr / 10.0)), shared);
}

#[test]
fn a_window_actor_reads_the_window_and_round_trips() {
    use cinder::agent::ActorInput;
    let device = Backend::Flex.device();
    // d_model 8, so that the actor's input width (16 window values) differs from it.
    let config = MuLvRepConfig {
        actor_input: ActorInput::Window,
        d_model: 8,
        ..quick(4)
    };
    let mut env = windowed("PendulumNoVel-v1", 4);
    let mut agent = MuLvRep::new(config, env.as_ref(), &device).unwrap();
    agent.learn(env.as_mut(), 400).unwrap();
    let window = env.reset(Some(3));

    let path = std::env::temp_dir().join(format!(
        "cinder-mulvrep-window-{}.safetensors",
        std::process::id()
    ));
    agent.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    // The actor's first layer takes the 4 × (2 + 1 + 1) = 16 window values.
    let first = st.tensor("actor.net.layers.0.weight").unwrap();
    assert_eq!(first.shape(), [agent.layout().flat_dim(), 32]);
    let loaded = MuLvRep::load(&path, &device).unwrap();
    assert_eq!(loaded.config().actor_input, ActorInput::Window);
    assert_eq!(
        loaded.policy(&window).unwrap(),
        agent.policy(&window).unwrap()
    );
    std::fs::remove_file(&path).ok();

    // A window actor acts differently from an embedding actor built from the same seed.
    let mut env = windowed("PendulumNoVel-v1", 4);
    let embedding_config = MuLvRepConfig {
        d_model: 8,
        ..quick(4)
    };
    let mut embedding = MuLvRep::new(embedding_config, env.as_ref(), &device).unwrap();
    embedding.learn(env.as_mut(), 400).unwrap();
    assert_ne!(
        embedding.policy(&window).unwrap(),
        agent.policy(&window).unwrap()
    );
}

#[test]
fn with_critic_trains_representation_the_critic_gradient_reaches_the_encoder_and_prior_only() {
    // Two agents on the same seed and the same env steps: the first update (step 201) samples
    // the same batch and the same ELBO draws. The ELBO alone moves the posterior and decoder
    // identically in both; the encoder and prior move differently only where the critic's
    // gradient joins the ELBO's.
    let device = Backend::Flex.device();
    let run = |joint: bool| {
        let config = MuLvRepConfig {
            critic_trains_representation: joint,
            ..quick(7)
        };
        let mut env = windowed("PendulumNoVel-v1", 4);
        let mut agent = MuLvRep::new(config, env.as_ref(), &device).unwrap();
        agent.learn(env.as_mut(), 201).unwrap();
        agent
    };
    let (elbo_only, joint) = (run(false), run(true));
    let (a, b) = (elbo_only.model(), joint.model());
    assert_eq!(
        crate::common::values(&a.posterior),
        crate::common::values(&b.posterior),
        "the posterior learns from the ELBO alone"
    );
    assert_eq!(
        crate::common::values(&a.decoder),
        crate::common::values(&b.decoder)
    );
    assert_ne!(
        crate::common::values(&a.encoder),
        crate::common::values(&b.encoder),
        "the critic's gradient reaches the transformer"
    );
    assert_ne!(
        crate::common::values(&a.prior),
        crate::common::values(&b.prior)
    );

    let path = std::env::temp_dir().join(format!(
        "cinder-mulvrep-joint-{}.safetensors",
        std::process::id()
    ));
    joint.save(&path).unwrap();
    let loaded = MuLvRep::load(&path, &device).unwrap();
    assert!(loaded.config().critic_trains_representation);
    let window = windowed("PendulumNoVel-v1", 4).reset(Some(3));
    assert_eq!(
        loaded.policy(&window).unwrap(),
        joint.policy(&window).unwrap()
    );
    assert_eq!(
        loaded.q_values(&window, &[0.5]).unwrap(),
        joint.q_values(&window, &[0.5]).unwrap()
    );
    std::fs::remove_file(&path).ok();
}

/// `bounded_heads`: the prior's and the posterior's means stay in (−1, 1) however large the
/// embedding, their log σ stays clamped, the heads' `LayerNorm`s learn from the ELBO, and a
/// checkpoint of the agent rebuilds them.
#[test]
fn bounded_heads_keep_the_latent_means_in_the_unit_box_and_learn() {
    let d = Backend::Flex.device();
    let layout = HistoryLayout {
        len: 4,
        obs_dim: 2,
        act_dim: 1,
    };
    let config = LatentModelConfig {
        bounded_heads: true,
        ..small_config()
    };
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    let m = LatentModel::new(&config, layout, 1, &mut rng, &d);
    let plain = model(layout, &d);
    // A huge embedding: the plain prior's means leave the unit box, the bounded ones cannot.
    let h: Vec<f32> = (0..16).map(|i| 1e3 * ((i as f32) - 7.5)).collect();
    let h = t2(&h, 16, &d);
    let a = t2(&[0.4], 1, &d);
    let bounded = m.prior(h.clone(), a.clone());
    let means = to_vec(bounded.mean);
    assert!(means.iter().all(|v| v.abs() < 1.0), "{means:?}");
    assert!(
        to_vec(plain.prior(h.clone(), a.clone()).mean)
            .iter()
            .any(|v| v.abs() > 1.0),
        "the unbounded prior leaves the box on this input"
    );
    let log_std = to_vec(bounded.log_std);
    assert!(log_std.iter().all(|v| (-10.0..=2.0).contains(v)));
    let future = t2(&[10.0f32, -10.0, 10.0, -10.0, 10.0, -10.0], 6, &d);
    let post = m.posterior(h, a, future, t2(&[1.0, 1.0, 1.0], 3, &d));
    assert!(to_vec(post.mean).iter().all(|v| v.abs() < 1.0));

    // The ELBO's gradient reaches every head norm.
    let ad = d.clone().autodiff();
    let layout = HistoryLayout {
        len: 4,
        obs_dim: 1,
        act_dim: 1,
    };
    let m = {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
        LatentModel::new(&config, layout, 1, &mut rng, &ad)
    };
    let mut buffer = SequenceBuffer::new(
        1_000,
        4,
        &Space::symmetric(&[10.0]),
        &Space::symmetric(&[1.0]),
        0,
    );
    fill_linear_gaussian(&mut buffer, 1_000, 3);
    let batch = batch_tensors(&buffer.sample(64, 3), layout, &ad);
    let eps = t2(
        &vec![0.5f32; 64 * config.latent_dim],
        config.latent_dim,
        &ad,
    );
    let grads = GradientsParams::from_grads(m.elbo(&batch, eps).loss.backward(), &m);
    let norms = m.head_norms.as_ref().expect("bounded heads have norms");
    for norm in [
        &norms.prior_mean,
        &norms.prior_log_std,
        &norms.posterior_mean,
        &norms.posterior_log_std,
    ] {
        let mut seen = Grads(&grads, Vec::new());
        norm.visit(&mut seen);
        assert_eq!(seen.1.len(), 2, "the norm's scale and shift have gradients");
        assert!(seen.1.iter().flatten().any(|g| *g != 0.0));
    }

    let agent_config = MuLvRepConfig {
        bounded_heads: true,
        ..quick(5)
    };
    let mut env = windowed("PendulumNoVel-v1", 4);
    let mut agent = MuLvRep::new(agent_config, env.as_ref(), &d).unwrap();
    agent.learn(env.as_mut(), 250).unwrap();
    let path = std::env::temp_dir().join(format!(
        "cinder-mulvrep-bounded-{}.safetensors",
        std::process::id()
    ));
    agent.save(&path).unwrap();
    let loaded = MuLvRep::load(&path, &d).unwrap();
    std::fs::remove_file(&path).ok();
    assert!(loaded.config().bounded_heads);
    assert!(loaded.model().head_norms.is_some());
    let window = windowed("PendulumNoVel-v1", 4).reset(Some(3));
    assert_eq!(
        loaded.q_values(&window, &[0.5]).unwrap(),
        agent.q_values(&window, &[0.5]).unwrap()
    );
}
