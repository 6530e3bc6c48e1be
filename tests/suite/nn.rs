//! Shared network machinery: initialisation, target updates, gradient clipping, on both CPU
//! backends.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use cinder::config::Backend;
use cinder::nn::{Activation, Mlp, MlpConfig, clip_grad_norm, hard_update, polyak_update, to_vec};
use rand::SeedableRng;

fn net(seed: u64, device: &Device) -> Mlp {
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed);
    MlpConfig::new(3, &[8, 8], 2, Activation::Relu).init(&mut rng, device)
}

/// Every parameter as (requires grad, is autodiff, values).
struct Params(Vec<(bool, bool, Vec<f32>)>);

impl ModuleVisitor for Params {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        self.0
            .push((t.is_require_grad(), t.is_autodiff(), to_vec(t)));
    }
}

fn params<M: Module>(m: &M) -> Vec<(bool, bool, Vec<f32>)> {
    let mut p = Params(Vec::new());
    m.visit(&mut p);
    p.0
}

fn backends() -> [Device; 2] {
    [Backend::Flex.device(), Backend::Ndarray.device()]
}

#[test]
fn initialisation_is_pytorch_default_and_seeded() {
    let device = Backend::Flex.device();
    let p = params(&net(3, &device));
    assert_eq!(p.len(), 6);
    // Layer 1 has fan-in 3: U(−1/√3, 1/√3); layers 2 and 3 fan-in 8.
    for (i, (_, _, v)) in p.iter().enumerate() {
        let bound = if i < 2 {
            1.0 / 3f32.sqrt()
        } else {
            1.0 / 8f32.sqrt()
        };
        assert!(v.iter().all(|x| x.abs() <= bound), "param {i}");
        assert!(
            v.iter().any(|x| x.abs() > bound / 2.0),
            "param {i} uses its range"
        );
    }
    assert_eq!(p, params(&net(3, &device)));
    assert_ne!(p, params(&net(4, &device)));
}

#[test]
fn both_backends_build_and_run_the_same_network() {
    let [flex, ndarray] = backends();
    let (a, b) = (net(5, &flex), net(5, &ndarray));
    let values = |p: Vec<(bool, bool, Vec<f32>)>| p.into_iter().map(|x| x.2).collect::<Vec<_>>();
    assert_eq!(values(params(&a)), values(params(&b)));
    let x = [0.3f32, -1.2, 2.0, 0.1, 0.0, -0.5];
    let input = |d: &Device| Tensor::<2>::from_data(TensorData::new(x.to_vec(), [2, 3]), d);
    let (ya, yb) = (
        to_vec(a.forward(input(&flex))),
        to_vec(b.forward(input(&ndarray))),
    );
    for (u, v) in ya.iter().zip(&yb) {
        assert!((u - v).abs() < 1e-6, "{ya:?} vs {yb:?}");
    }
}

#[test]
fn hard_update_copies_exactly_and_leaves_the_graph() {
    for device in backends() {
        let online = net(1, &device.clone().autodiff());
        let target = hard_update(&online);
        let (po, pt) = (params(&online), params(&target));
        for ((g, ad, v), (tg, tad, tv)) in po.iter().zip(&pt) {
            assert!(*g && *ad, "online params are trainable autodiff leaves");
            assert!(!tg && !tad, "target params carry no autodiff graph");
            assert_eq!(v, tv);
        }
    }
}

#[test]
fn polyak_update_is_the_convex_combination() {
    for device in backends() {
        let online = net(1, &device.clone().autodiff());
        let target = hard_update(&net(2, &device));
        let tau = 0.005;
        let before = params(&target);
        let after = params(&polyak_update(target, &online, tau));
        for (((_, _, t), (_, _, s)), (g, ad, u)) in before.iter().zip(&params(&online)).zip(&after)
        {
            assert!(!g && !ad);
            for ((t, s), u) in t.iter().zip(s).zip(u) {
                let expected = (1.0 - tau as f32) * t + tau as f32 * s;
                assert!((u - expected).abs() <= 1e-7, "{u} vs {expected}");
            }
        }
        // τ = 1 is the hard copy.
        let copied = polyak_update(hard_update(&net(2, &device)), &online, 1.0);
        let values =
            |p: Vec<(bool, bool, Vec<f32>)>| p.into_iter().map(|x| x.2).collect::<Vec<_>>();
        assert_eq!(values(params(&copied)), values(params(&online)));
    }
}

fn grads_of(model: &Mlp, device: &Device, scale: f32) -> GradientsParams {
    let x = Tensor::<2>::from_data(
        TensorData::new(vec![1.0f32, -2.0, 0.5, 3.0, 0.2, -1.0], [2, 3]),
        device,
    );
    let loss = model.forward(x).sum().mul_scalar(scale);
    GradientsParams::from_grads(loss.backward(), model)
}

struct GradNorm<'a>(&'a GradientsParams, f64);

impl ModuleVisitor for GradNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.0.get::<D>(param.id) {
            self.1 += to_vec(g).iter().map(|v| (*v as f64).powi(2)).sum::<f64>();
        }
    }
}

fn global_norm(model: &Mlp, grads: &GradientsParams) -> f64 {
    let mut n = GradNorm(grads, 0.0);
    model.visit(&mut n);
    n.1.sqrt()
}

#[test]
fn gradient_clipping_uses_the_global_norm() {
    for device in backends() {
        let ad = device.clone().autodiff();
        let model = net(9, &ad);
        let raw = grads_of(&model, &ad, 100.0);
        let norm = global_norm(&model, &raw);
        assert!(norm > 1.0);
        let clipped = clip_grad_norm(&model, raw, 1.0);
        // PyTorch: every gradient times max_norm / (‖g‖ + 1e-6).
        let clipped_norm = global_norm(&model, &clipped);
        assert!(
            (clipped_norm - norm / (norm + 1e-6)).abs() < 1e-4,
            "{clipped_norm}"
        );
        let reference = grads_of(&model, &ad, 100.0);
        let factor = 1.0 / (norm + 1e-6);
        let g0 = to_vec(reference.get::<2>(model.layers[0].weight.id).unwrap());
        let c0 = to_vec(clipped.get::<2>(model.layers[0].weight.id).unwrap());
        for (g, c) in g0.iter().zip(&c0) {
            assert!((*g as f64 * factor - *c as f64).abs() < 1e-5 * (1.0 + g.abs() as f64));
        }
        // Below the threshold nothing changes.
        let small = grads_of(&model, &ad, 1e-3);
        let before = to_vec(small.get::<2>(model.layers[1].weight.id).unwrap());
        let kept = clip_grad_norm(&model, small, 1e6);
        assert_eq!(
            before,
            to_vec(kept.get::<2>(model.layers[1].weight.id).unwrap())
        );
    }
}

/// Twenty steps of a regression loss on `model` with `optimizer`; the parameters after each.
fn adam_trajectory(
    mut model: Mlp,
    mut optimizer: burn::optim::ModuleOptimizer,
    device: &Device,
) -> Vec<Vec<(bool, bool, Vec<f32>)>> {
    let x = Tensor::<2>::from_data(
        TensorData::new(vec![1.0f32, -2.0, 0.5, 3.0, 0.2, -1.0], [2, 3]),
        device,
    );
    (0..20)
        .map(|step| {
            let loss = model.forward(x.clone()).powi_scalar(2).sum();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            // A changing learning rate exercises the bias corrections at every step count.
            model = optimizer.step(1e-2 / (1.0 + step as f64), model.clone(), grads);
            params(&model)
        })
        .collect()
}

/// Three steps of `torch.optim.Adam([p], lr=1e-2, eps=1e-8)` (torch 2.15, CPU, float32):
/// parameters, `exp_avg` and `exp_avg_sq` as printed by PyTorch, bit patterns.
#[test]
fn fused_adam_takes_pytorchs_adam_steps() {
    use burn::optim::Optimizer;
    use cinder::nn::FusedAdam;
    let device = Backend::Flex.device();
    let t = |v: [f32; 4]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [4]), &device);
    let mut theta = t([0.5, -0.25, 1.0, 0.0]);
    let mut state = None;
    for g in [
        [0.3, -0.02, 1e-4, 0.0],
        [-0.1, -0.03, 2e-4, 0.0],
        [0.25, 0.01, -1e-4, 0.0],
    ] {
        (theta, state) = FusedAdam::new(1e-8).step(1e-2, theta, t(g), state);
    }
    let state = state.unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let close = |ours: &[f32], torch: [u32; 4], what: &str| {
        for (a, b) in ours.iter().zip(torch.map(f32::from_bits)) {
            // PyTorch's lerp_ uses a fused multiply-add; allow one rounding.
            assert!(
                (a - b).abs() <= 2.0 * f32::EPSILON * b.abs(),
                "{what}: {:x?} vs PyTorch's {torch:x?}",
                bits(ours)
            );
        }
    };
    close(
        &state.moment_1,
        [0x3d25119d, 0xbb59945c, 0x37870e7c, 0x0],
        "exp_avg",
    );
    // With 1 − β₂ formed in f32 from 0.999f32 (Burn's Adam), every entry is 1.3e-5 too small.
    close(
        &state.moment_2,
        [0x392a31ca, 0x35bbad3d, 0x2e83cf3a, 0x0],
        "exp_avg_sq",
    );
    close(
        &to_vec(theta),
        [0x3ef58f25, 0xbe65ce6d, 0x3f79e4eb, 0x0],
        "parameters",
    );
}

#[test]
fn fused_adam_agrees_with_burns_adam_to_rounding() {
    use burn::optim::AdamConfig;
    use cinder::nn::FusedAdam;
    for device in backends() {
        let ad = device.clone().autodiff();
        for epsilon in [1e-8, 1e-5] {
            let burn_adam = AdamConfig::new().with_epsilon(epsilon).init();
            let expected = adam_trajectory(net(4, &ad), burn_adam, &ad);
            let fused = adam_trajectory(net(4, &ad), FusedAdam::new(epsilon).init(), &ad);
            // The same update in exact arithmetic; Burn rounds 1 − β₂ to f32 first.
            for (f, e) in fused.iter().flatten().zip(expected.iter().flatten()) {
                assert_eq!((f.0, f.1), (e.0, e.1));
                for (a, b) in f.2.iter().zip(&e.2) {
                    assert!((a - b).abs() <= 1e-5 * b.abs().max(1e-2), "{a} vs {b}");
                }
            }
            // The parameters did move.
            assert_ne!(expected[0], expected[19]);
        }
    }
}

#[test]
fn fused_adam_flushes_decaying_moments_without_changing_the_parameters() {
    use burn::optim::Optimizer;
    use cinder::nn::FusedAdam;
    // One gradient, then zeros (a dead unit): the first moment 0.03·0.9^(t−1) would be
    // subnormal from step 797 to about 950 (then it underflows to zero anyway).
    let device = Backend::Flex.device();
    let grad = |g: f32| Tensor::<1>::from_data(TensorData::new(vec![g, -g], [2]), &device);
    let mut theta = Tensor::<1>::from_data(TensorData::new(vec![0.5f32, -0.25], [2]), &device);
    let mut state = None;
    for step in 0..900 {
        let g = if step == 0 { 0.3 } else { 0.0 };
        (theta, state) = FusedAdam::new(1e-8).step(1e-3, theta, grad(g), state);
    }
    let state = state.expect("a state after the first step");
    // Unflushed it would be 0.03·0.9^899 ≈ 2.2e-43 here.
    for m in &state.moment_1 {
        assert_eq!(*m, 0.0, "a subnormal first moment was kept");
    }
    // The same steps keeping the subnormals (PyTorch's arithmetic, as FusedAdam computes it)
    // end at the same bits.
    let mut expected = [0.5f32, -0.25];
    let (mut m, mut v) = ([0.0f32; 2], [0.0f32; 2]);
    for step in 0..900 {
        let t = step + 1;
        let g0 = if step == 0 { 0.3f32 } else { 0.0 };
        let step_size = (1e-3 / (1.0 - 0.9f64.powi(t))) as f32;
        let correction_2 = (1.0 - 0.999f64.powi(t)).sqrt() as f32;
        for (i, g) in [g0, -g0].into_iter().enumerate() {
            m[i] += 0.1f32 * (g - m[i]);
            v[i] = v[i] * 0.999f32 + 0.001f32 * g * g;
            expected[i] -= step_size * m[i] / (v[i].sqrt() / correction_2 + 1e-8f32);
        }
    }
    assert!(
        m[0] != 0.0 && m[0].abs() < f32::MIN_POSITIVE,
        "the reference kept a subnormal"
    );
    assert_eq!(to_vec(theta), expected);
}

#[test]
fn fused_adam_state_survives_a_record_round_trip() {
    use cinder::nn::FusedAdam;
    let ad = Backend::Flex.device().autodiff();
    let x = Tensor::<2>::from_data(TensorData::new(vec![0.3f32, -1.0, 2.0], [1, 3]), &ad);
    let step = |model: Mlp, optimizer: &mut burn::optim::ModuleOptimizer| {
        let loss = model.forward(x.clone()).sum();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        optimizer.step(1e-2, model, grads)
    };
    let mut optimizer = FusedAdam::new(1e-8).init();
    let mut model = net(5, &ad);
    for _ in 0..3 {
        model = step(model, &mut optimizer);
    }
    let bytes = optimizer.into_bytes().expect("state serialises");
    let mut restored = FusedAdam::new(1e-8)
        .init()
        .from_bytes(bytes)
        .expect("state deserialises");
    let continued = step(model.clone(), &mut optimizer);
    let resumed = step(model, &mut restored);
    assert_eq!(params(&resumed), params(&continued));
}

#[test]
fn layer_norm_mlp_normalises_each_hidden_layer_before_its_activation() {
    let device = Backend::Flex.device();
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(3);
    let config = MlpConfig::new(3, &[16], 2, Activation::Relu).with_layer_norm(true);
    let model = config.init(&mut rng, &device);
    assert_eq!(model.norms.len(), 1);
    let x = Tensor::<2>::from_data(TensorData::new(vec![40.0f32, -2.0, 7.5], [1, 3]), &device);
    // By hand: relu((h − mean h) / √(var h + 1e-5)) (fresh LayerNorm: γ = 1, β = 0), then the
    // output layer.
    let h = to_vec(model.layers[0].forward(x.clone()));
    let mean = h.iter().sum::<f32>() / h.len() as f32;
    let var = h.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / h.len() as f32;
    let normed: Vec<f32> = h
        .iter()
        .map(|v| ((v - mean) / (var + 1e-5).sqrt()).max(0.0))
        .collect();
    let normed = Tensor::<2>::from_data(TensorData::new(normed, [1, 16]), &device);
    let expected = to_vec(model.layers[1].forward(normed));
    let got = to_vec(model.forward(x));
    for (e, g) in expected.iter().zip(&got) {
        assert!((e - g).abs() < 1e-5, "{e} vs {g}");
    }
    let plain = MlpConfig::new(3, &[16], 2, Activation::Relu).init(&mut rng, &device);
    assert!(plain.norms.is_empty());
}

/// Replaces every element of the `n`-th float parameter (in visiting order) with `value`.
struct Poison {
    index: usize,
    seen: usize,
    value: f32,
}

impl burn::module::ModuleMapper for Poison {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        self.seen += 1;
        if self.seen - 1 != self.index {
            return param;
        }
        let value = self.value;
        param.map(|t| t.mul_scalar(0.0).add_scalar(value))
    }
}

#[test]
fn first_non_finite_names_the_poisoned_parameter() {
    let device = Backend::Flex.device();
    let clean = net(0, &device);
    assert_eq!(cinder::nn::first_non_finite(&clean), None);
    // Parameters are visited layer by layer, weight before bias: index 2 is layers.1.weight.
    for (value, index) in [(f32::NAN, 2), (f32::INFINITY, 5), (f32::NEG_INFINITY, 0)] {
        let poisoned = net(0, &device).map(&mut Poison {
            index,
            seen: 0,
            value,
        });
        let name = cinder::nn::first_non_finite(&poisoned).expect("found");
        assert!(name.starts_with("layers."), "{name}");
        assert!(name.ends_with("weight") || name.ends_with("bias"), "{name}");
        let layer = index / 2;
        assert!(
            name.contains(&format!("layers.{layer}.")),
            "{value} at {index}: {name}"
        );
    }
}

/// Values and input gradients of `f` at `xs`, the gradient of `Σ wᵢ f(xᵢ)` (weights vary so a
/// wrong sign or a swapped term shows).
fn value_and_grad(
    f: impl Fn(Tensor<2>) -> Tensor<2>,
    xs: &[f32],
    device: &Device,
) -> (Vec<f32>, Vec<f32>) {
    let n = xs.len();
    let x = Tensor::<2>::from_data(TensorData::new(xs.to_vec(), [1, n]), device)
        .autodiff()
        .require_grad();
    let weights: Vec<f32> = (0..n).map(|i| 0.5 + (i % 7) as f32 * 0.25).collect();
    let w = Tensor::<2>::from_data(TensorData::new(weights, [1, n]), device);
    let y = f(x.clone());
    let grads = (y.clone() * w).sum().backward();
    (
        to_vec(y),
        to_vec(x.grad(&grads).expect("x takes part in the loss")),
    )
}

fn assert_close(what: &str, got: &[f32], want: &[f64], xs: &[f32]) {
    for ((g, w), x) in got.iter().zip(want).zip(xs) {
        let tolerance = 1e-6 * w.abs().max(1.0);
        assert!(
            (*g as f64 - w).abs() <= tolerance,
            "{what} at x = {x}: {g} against {w}"
        );
    }
}

/// `f(x)` and `w·f′(x)` in f64 for the weights of [`value_and_grad`].
fn reference(f: impl Fn(f64) -> (f64, f64), xs: &[f32]) -> (Vec<f64>, Vec<f64>) {
    xs.iter()
        .enumerate()
        .map(|(i, &x)| {
            let (value, slope) = f(x as f64);
            (value, slope * (0.5 + (i % 7) as f64 * 0.25))
        })
        .unzip()
}

#[test]
fn elementwise_functions_give_exact_values_and_gradients() {
    use burn::tensor::activation;
    use cinder::nn::elementwise;
    let mut xs: Vec<f32> = (-400..=400).map(|i| i as f32 * 0.05).collect();
    xs.extend([
        0.0, -0.0, 1e-30, -1e-30, 60.0, -60.0, 87.0, -87.0, 123.4, -1234.5,
    ]);
    let exp_slope = |x: f64| (x.exp(), x.exp());
    let elu = |x: f64| {
        if x > 0.0 {
            (x, 1.0)
        } else {
            (x.exp_m1(), x.exp())
        }
    };
    for device in backends() {
        let (v, g) = value_and_grad(elementwise::elu, &xs, &device);
        let (want_v, want_g) = reference(elu, &xs);
        assert_close("elu", &v, &want_v, &xs);
        assert_close("elu'", &g, &want_g, &xs);
        // Burn's own ELU agrees wherever its gradient is finite (above x ≈ 88 it is NaN: the
        // masked-out branch multiplies a zero gradient by exp(x) = ∞).
        let (vb, gb) = value_and_grad(|x| activation::elu(x, 1.0), &xs, &device);
        for i in 0..xs.len() {
            if gb[i].is_finite() {
                let close = |a: f32, b: f32| (a - b).abs() <= 1e-6 * b.abs().max(1.0);
                assert!(close(v[i], vb[i]) && close(g[i], gb[i]), "elu at {}", xs[i]);
            }
        }

        let small: Vec<f32> = xs.iter().copied().filter(|x| x.abs() < 80.0).collect();
        let (v, g) = value_and_grad(elementwise::exp, &small, &device);
        let (want_v, want_g) = reference(exp_slope, &small);
        assert_close("exp", &v, &want_v, &small);
        assert_close("exp'", &g, &want_g, &small);

        let (v, g) = value_and_grad(|x| elementwise::sin_cos(x).0, &xs, &device);
        let (want_v, want_g) = reference(|x| (x.sin(), x.cos()), &xs);
        assert_close("sin", &v, &want_v, &xs);
        assert_close("sin'", &g, &want_g, &xs);
        let (v, g) = value_and_grad(|x| elementwise::sin_cos(x).1, &xs, &device);
        let (want_v, want_g) = reference(|x| (x.cos(), -x.sin()), &xs);
        assert_close("cos", &v, &want_v, &xs);
        assert_close("cos'", &g, &want_g, &xs);
    }
}

/// `elementwise::softmax` over the last axis of a `[2, 3, 5]` tensor against softmax and its
/// gradient in f64, with keys excluded per first-axis index: an excluded entry has weight 0 and
/// gradient 0, and the others are the softmax of the kept entries alone.
#[test]
fn softmax_gives_exact_values_and_gradients_and_ignores_excluded_entries() {
    use cinder::nn::elementwise;
    let (b, r, n) = (2, 3, 5);
    // Wide-ranging scores, one row far from 0 (the shift by the row's maximum matters).
    let xs: Vec<f32> = (0..b * r * n)
        .map(|i| ((i * 37 % 23) as f32 - 11.0) * 0.7 + if i / n == 4 { 80.0 } else { 0.0 })
        .collect();
    let upstream: Vec<f64> = (0..xs.len()).map(|i| 0.5 + (i % 7) as f64 * 0.25).collect();
    // Batch 0 excludes keys 1 and 4; batch 1 excludes none.
    let excluded = [
        false, true, false, false, true, false, false, false, false, false,
    ];
    for device in backends() {
        for mask in [None, Some(&excluded[..])] {
            let x = Tensor::<3>::from_data(TensorData::new(xs.clone(), [b, r, n]), &device)
                .autodiff()
                .require_grad();
            let w = Tensor::<3>::from_data(
                TensorData::new(upstream.iter().map(|&w| w as f32).collect(), [b, r, n]),
                &device,
            );
            let y = elementwise::softmax(x.clone(), mask);
            let grads = (y.clone() * w).sum().backward();
            let (values, gradient) = (to_vec(y), to_vec(x.grad(&grads).unwrap()));
            for row in 0..b * r {
                let keep = |j: usize| mask.is_none_or(|m| !m[row / r * n + j]);
                let span = row * n..(row + 1) * n;
                let max = span.clone().filter(|&i| keep(i % n)).map(|i| xs[i] as f64);
                let max = max.fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = span
                    .clone()
                    .map(|i| {
                        if keep(i % n) {
                            (xs[i] as f64 - max).exp()
                        } else {
                            0.0
                        }
                    })
                    .collect();
                let sum: f64 = e.iter().sum();
                let want: Vec<f64> = e.iter().map(|e| e / sum).collect();
                // ∂/∂xⱼ Σᵢ wᵢ yᵢ = yⱼ (wⱼ − Σᵢ wᵢ yᵢ).
                let mean: f64 = span.clone().zip(&want).map(|(i, y)| upstream[i] * y).sum();
                for (j, i) in span.enumerate() {
                    let want_grad = want[j] * (upstream[i] - mean);
                    assert!(
                        (values[i] as f64 - want[j]).abs() <= 1e-6,
                        "y[{i}] {mask:?}"
                    );
                    assert!(
                        (gradient[i] as f64 - want_grad).abs() <= 1e-6,
                        "dy[{i}] {mask:?}"
                    );
                    if !keep(j) {
                        assert!(values[i] == 0.0 && gradient[i] == 0.0, "excluded {i}");
                    }
                }
            }
            // Untracked, and without autodiff, it returns the same values; an untracked
            // autodiff input gives an autodiff result, which tracked tensors can join.
            let plain = Tensor::<3>::from_data(TensorData::new(xs.clone(), [b, r, n]), &device);
            let untracked = elementwise::softmax(x.clone().detach(), mask);
            assert!(untracked.is_autodiff());
            let joined = (untracked.clone() * x.clone()).sum().backward();
            assert!(x.grad(&joined).is_some());
            assert_eq!(to_vec(untracked), values, "tracked and untracked values");
            assert_eq!(to_vec(elementwise::softmax(plain, mask)), values);
        }
    }
}

/// The vectorised kernels over their whole range, against f64 libm: within 2 units in the last
/// place for `exp`, 1e-7 absolute for `sin`/`cos` (libm's f32 functions: 3.3e-8), and IEEE's
/// answers at the edges.
#[test]
fn elementwise_kernels_are_accurate_over_their_range() {
    use cinder::nn::elementwise::kernels;
    let n = 200_000;
    let xs: Vec<f32> = (0..n)
        .map(|i| -87.0 + 175.7 * i as f32 / n as f32)
        .collect();
    let mut out = vec![0.0; n];
    kernels::exp(&xs, &mut out);
    for (x, y) in xs.iter().zip(&out) {
        let want = (*x as f64).exp();
        let ulp = want * f32::EPSILON as f64;
        assert!(
            ((*y as f64) - want).abs() <= 2.0 * ulp,
            "exp({x}) = {y}, not {want}"
        );
    }
    let mut edges = [0.0; 6];
    kernels::exp(
        &[89.0, f32::INFINITY, -200.0, f32::NEG_INFINITY, 0.0, -100.0],
        &mut edges,
    );
    assert_eq!(edges[..5], [f32::INFINITY, f32::INFINITY, 0.0, 0.0, 1.0]);
    assert!(
        (edges[5] as f64 - (-100f64).exp()).abs() < 2e-45,
        "subnormal exp(-100)"
    );
    let mut nan = [0.0];
    kernels::exp(&[f32::NAN], &mut nan);
    assert!(nan[0].is_nan());

    let mut xs: Vec<f32> = (0..n)
        .map(|i| -9000.0 + 18000.0 * i as f32 / n as f32)
        .collect();
    xs.extend((0..n).map(|i| -7.0 + 14.0 * i as f32 / n as f32));
    xs.extend([0.0, -0.0, 1e-30, 1e6, -3e7, f32::MAX]);
    let (mut sin, mut cos) = (vec![0.0; xs.len()], vec![0.0; xs.len()]);
    kernels::sin_cos(&xs, &mut sin, &mut cos);
    for i in 0..xs.len() {
        let x = xs[i] as f64;
        assert!(
            (sin[i] as f64 - x.sin()).abs() <= 1e-7,
            "sin({x}) = {}",
            sin[i]
        );
        assert!(
            (cos[i] as f64 - x.cos()).abs() <= 1e-7,
            "cos({x}) = {}",
            cos[i]
        );
    }
    assert_eq!(
        sin[2 * n + 1].to_bits(),
        (-0.0f32).to_bits(),
        "sin(-0) = -0"
    );
    let (mut s, mut c) = ([0.0; 2], [0.0; 2]);
    kernels::sin_cos(&[f32::NAN, f32::INFINITY], &mut s, &mut c);
    assert!(s.iter().chain(&c).all(|v| v.is_nan()));
}

/// The vectorised `tanh` within 2 units in the last place of f64's over the range where it is
/// not ±1 in f32, odd, and IEEE's answers at the edges.
#[test]
fn tanh_kernel_is_accurate_and_odd() {
    use cinder::nn::elementwise::kernels;
    let n = 200_000;
    let mut xs: Vec<f32> = (0..n).map(|i| -10.0 + 20.0 * i as f32 / n as f32).collect();
    xs.extend((0..n).map(|i| 1e-6 * 1.0001f32.powi(i / 2)));
    xs.extend([0.624, 0.625, 0.626, 43.9, 44.1, 1e-30]);
    let mut out = vec![0.0; xs.len()];
    kernels::tanh(&xs, &mut out);
    let mut negated = vec![0.0; xs.len()];
    let minus: Vec<f32> = xs.iter().map(|x| -x).collect();
    kernels::tanh(&minus, &mut negated);
    for ((x, y), m) in xs.iter().zip(&out).zip(&negated) {
        let want = (*x as f64).tanh();
        let ulp = want.abs().max(f32::MIN_POSITIVE as f64) * f32::EPSILON as f64;
        assert!(
            ((*y as f64) - want).abs() <= 2.0 * ulp,
            "tanh({x}) = {y}, not {want}"
        );
        assert_eq!(-y, *m, "tanh(-{x})");
    }
    let mut edges = [0.0; 5];
    kernels::tanh(
        &[f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0, f32::NAN],
        &mut edges,
    );
    assert_eq!(edges[..2], [1.0, -1.0]);
    assert_eq!(
        (edges[2].to_bits(), edges[3].to_bits()),
        (0.0f32.to_bits(), (-0.0f32).to_bits())
    );
    assert!(edges[4].is_nan());
}

/// The AVX-512, AVX2 and baseline copies of the kernels give the same bits, so a seed gives
/// the same numbers whatever the CPU's vector width (on the paths this CPU can run).
#[test]
fn elementwise_kernels_agree_bit_for_bit_on_every_path() {
    use cinder::nn::elementwise::kernels::{self, VectorPath};
    let xs: Vec<f32> = (0..50_001)
        .map(|i| (i as f32 - 25_000.0) * 0.0037)
        .chain([f32::NAN, f32::INFINITY, -0.0, 88.7, -104.0])
        .collect();
    let run = |path: VectorPath| {
        let (mut e, mut s, mut c) = (
            vec![0.0; xs.len()],
            vec![0.0; xs.len()],
            vec![0.0; xs.len()],
        );
        assert!(kernels::exp_on(path, &xs, &mut e), "{path:?} is available");
        assert!(kernels::sin_cos_reduced_on(path, &xs, &mut s, &mut c));
        let mut t = vec![0.0; xs.len()];
        assert!(kernels::tanh_on(path, &xs, &mut t));
        [e, s, c, t].map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>())
    };
    let baseline = run(VectorPath::Baseline);
    let mut checked = 0;
    for path in [VectorPath::Avx512, VectorPath::Avx2] {
        if path.is_available() {
            assert!(run(path) == baseline, "{path:?} differs from the baseline");
            checked += 1;
        } else {
            let mut out = vec![0.0; xs.len()];
            assert!(
                !kernels::exp_on(path, &xs, &mut out),
                "{path:?} reported available"
            );
        }
    }
    eprintln!("{checked} vector paths checked against the baseline");
}

/// The fused Adam loop's vector copies give the baseline's bits, moments near the subnormal
/// range included.
#[test]
fn adam_kernel_agrees_bit_for_bit_on_every_path() {
    use cinder::nn::elementwise::kernels::{self, AdamScalars, VectorPath};
    let n = 10_007; // not a multiple of any vector width
    let value = |i: usize, scale: f32| (i as f32 * 0.61).sin() * scale;
    let theta: Vec<f32> = (0..n).map(|i| value(i, 0.3)).collect();
    // Every fifth gradient is zero and its moments tiny, so some decay into the subnormal range.
    let every_fifth = |special: f32, offset: usize, scale: f32| -> Vec<f32> {
        (0..n)
            .map(|i| {
                if i % 5 == 0 {
                    special
                } else {
                    value(i + offset, scale)
                }
            })
            .collect()
    };
    let grad = every_fifth(0.0, 1, 2.0);
    let moment_1 = every_fifth(1.2e-38, 2, 0.1);
    let moment_2: Vec<f32> = every_fifth(1.176e-38, 3, 0.1)
        .iter()
        .map(|v| v.abs())
        .collect();
    let scalars = AdamScalars {
        weight_1: 0.1,
        decay_2: 0.999,
        weight_2: 1.0 - 0.999,
        step_size: 1e-3 / (1.0 - 0.9f32.powi(7)),
        correction_2: (1.0 - 0.999f32.powi(7)).sqrt(),
        epsilon: 1e-8,
    };
    let run = |path: VectorPath| {
        let (mut t, mut m, mut v) = (theta.clone(), moment_1.clone(), moment_2.clone());
        assert!(kernels::adam_on(
            path, &mut t, &grad, &mut m, &mut v, scalars
        ));
        [t, m, v].map(|x| x.iter().map(|y| y.to_bits()).collect::<Vec<u32>>())
    };
    let baseline = run(VectorPath::Baseline);
    // The step moved the parameters, and flushed the decayed moments to zero.
    assert!(
        baseline[0]
            .iter()
            .zip(&theta)
            .any(|(a, b)| *a != b.to_bits())
    );
    assert!(
        (0..n)
            .step_by(5)
            .all(|i| baseline[1][i] == 0 && baseline[2][i] == 0)
    );
    for path in [VectorPath::Avx512, VectorPath::Avx2] {
        if path.is_available() {
            assert!(run(path) == baseline, "{path:?} differs from the baseline");
        }
    }
}
