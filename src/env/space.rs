//! Observation and action spaces, and the action type agents send to environments.

use std::fmt;

use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::EnvError;

/// The most choices of a `Discrete` space or values in a `Box` that a space read from a file
/// may have (2²⁴: every index is exact in f32, and no table or layer built from it can exhaust
/// memory by itself).
pub const MAX_SPACE_SIZE: usize = 1 << 24;

/// A Gymnasium-style space.
///
/// Observations are always `f32` vectors: a `Discrete(n)` observation space yields one-element
/// vectors holding the state index (`0.0 ..= (n-1) as f32`), as Gymnasium yields an integer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Space {
    /// `n` choices, `0..n`.
    Discrete(usize),
    /// A box of real vectors with per-component bounds (which may be infinite).
    Box {
        /// Lower bound of each component.
        #[serde(with = "bounds")]
        low: Vec<f32>,
        /// Upper bound of each component.
        #[serde(with = "bounds")]
        high: Vec<f32>,
        /// Shape of the box (`[dim]` for every built-in environment).
        shape: Vec<usize>,
    },
}

impl Space {
    /// A one-dimensional box with the given bounds (bounds of unequal length make a box that
    /// [`check`](Self::check) refuses, as agents do when built on it).
    pub fn bounded(low: Vec<f32>, high: Vec<f32>) -> Self {
        let shape = vec![low.len()];
        Space::Box { low, high, shape }
    }

    /// A one-dimensional box `[-bound, bound]^dim`.
    pub fn symmetric(bound: &[f32]) -> Self {
        Self::bounded(bound.iter().map(|b| -b).collect(), bound.to_vec())
    }

    /// Length of the flat `f32` vector that carries one element of this space
    /// (1 for `Discrete`, the product of the shape for `Box`).
    pub fn flat_dim(&self) -> usize {
        match self {
            Space::Discrete(_) => 1,
            Space::Box { shape, .. } => shape.iter().product(),
        }
    }

    /// Checks that the space is well formed, as one read from a file may not be: `Discrete(n)`
    /// with `1 ≤ n ≤` [`MAX_SPACE_SIZE`]; a `Box` whose shape's product is at most
    /// [`MAX_SPACE_SIZE`], with one `low ≤ high` pair per component. Returns what is wrong.
    pub fn check(&self) -> Result<(), String> {
        match self {
            Space::Discrete(n) if !(1..=MAX_SPACE_SIZE).contains(n) => Err(format!(
                "Discrete({n}) must have between 1 and {MAX_SPACE_SIZE} choices"
            )),
            Space::Discrete(_) => Ok(()),
            Space::Box { low, high, shape } => {
                let size = shape
                    .iter()
                    .try_fold(1usize, |acc, &d| acc.checked_mul(d))
                    .filter(|&n| (1..=MAX_SPACE_SIZE).contains(&n))
                    .ok_or_else(|| {
                        format!("a Box of shape {shape:?} must hold 1 to {MAX_SPACE_SIZE} values")
                    })?;
                if low.len() != size || high.len() != size {
                    return Err(format!(
                        "a Box of shape {shape:?} needs {size} bounds, has {} low and {} high",
                        low.len(),
                        high.len()
                    ));
                }
                match low
                    .iter()
                    .zip(high)
                    .position(|(l, h)| l.is_nan() || h.is_nan() || l > h)
                {
                    Some(i) => Err(format!(
                        "Box component {i} has low {} above high {} (or a NaN bound)",
                        low[i], high[i]
                    )),
                    None => Ok(()),
                }
            }
        }
    }

    /// Number of choices of a `Discrete` space, `None` for a `Box`.
    pub fn n(&self) -> Option<usize> {
        match self {
            Space::Discrete(n) => Some(*n),
            Space::Box { .. } => None,
        }
    }

    /// Whether this is a `Discrete` space.
    pub fn is_discrete(&self) -> bool {
        matches!(self, Space::Discrete(_))
    }

    /// Bounds of a `Box` space, `None` for `Discrete`.
    pub fn bounds(&self) -> Option<(&[f32], &[f32])> {
        match self {
            Space::Box { low, high, .. } => Some((low, high)),
            Space::Discrete(_) => None,
        }
    }

    /// Checks that `action` is of this space's kind and shape and is finite; it does not check
    /// Box bounds, because environments clip out-of-range actions where Gymnasium does.
    pub fn validate(&self, action: &Action) -> Result<(), EnvError> {
        match (self, action) {
            (Space::Discrete(n), Action::Discrete(a)) => {
                if a < n {
                    Ok(())
                } else {
                    Err(EnvError::ActionOutOfRange { action: *a, n: *n })
                }
            }
            (Space::Box { .. }, Action::Continuous(values)) => {
                let expected = self.flat_dim();
                if values.len() != expected {
                    return Err(EnvError::ActionShape {
                        expected,
                        got: values.len(),
                    });
                }
                match values.iter().position(|v| !v.is_finite()) {
                    Some(index) => Err(EnvError::NonFiniteAction {
                        index,
                        value: values[index],
                    }),
                    None => Ok(()),
                }
            }
            (space, action) => Err(EnvError::ActionKind {
                space: space.to_string(),
                got: action.kind(),
            }),
        }
    }

    /// The action a policy's flat output stands for: `[index]` → `Discrete(index)`, a Box
    /// vector clipped to the bounds (as SB3 clips before stepping).
    pub fn clip(&self, values: &[f32]) -> Action {
        match self {
            Space::Discrete(_) => Action::Discrete(values.first().map_or(0, |&v| v as usize)),
            Space::Box { low, high, .. } => Action::Continuous(
                values
                    .iter()
                    .zip(low.iter().zip(high))
                    .map(|(a, (lo, hi))| a.clamp(*lo, *hi))
                    .collect(),
            ),
        }
    }

    /// Whether `value` is a member of the space (in range, right length, finite).
    pub fn contains(&self, value: &[f32]) -> bool {
        match self {
            Space::Discrete(n) => {
                value.len() == 1
                    && value[0] >= 0.0
                    && value[0].fract() == 0.0
                    && (value[0] as usize) < *n
            }
            Space::Box { low, high, .. } => {
                value.len() == low.len()
                    && value
                        .iter()
                        .zip(low.iter().zip(high))
                        .all(|(v, (lo, hi))| !v.is_nan() && v >= lo && v <= hi)
            }
        }
    }

    /// A uniformly random element (Box components with an infinite bound are drawn from a
    /// standard normal shifted to the finite bound, as Gymnasium does, or a normal if both are
    /// infinite).
    pub fn sample(&self, rng: &mut impl rand::Rng) -> Action {
        match self {
            Space::Discrete(n) => Action::Discrete(rng.random_range(0..*n)),
            Space::Box { low, high, .. } => Action::Continuous(
                low.iter()
                    .zip(high)
                    .map(|(&lo, &hi)| match (lo.is_finite(), hi.is_finite()) {
                        (true, true) => lo + (hi - lo) * rng.random::<f32>(),
                        (true, false) => lo + exponential(rng),
                        (false, true) => hi - exponential(rng),
                        (false, false) => standard_normal(rng) as f32,
                    })
                    .collect(),
            ),
        }
    }
}

fn exponential(rng: &mut impl rand::Rng) -> f32 {
    -(1.0 - rng.random::<f64>()).ln() as f32
}

/// One standard-normal draw (Box–Muller; the second value of the pair is discarded so each call
/// consumes exactly two uniforms, which keeps seeded streams easy to reason about).
pub fn standard_normal(rng: &mut impl rand::Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `n` standard-normal draws as `f32` (network noise, smoothing noise), in draw order.
pub fn standard_normals(rng: &mut impl rand::Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| standard_normal(rng) as f32).collect()
}

impl fmt::Display for Space {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Space::Discrete(n) => write!(f, "Discrete({n})"),
            Space::Box { low, high, shape } => {
                write!(f, "Box({low:?}, {high:?}, {shape:?})")
            }
        }
    }
}

/// An action sent to an environment.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// An index into a `Discrete` action space.
    Discrete(usize),
    /// A vector in a `Box` action space.
    Continuous(Vec<f32>),
}

impl Action {
    /// `"discrete"` or `"continuous"`, for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Action::Discrete(_) => "discrete",
            Action::Continuous(_) => "continuous",
        }
    }

    /// The action as a flat `f32` vector (a discrete action becomes `[index]`), the form
    /// replay buffers store.
    pub fn to_vec(&self) -> Vec<f32> {
        match self {
            Action::Discrete(a) => vec![*a as f32],
            Action::Continuous(v) => v.clone(),
        }
    }

    /// The inverse of [`Action::to_vec`] for the given space; validates the result.
    pub fn from_slice(space: &Space, values: &[f32]) -> Result<Action, EnvError> {
        let action = match space {
            Space::Discrete(n) => {
                if values.len() != 1 {
                    return Err(EnvError::ActionShape {
                        expected: 1,
                        got: values.len(),
                    });
                }
                let v = values[0];
                if !v.is_finite() {
                    return Err(EnvError::NonFiniteAction { index: 0, value: v });
                }
                if v < 0.0 || v.fract() != 0.0 {
                    return Err(EnvError::NotAnIndex { value: v, n: *n });
                }
                Action::Discrete(v as usize)
            }
            Space::Box { .. } => Action::Continuous(values.to_vec()),
        };
        space.validate(&action)?;
        Ok(action)
    }
}

/// Box bounds in JSON, which has no infinities: non-finite bounds are written as the strings
/// `"inf"` and `"-inf"` (as NumPy prints them), finite ones as numbers.
mod bounds {
    use serde::de::Error;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    #[serde(untagged)]
    enum Bound {
        Number(f32),
        Text(String),
    }

    pub fn serialize<S: Serializer>(values: &[f32], serializer: S) -> Result<S::Ok, S::Error> {
        values
            .iter()
            .map(|&v| match v {
                f32::INFINITY => Bound::Text("inf".into()),
                f32::NEG_INFINITY => Bound::Text("-inf".into()),
                v => Bound::Number(v),
            })
            .collect::<Vec<_>>()
            .serialize(serializer)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Vec<f32>, D::Error> {
        Vec::<Bound>::deserialize(deserializer)?
            .into_iter()
            .map(|b| match b {
                Bound::Number(v) => Ok(v),
                Bound::Text(t) if t == "inf" => Ok(f32::INFINITY),
                Bound::Text(t) if t == "-inf" => Ok(f32::NEG_INFINITY),
                Bound::Text(t) => Err(D::Error::custom(format!("`{t}` is not a bound"))),
            })
            .collect()
    }
}
