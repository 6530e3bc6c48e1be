//! cinder: deep reinforcement learning on Burn.
pub mod buffer;
pub mod env;
