//! cinder: deep reinforcement learning on Burn.
pub mod agent;
pub mod bench;
pub mod buffer;
pub mod checkpoint;
pub mod config;
pub mod env;
mod error;
pub mod nn;
pub mod plot;
pub mod train;

pub use error::{Error, Result, check_observation};
