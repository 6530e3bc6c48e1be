//! Adam with its whole per-parameter update fused into one host loop.
//!
//! Burn's `Adam` builds the update from about a dozen tensor operations per parameter (two
//! moment updates, the bias corrections, a square root, a division, the step), each a pass
//! over the parameter with its own dispatch. For the small networks of RL agents that
//! bookkeeping, not arithmetic, is what an update costs; this optimiser reads the parameter, its
//! gradient and both moments once and writes them back once. It computes what PyTorch's Adam
//! computes, with PyTorch's roundings (so that DQN's update follows Stable-Baselines3's to float
//! rounding; `tests/suite/dqn_parity.rs`):
//!
//! ```text
//!   m ← β₁ m + (1 − β₁) g          v ← β₂ v + (1 − β₂) g²
//!   θ ← θ − lr · (m / (1 − β₁ᵗ)) / (√(v / (1 − β₂ᵗ)) + ε)
//! ```
//!
//! Burn's `Adam` is the same in exact arithmetic, but it forms `1 − β₂` in f32 from
//! `β₂ = 0.999f32` (0.99900001), which makes every second moment 1.3e-5 too small. In the DQN
//! zoo preset that alone moved the weights by up to 9.5e-2 (relative to their largest) from
//! Stable-Baselines3's within 1,000 gradient steps from the same start on the same minibatches;
//! with PyTorch's roundings they stay within 1.4e-5, as close as SB3's float32 run stays to its
//! own float64 run.

use burn::optim::{LearningRate, ModuleOptimizer, Optimizer, RecordState, StateSink, StateSource};
use burn::tensor::{Device, Tensor, TensorData};

use super::elementwise::kernels::{self, AdamScalars};

/// Adam (Kingma & Ba 2015) without weight decay or AMSGrad, fused per parameter tensor.
/// Moments that would be subnormal are stored as zero (see
/// [`flush_subnormal`](super::elementwise::kernels::flush_subnormal)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FusedAdam {
    /// Decay of the first moment (0.9).
    pub beta_1: f64,
    /// Decay of the second moment (0.999).
    pub beta_2: f64,
    /// Added to `√v̂` (PyTorch's 1e-8).
    pub epsilon: f32,
}

impl FusedAdam {
    /// PyTorch's defaults with the given ε.
    pub fn new(epsilon: f32) -> Self {
        Self {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon,
        }
    }

    /// A module optimiser running this update on every parameter.
    pub fn init(self) -> ModuleOptimizer {
        ModuleOptimizer::from(self)
    }
}

/// One parameter's step count and moments, kept on the host between steps (the update reads
/// and writes them there, so they never make a round trip through a tensor).
#[derive(Clone)]
pub struct FusedAdamState<const D: usize> {
    /// Updates taken so far.
    pub time: usize,
    /// First moment `m`, row-major.
    pub moment_1: Vec<f32>,
    /// Second moment `v`, row-major.
    pub moment_2: Vec<f32>,
    /// The parameter's shape.
    pub shape: [usize; D],
}

impl<const D: usize> RecordState for FusedAdamState<D> {
    fn state_flatten(&self, prefix: &str, out: &mut StateSink) {
        out.push_scalar(prefix, "time", (self.time as u64).into());
        for (leaf, moment) in [("moment_1", &self.moment_1), ("moment_2", &self.moment_2)] {
            out.push_tensor(prefix, leaf, TensorData::new(moment.clone(), self.shape));
        }
    }

    fn state_unflatten(prefix: &str, src: &mut StateSource, _device: &Device) -> Option<Self> {
        let time = u64::try_from(src.take_scalar(prefix, "time")?).ok()? as usize;
        let moment_1 = src.take_tensor(prefix, "moment_1")?;
        let shape: [usize; D] = moment_1.shape().as_slice().try_into().ok()?;
        let moment_1 = moment_1.try_into_vec::<f32>().ok()?;
        let moment_2 = src
            .take_tensor(prefix, "moment_2")?
            .try_into_vec::<f32>()
            .ok()?;
        (moment_1.len() == moment_2.len()).then_some(Self {
            time,
            moment_1,
            moment_2,
            shape,
        })
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = FusedAdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let shape = tensor.dims();
        let device = tensor.device();
        // Borrowed in place: converting to `Vec<f32>` would copy the gradient (a matrix
        // product's output, allocated 16-aligned) and any parameter not allocated as f32.
        let mut theta = tensor.into_data();
        let grad = grad.into_data();
        let g = grad.as_slice::<f32>().expect("float gradients are f32");
        let mut state = match state {
            Some(s) if s.moment_1.len() == g.len() => s,
            _ => FusedAdamState {
                time: 0,
                moment_1: vec![0.0; g.len()],
                moment_2: vec![0.0; g.len()],
                shape,
            },
        };
        state.time += 1;
        // PyTorch's single-tensor Adam (`torch.optim.adam._single_tensor_adam`), operation for
        // operation: scalars in f64, rounded to f32 where they meet the tensors; elementwise
        //   m ← m + (1 − β₁)(g − m)            (lerp_)
        //   v ← v·β₂ + (1 − β₂)·g·g            (mul_, addcmul_)
        //   θ ← θ − (lr / (1 − β₁ᵗ))·m / (√v / √(1 − β₂ᵗ) + ε)   (addcdiv_)
        // In exact arithmetic this is Burn's Adam too, but Burn forms 1 − β₂ in f32 from
        // β₂ = 0.999f32 (= 0.99900001), a step 1.3e-5 too small in every second moment.
        let time = state.time as i32;
        let (b1, b2) = (self.beta_1, self.beta_2);
        let scalars = AdamScalars {
            weight_1: (1.0 - b1) as f32,
            decay_2: b2 as f32,
            weight_2: (1.0 - b2) as f32,
            step_size: (lr / (1.0 - b1.powi(time))) as f32,
            correction_2: ((1.0 - b2.powi(time)).sqrt()) as f32,
            epsilon: self.epsilon,
        };
        // Vectorised for the CPU's widest path; the same bits on every path.
        kernels::adam(
            theta
                .as_mut_slice::<f32>()
                .expect("float parameters are f32"),
            g,
            &mut state.moment_1,
            &mut state.moment_2,
            scalars,
        );
        let tensor = Tensor::<D>::from_data(theta, &device);
        (tensor, Some(state))
    }

    fn to_device<const D: usize>(state: Self::State<D>, _device: &Device) -> Self::State<D> {
        state
    }
}
