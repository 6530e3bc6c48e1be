//! Helpers shared by the integration tests (each test crate uses some of them).
#![allow(dead_code)]

pub mod bilinear;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};
use cinder::nn::to_vec;

/// A `[rows, cols]` tensor from row-major values.
pub fn t2(values: &[f32], cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(
        TensorData::new(values.to_vec(), [values.len() / cols, cols]),
        device,
    )
}

struct Values(Vec<Vec<f32>>);

impl ModuleVisitor for Values {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(to_vec(param.val()));
    }
}

/// Every float parameter of a module, flattened, in visiting order.
pub fn values<M: Module>(m: &M) -> Vec<Vec<f32>> {
    let mut v = Values(Vec::new());
    m.visit(&mut v);
    v.0
}

/// `α sqrt(φᵀ Σ⁻¹ φ)` with `Σ = λ I + Σ_i f_i f_iᵀ` over `rows`, by Gauss–Jordan elimination:
/// the UCB bonus computed directly, to check the incremental one against.
pub fn closed_form_bonus(rows: &[Vec<f64>], target: &[f64], alpha: f64, lambda: f64) -> f64 {
    let d = target.len();
    let mut gram = vec![vec![0.0; d]; d];
    for (i, row) in gram.iter_mut().enumerate() {
        row[i] = lambda;
    }
    for f in rows {
        for i in 0..d {
            for j in 0..d {
                gram[i][j] += f[i] * f[j];
            }
        }
    }
    // Solve Σ x = φ.
    let mut m: Vec<Vec<f64>> = gram
        .into_iter()
        .zip(target)
        .map(|(mut row, &b)| {
            row.push(b);
            row
        })
        .collect();
    for c in 0..d {
        let pivot = (c..d)
            .max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs()))
            .unwrap();
        m.swap(c, pivot);
        let pivot_row = m[c].clone();
        for (r, row) in m.iter_mut().enumerate() {
            if r != c {
                let f = row[c] / pivot_row[c];
                for (x, p) in row.iter_mut().zip(&pivot_row).skip(c) {
                    *x -= f * p;
                }
            }
        }
    }
    let x: Vec<f64> = (0..d).map(|i| m[i][d] / m[i][i]).collect();
    alpha
        * target
            .iter()
            .zip(&x)
            .map(|(a, b)| a * b)
            .sum::<f64>()
            .sqrt()
}

// Small sizes of the representation agents, for runs that must be quick (resume and Gymnasium
// tests); each test adds its warm-up, window and options. Macros rather than constants so that
// `concat!` can extend them into one `&'static str`.

/// CTRL-SR's and SPEDER's small sizes.
#[macro_export]
macro_rules! small_bilinear {
    () => {
        "batch_size = 16\nfeature_dim = 8\nphi_hidden = [16]\nmu_hidden = [16]\n\
         critic_fourier = 16\ncritic_hidden = [16]\nactor_arch = [16]\n"
    };
}

/// Diff-SR's small sizes.
#[macro_export]
macro_rules! small_diffsr {
    () => {
        "batch_size = 16\nfeature_dim = 8\npsi_hidden = [16]\nscore_hidden = [16]\n\
         level_dim = 4\nnoise_levels = 10\nreward_hidden = 8\ncritic_fourier = 16\n\
         critic_hidden = [16]\nactor_arch = [16]\n"
    };
}

/// SPEDE's small sizes, Thompson sampling over 4 candidates.
#[macro_export]
macro_rules! small_spede {
    () => {
        "batch_size = 16\nnum_frequencies = 8\nmodel_hidden = [16]\nactor_arch = [16]\n\
         thompson = { scale = 1.0, candidates = 4 }\n"
    };
}

/// μLV-Rep's small sizes (the window length is the test's).
#[macro_export]
macro_rules! small_mulvrep {
    () => {
        "future_len = 2\nd_model = 8\nd_ff = 16\nn_heads = 2\nn_layers = 1\nlatent_dim = 4\n\
         repr_hidden = [8]\nnum_noise = 2\nbatch_size = 8\nactor_arch = [16]\ncritic_arch = [16]\n"
    };
}

/// A checkpoint file's tensors as `(name, bytes)`, sorted by name, without its metadata (which
/// holds wall-clock times): what two runs that should agree are compared by.
pub fn checkpoint_tensors(path: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(name, view)| (name, view.data().to_vec()))
        .collect();
    out.sort();
    out
}
