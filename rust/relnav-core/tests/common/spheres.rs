//! The SPHERES satellite's mass properties, the one copy of these numbers for the Rust
//! tests, benches and examples of every crate (relnav-core's test kit `tests/common`;
//! relnav-wire's and relnav-estimator's tests and relnav-loadgen include this file by
//! `#[path]`). Plain numbers only, so that a crate without relnav-core can use it.
//!
//! Mass: flight-code constant (ISS unit, half fuel). Inertia: about diag(0.0230, 0.0242,
//! 0.0214) kg·m² with small products, not confirmed by a source (docs/configuration.md);
//! the scenarios in `configs/` carry their own copy as configuration.

/// Mass (kg).
pub const SPHERES_MASS_KG: f64 = 4.616;

/// Inertia tensor about the centre of mass, body axes, row-major (kg·m²).
pub const SPHERES_INERTIA_KG_M2: [f64; 9] = [0.0230, -0.0003, 0.0002, -0.0003, 0.0242, -0.0001, 0.0002, -0.0001, 0.0214];
