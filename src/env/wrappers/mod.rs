//! Wrappers that change how an environment is seen: time limits, partial observability
//! (observation masks) and L-step history windows for POMDP agents.

mod history_window;
mod observation_mask;
mod time_limit;

pub use history_window::{HistoryLayout, HistoryWindow, encode_action, encoded_action_dim};
pub use observation_mask::ObservationMask;
pub use time_limit::TimeLimit;
