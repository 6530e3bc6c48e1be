//! Network building blocks shared by the agents: an [`Mlp`] with PyTorch's default
//! initialisation drawn from a seeded host stream, target-network updates, and a global-norm
//! gradient clip.

mod clip;
mod mlp;
mod target;

pub use clip::clip_grad_norm;
pub use mlp::{Activation, Mlp, MlpConfig, linear};
pub use target::{hard_update, polyak_update};
