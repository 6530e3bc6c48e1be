use serde::{Deserialize, Serialize};

/// A value moved linearly from `start` to `end` over the first `fraction` of training, then
/// held (SB3's `get_linear_fn`, used for DQN's ε).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearSchedule {
    /// Value at progress 0.
    pub start: f64,
    /// Value from progress `fraction` on.
    pub end: f64,
    /// Fraction of training over which the value moves.
    pub fraction: f64,
}

impl LinearSchedule {
    /// A schedule.
    pub fn new(start: f64, end: f64, fraction: f64) -> Self {
        Self {
            start,
            end,
            fraction,
        }
    }

    /// The value after `step` of `total` steps.
    pub fn value(&self, step: u64, total: u64) -> f64 {
        let progress = if total == 0 {
            1.0
        } else {
            step as f64 / total as f64
        };
        if self.fraction <= 0.0 || progress >= self.fraction {
            self.end
        } else {
            self.start + (self.end - self.start) * progress / self.fraction
        }
    }
}
