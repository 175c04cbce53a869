//! The one place where Rust errors become Python exceptions.

use pyo3::exceptions::{PyMemoryError, PyValueError};
use pyo3::PyErr;
use relnav_core::{FilterError, ModelError};
use relnav_wire::WireError;

/// Every error a binding can return. Converted at the boundary: `MemoryError` for
/// [`BindingError::Memory`], `ValueError` for the rest.
#[derive(Debug)]
pub enum BindingError {
    /// Invalid physical input, as judged by the core.
    Model(ModelError),
    /// An argument of the wrong shape or kind.
    Argument(String),
    /// A malformed bus message, as judged by relnav-wire.
    Wire(WireError),
    /// A filter (or bound) refused its input or its covariance failed the health check.
    Filter(FilterError),
    /// An output this machine has no memory for (checked before allocating).
    Memory(String),
}

impl From<FilterError> for BindingError {
    fn from(e: FilterError) -> Self {
        Self::Filter(e)
    }
}

impl From<WireError> for BindingError {
    fn from(e: WireError) -> Self {
        Self::Wire(e)
    }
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
            BindingError::Wire(w) => PyValueError::new_err(format!("{w} [{}]", w.reason())),
            BindingError::Filter(f) => PyValueError::new_err(f.to_string()),
            BindingError::Memory(s) => PyMemoryError::new_err(s),
        }
    }
}

/// Shorthand for binding results.
pub type BindingResult<T> = Result<T, BindingError>;
