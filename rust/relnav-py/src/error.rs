//! The one place where Rust errors become Python exceptions.

use pyo3::exceptions::PyValueError;
use pyo3::PyErr;
use relnav_core::ModelError;

/// Every error a binding can return. Converted to `ValueError` at the boundary.
#[derive(Debug)]
pub enum BindingError {
    /// Invalid physical input, as judged by the core.
    Model(ModelError),
    /// An argument of the wrong shape or kind.
    Argument(String),
}

impl From<ModelError> for BindingError {
    fn from(e: ModelError) -> Self {
        Self::Model(e)
    }
}

impl From<BindingError> for PyErr {
    fn from(e: BindingError) -> Self {
        match e {
            BindingError::Model(m) => PyValueError::new_err(m.to_string()),
            BindingError::Argument(s) => PyValueError::new_err(s),
        }
    }
}

/// Shorthand for binding results.
pub type BindingResult<T> = Result<T, BindingError>;
