//! Element-wise functions: `exp`, `tanh`, `sin`/`cos` and ELU, vectorised on the host and evaluated
//! once for the forward and the backward pass together.
//!
//! Burn's CPU backends compute `exp`, `sin` and `cos` with one scalar libm call per element,
//! and its autodiff calls them again in the backward pass; those calls were a third of a
//! Diff-SR update. Here each function is evaluated once, by a branch-free polynomial kernel
//! that the compiler vectorises (AVX-512 or AVX2 + FMA, chosen at run time), on the detached
//! input `x̄`, and joined to the graph by a first-order term that is exactly zero:
//! `f(x̄) + (x − x̄)·f′(x̄)` has the value `f(x)` and the gradient `g·f′(x)`.
//!
//! The kernels are Cephes' single-precision `expf`, `tanhf` and `sinf`/`cosf` (S. L. Moshier):
//! `exp` and `tanh` within 2 units in the last place, `sin` and `cos` within 1e-7 absolute (tests/suite/nn.rs checks
//! both against f64). Every dispatch path performs the same IEEE operations (fused
//! multiply-adds throughout), so a seed gives the same numbers whichever vector width the CPU
//! has.

use burn::tensor::{Tensor, TensorData, activation};

/// `eˣ`, one kernel pass for forward and backward together.
pub fn exp<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let detached = x.clone().detach();
    let [value] = on_host(detached.clone(), |x, [y]| kernels::exp(x, y));
    // Off the autodiff graph the value alone is the answer. (An autodiff tensor keeps the
    // zero term even when untracked, so the result stays an autodiff tensor.)
    if !x.is_autodiff() {
        return value;
    }
    value.clone() + (x - detached) * value
}

/// `tanh x`, one kernel pass for forward and backward together (the derivative is
/// `1 − tanh²`, from the same values).
pub fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let detached = x.clone().detach();
    let [value] = on_host(detached.clone(), |x, [y]| kernels::tanh(x, y));
    if !x.is_autodiff() {
        return value;
    }
    let slope = value.clone().powi_scalar(2).neg().add_scalar(1.0);
    value + (x - detached) * slope
}

/// Softmax over the last axis, its values from one vectorised `exp` pass on the host.
/// Entries whose `excluded[b · n + j]` is true (`b` the index on the first axis, `j` on the
/// last, of length `n`) get weight exactly 0 and no gradient, as attention's padded keys.
///
/// With `ȳ = softmax(x̄)` on the detached input and `d = x − x̄` (exactly zero),
/// `y = ȳ + ȳ ⊙ (d − Σⱼ ȳⱼ dⱼ)` has the value `ȳ` and the Jacobian `diag(ȳ) − ȳ ȳᵀ` of
/// softmax. Burn's softmax evaluates `exp` per element with libm, and its autodiff evaluates
/// it again in the backward pass: a tenth of a μLV-Rep update at L = 65.
///
/// # Panics
/// If `excluded` is given and is not `[first axis, last axis]` long, or excludes every entry
/// of a row.
pub fn softmax<const D: usize>(x: Tensor<D>, excluded: Option<&[bool]>) -> Tensor<D> {
    let dims = x.dims();
    let (batch, n) = (dims[0], dims[D - 1]);
    if let Some(excluded) = excluded {
        assert_eq!(excluded.len(), batch * n, "softmax: mask length");
    }
    let detached = x.clone().detach();
    let [value] = on_host(detached.clone(), |x, [y]| {
        kernels::softmax_rows(x, n, excluded.map(|m| (m, x.len() / batch)), y)
    });
    if !x.is_autodiff() {
        return value;
    }
    let offset = x - detached; // exactly 0: it only carries the gradient
    let projected = (value.clone() * offset.clone()).sum_dim(D - 1);
    value.clone() + value * (offset - projected)
}

/// `(sin x, cos x)`, one kernel pass for both values and both gradients.
pub fn sin_cos<const D: usize>(x: Tensor<D>) -> (Tensor<D>, Tensor<D>) {
    let detached = x.clone().detach();
    let [sin, cos] = on_host(detached.clone(), |x, [s, c]| kernels::sin_cos(x, s, c));
    let offset = x - detached; // exactly 0: it only carries the gradient
    (
        sin.clone() + offset.clone() * cos.clone(),
        cos - offset * sin,
    )
}

/// ELU with α = 1 as `r + (exp(x − r) − 1)`, `r = relu(x)`, from element-wise ops only: for
/// `x > 0` the second term is exactly 0 and its gradient cancels exactly. Burn's
/// `activation::elu` selects with `mask_where`, whose loops branch on every element (on
/// activations of random sign that branch is mispredicted half the time: a sixth of a Diff-SR
/// update), and its gradient is NaN above x ≈ 88 (0·exp(x)); this one is 1 there.
pub fn elu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let positive = activation::relu(x.clone());
    let negative = x - positive.clone();
    positive + exp(negative).sub_scalar(1.0)
}

/// `kernel` applied on the host to a (detached) tensor's values, filling `N` outputs of its
/// shape; the results are constants.
fn on_host<const D: usize, const N: usize>(
    x: Tensor<D>,
    kernel: impl FnOnce(&[f32], [&mut [f32]; N]),
) -> [Tensor<D>; N] {
    let shape = x.shape();
    let device = x.device();
    let input = crate::nn::to_vec(x);
    let mut outputs: [Vec<f32>; N] = std::array::from_fn(|_| vec![0.0; input.len()]);
    kernel(&input, outputs.each_mut().map(Vec::as_mut_slice));
    outputs.map(|values| Tensor::from_data(TensorData::new(values, shape.clone()), &device))
}

/// The vectorised kernels, public so tests can check them against libm element by element.
pub mod kernels {
    /// The instruction sets the kernels are compiled for. Every path performs the same IEEE
    /// operations, so they agree bit for bit (tests/suite/nn.rs checks it on the paths the CPU has).
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub enum VectorPath {
        /// AVX-512 (F, DQ, VL) with FMA.
        Avx512,
        /// AVX2 with FMA.
        Avx2,
        /// The target's baseline (SSE2 on x86-64); `mul_add` is a library call without FMA.
        Baseline,
    }

    impl VectorPath {
        /// Whether this CPU can run the path.
        pub fn is_available(self) -> bool {
            #[cfg(target_arch = "x86_64")]
            {
                use std::arch::is_x86_feature_detected as has;
                match self {
                    Self::Avx512 => has!("avx512f") && has!("avx512dq") && has!("avx512vl"),
                    Self::Avx2 => has!("avx2") && has!("fma"),
                    Self::Baseline => true,
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            {
                self == Self::Baseline
            }
        }

        /// The widest path this CPU can run (what `exp` and `sin_cos` use).
        pub fn widest() -> Self {
            [Self::Avx512, Self::Avx2]
                .into_iter()
                .find(|path| path.is_available())
                .unwrap_or(Self::Baseline)
        }
    }

    /// Defines `pub fn $name(path, …) -> bool`, which runs `$body` compiled for `path` and
    /// returns false (doing nothing) if the CPU cannot run it.
    macro_rules! vectorised {
        ($(#[$doc:meta])* fn $name:ident($($arg:ident: $ty:ty),*) => $body:ident) => {
            $(#[$doc])*
            pub fn $name(path: VectorPath, $($arg: $ty),*) -> bool {
                if !path.is_available() {
                    return false;
                }
                #[cfg(target_arch = "x86_64")]
                {
                    #[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
                    fn avx512($($arg: $ty),*) {
                        $body($($arg),*)
                    }
                    #[target_feature(enable = "avx2,fma")]
                    fn avx2($($arg: $ty),*) {
                        $body($($arg),*)
                    }
                    match path {
                        // SAFETY: `is_available` detected the features each copy needs.
                        VectorPath::Avx512 => unsafe { avx512($($arg),*) },
                        // SAFETY: as above.
                        VectorPath::Avx2 => unsafe { avx2($($arg),*) },
                        VectorPath::Baseline => $body($($arg),*),
                    }
                }
                #[cfg(not(target_arch = "x86_64"))]
                $body($($arg),*);
                true
            }
        };
    }

    vectorised! {
        /// `output[i] = exp(input[i])` on `path` (equal lengths).
        fn exp_on(input: &[f32], output: &mut [f32]) => exp_loop
    }

    vectorised! {
        /// `output[i] = tanh(input[i])` on `path` (equal lengths).
        fn tanh_on(input: &[f32], output: &mut [f32]) => tanh_loop
    }

    vectorised! {
        /// `sin[i], cos[i] = sin(input[i]), cos(input[i])` on `path`, accurate for
        /// `|input[i]| ≤ 8192` (equal lengths; [`sin_cos`] handles larger arguments).
        fn sin_cos_reduced_on(input: &[f32], sin: &mut [f32], cos: &mut [f32]) => sin_cos_loop
    }

    /// The scalars of one Adam step, already rounded to f32 (see [`FusedAdam`](crate::nn::FusedAdam)).
    #[derive(Clone, Copy, Debug, PartialEq)]
    pub struct AdamScalars {
        /// `1 − β₁`.
        pub weight_1: f32,
        /// `β₂`.
        pub decay_2: f32,
        /// `1 − β₂`.
        pub weight_2: f32,
        /// `lr / (1 − β₁ᵗ)`.
        pub step_size: f32,
        /// `√(1 − β₂ᵗ)`.
        pub correction_2: f32,
        /// `ε`.
        pub epsilon: f32,
    }

    vectorised! {
        /// One Adam step over a parameter tensor on `path` (equal lengths):
        /// `m ← m + (1 − β₁)(g − m)`, `v ← v·β₂ + (1 − β₂)·g·g` (each stored as 0 if
        /// subnormal), `θ ← θ − step_size·m / (√v / √(1 − β₂ᵗ) + ε)`.
        fn adam_on(
            theta: &mut [f32],
            grad: &[f32],
            moment_1: &mut [f32],
            moment_2: &mut [f32],
            scalars: AdamScalars
        ) => adam_loop
    }

    /// [`adam_on`] on the widest path this CPU has.
    ///
    /// # Panics
    /// If the slices' lengths differ.
    pub fn adam(
        theta: &mut [f32],
        grad: &[f32],
        moment_1: &mut [f32],
        moment_2: &mut [f32],
        scalars: AdamScalars,
    ) {
        let n = theta.len();
        assert!(grad.len() == n && moment_1.len() == n && moment_2.len() == n);
        adam_on(
            VectorPath::widest(),
            theta,
            grad,
            moment_1,
            moment_2,
            scalars,
        );
    }

    /// `x`, or 0 if `x` is subnormal (below `f32::MIN_POSITIVE` in magnitude).
    ///
    /// A parameter whose gradient stays zero (a dead ReLU unit) has its first moment decay by
    /// β₁ every step, into the subnormal range after about 800 steps. Intel CPUs compute on
    /// subnormal floats through a microcode assist, about a hundred times slower: on an Intel
    /// Xeon the DQN preset spent 68% of its time in the Adam loop. A subnormal first moment
    /// moves its parameter by less than `lr`·1e-29, and a subnormal second moment changes `√v`
    /// by less than 1.1e-19 next to ε (1e-8): both are below the last bit of the parameter,
    /// so flushing them leaves the parameters as they were (tested against the same
    /// arithmetic without flushing).
    #[inline(always)]
    pub fn flush_subnormal(x: f32) -> f32 {
        if x.abs() < f32::MIN_POSITIVE { 0.0 } else { x }
    }

    // Plain IEEE operations (Rust contracts nothing into FMAs), so every path rounds alike.
    #[inline(always)]
    fn adam_loop(
        theta: &mut [f32],
        grad: &[f32],
        moment_1: &mut [f32],
        moment_2: &mut [f32],
        s: AdamScalars,
    ) {
        let moments = moment_1.iter_mut().zip(moment_2.iter_mut());
        for ((p, &g), (m, v)) in theta.iter_mut().zip(grad).zip(moments) {
            *m = flush_subnormal(*m + s.weight_1 * (g - *m));
            *v = flush_subnormal(*v * s.decay_2 + s.weight_2 * g * g);
            *p -= s.step_size * *m / (v.sqrt() / s.correction_2 + s.epsilon);
        }
    }

    /// `output[i] = tanh(input[i])`.
    pub fn tanh(input: &[f32], output: &mut [f32]) {
        assert_eq!(input.len(), output.len());
        tanh_on(VectorPath::widest(), input, output);
    }

    /// `output[i] = exp(input[i])`.
    pub fn exp(input: &[f32], output: &mut [f32]) {
        assert_eq!(input.len(), output.len());
        exp_on(VectorPath::widest(), input, output);
    }

    /// Softmax of each row of `n` entries of `input` into `output`. With `excluded =
    /// Some((mask, block))`, entry `j` of a row in the `b`-th block of `block` entries has
    /// weight 0 where `mask[b · n + j]` is true.
    ///
    /// # Panics
    /// If a row has every entry excluded.
    pub fn softmax_rows(
        input: &[f32],
        n: usize,
        excluded: Option<(&[bool], usize)>,
        output: &mut [f32],
    ) {
        assert_eq!(input.len(), output.len());
        let mut shifted = vec![0.0f32; input.len()];
        // `biases[b · n + j]`: 0 for a kept entry, −∞ for an excluded one; one block of zeros
        // over everything when nothing is excluded.
        let (biases, block): (Vec<f32>, usize) = match excluded {
            Some((mask, block)) => {
                for keys in mask.chunks(n) {
                    assert!(
                        keys.contains(&false),
                        "softmax: a row with every entry excluded"
                    );
                }
                let bias = |&excluded: &bool| if excluded { f32::NEG_INFINITY } else { 0.0 };
                (mask.iter().map(bias).collect(), block)
            }
            None => (vec![0.0; n], input.len().max(1)),
        };
        for (r, (row, out)) in input.chunks(n).zip(shifted.chunks_mut(n)).enumerate() {
            let b = r * n / block;
            let bias = &biases[b * n..(b + 1) * n];
            let max = row
                .iter()
                .zip(bias)
                .map(|(x, b)| x + b)
                .fold(f32::NEG_INFINITY, f32::max);
            for ((y, x), b) in out.iter_mut().zip(row).zip(bias) {
                *y = x + b - max;
            }
        }
        exp(&shifted, output);
        for row in output.chunks_mut(n) {
            let sum: f32 = row.iter().sum();
            for y in row {
                *y /= sum;
            }
        }
    }

    /// `sin[i], cos[i] = sin(input[i]), cos(input[i])`.
    pub fn sin_cos(input: &[f32], sin: &mut [f32], cos: &mut [f32]) {
        assert!(input.len() == sin.len() && input.len() == cos.len());
        sin_cos_reduced_on(VectorPath::widest(), input, sin, cos);
        // Beyond |x| = 8192 the three-part reduction by π/4 loses accuracy: libm there. (The
        // branch-free test vectorises; a loop that branches per element would cost more than
        // the kernel.)
        let any_large = input
            .iter()
            .fold(false, |any, x| any | (x.abs() > REDUCTION_LIMIT));
        if any_large {
            for (i, &x) in input.iter().enumerate() {
                if x.abs() > REDUCTION_LIMIT {
                    (sin[i], cos[i]) = x.sin_cos();
                }
            }
        }
    }

    const REDUCTION_LIMIT: f32 = 8192.0;
    /// `1.5·2²³`: adding it rounds to an integer, held in the low mantissa bits.
    const ROUNDING_SHIFT: f32 = 12_582_912.0;
    /// `2²³`: adding it to an integer-valued `0 ≤ y < 2²³` puts `y` in the mantissa bits.
    const INTEGER_SHIFT: f32 = 8_388_608.0;

    #[inline(always)]
    fn exp_loop(input: &[f32], output: &mut [f32]) {
        for (y, &x) in output.iter_mut().zip(input) {
            *y = exp_one(x);
        }
    }

    #[inline(always)]
    fn tanh_loop(input: &[f32], output: &mut [f32]) {
        for (y, &x) in output.iter_mut().zip(input) {
            *y = tanh_one(x);
        }
    }

    /// Cephes `tanhf`: an odd polynomial `x + x³ P(x²)` for `|x| < 0.625`, else
    /// `1 − 2 / (e^{2|x|} + 1)` with the sign of `x` (1 beyond `|x|` = 44, where `e^{2|x|}` would
    /// overflow). Both branches are computed and one selected, so the loop vectorises.
    #[inline(always)]
    fn tanh_one(x: f32) -> f32 {
        let ax = x.abs();
        let z = x * x;
        let mut p = -5.704_988_7e-3_f32;
        p = p.mul_add(z, 2.063_909e-2);
        p = p.mul_add(z, -5.373_971_6e-2);
        p = p.mul_add(z, 1.333_144_2e-1);
        p = p.mul_add(z, -3.333_328e-1);
        // The sign copied from x keeps tanh(−0) = −0.
        let small = (p * z).mul_add(x, x).copysign(x);
        let e = exp_one(2.0 * ax.min(44.0));
        let large = 1.0 - 2.0 / (e + 1.0);
        let large = if x < 0.0 { -large } else { large };
        if ax < 0.625 {
            small
        } else if ax.is_nan() {
            x
        } else {
            large
        }
    }

    #[inline(always)]
    fn sin_cos_loop(input: &[f32], sin: &mut [f32], cos: &mut [f32]) {
        for ((s, c), &x) in sin.iter_mut().zip(cos.iter_mut()).zip(input) {
            (*s, *c) = sin_cos_one(x);
        }
    }

    /// Cephes `expf`: `eˣ = 2ⁿ·e^r` with `n = round(x / ln 2)`, `r = x − n ln 2` (ln 2 in two
    /// parts), `e^r` by a degree-7 polynomial; the power of two is applied in two halves so
    /// that `n` from −150 to 128 stays within the exponent field.
    #[inline(always)]
    fn exp_one(x: f32) -> f32 {
        const HIGH: f32 = 88.722_84; // ln(f32::MAX)
        const LOW: f32 = -103.972_08; // ln of the smallest subnormal
        let clamped = x.clamp(LOW, HIGH);
        // round(x / ln 2) by adding 1.5·2²³, which leaves n in the low mantissa bits: pure
        // float and bit operations vectorise, where `as i32` (saturating) does not.
        let shifted = clamped * std::f32::consts::LOG2_E + ROUNDING_SHIFT;
        let n = shifted - ROUNDING_SHIFT;
        let k = shifted.to_bits() as i32 - ROUNDING_SHIFT.to_bits() as i32;
        let r = n.mul_add(-0.693_359_4, clamped);
        let r = n.mul_add(2.121_944_4e-4, r);
        let mut p = 1.987_569_1e-4_f32;
        p = p.mul_add(r, 1.398_199_9e-3);
        p = p.mul_add(r, 8.333_452e-3);
        p = p.mul_add(r, 4.166_579_6e-2);
        p = p.mul_add(r, 1.666_666_5e-1);
        p = p.mul_add(r, 0.5); // Cephes: 5.0000001201e-1, which rounds to 0.5 in f32
        let e_r = p.mul_add(r * r, r) + 1.0;
        let half = k >> 1;
        let y = e_r * power_of_two(half) * power_of_two(k - half);
        if x > HIGH {
            f32::INFINITY
        } else if x < LOW {
            0.0
        } else {
            y
        }
    }

    /// `2ᵏ` for `−126 ≤ k ≤ 127`.
    #[inline(always)]
    fn power_of_two(k: i32) -> f32 {
        f32::from_bits(((k + 127) as u32) << 23)
    }

    /// Cephes `sinf`/`cosf`: `|x| = q·π/2 + r` with `|r| ≤ π/4` (π/4 in three parts), then
    /// the sine and cosine polynomials on `r`, swapped and signed by the quadrant `q`.
    #[inline(always)]
    fn sin_cos_one(x: f32) -> (f32, f32) {
        let ax = x.abs();
        // The octant ⌊|x|·4/π⌋ as an integer through the mantissa (see `exp_one`), rounded
        // up to even.
        let octant = (ax * 1.273_239_5).floor();
        let j = (((octant + INTEGER_SHIFT).to_bits() - INTEGER_SHIFT.to_bits()) as i32 + 1) & !1;
        let y = j as f32;
        let r = y.mul_add(-0.785_156_25, ax);
        let r = y.mul_add(-2.418_756_5e-4, r);
        let r = y.mul_add(-3.774_895e-8, r);
        let z = r * r;
        let mut sp = -1.951_529_6e-4_f32;
        sp = sp.mul_add(z, 8.332_161e-3);
        sp = sp.mul_add(z, -1.666_665_5e-1);
        let sin_r = (sp * z).mul_add(r, r);
        let mut cp = 2.443_315_7e-5_f32;
        cp = cp.mul_add(z, -1.388_731_6e-3);
        cp = cp.mul_add(z, 4.166_664_6e-2);
        let cos_r = (cp * z).mul_add(z, (-0.5f32).mul_add(z, 1.0));
        let q = (j >> 1) & 3;
        let (s, c) = if q & 1 == 1 {
            (cos_r, sin_r)
        } else {
            (sin_r, cos_r)
        };
        let sin_sign = (((q & 2) as u32) << 30) ^ (x.to_bits() & 0x8000_0000);
        let cos_sign = (((q + 1) & 2) as u32) << 30;
        (
            f32::from_bits(s.to_bits() ^ sin_sign),
            f32::from_bits(c.to_bits() ^ cos_sign),
        )
    }
}
