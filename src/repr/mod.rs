//! Representation learners used by representation-based agents: the latent-variable model
//! trained by an ELBO (LV-Rep / μLV-Rep), the score-based spectral representation (Diff-SR),
//! the factored model `φ(s, a)ᵀ μ(s')` with its contrastive (CTRL-SR) and spectral (SPEDER)
//! losses, SPEDE's random-Fourier features of a learned dynamics model, the kernel
//! conditional-mean-embedding world model of POWR, and the UCB exploration bonus on learned
//! features.

pub mod bilinear;
pub mod contrastive;
pub mod dynamics;
pub mod elbo;
pub mod kernel;
pub mod score;
pub mod spectral;
pub mod ucb;
