//! Bindings of the filters: the `Mekf`, `Ukf` and `Rmekf` classes, and the argument conversions the
//! filter bindings share (configuration, frames, inputs). Conversion and delegation only:
//! every filter step is `relnav_core::filter::Filter::process` / `predict_to`, the same calls
//! the estimator makes.

use nalgebra::{Quaternion, Vector3};
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::prelude::*;
use relnav_core::filter::config::{
    DEFAULT_MAX_DT_S, DEFAULT_OUTLIER_FACTOR, DEFAULT_OUTLIER_RATE, DEFAULT_STUDENT_T_DOF, DEFAULT_STUDENT_T_MAX_ITERATIONS,
    DEFAULT_STUDENT_T_TOLERANCE, MAX_STUDENT_T_ITERATIONS,
};
use relnav_core::stats;
use relnav_core::{
    AnyFilter, CovFrame, Filter, FilterConfig, FilterKind, MeanPropagation, Measurement, OutlierMixture, RmekfNoise, StudentT,
};
use relnav_core::{ErrorMatrix, Inputs, RigidBody, RigidState, StateVector, ERROR_DIM, STATE_DIM};

use crate::convert::{matrix3, psd3, square, vector, F64Like};
use crate::error::{BindingError, BindingResult};

/// `"body"` or `"observer"`: the axes of a measurement covariance's attitude block.
pub(crate) fn cov_frame(name: &str) -> BindingResult<CovFrame> {
    Ok(name.parse::<CovFrame>()?)
}

/// `"rk4"` or `"first_order"`: the MEKF's mean propagation (the UKF ignores it).
pub(crate) fn mean_propagation(name: &str) -> BindingResult<MeanPropagation> {
    Ok(name.parse::<MeanPropagation>()?)
}

/// The robust MEKF's settings (`rmekf_dof`, `rmekf_r_is_covariance`, `rmekf_max_iterations`,
/// `rmekf_tolerance`; relnav-core validates them, the iteration count is checked here for its
/// integer range).
pub(crate) fn student_t(dof: f64, r_is_covariance: bool, max_iterations: i64, tolerance: f64) -> BindingResult<StudentT> {
    let max_iterations =
        u32::try_from(max_iterations).ok().filter(|n| (1..=MAX_STUDENT_T_ITERATIONS).contains(n)).ok_or_else(|| {
            BindingError::Argument(format!(
                "rmekf_max_iterations must be an integer from 1 to {MAX_STUDENT_T_ITERATIONS}, got {max_iterations}"
            ))
        })?;
    Ok(StudentT { dof, r_is_covariance, max_iterations, tolerance })
}

/// The robust MEKF's noise model (`rmekf_noise`, `rmekf_outlier_rate`,
/// `rmekf_outlier_factor`; relnav-core validates the mixture's two numbers, also when the
/// model is the Student-t and they are unused, so that a bad value is never silently kept).
pub(crate) fn rmekf_noise(name: &str, outlier_rate: f64, outlier_factor: f64) -> BindingResult<RmekfNoise> {
    let mixture = OutlierMixture { rate: outlier_rate, factor: outlier_factor };
    mixture.validate()?;
    Ok(RmekfNoise::from_name(name, mixture)?)
}

/// Defaults of the robust MEKF's settings, for the signatures.
pub(crate) const DOF: f64 = DEFAULT_STUDENT_T_DOF;
/// See [`DOF`].
pub(crate) const OUTLIER_RATE: f64 = DEFAULT_OUTLIER_RATE;
/// See [`DOF`].
pub(crate) const OUTLIER_FACTOR: f64 = DEFAULT_OUTLIER_FACTOR;
/// See [`DOF`].
pub(crate) const ITERATIONS: i64 = DEFAULT_STUDENT_T_MAX_ITERATIONS as i64;
/// See [`DOF`].
pub(crate) const TOLERANCE: f64 = DEFAULT_STUDENT_T_TOLERANCE;

/// An optional (3,) input vector (`None`: zero).
fn input3(name: &str, a: Option<&F64Like<'_>>) -> BindingResult<Vector3<f64>> {
    match a {
        Some(a) => vector::<3>(name, a),
        None => Ok(Vector3::zeros()),
    }
}

/// The body-frame thruster inputs of a `predict`/`predict_to`/`process` call (zero if not given).
fn body_inputs(force_body_n: Option<&F64Like<'_>>, torque_body_nm: Option<&F64Like<'_>>) -> BindingResult<Inputs> {
    Ok(Inputs::body(input3("force_body_n", force_body_n)?, input3("torque_body_nm", torque_body_nm)?))
}

/// A (4,) `[w, x, y, z]` array as a quaternion (validated by the core).
pub(crate) fn quat(name: &str, a: &F64Like<'_>) -> BindingResult<Quaternion<f64>> {
    let v = vector::<4>(name, a)?;
    Ok(Quaternion::new(v[0], v[1], v[2], v[3]))
}

/// A measurement from the arguments of `update`/`process`.
fn measurement(t_s: f64, r_m: &F64Like<'_>, q: &F64Like<'_>, cov: &F64Like<'_>, frame: &str) -> BindingResult<Measurement> {
    Ok(Measurement {
        t_s,
        r_m: vector::<3>("r_m", r_m)?,
        q_obs_from_body: quat("q", q)?,
        cov: square::<6>("R", cov)?,
        attitude_cov_frame: cov_frame(frame)?,
    })
}

/// The filter configuration of a binding's arguments (relnav-core validates it).
#[allow(clippy::too_many_arguments)]
pub(crate) fn config(
    mass_kg: f64,
    inertia_kg_m2: &F64Like<'_>,
    force_psd_n2_s: &Bound<'_, PyAny>,
    torque_psd_n2m2_s: &Bound<'_, PyAny>,
    gate_probability: Option<f64>,
    max_dt_s: f64,
    mekf_mean_propagation: &str,
    student_t: StudentT,
    noise: RmekfNoise,
) -> BindingResult<FilterConfig> {
    let body = RigidBody::new(mass_kg, matrix3("inertia_kg_m2", inertia_kg_m2)?)?;
    Ok(FilterConfig::new(body, psd3("force_psd_n2_s", force_psd_n2_s)?, psd3("torque_psd_n2m2_s", torque_psd_n2m2_s)?)?
        .with_gate(gate_probability)?
        .with_max_dt(max_dt_s)?
        .with_mean_propagation(mean_propagation(mekf_mean_propagation)?)
        .with_student_t(student_t)?
        .with_rmekf_noise(noise)?)
}

/// The filter settings the filter bindings (`Mekf`, `Ukf`, `Rmekf`, `run_filter`,
/// `run_filter_late`) take, each field named as its Python argument so that a binding
/// passes them on by name: the one place they become relnav-core's [`FilterConfig`].
pub(crate) struct FilterSettings<'a, 'py> {
    pub(crate) mass_kg: f64,
    pub(crate) inertia_kg_m2: F64Like<'py>,
    pub(crate) force_psd_n2_s: &'a Bound<'py, PyAny>,
    pub(crate) torque_psd_n2m2_s: &'a Bound<'py, PyAny>,
    pub(crate) gate_probability: Option<f64>,
    pub(crate) max_dt_s: f64,
    pub(crate) mekf_mean_propagation: &'a str,
    pub(crate) rmekf_dof: f64,
    pub(crate) rmekf_r_is_covariance: bool,
    pub(crate) rmekf_max_iterations: i64,
    pub(crate) rmekf_tolerance: f64,
    pub(crate) rmekf_noise: &'a str,
    pub(crate) rmekf_outlier_rate: f64,
    pub(crate) rmekf_outlier_factor: f64,
}

impl FilterSettings<'_, '_> {
    /// The validated configuration. The robust MEKF's settings are read first ([`student_t`],
    /// [`rmekf_noise`]), then [`config`] checks the rest in its order, so that of several bad
    /// arguments every binding names the same one.
    pub(crate) fn config(self) -> BindingResult<FilterConfig> {
        let t = student_t(self.rmekf_dof, self.rmekf_r_is_covariance, self.rmekf_max_iterations, self.rmekf_tolerance)?;
        let noise = rmekf_noise(self.rmekf_noise, self.rmekf_outlier_rate, self.rmekf_outlier_factor)?;
        config(
            self.mass_kg,
            &self.inertia_kg_m2,
            self.force_psd_n2_s,
            self.torque_psd_n2m2_s,
            self.gate_probability,
            self.max_dt_s,
            self.mekf_mean_propagation,
            t,
            noise,
        )
    }
}

/// A state as a (13,) array.
pub(crate) fn state_array<'py>(py: Python<'py>, s: &RigidState) -> Bound<'py, PyArray1<f64>> {
    Array1::from_iter(s.to_vector().iter().copied()).into_pyarray(py)
}

fn matrix_array<'py>(py: Python<'py>, p: &ErrorMatrix) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((ERROR_DIM, ERROR_DIM), |(i, j)| p[(i, j)]).into_pyarray(py)
}

/// The methods shared by `Mekf` and `Ukf`, which differ only in their kind and doc.
macro_rules! filter_class {
    ($name:ident, $kind:expr, $doc:literal) => {
        #[doc = $doc]
        #[pyclass(module = "relnav._relnav")]
        pub struct $name {
            inner: AnyFilter,
        }

        #[pymethods]
        impl $name {
            #[new]
            #[pyo3(
                signature = (x0, P0, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, gate_probability=None, max_dt_s=DEFAULT_MAX_DT_S, t0_s=0.0, mekf_mean_propagation="rk4", rmekf_dof=DOF, rmekf_r_is_covariance=false, rmekf_max_iterations=ITERATIONS, rmekf_tolerance=TOLERANCE, rmekf_noise="student_t", rmekf_outlier_rate=OUTLIER_RATE, rmekf_outlier_factor=OUTLIER_FACTOR),
                text_signature = "(x0, P0, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, gate_probability=None, max_dt_s=0.01, t0_s=0.0, mekf_mean_propagation='rk4', rmekf_dof=20.0, rmekf_r_is_covariance=False, rmekf_max_iterations=10, rmekf_tolerance=0.001, rmekf_noise='student_t', rmekf_outlier_rate=0.05, rmekf_outlier_factor=5.0)"
            )]
            #[allow(non_snake_case, clippy::too_many_arguments)]
            fn new(
                x0: F64Like<'_>,
                P0: F64Like<'_>,
                mass_kg: f64,
                inertia_kg_m2: F64Like<'_>,
                force_psd_n2_s: &Bound<'_, PyAny>,
                torque_psd_n2m2_s: &Bound<'_, PyAny>,
                gate_probability: Option<f64>,
                max_dt_s: f64,
                t0_s: f64,
                mekf_mean_propagation: &str,
                rmekf_dof: f64,
                rmekf_r_is_covariance: bool,
                rmekf_max_iterations: i64,
                rmekf_tolerance: f64,
                rmekf_noise: &str,
                rmekf_outlier_rate: f64,
                rmekf_outlier_factor: f64,
            ) -> BindingResult<Self> {
                let cfg = FilterSettings { mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, gate_probability, max_dt_s, mekf_mean_propagation, rmekf_dof, rmekf_r_is_covariance, rmekf_max_iterations, rmekf_tolerance, rmekf_noise, rmekf_outlier_rate, rmekf_outlier_factor }.config()?;
                let x: StateVector = vector::<STATE_DIM>("x0", &x0)?;
                let p0 = square::<12>("P0", &P0)?;
                Ok(Self { inner: AnyFilter::new_kind($kind, &cfg, &RigidState::from_vector(&x), &p0, t0_s)? })
            }

            /// Predict by `dt_s` with body-frame thruster inputs held.
            ///
            /// Arguments:
            ///     dt_s: time to predict over (s), > 0; taken in substeps of at most
            ///         `max_dt_s`, the last one shorter.
            ///     force_body_n, torque_body_nm: (3,) thrust (N) and torque (N m), body axes;
            ///         None: zero.
            ///
            /// Returns:
            ///     the number of substeps.
            ///
            /// Raises:
            ///     ValueError: bad input, or the predicted covariance failed its health
            ///         check (the filter is then left as it was).
            #[pyo3(signature = (dt_s, force_body_n=None, torque_body_nm=None))]
            fn predict(
                &mut self,
                py: Python<'_>,
                dt_s: f64,
                force_body_n: Option<F64Like<'_>>,
                torque_body_nm: Option<F64Like<'_>>,
            ) -> BindingResult<usize> {
                let u = body_inputs(force_body_n.as_ref(), torque_body_nm.as_ref())?;
                let f = &mut self.inner;
                Ok(py.detach(|| f.predict(dt_s, &u))?)
            }

            /// Predict to the absolute time `t_s` (s), as `predict`; returns the number of
            /// substeps (0 if `t_s` is the filter's time).
            #[pyo3(signature = (t_s, force_body_n=None, torque_body_nm=None))]
            fn predict_to(
                &mut self,
                py: Python<'_>,
                t_s: f64,
                force_body_n: Option<F64Like<'_>>,
                torque_body_nm: Option<F64Like<'_>>,
            ) -> BindingResult<usize> {
                let u = body_inputs(force_body_n.as_ref(), torque_body_nm.as_ref())?;
                let f = &mut self.inner;
                Ok(py.detach(|| f.predict_to(t_s, &u))?)
            }

            /// Update with a pose measured at the filter's current time.
            ///
            /// Arguments:
            ///     r_m: (3,) measured position, observer axes (m).
            ///     q: (4,) measured attitude q_obs_from_body `[w, x, y, z]`, unit to 1e-6.
            ///     R: (6, 6) covariance on `[r (m), dtheta (rad)]`, symmetric positive definite.
            ///     attitude_cov_frame: "body" (`q_true = q_meas * exp(dtheta)`, body axes) or
            ///         "observer" (`q_true = exp(dtheta) * q_meas`, observer axes; the filter
            ///         rotates R with its predicted attitude).
            ///
            /// Returns:
            ///     (nis, accepted): the normalised innovation squared (6 dof) and whether the
            ///     update was applied (False: refused by the gate).
            ///
            /// Raises:
            ///     ValueError: bad input, or the updated covariance failed its health check
            ///         (the filter is then left as it was).
            #[pyo3(signature = (r_m, q, R, attitude_cov_frame="body"))]
            #[allow(non_snake_case)]
            fn update(&mut self, r_m: F64Like<'_>, q: F64Like<'_>, R: F64Like<'_>, attitude_cov_frame: &str) -> BindingResult<(f64, bool)> {
                let m = measurement(self.inner.time_s(), &r_m, &q, &R, attitude_cov_frame)?;
                let rep = self.inner.update(&m)?;
                Ok((rep.nis, rep.accepted))
            }

            /// Predict to `t_s` with the inputs held, then update (`Filter::process`, the
            /// one time path). Arguments as `predict_to` and `update`; returns
            /// `(nis, accepted)`; raises `ValueError` as they do, the filter left as it was.
            #[pyo3(signature = (t_s, r_m, q, R, force_body_n=None, torque_body_nm=None, attitude_cov_frame="body"))]
            #[allow(non_snake_case, clippy::too_many_arguments)]
            fn process(
                &mut self,
                t_s: f64,
                r_m: F64Like<'_>,
                q: F64Like<'_>,
                R: F64Like<'_>,
                force_body_n: Option<F64Like<'_>>,
                torque_body_nm: Option<F64Like<'_>>,
                attitude_cov_frame: &str,
            ) -> BindingResult<(f64, bool)> {
                let u = body_inputs(force_body_n.as_ref(), torque_body_nm.as_ref())?;
                let m = measurement(t_s, &r_m, &q, &R, attitude_cov_frame)?;
                let rep = self.inner.process(&m, &u)?;
                Ok((rep.nis, rep.accepted))
            }

            /// NEES of the current estimate against a true state `x_true` (13,):
            /// `dx^T P^-1 dx` on `[dr, dv, dtheta, domega]` (12 dof). Raises ValueError
            /// for a bad `x_true`.
            fn nees(&self, x_true: F64Like<'_>) -> BindingResult<f64> {
                let t = RigidState::validated(&vector::<STATE_DIM>("x_true", &x_true)?)?;
                Ok(stats::nees(&self.inner.state(), &self.inner.covariance(), &t)?)
            }

            /// The estimate (13,): `[r (m), v (m/s), q (w, x, y, z), omega (rad/s)]`.
            #[getter]
            fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                state_array(py, &self.inner.state())
            }

            /// The error covariance (12, 12) on `[dr, dv, dtheta, domega]` (dtheta in rad, body axes).
            #[getter]
            fn covariance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
                matrix_array(py, &self.inner.covariance())
            }

            /// Time of the estimate (s), on the measurements' clock.
            #[getter]
            fn time_s(&self) -> f64 {
                self.inner.time_s()
            }

            /// Which filter this is: `"mekf"`, `"ukf"` or `"rmekf"`.
            #[getter]
            fn kind(&self) -> &'static str {
                self.inner.kind().name()
            }
        }
    };
}

filter_class!(
    Mekf,
    FilterKind::Mekf,
    "The multiplicative EKF of relnav-core (docs/filters.md).

Arguments (arrays under the module's coercion rule: anything numpy.asarray(a,
dtype=float64) takes):
    x0: (13,) initial estimate [r (m), v (m/s), q (w, x, y, z), omega (rad/s, body axes)].
    P0: (12, 12) its error covariance on [dr, dv, dtheta, domega], symmetric positive definite.
    mass_kg: mass (kg) the filter assumes. inertia_kg_m2: (3, 3) inertia, body axes (kg m^2).
    force_psd_n2_s: white force noise PSD (the paper's Wc1, N^2 s, observer axes): a
        number, a (3,) diagonal or a (3, 3) matrix.
    torque_psd_n2m2_s: white torque noise PSD (Wc2, N^2 m^2 s, body axes), likewise.
    gate_probability: chi-square gate probability in (0, 1) for the NIS; None: no gate.
    max_dt_s: longest prediction substep (s), default 0.01.
    t0_s: time of x0 (s).
    mekf_mean_propagation: \"rk4\" (default) or \"first_order\" (one Euler step of the full
        model per substep, the paper's eq. 30).
    rmekf_dof, rmekf_r_is_covariance, rmekf_max_iterations, rmekf_tolerance, rmekf_noise,
        rmekf_outlier_rate, rmekf_outlier_factor: the robust MEKF's settings (see Rmekf);
        validated and ignored here.

Raises:
    ValueError: a bad shape or value (a body no physics allows, P0 not positive definite, ...)."
);
filter_class!(
    Ukf,
    FilterKind::Ukf,
    "The multiplicative UKF (USQUE) of relnav-core (docs/filters.md).

Arguments as Mekf's (arrays under the module's coercion rule); mekf_mean_propagation is
accepted and ignored: the UKF's sigma points always go through RK4.

Raises:
    ValueError: a bad shape or value."
);
filter_class!(
    Rmekf,
    FilterKind::Rmekf,
    "The robust MEKF of relnav-core (docs/filters.md): the MEKF's prediction and a
variational-Bayes update for heavy-tailed measurement noise, v | lambda ~ N(0, S/lambda),
one lambda per image: Student-t (lambda ~ Gamma(nu/2, nu/2); S = R, or (nu - 2)/nu R when R
is the covariance of the noise) or a two-component outlier mixture (lambda = 1, or 1/f with
probability rho; S = R, or R / (1 - rho + rho f) when R is the covariance of the noise).

Arguments as Mekf's (arrays under the module's coercion rule), and:
    rmekf_dof: the degrees of freedom nu, finite and > 0 (default 20).
    rmekf_r_is_covariance: R is the covariance of the Student-t noise (S = (nu - 2)/nu R,
        nu > 2), not its scale matrix (S = R, the default: the covariance of an ordinary
        image, heavier ones on top).
    rmekf_max_iterations: most variational iterations per update, 1 to 100 (default 10).
    rmekf_tolerance: stop when E[lambda] changes by at most this fraction, in (0, 1)
        (default 1e-3).
    rmekf_noise: \"student_t\" (default; rmekf_dof) or \"mixture\" (the next two).
    rmekf_outlier_rate: the mixture's prior outlier probability rho, in [0, 1) (default
        0.05; 0 is the MEKF).
    rmekf_outlier_factor: the mixture's outlier variance factor f, finite and > 1
        (default 5).
gate_probability gates on the NIS with the nominal R.

Raises:
    ValueError: a bad shape or value (rmekf_dof <= 0, ...)."
);
