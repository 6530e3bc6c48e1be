//! Network building blocks shared by the agents: an [`Mlp`] with PyTorch's default
//! initialisation drawn from a seeded host stream, a transformer [`WindowEncoder`] over history
//! windows and a GRU over them, target-network updates, and a global-norm gradient clip.

mod adam;
mod clip;
pub mod elementwise;
mod finite;
mod lazy_init;
mod loss;
mod mlp;
mod policy;
mod target;
mod window_encoder;
mod window_gru;

pub use adam::{FusedAdam, FusedAdamState};
pub use clip::clip_grad_norm;
pub use finite::{DIVERGED_MAGNITUDE, first_non_finite};
pub use lazy_init::build_seeded;
pub use loss::{TdLoss, td_loss};
pub use mlp::{Activation, InitRng, Mlp, MlpConfig, linear, orthogonal_linear};
pub use policy::{CategoricalPolicy, GaussianPolicy, Policy, gaussian_entropy, gaussian_log_prob};
pub use target::{frozen_autodiff, hard_update, polyak_update};
pub use window_encoder::{WindowEncoder, WindowEncoderConfig};
pub use window_gru::WindowGru;

use burn::tensor::Tensor;

/// Reads a float tensor back to the host as a flat row-major vector.
pub fn to_vec<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor
        .into_data()
        .try_into_vec::<f32>()
        .expect("float tensors read back as f32")
}
