use burn::module::{Module, Param, ParamId, Parameter};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation;
use burn::tensor::{Device, Shape, Tensor, TensorData};
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// A hidden-layer nonlinearity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `max(0, x)`, SB3's default for off-policy agents.
    #[default]
    Relu,
    /// `tanh(x)`, SB3's default for on-policy agents.
    Tanh,
    /// `x` for `x > 0`, `eˣ − 1` otherwise.
    Elu,
    /// Gaussian error linear unit.
    Gelu,
    /// No nonlinearity.
    Identity,
}

impl Activation {
    /// Applies the nonlinearity.
    pub fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Activation::Relu => activation::relu(x),
            Activation::Tanh => super::elementwise::tanh(x),
            Activation::Elu => super::elementwise::elu(x),
            Activation::Gelu => activation::gelu(x),
            Activation::Identity => x,
        }
    }
}

/// A random stream networks are initialised from: cloned, so that a parameter's values can be
/// drawn when it is first used (see [`linear`]).
pub trait InitRng: Rng + Clone + Send + Sync + 'static {}

impl<R: Rng + Clone + Send + Sync + 'static> InitRng for R {}

/// A linear layer `y = x W + b` (Burn stores `W` as `[in, out]`) initialised as PyTorch's
/// `nn.Linear`: `W, b ~ U(−1/√in, 1/√in)`, drawn from `rng` so a seed fixes the network on
/// every backend.
///
/// The parameters are lazy (Burn's `Param::uninitialized`): `rng` advances past the draws now,
/// and a copy of it makes the same values on first use. A network built only to receive a
/// checkpoint's weights therefore never allocates its random ones.
pub fn linear(d_in: usize, d_out: usize, rng: &mut impl InitRng, device: &Device) -> Linear {
    let bound = 1.0 / (d_in as f32).sqrt();
    let mut layer = LinearConfig::new(d_in, d_out).init(device);
    layer.weight = lazy_uniform(rng, bound, [d_in, d_out], device);
    layer.bias = Some(lazy_uniform(rng, bound, [d_out], device));
    layer
}

/// A parameter of `shape` with values `U(−bound, bound)`, drawn on first use from `rng` as it
/// is now; `rng` is moved past those draws.
fn lazy_uniform<const D: usize>(
    rng: &mut impl InitRng,
    bound: f32,
    shape: [usize; D],
    device: &Device,
) -> Param<Tensor<D>> {
    let n: usize = shape.iter().product();
    let mut stream = rng.clone();
    for _ in 0..n {
        rng.random::<f32>();
    }
    Param::uninitialized(
        ParamId::new(),
        move |device, require_grad| {
            let values: Vec<f32> = (0..n)
                .map(|_| bound * (2.0 * stream.random::<f32>() - 1.0))
                .collect();
            Parameter::set_require_grad(
                Tensor::<D>::from_data(TensorData::new(values, shape), device),
                require_grad,
            )
        },
        device.clone(),
        true,
        Shape::new(shape),
    )
}

/// Sizes and nonlinearities of an [`Mlp`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MlpConfig {
    /// Input width.
    pub input: usize,
    /// Hidden widths, e.g. `[256, 256]`.
    pub hidden: Vec<usize>,
    /// Output width.
    pub output: usize,
    /// Nonlinearity after each hidden layer.
    #[serde(default)]
    pub activation: Activation,
    /// A `LayerNorm` between each hidden layer's linear map and its nonlinearity (as the
    /// representation papers' actors and critics use), keeping hidden features at unit scale.
    #[serde(default)]
    pub layer_norm: bool,
}

impl MlpConfig {
    /// A config.
    pub fn new(input: usize, hidden: &[usize], output: usize, activation: Activation) -> Self {
        Self {
            input,
            hidden: hidden.to_vec(),
            output,
            activation,
            layer_norm: false,
        }
    }

    /// The same network with a `LayerNorm` after each hidden linear map (or without).
    pub fn with_layer_norm(mut self, layer_norm: bool) -> Self {
        self.layer_norm = layer_norm;
        self
    }

    /// Builds the network with weights drawn from `rng`.
    pub fn init(&self, rng: &mut impl InitRng, device: &Device) -> Mlp {
        self.build(device, |d_in, d_out, _| linear(d_in, d_out, rng, device))
    }

    /// The network with its linear layers from `layer(d_in, d_out, is_output)`, input first,
    /// and the layer norms the config asks for.
    fn build(&self, device: &Device, mut layer: impl FnMut(usize, usize, bool) -> Linear) -> Mlp {
        let mut widths = vec![self.input];
        widths.extend(&self.hidden);
        widths.push(self.output);
        let last = widths.len() - 2;
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| layer(w[0], w[1], i == last))
            .collect();
        let norms = match self.layer_norm {
            true => self
                .hidden
                .iter()
                .map(|&w| LayerNormConfig::new(w).init(device))
                .collect(),
            false => Vec::new(),
        };
        Mlp {
            layers,
            norms,
            activation: self.activation,
        }
    }
}

/// A multilayer perceptron: linear layers with a nonlinearity between them (none after the
/// last), optionally layer-normalised before each nonlinearity. Parameters are named
/// `layers.{i}.weight` / `layers.{i}.bias` (and `norms.{i}.gamma` / `norms.{i}.beta`) in
/// checkpoints.
#[derive(Module, Debug)]
pub struct Mlp {
    /// The linear layers, input first.
    pub layers: Vec<Linear>,
    /// One `LayerNorm` per hidden layer, or none.
    pub norms: Vec<LayerNorm>,
    /// The hidden nonlinearity.
    #[module(skip)]
    pub activation: Activation,
}

impl Mlp {
    /// `[batch, input] → [batch, output]` (any leading dimensions work).
    pub fn forward<const D: usize>(&self, mut x: Tensor<D>) -> Tensor<D> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                if let Some(norm) = self.norms.get(i) {
                    x = norm.forward(x);
                }
                x = self.activation.apply(x);
            }
        }
        x
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.layers[0].weight.dims()[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].weight.dims()[1]
    }
}

/// A linear layer with an orthogonal weight scaled by `gain` and a zero bias: PyTorch's
/// `nn.init.orthogonal_(weight, gain)` and `bias.fill_(0)`, as PPO's implementations initialise
/// (Huang et al. 2022, detail 2). The Gaussian matrix is drawn from `rng` in PyTorch's
/// `[out, in]` order and made orthogonal by Gram–Schmidt on its longer side, with the signs
/// fixed so `R` has a positive diagonal (what `orthogonal_` does with its QR).
pub fn orthogonal_linear(
    d_in: usize,
    d_out: usize,
    gain: f64,
    rng: &mut impl Rng,
    device: &Device,
) -> Linear {
    let w = orthogonal(d_out, d_in, rng);
    // `w` is [out, in]; Burn stores [in, out].
    let mut burn_w = vec![0.0f32; d_in * d_out];
    for o in 0..d_out {
        for i in 0..d_in {
            burn_w[i * d_out + o] = (gain * w[o * d_in + i]) as f32;
        }
    }
    let mut layer = LinearConfig::new(d_in, d_out).init(device);
    layer.weight = Param::from_tensor(Tensor::from_data(
        TensorData::new(burn_w, [d_in, d_out]),
        device,
    ));
    layer.bias = Some(Param::from_tensor(Tensor::from_data(
        TensorData::new(vec![0.0f32; d_out], [d_out]),
        device,
    )));
    layer
}

/// A `rows × cols` (row-major) matrix with orthonormal rows (if `rows ≤ cols`) or columns.
pub(crate) fn orthogonal(rows: usize, cols: usize, rng: &mut impl Rng) -> Vec<f64> {
    let a: Vec<f64> = (0..rows * cols)
        .map(|_| crate::env::standard_normal(rng))
        .collect();
    // Orthonormalise the `k` vectors of length `len` along the longer side.
    let (k, len, tall) = if rows >= cols {
        (cols, rows, true)
    } else {
        (rows, cols, false)
    };
    let at = |v: usize, j: usize| {
        if tall {
            a[j * cols + v]
        } else {
            a[v * cols + j]
        }
    };
    let mut q: Vec<Vec<f64>> = Vec::with_capacity(k);
    for v in 0..k {
        let mut u: Vec<f64> = (0..len).map(|j| at(v, j)).collect();
        // Modified Gram–Schmidt, twice for the orthogonality of nearly dependent draws.
        for _ in 0..2 {
            for prev in &q {
                let dot: f64 = u.iter().zip(prev).map(|(x, y)| x * y).sum();
                u.iter_mut().zip(prev).for_each(|(x, y)| *x -= dot * y);
            }
        }
        let norm = u.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-300);
        u.iter_mut().for_each(|x| *x /= norm);
        q.push(u);
    }
    let mut out = vec![0.0; rows * cols];
    for (v, u) in q.iter().enumerate() {
        for (j, &x) in u.iter().enumerate() {
            if tall {
                out[j * cols + v] = x;
            } else {
                out[v * cols + j] = x;
            }
        }
    }
    out
}

impl MlpConfig {
    /// The network with orthogonal weights and zero biases: `hidden_gain` for the hidden
    /// layers (√2 for tanh or ReLU nets in PPO), `output_gain` for the last (0.01 for a
    /// policy head, 1 for a value head).
    pub fn init_orthogonal(
        &self,
        hidden_gain: f64,
        output_gain: f64,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Mlp {
        self.build(device, |d_in, d_out, is_output| {
            let gain = if is_output { output_gain } else { hidden_gain };
            orthogonal_linear(d_in, d_out, gain, rng, device)
        })
    }
}
