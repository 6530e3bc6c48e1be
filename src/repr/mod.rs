//! Representation learners used by representation-based agents: the latent-variable model
//! trained by an ELBO (LV-Rep / μLV-Rep) and the score-based spectral representation
//! (Diff-SR).

pub mod elbo;
pub mod kernel;
pub mod score;
