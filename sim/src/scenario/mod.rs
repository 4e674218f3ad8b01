//! Scenario files: the plain serde specification ([`spec`]) and its checked form ([`check`]).

pub mod check;
pub mod spec;

pub use check::{FieldError, Scenario, ScenarioError};
pub use spec::*;
