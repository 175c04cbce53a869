//! relnav-py: thin pyo3 bindings of relnav-core, built as `relnav._relnav`.
//!
//! Bindings only convert and delegate: no numerics live here. Errors cross into Python in
//! one place (`error.rs`).

/// numpy ↔ nalgebra conversions.
mod convert;
/// The one Rust → Python error conversion.
mod error;
/// `Mekf`, `Ukf`, `run_filter`, `nees`, `chi2_quantile`, `init_from_measurement`.
mod filters;
/// `pcrb_information`.
mod pcrb;
/// `propagate`.
mod propagate;
/// The bus message encoder/decoder (`wire_*`).
mod wire;

use pyo3::prelude::*;

#[pymodule]
fn _relnav(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(propagate::propagate, m)?)?;
    m.add_function(wrap_pyfunction!(pcrb::pcrb_information, m)?)?;
    wire::register(m)?;
    filters::register(m)?;
    Ok(())
}
