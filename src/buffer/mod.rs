//! Experience storage: a uniform replay ring buffer (off-policy agents), an episode buffer with
//! return/advantage helpers (on-policy agents), and a sequence buffer that cuts L-step windows
//! and future observations out of stored episodes (window-encoder agents).

mod episode;
mod replay;
mod sequence;
mod window_store;

pub use episode::{Episode, EpisodeBuffer, EpisodeStep, discounted_return, gae, reward_to_go};
pub use replay::{ReplayBatch, ReplayBuffer, StoredTransition, Transition};
pub use sequence::{SequenceBatch, SequenceBuffer};
pub use window_store::{WindowRef, WindowStore, bits_equal};

use burn::tensor::{Device, Int, Tensor, TensorData};

/// A `[rows, cols]` float tensor from a row-major host vector.
pub fn tensor2(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

/// The two devices a learning agent builds batch tensors on: the plain backend (targets,
/// acting, anything that must record no graph) and its autodiff wrapper (what is trained).
#[derive(Clone, Debug)]
pub struct Devices {
    /// The plain (non-autodiff) backend.
    pub plain: Device,
    /// Its autodiff wrapper.
    pub autodiff: Device,
}

impl Devices {
    /// The plain backend under `device` (which may be either) and its autodiff wrapper.
    pub fn new(device: &Device) -> Self {
        let plain = device.clone().inner();
        let autodiff = plain.clone().autodiff();
        Self { plain, autodiff }
    }

    /// A `[values.len() / cols, cols]` tensor from row-major `values`, on the autodiff device
    /// if `autodiff`, else on the plain one.
    pub fn tensor(&self, values: &[f32], cols: usize, autodiff: bool) -> Tensor<2> {
        let device = if autodiff {
            &self.autodiff
        } else {
            &self.plain
        };
        tensor2(values.to_vec(), values.len() / cols, cols, device)
    }
}

/// A `[rows, 1]` integer tensor (e.g. discrete actions for `gather`).
pub fn int_column(values: Vec<i64>, device: &Device) -> Tensor<2, Int> {
    let rows = values.len();
    Tensor::from_data(TensorData::new(values, [rows, 1]), device)
}
