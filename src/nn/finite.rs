//! Finiteness of a module's parameters, checked on the device (one reduction per tensor).

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// The magnitude at which a parameter counts as diverged though still finite: √(f32::MAX) ≈
/// 1.8·10¹⁹, past which its square (in any squared loss or weight norm) overflows f32. A
/// learning rate of 10³⁰ puts REINFORCE's weights near 10³⁰ in one Adam step, where every loss
/// stays finite but the policy is no longer one.
pub const DIVERGED_MAGNITUDE: f64 = 1.8e19;

struct FirstNonFinite {
    path: Vec<String>,
    found: Option<String>,
}

impl ModuleVisitor for FirstNonFinite {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.found.is_some() {
            return;
        }
        // Below the bound, so neither NaN (no comparison holds) nor infinite. A value that
        // cannot be read back counts as not finite: stopping is the safe answer.
        let finite = param
            .val()
            .abs()
            .lower_elem(DIVERGED_MAGNITUDE)
            .all()
            .try_into_scalar::<bool>()
            .unwrap_or(false);
        if !finite {
            self.found = Some(self.path.join("."));
        }
    }
}

/// The path (`layers.0.weight`, …) of the first float parameter of `module` holding a NaN,
/// an infinity or a value of magnitude [`DIVERGED_MAGNITUDE`] or more, if any.
pub fn first_non_finite<M: Module>(module: &M) -> Option<String> {
    let mut visitor = FirstNonFinite {
        path: Vec::new(),
        found: None,
    };
    module.visit(&mut visitor);
    visitor.found
}
