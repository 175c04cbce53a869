//! relnav-core: the numerical heart of relnav, with no I/O and no Python.
//!
//! Everything here works on fixed-size nalgebra types and does not allocate in its hot
//! paths, so that the same code runs in the estimator process, behind the Python bindings,
//! under `cargo test` and, later, on an embedded target.
//!
//! Modules depend on each other one way: `attitude` ← `dynamics` ← `propagate`;
//! `error` and `linalg` under everything; `stats` on those; `filter` (its interface and
//! shared parts, then `filter::mekf` and `filter::ukf`, `filter::rmekf` on the MEKF, then
//! `filter::any`) and `pcrb` on
//! top.
//!
//! # Example
//!
//! A UKF on a 5 kg body, predicted 10 ms and updated with a pose measured then:
//!
//! ```
//! use nalgebra::{Matrix3, Quaternion, Vector3};
//! use relnav_core::{ErrorMatrix, Filter, FilterConfig, Inputs, Matrix6, Measurement, RigidBody, RigidState, Ukf};
//!
//! let body = RigidBody::new(5.0, Matrix3::from_diagonal(&Vector3::new(0.02, 0.03, 0.025)))?;
//! // white force (N²·s) and torque (N²·m²·s) noise
//! let config = FilterConfig::new(body, Matrix3::identity() * 1e-8, Matrix3::identity() * 1e-10)?;
//! let x0 = RigidState {
//!     r_m: Vector3::new(1.0, 0.0, 0.0),
//!     v_m_s: Vector3::zeros(),
//!     q_obs_from_body: Quaternion::identity(),
//!     omega_b_rad_s: Vector3::new(0.1, 0.0, 0.0),
//! };
//! let mut ukf = Ukf::new(&config, &x0, &(ErrorMatrix::identity() * 1e-4), 0.0)?;
//!
//! ukf.predict(0.01, &Inputs::default())?; // 10 ms, no thrust
//! let r = Matrix6::identity() * 1e-6; // on [r (m), δθ (rad)]
//! let m = Measurement::new(0.01, Vector3::new(1.001, 0.0, 0.0), Quaternion::identity(), r)?;
//! let report = ukf.update(&m)?;
//! assert!(report.accepted && report.nis > 0.0);
//!
//! let s = ukf.state();
//! assert_eq!(ukf.time_s(), 0.01);
//! // the estimate moves most of the way to the (much more certain) measurement
//! assert!(s.r_m.x > 1.0009 && s.r_m.x < 1.001, "r_x = {}", s.r_m.x);
//! # Ok::<(), relnav_core::FilterError>(())
//! ```
#![deny(missing_docs)]

// Lets the shared test kit (`tests/common`, also compiled into the unit tests below) name
// this crate as `relnav_core::` from inside it as well as from the tests and benches.
extern crate self as relnav_core;

/// Quaternion products, rotation matrices, rotation vectors, MRPs/GRPs, Euler angles.
pub mod attitude;
/// The 6-DOF rigid-body model, its state layout and its error-state Jacobian.
pub mod dynamics;
/// Typed errors of the core, one type per domain.
pub mod error;
/// The filter interface and time path, the shared parts, the MEKF, the UKF, either one.
pub mod filter;
/// Cholesky factor, triangular solves and symmetry helpers on fixed-size matrices.
pub mod linalg;
/// The posterior Cramér–Rao bound along truth trajectories.
pub mod pcrb;
/// Fixed-step RK4 propagation.
pub mod propagate;
/// Estimation error, NEES, and the chi-square distribution.
pub mod stats;

/// The shared test kit (`tests/common/mod.rs`), for the unit tests.
#[cfg(test)]
#[path = "../tests/common/mod.rs"]
pub(crate) mod testkit;

pub use dynamics::{ErrorMatrix, ErrorVector, Inputs, RigidBody, RigidState, StateVector, ERROR_DIM, STATE_DIM};
pub use error::{FilterError, ModelError};
pub use filter::any::AnyFilter;
pub use filter::config::{FilterConfig, MeanPropagation, OutlierMixture, RmekfNoise, StudentT};
pub use filter::measurement::{CovFrame, Matrix6, Measurement, Vector6};
pub use filter::mekf::Mekf;
pub use filter::rmekf::Rmekf;
pub use filter::track::{Track, TrackStart, TrackStep};
pub use filter::ukf::Ukf;
pub use filter::{Filter, FilterKind, UpdateReport};
