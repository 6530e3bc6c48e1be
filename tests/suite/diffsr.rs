//! Diff-SR: the score-matching objective against its closed-form minimum on a linear-Gaussian
//! transition, what ψ learns, update isolation, checkpoints and determinism.

use crate::common::{t2, values};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Device;
use cinder::agent::{Agent, DiffSr, DiffSrConfig};
use cinder::config::Backend;
use cinder::env::{make, standard_normal};
use cinder::nn::{Activation, to_vec};
use cinder::repr::score::{
    NoiseSchedule, ScoreBatch, ScoreModel, ScoreModelConfig, gaussian_minimum, level_features,
};
use cinder::train::Learn;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

#[test]
fn the_vp_schedule_is_increasing_and_ends_near_pure_noise() {
    let s = NoiseSchedule::vp(50);
    assert_eq!(s.len(), 50);
    assert!(s.levels.windows(2).all(|w| w[0] < w[1]));
    // β_1 = 1 − exp(−0.1/50 − 0.5 · 9.9 / 2500), β_T = 1 − exp(−0.1 − 4.95).
    assert!((s.levels[0] - (1.0 - (-0.002f64 - 0.00198).exp())).abs() < 1e-12);
    assert!((s.levels[49] - (1.0 - (-5.05f64).exp())).abs() < 1e-9);
    assert_eq!(level_features(0, 16).len(), 16);
    assert_ne!(level_features(3, 16), level_features(4, 16));
}

/// `s' = A s + B a + σ ξ` with `s ~ N(0, I₂)`, `a ~ U(−1, 1)`.
const A: [[f32; 2]; 2] = [[0.9, 0.2], [-0.3, 0.8]];
const B: [f32; 2] = [0.5, -0.4];
const SIGMA: f32 = 0.3;

struct Samples {
    states: Vec<f32>,
    actions: Vec<f32>,
    means: Vec<f32>,
    next: Vec<f32>,
}

fn linear_gaussian(n: usize, rng: &mut Xoshiro256PlusPlus) -> Samples {
    let mut out = Samples {
        states: Vec::new(),
        actions: Vec::new(),
        means: Vec::new(),
        next: Vec::new(),
    };
    for _ in 0..n {
        let s = [standard_normal(rng) as f32, standard_normal(rng) as f32];
        let a: f32 = rng.random_range(-1.0..=1.0);
        for i in 0..2 {
            let m = A[i][0] * s[0] + A[i][1] * s[1] + B[i] * a;
            out.means.push(m);
            out.next.push(m + SIGMA * standard_normal(rng) as f32);
        }
        out.states.extend(s);
        out.actions.push(a);
    }
    out
}

fn score_batch(
    data: &Samples,
    levels: &[usize],
    schedule: &NoiseSchedule,
    rng: &mut Xoshiro256PlusPlus,
    device: &Device,
) -> ScoreBatch {
    let n = levels.len();
    let beta: Vec<f32> = levels.iter().map(|&t| schedule.levels[t] as f32).collect();
    let features: Vec<f32> = levels
        .iter()
        .flat_map(|&t| level_features(t + 1, 16))
        .collect();
    let noise: Vec<f32> = (0..2 * n).map(|_| standard_normal(rng) as f32).collect();
    ScoreBatch {
        states: t2(&data.states, 2, device),
        actions: t2(&data.actions, 1, device),
        next_states: t2(&data.next, 2, device),
        rewards: t2(&vec![0.0; n], 1, device),
        levels: t2(&beta, 1, device),
        level_features: t2(&features, 16, device),
        noise: t2(&noise, 2, device),
    }
}

/// Least-squares R² of predicting `targets` (`[n, k]`) linearly (with bias) from `features`.
fn linear_r2(features: &[f32], dim: usize, targets: &[f32], k: usize) -> f64 {
    let n = targets.len() / k;
    let p = dim + 1;
    let row = |i: usize| -> Vec<f64> {
        let mut r: Vec<f64> = features[i * dim..(i + 1) * dim]
            .iter()
            .map(|&v| v as f64)
            .collect();
        r.push(1.0);
        r
    };
    // Normal equations (XᵀX + λI) W = Xᵀ Y, solved by Gauss–Jordan elimination.
    let mut m = vec![vec![0.0f64; p + k]; p];
    for i in 0..n {
        let x = row(i);
        for a in 0..p {
            for b in 0..p {
                m[a][b] += x[a] * x[b];
            }
            for j in 0..k {
                m[a][p + j] += x[a] * targets[i * k + j] as f64;
            }
        }
    }
    for (a, r) in m.iter_mut().enumerate() {
        r[a] += 1e-6;
    }
    for c in 0..p {
        let pivot = (c..p)
            .max_by(|&x, &y| m[x][c].abs().total_cmp(&m[y][c].abs()))
            .unwrap();
        m.swap(c, pivot);
        let div = m[c][c];
        for v in m[c].iter_mut() {
            *v /= div;
        }
        for r in 0..p {
            if r != c {
                let f = m[r][c];
                let pivot_row = m[c].clone();
                for (v, pv) in m[r].iter_mut().zip(pivot_row) {
                    *v -= f * pv;
                }
            }
        }
    }
    let (mut sse, mut sst) = (0.0, 0.0);
    for j in 0..k {
        let mean = (0..n).map(|i| targets[i * k + j] as f64).sum::<f64>() / n as f64;
        for i in 0..n {
            let x = row(i);
            let pred: f64 = (0..p).map(|a| x[a] * m[a][p + j]).sum();
            let y = targets[i * k + j] as f64;
            sse += (y - pred).powi(2);
            sst += (y - mean).powi(2);
        }
    }
    1.0 - sse / sst
}

#[test]
fn score_matching_reaches_the_gaussian_minimum_and_psi_encodes_the_mean() {
    let device = Backend::Flex.device().autodiff();
    let config = ScoreModelConfig {
        state_dim: 2,
        action_dim: 1,
        feature_dim: 16,
        psi_hidden: vec![64, 64],
        score_hidden: vec![128, 128],
        level_dim: 16,
        reward_hidden: 8,
        activation: Activation::Elu,
    };
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let mut model = ScoreModel::new(&config, &mut rng, &device);
    let schedule = NoiseSchedule::vp(50);
    let mut optimizer = AdamConfig::new().init();
    let steps = 4_000;
    for step in 0..steps {
        let data = linear_gaussian(512, &mut rng);
        let levels: Vec<usize> = (0..512).map(|_| rng.random_range(0..50)).collect();
        let batch = score_batch(&data, &levels, &schedule, &mut rng, &device);
        let loss = model.loss(&batch, 0.0).loss;
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        // A step-size decay for the last half settles the minibatch noise.
        let lr = if step < steps / 2 { 1e-3 } else { 2e-4 };
        model = optimizer.step(lr, model, grads);
    }

    // Per-level loss on fresh data, against the minimum and against a score of zero
    // (the loss then is |s|·β, so the minimum is well below it at these levels).
    let model = model.valid();
    let inner = device.clone().inner();
    let mut close = 0;
    let mut report = Vec::new();
    for t in [5usize, 10, 15, 20, 25, 30, 35, 40, 45] {
        let data = linear_gaussian(8192, &mut rng);
        let batch = score_batch(&data, &vec![t; 8192], &schedule, &mut rng, &inner);
        let loss = model
            .loss(&batch, 0.0)
            .per_sample
            .mean()
            .into_scalar::<f32>() as f64;
        let beta = schedule.levels[t];
        let minimum = gaussian_minimum(2, SIGMA as f64, beta);
        assert!(
            2.0 * beta > 1.5 * minimum,
            "level {t} does not discriminate"
        );
        assert!(
            loss > 0.95 * minimum,
            "below the minimum at level {t}: {loss} < {minimum}"
        );
        if loss <= 1.1 * minimum {
            close += 1;
        }
        report.push((t, beta, loss, minimum));
    }
    eprintln!("per-level (t, β, loss, minimum): {report:?}");
    assert!(close >= 3, "per-level (t, β, loss, minimum): {report:?}");

    // ψ carries E[s' | s, a] linearly.
    let data = linear_gaussian(4096, &mut rng);
    let psi = to_vec(model.features(t2(&data.states, 2, &inner), t2(&data.actions, 1, &inner)));
    let r2 = linear_r2(&psi, 16, &data.means, 2);
    eprintln!("R² of the linear read-out of ψ: {r2}");
    assert!(r2 >= 0.9, "R² of the linear read-out: {r2}");
}

fn quick(seed: u64) -> DiffSrConfig {
    DiffSrConfig {
        seed,
        feature_dim: 16,
        psi_hidden: vec![32],
        score_hidden: vec![32],
        reward_hidden: 16,
        critic_fourier: 16,
        critic_hidden: vec![16],
        actor_arch: vec![32],
        learning_starts: 200,
        batch_size: 32,
        ..DiffSrConfig::default()
    }
}

#[test]
fn score_steps_leave_the_critics_alone_and_td3_steps_leave_psi_alone() {
    let device = Backend::Flex.device();
    let mut env = make("Pendulum-v1").unwrap();
    let mut agent = DiffSr::new(quick(0), env.as_ref(), &device).unwrap();
    agent.learn(env.as_mut(), 200).unwrap(); // fills the buffer, no updates yet
    let mut replay = agent.replay().clone();
    let batch = replay.sample(32);
    let (model, critics) = (values(agent.model()), values(agent.critics()));
    agent.representation_step(&batch);
    assert_eq!(
        values(agent.critics()),
        critics,
        "a score step moved a critic"
    );
    assert_ne!(values(agent.model()), model);
    let model = values(agent.model());
    let losses = agent.actor_critic_step(&replay, &batch).unwrap();
    assert_eq!(
        values(agent.model()),
        model,
        "the critic's gradient reached ψ"
    );
    assert_ne!(values(agent.critics()), critics);
    assert!(losses.iter().all(|(_, v)| v.is_finite()));
}

#[test]
fn checkpoints_round_trip_bit_exactly_and_seeds_repeat() {
    let device = Backend::Flex.device();
    let run = |seed| {
        let mut env = make("Pendulum-v1").unwrap();
        let mut agent = DiffSr::new(quick(seed), env.as_ref(), &device).unwrap();
        agent.learn(env.as_mut(), 400).unwrap();
        agent
    };
    let obs = [0.3, -0.9, 1.5];
    let agent = run(3);
    let again = run(3);
    assert_eq!(agent.policy(&obs).unwrap(), again.policy(&obs).unwrap());
    assert_eq!(
        agent.q_values(&obs, &[0.5]).unwrap(),
        again.q_values(&obs, &[0.5]).unwrap()
    );
    assert_ne!(agent.policy(&obs).unwrap(), run(4).policy(&obs).unwrap());

    let path =
        std::env::temp_dir().join(format!("cinder-diffsr-{}.safetensors", std::process::id()));
    agent.save(&path).unwrap();
    let loaded = DiffSr::load(&path, &device).unwrap();
    assert_eq!(values(loaded.model()), values(agent.model()));
    assert_eq!(values(loaded.critics()), values(agent.critics()));
    assert_eq!(loaded.policy(&obs).unwrap(), agent.policy(&obs).unwrap());
    assert_eq!(
        loaded.features(&obs, &[0.5]).unwrap(),
        agent.features(&obs, &[0.5]).unwrap()
    );
    let mut any = cinder::agent::load(&path, &device).unwrap();
    assert!(any.act(&obs, true).is_ok());
    assert!(
        cinder::agent::MuLvRep::load(&path, &device).is_err(),
        "a Diff-SR file is not μLV-Rep"
    );
    assert!(
        DiffSr::new(quick(0), make("CartPole-v1").unwrap().as_ref(), &device).is_err(),
        "discrete actions are refused"
    );
    let odd = DiffSrConfig {
        level_dim: 15,
        ..quick(0)
    };
    assert!(
        DiffSr::new(odd, make("Pendulum-v1").unwrap().as_ref(), &device).is_err(),
        "an odd number of level features is refused"
    );
}

#[test]
fn the_shipped_model_swings_up_the_pendulum() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join("diffsr-Pendulum-v1.safetensors");
    let mut agent = DiffSr::load(&path, &Backend::Flex.device()).unwrap();
    let mut env = make("Pendulum-v1").unwrap();
    let result = cinder::train::evaluate(&mut agent, env.as_mut(), 10, 0, true).unwrap();
    assert!(result.mean >= -200.0, "{}", result.mean);
}
