//! Representation learners used by representation-based agents: the latent-variable model
//! trained by an ELBO (LV-Rep / μLV-Rep), the score-based spectral representation (Diff-SR),
//! the kernel conditional-mean-embedding world model of POWR, and the UCB exploration bonus on
//! learned features.

pub mod elbo;
pub mod kernel;
pub mod score;
pub mod ucb;
