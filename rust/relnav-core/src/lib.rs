//! relnav-core: the numerical heart of relnav, with no I/O and no Python.
//!
//! Everything here works on fixed-size nalgebra types and does not allocate in its hot
//! paths, so that the same code runs in the estimator process, behind the Python bindings,
//! under `cargo test` and, later, on an embedded target.
#![deny(missing_docs)]

/// Quaternion products, rotation matrices, rotation vectors, MRPs/GRPs, Euler angles.
pub mod attitude;
/// The 6-DOF rigid-body model, its state layout and its error-state Jacobian.
pub mod dynamics;
/// Typed errors of the core.
pub mod error;
/// The filter interface and time driver, measurements, gating, NEES, covariance health, noise discretisation.
pub mod filter;
/// The multiplicative extended Kalman filter (MRP-type attitude error).
pub mod mekf;
/// The posterior Cramér–Rao bound along truth trajectories.
pub mod pcrb;
/// Fixed-step RK4 propagation.
pub mod propagate;
/// The multiplicative unscented Kalman filter (USQUE).
pub mod ukf;

pub use dynamics::{ErrorMatrix, Inputs, RigidBody, RigidState, StateVector, ERROR_DIM, STATE_DIM};
pub use error::{FilterError, ModelError};
pub use filter::{AnyFilter, Filter, FilterConfig, FilterKind, Measurement, UpdateReport};
pub use mekf::Mekf;
pub use ukf::Ukf;
