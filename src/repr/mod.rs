//! Representation learners used by representation-based agents: the latent-variable model
//! trained by an ELBO (LV-Rep / μLV-Rep).

pub mod elbo;
