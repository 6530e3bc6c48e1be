//! Target networks (Mnih et al. 2015; Lillicrap et al. 2015).
//!
//! A target network is kept off the autodiff graph: it lives on the inner (non-autodiff)
//! backend, so its forward passes record nothing and cannot leak gradients into the online
//! network. Its parameters keep the online network's `ParamId`s.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// The hard update `θ⁻ ← θ`: a copy of `online` off the autodiff graph.
pub fn hard_update<M: Module>(online: &M) -> M {
    online.valid()
}

struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.val().inner().flatten::<1>(0, D - 1));
    }
}

struct Blend {
    source: std::vec::IntoIter<Tensor<1>>,
    tau: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let source = self
            .source
            .next()
            .expect("online and target networks have the same parameters");
        let tau = self.tau;
        param.map(|target| {
            let shape = target.shape();
            let source: Tensor<D> = source.reshape(shape);
            (target.mul_scalar(1.0 - tau) + source.mul_scalar(tau)).detach()
        })
    }
}

/// The soft (Polyak) update `θ⁻ ← (1 − τ) θ⁻ + τ θ`, parameter by parameter. `target` must
/// have the structure of `online` (e.g. come from [`hard_update`]); the result stays off the
/// autodiff graph.
pub fn polyak_update<M: Module>(target: M, online: &M, tau: f64) -> M {
    let mut collect = Collect(Vec::new());
    online.visit(&mut collect);
    let mut blend = Blend {
        source: collect.0.into_iter(),
        tau,
    };
    let updated = target.map(&mut blend);
    assert!(
        blend.source.next().is_none(),
        "online network has more parameters than the target"
    );
    updated
}

struct Lift;

impl ModuleMapper for Lift {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| t.autodiff()).set_require_grad(false)
    }
}

/// An autodiff copy of an off-graph (target/EMA) module whose parameters take no gradient:
/// gradients flow *through* it to its inputs (e.g. the actor's action), never into it.
pub fn frozen_autodiff<M: Module>(module: &M) -> M {
    module.clone().map(&mut Lift)
}
