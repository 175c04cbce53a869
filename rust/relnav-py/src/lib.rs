//! relnav-py: thin pyo3 bindings of relnav-core, built as `relnav._relnav`.
//!
//! Bindings only convert and delegate: no numerics live here. Errors cross into Python in
//! one place (`error.rs`): `ValueError` for bad input, `MemoryError` for an output this
//! machine cannot hold (checked before allocating, `memory.rs`).
//!
//! # One coercion rule for arrays (`convert.rs`)
//!
//! Every array argument is taken as `numpy.asarray(a, dtype=numpy.float64)` takes it
//! (`dtype=bool` for masks): lists, tuples, ints, float32, non-contiguous views. Its shape
//! is then checked, and a wrong one is a `ValueError` naming the argument and the shape
//! wanted; something numpy cannot make float64 of is a `TypeError` naming the argument.
//! Noise intensities are a number, a (3,) diagonal or a (3, 3) matrix.

/// numpy ↔ nalgebra conversions.
mod convert;
/// The one Rust → Python error conversion.
mod error;
/// `Mekf`, `Ukf`, `Rmekf`, and the argument conversions the filter bindings share.
mod filters;
/// Size checks before allocating (`MemoryError`, not an abort).
mod memory;
/// `pcrb_information`.
mod pcrb;
/// `propagate`.
mod propagate;
/// `run_filter`.
mod run;
/// `nees`, `chi2_quantile`, `init_from_measurement`, `interval_inputs`.
mod stats;
/// The bus message encoder/decoder (`wire_*`).
mod wire;

use pyo3::prelude::*;

#[pymodule]
fn _relnav(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(propagate::propagate, m)?)?;
    m.add_function(wrap_pyfunction!(pcrb::pcrb_information, m)?)?;
    wire::register(m)?;
    m.add_class::<filters::Mekf>()?;
    m.add_class::<filters::Ukf>()?;
    m.add_class::<filters::Rmekf>()?;
    m.add_function(wrap_pyfunction!(run::run_filter, m)?)?;
    m.add_function(wrap_pyfunction!(run::predict_from, m)?)?;
    m.add_function(wrap_pyfunction!(stats::nees, m)?)?;
    m.add_function(wrap_pyfunction!(stats::chi2_quantile, m)?)?;
    m.add_function(wrap_pyfunction!(stats::init_from_measurement, m)?)?;
    m.add_function(wrap_pyfunction!(stats::interval_inputs, m)?)?;
    Ok(())
}
