//! The integration tests, one module per topic, in one test crate: a change links one test
//! binary instead of one per file. `tests/gymnasium.rs` and `tests/presets.rs` stay apart, as
//! CI runs them again with the `gymnasium` feature.

#[macro_use]
#[path = "../common/mod.rs"]
mod common;

mod actor_critic;
mod actor_critic_core;
mod bad_input;
mod bc;
mod buffers;
mod callbacks;
mod checkpoint;
mod cli;
mod config_defaults;
mod ctrlsr;
mod diffsr;
mod dqn;
mod dqn_parity;
mod env_behaviour;
mod env_parity;
mod fuzz_smoke;
mod irl;
mod lqr;
mod mulvrep;
mod mulvrep_discrete;
mod nn;
mod powr;
mod ppo;
mod reinforce;
mod render;
mod resume;
mod sac;
mod source_rules;
mod spede;
mod speder;
mod tabular;
mod train_loop;
mod ucb;
mod vec_env;
mod vtrace;
