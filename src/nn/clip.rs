use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;

struct Ids(Vec<(ParamId, usize)>);

impl ModuleVisitor for Ids {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push((param.id, D));
    }
}

fn squared_norm<const D: usize>(grads: &GradientsParams, id: ParamId) -> Option<Tensor<1>> {
    grads.get::<D>(id).map(|g| g.powi_scalar(2).sum())
}

fn rescale<const D: usize>(grads: &mut GradientsParams, id: ParamId, scale: &Tensor<1>) {
    if let Some(g) = grads.remove::<D>(id) {
        let s: Tensor<D> = scale.clone().reshape([1; D]);
        grads.register::<D>(id, g * s);
    }
}

/// Clips `module`'s gradients to a global L2 norm of at most `max_norm`, as PyTorch's
/// `clip_grad_norm_` (which SB3 uses): all gradients are scaled by
/// `min(1, max_norm / (‖g‖ + 1e-6))` with `‖g‖` over every parameter together. (Burn's built-in
/// `GradientClipping::Norm` clips each tensor on its own.) The scale stays on the device, so
/// there is no host round-trip.
pub fn clip_grad_norm<M: Module>(
    module: &M,
    mut grads: GradientsParams,
    max_norm: f64,
) -> GradientsParams {
    let mut ids = Ids(Vec::new());
    module.visit(&mut ids);
    let squares: Vec<Tensor<1>> = ids
        .0
        .iter()
        .filter_map(|&(id, rank)| match rank {
            1 => squared_norm::<1>(&grads, id),
            2 => squared_norm::<2>(&grads, id),
            3 => squared_norm::<3>(&grads, id),
            4 => squared_norm::<4>(&grads, id),
            r => panic!("gradient clipping supports parameters up to rank 4, got {r}"),
        })
        .collect();
    if squares.is_empty() {
        return grads;
    }
    let norm = Tensor::cat(squares, 0).sum().sqrt();
    let scale = (norm.add_scalar(1e-6).recip().mul_scalar(max_norm)).clamp_max(1.0);
    for &(id, rank) in &ids.0 {
        match rank {
            1 => rescale::<1>(&mut grads, id, &scale),
            2 => rescale::<2>(&mut grads, id, &scale),
            3 => rescale::<3>(&mut grads, id, &scale),
            _ => rescale::<4>(&mut grads, id, &scale),
        }
    }
    grads
}
