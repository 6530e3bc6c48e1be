//! A transformer encoder over L-step history windows (μLV-Rep's `h(x)`).

use burn::module::Module;
use burn::nn::activation::ActivationConfig;
use burn::nn::attention::MultiHeadAttention;
use burn::nn::transformer::{
    TransformerEncoder, TransformerEncoderConfig, TransformerEncoderInput, TransformerEncoderLayer,
};
use burn::nn::{Linear, PositionalEncoding, PositionalEncodingConfig};
use burn::tensor::activation::quiet_softmax;
use burn::tensor::{Bool, Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::{InitRng, elementwise, linear};
use crate::env::wrappers::HistoryLayout;

/// Rows per transformer call (see [`WindowEncoder::forward`]).
pub const CHUNK: usize = 128;

/// Sizes of a [`WindowEncoder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindowEncoderConfig {
    /// Width of the token embeddings and of the output `h(x)`.
    pub d_model: usize,
    /// Width of the transformer's position-wise feed-forward layers.
    pub d_ff: usize,
    /// Attention heads.
    pub n_heads: usize,
    /// Transformer layers.
    pub n_layers: usize,
    /// Dropout inside the transformer (0 for RL).
    pub dropout: f64,
}

/// Embeds each token `(o_i, a_{i−1})` of a window linearly, adds sinusoidal positions, runs a
/// pre-norm transformer encoder whose attention ignores padded steps (the window's validity
/// flags become the padding mask), and returns the newest token's output as `h(x)`. The newest
/// token is always taken as a real step, whatever its flag says (a window of the history
/// wrapper always has it valid; a hand-made window with every flag 0 would otherwise leave its
/// attention nothing to weigh), and padded steps are masked as attention keys, so what stands
/// in a padded slot cannot change `h(x)`.
#[derive(Module, Debug)]
pub struct WindowEncoder {
    /// Token embedding `[obs_dim + act_dim] → d_model`.
    pub embed: Linear,
    /// Sinusoidal position encoding.
    pub positions: PositionalEncoding,
    /// The transformer.
    pub transformer: TransformerEncoder,
    /// The window layout.
    #[module(skip)]
    pub layout: HistoryLayout,
}

impl WindowEncoder {
    /// Builds the encoder. The embedding is drawn from `rng`; the transformer uses Burn's
    /// initialiser, which draws lazily from the backend's seeded stream: build inside
    /// [`build_seeded`](super::build_seeded) for reproducibility.
    pub fn new(
        config: &WindowEncoderConfig,
        layout: HistoryLayout,
        rng: &mut impl InitRng,
        device: &Device,
    ) -> Self {
        let input = layout.obs_dim + layout.act_dim;
        Self {
            embed: linear(input, config.d_model, rng, device),
            positions: PositionalEncodingConfig::new(config.d_model)
                .with_max_sequence_size(layout.len.max(1))
                .init(device),
            transformer: TransformerEncoderConfig::new(
                config.d_model,
                config.d_ff,
                config.n_heads,
                config.n_layers,
            )
            .with_dropout(config.dropout)
            .with_norm_first(true)
            // Burn's GELU evaluates erf per element on the host: a sixth of a μLV-Rep update
            // went to it. ReLU feed-forward layers cost a fraction of that.
            .with_activation(ActivationConfig::Relu)
            .init(device),
            layout,
        }
    }

    /// `h(x)` `[batch, d_model]` for flat windows `[batch, L · token_dim]`.
    ///
    /// Large batches run in chunks of `CHUNK` (128) rows. This was measured when the
    /// projections ran as Burn's batched `L × d` products, for which burn-flex takes a much
    /// slower parallel path above about two million multiply-adds (12.6 ms for 128 rows, 48.9
    /// ms for 256, forward and backward); the attention's `L × L` products still are batched.
    pub fn forward(&self, windows: Tensor<2>) -> Tensor<2> {
        let [batch, width] = windows.dims();
        if batch <= CHUNK {
            return self.forward_chunk(windows);
        }
        let chunks: Vec<Tensor<2>> = (0..batch)
            .step_by(CHUNK)
            .map(|start| {
                let end = (start + CHUNK).min(batch);
                self.forward_chunk(windows.clone().slice([start..end, 0..width]))
            })
            .collect();
        Tensor::cat(chunks, 0)
    }

    fn forward_chunk(&self, windows: Tensor<2>) -> Tensor<2> {
        let (mut x, padded) = self.embedded_tokens(windows);
        let Some((last, earlier)) = self.transformer.layers.split_last() else {
            return newest(x);
        };
        if !last.norm_first {
            let padded = padded.to_tensor(&x.device());
            for layer in earlier {
                x = layer.forward(x, Some(padded.clone()), None);
            }
            return newest(last.forward(x, Some(padded), None));
        }
        for layer in earlier {
            x = pre_norm_layer(layer, x, &padded, false);
        }
        let [batch, _, d] = x.dims();
        pre_norm_layer(last, x, &padded, true).reshape([batch, d])
    }

    /// The transformer's output at every position, `[batch, L, d_model]`, of which
    /// [`forward`](Self::forward) computes only the newest (tests compare the two).
    pub fn forward_all_positions(&self, windows: Tensor<2>) -> Tensor<3> {
        let (x, padded) = self.embedded_tokens(windows);
        let padded = padded.to_tensor(&x.device());
        self.transformer
            .forward(TransformerEncoderInput::new(x).mask_pad(padded))
    }

    /// Embedded, position-encoded tokens `[batch, L, d_model]` and the padding mask of flat
    /// windows, read once on the host.
    fn embedded_tokens(&self, windows: Tensor<2>) -> (Tensor<3>, Padding) {
        let [batch, _] = windows.dims();
        let (len, token) = (self.layout.len, self.layout.token_dim());
        let features = self.layout.obs_dim + self.layout.act_dim;
        let tokens: Tensor<3> = windows.reshape([batch, len, token]);
        let inputs = tokens.clone().slice([0..batch, 0..len, 0..features]);
        let flags = crate::nn::to_vec(tokens.slice([0..batch, 0..len, token - 1..token]));
        let padded = flags
            .iter()
            .enumerate()
            .map(|(i, &flag)| i % len != len - 1 && flag < 0.5)
            .collect();
        (
            self.positions.forward(per_token(&self.embed, inputs)),
            Padding { padded, batch, len },
        )
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.embed.weight.dims()[1]
    }
}

/// Which steps of each window are padding, `padded[b · L + i]`; never the newest (`i = L − 1`).
struct Padding {
    padded: Vec<bool>,
    batch: usize,
    len: usize,
}

impl Padding {
    /// The mask as a `[batch, L]` tensor (true where a step is padding), for Burn's layers.
    fn to_tensor(&self, device: &Device) -> Tensor<2, Bool> {
        Tensor::from_data(
            TensorData::new(self.padded.clone(), [self.batch, self.len]),
            device,
        )
    }
}

/// The newest position `[batch, d]` of `[batch, L, d]`.
fn newest(x: Tensor<3>) -> Tensor<2> {
    let [batch, len, d] = x.dims();
    x.slice([0..batch, len - 1..len, 0..d]).reshape([batch, d])
}

/// `linear` on every token of `[batch, len, d]` as one `[batch · len, d]` product. Burn folds
/// the batch into the rows only when its tiling policy finds the folded output squarer (and
/// never when `len` is a multiple of 32), so at L = 33 or 65 with d = 64 it runs `batch`
/// separate small products: 3.7× slower at L = 33 and 1.9× at L = 65 than one product, forward
/// and backward, on one thread here (docs/performance.md).
fn per_token(linear: &Linear, x: Tensor<3>) -> Tensor<3> {
    let [batch, len, d] = x.dims();
    let out = linear.weight.dims()[1];
    linear
        .forward(x.reshape([batch * len, d]))
        .reshape([batch, len, out])
}

/// A pre-norm encoder layer, as Burn's `TransformerEncoderLayer::forward` with its own
/// parameters, every linear map applied per token ([`per_token`]). With `newest_only` it is
/// evaluated at the newest position alone, `[batch, 1, d]`: `h(x)` reads nothing else of the
/// last layer, and attention, the residuals, LayerNorm and the feed-forward act per query
/// token, so only the keys and values need every position. Both are checked against Burn's
/// layer in values and gradients (tests/suite/mulvrep.rs); the newest-only form saves the query,
/// output and feed-forward products of the other `L − 1` positions (a quarter of the
/// encoder's work at L = 4, two layers; half at L = 128).
fn pre_norm_layer(
    layer: &TransformerEncoderLayer,
    x: Tensor<3>,
    padded: &Padding,
    newest_only: bool,
) -> Tensor<3> {
    let [batch, len, d] = x.dims();
    let normed = layer.norm_2.forward(x.clone());
    let (query, residual) = if newest_only {
        (
            normed.clone().slice([0..batch, len - 1..len, 0..d]),
            x.slice([0..batch, len - 1..len, 0..d]),
        )
    } else {
        (normed.clone(), x)
    };
    let attended = self_attention(&layer.mha, query, normed, padded);
    let y = residual + layer.dropout.forward(attended);
    let ff = &layer.pwff;
    let hidden = ff.dropout.forward(
        ff.activation
            .forward(per_token(&ff.linear_inner, layer.norm_1.forward(y.clone()))),
    );
    y + layer.dropout.forward(per_token(&ff.linear_outer, hidden))
}

/// Burn's multi-head attention of `query` tokens `[batch, q, d]` over `tokens` `[batch, L, d]`
/// (keys and values), padded keys masked, with the linear maps per token.
fn self_attention(
    mha: &MultiHeadAttention,
    query: Tensor<3>,
    tokens: Tensor<3>,
    padded: &Padding,
) -> Tensor<3> {
    let [batch, queries, d] = query.dims();
    let len = tokens.dims()[1];
    let heads = |x: Tensor<3>| -> Tensor<4> {
        let rows = x.dims()[1];
        x.reshape([batch, rows, mha.n_heads, mha.d_k])
            .swap_dims(1, 2)
    };
    // The scale goes on the queries (`q` rows of `d_k`) rather than on the `q × L` scores:
    // the same products, and for d_k = 16 (d_model 64, 4 heads) the same bits, as √16 is a
    // power of two. It is applied before the heads are split off, while the tensor is
    // contiguous (burn-flex's element-wise ops on strided views take a slow path).
    let q = heads(per_token(&mha.query, query).div_scalar((mha.d_k as f32).sqrt()));
    let k = heads(per_token(&mha.key, tokens.clone()));
    let v = heads(per_token(&mha.value, tokens));
    let scores = q.matmul(k.transpose());
    let weights = if mha.quiet_softmax {
        let padded = padded
            .to_tensor(&scores.device())
            .reshape([batch, 1, 1, len]);
        quiet_softmax(scores.mask_fill(padded, mha.min_float), 3)
    } else {
        // Padded keys get weight exactly 0, as Burn's fill with `min_float` gives them.
        elementwise::softmax(scores, Some(&padded.padded))
    };
    let context = mha
        .dropout
        .forward(weights)
        .matmul(v)
        .swap_dims(1, 2)
        .reshape([batch, queries, d]);
    per_token(&mha.output, context)
}
