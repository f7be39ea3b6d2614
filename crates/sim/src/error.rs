//! Typed errors of the simulator crate.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum SimError {
    #[error("non-finite action component {field} = {value} (actions must be finite numbers)")]
    NonFiniteAction { field: &'static str, value: f32 },
    #[error(
        "action vector has {got} components, expected {expected} ([x, y, theta, close, press])"
    )]
    ActionLength { got: usize, expected: usize },
    #[error("unknown task '{name}'; valid tasks: {valid}")]
    UnknownTask { name: String, valid: String },
    #[error("unknown variant '{name}' for task {task}; valid variants: {valid}")]
    UnknownVariant {
        task: String,
        name: String,
        valid: String,
    },
    #[error("unknown start kind '{0}'; valid: id, ood")]
    UnknownStartKind(String),
    #[error("unknown scenario set '{0}'; valid: test, extended, validation")]
    UnknownScenarioSet(String),
    #[error("object {0} does not exist in this scene")]
    NoSuchObject(usize),
    #[error("scene state became invalid: {0}")]
    InvalidState(String),
}

pub type Result<T> = std::result::Result<T, SimError>;
