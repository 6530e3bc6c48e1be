//! Representation learners used by representation-based agents: the latent-variable model
//! trained by an ELBO (LV-Rep / μLV-Rep), the score-based spectral representation (Diff-SR),
//! and the kernel conditional-mean-embedding world model of POWR.

pub mod elbo;
pub mod kernel;
pub mod score;
