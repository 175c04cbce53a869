//! What both filters carry besides their own workspace: the configuration, the process
//! noise and the gate derived from it, the estimate `x̂`, its error covariance `P` and its
//! time; with the validated construction and the steps of the time path that do not
//! depend on the filter (the step length, committing a prediction, the shared update), and
//! the [`Filter`](crate::filter::Filter) accessors that only read them
//! (`common_accessors!`).

use crate::dynamics::{ErrorMatrix, RigidState, StateVector};
use crate::error::FilterError;
use crate::filter::config::FilterConfig;
use crate::filter::discretize::ProcessNoise;
use crate::filter::gate::Gate;
use crate::filter::health::{check_covariance, check_initial};
use crate::filter::measurement::Measurement;
use crate::filter::measurement::{Matrix6, Vector6};
use crate::filter::update::{correct_shared, linear_update, LinearUpdate};
use crate::filter::UpdateReport;
use crate::linalg::{check_finite, symmetrize};
use crate::propagate::check_dt;

/// The state both filters share (module doc).
#[derive(Clone, Debug)]
pub(crate) struct Common {
    /// The configuration the filter was built with.
    pub(crate) config: FilterConfig,
    /// The noise intensities as the error dynamics see them.
    pub(crate) noise: ProcessNoise,
    /// The NIS gate and its lock-out count.
    pub(crate) gate: Gate,
    /// The estimate.
    pub(crate) state: RigidState,
    /// Its error covariance on `[δr, δv, δθ, δω]`.
    pub(crate) p: ErrorMatrix,
    /// Its time (s).
    pub(crate) t_s: f64,
}

impl Common {
    /// Validated: the configuration, the state (finite, unit quaternion, renormalised), `p0`
    /// (symmetric positive definite; stored symmetrised) and `t0_s` (finite).
    pub(crate) fn new(config: &FilterConfig, state: &RigidState, p0: &ErrorMatrix, t0_s: f64) -> Result<Self, FilterError> {
        config.validate()?;
        let state = check_initial(state, p0, t0_s)?;
        Ok(Self {
            config: *config,
            noise: ProcessNoise::from_config(config),
            gate: Gate::new(config.gate_threshold()),
            state,
            p: symmetrize(p0),
            t_s: t0_s,
        })
    }

    /// Validated like [`Common::new`] but taken as they are: the state `x` (finite,
    /// quaternion unit to 1e-6, *not* renormalised) and `p` (symmetric positive definite,
    /// *not* symmetrised) at `t_s`; the gate starts with no lock-out. For an estimate this
    /// filter kind produced itself (e.g. published by the estimator), whose bits must be
    /// continued exactly: renormalising or symmetrising would change them.
    pub(crate) fn resume(config: &FilterConfig, x: &StateVector, p: &ErrorMatrix, t_s: f64) -> Result<Self, FilterError> {
        config.validate()?;
        if !t_s.is_finite() {
            return Err(FilterError::BadTime(t_s));
        }
        RigidState::validated(x)?; // the checks only: the renormalised copy is not kept
        check_covariance("P", p)?;
        Ok(Self {
            config: *config,
            noise: ProcessNoise::from_config(config),
            gate: Gate::new(config.gate_threshold()),
            state: RigidState::from_vector(x),
            p: *p,
            t_s,
        })
    }

    /// The length of one prediction step to `t_end_s`, which must be positive and finite.
    #[inline(always)]
    pub(crate) fn step_length(&self, t_end_s: f64) -> Result<f64, FilterError> {
        let dt = t_end_s - self.t_s;
        check_dt("time step", dt)?;
        Ok(dt)
    }

    /// Commit a prediction to `t_end_s`: the predicted flat state `x` (checked finite) and
    /// covariance `p` (its health is checked where the time path ends).
    #[inline(always)]
    pub(crate) fn commit_prediction(&mut self, t_end_s: f64, x: &StateVector, p: ErrorMatrix) -> Result<(), FilterError> {
        check_finite("state after predict", x)?;
        self.state = RigidState::from_vector(x);
        self.p = p;
        self.t_s = t_end_s;
        Ok(())
    }

    /// The shared update at the filter time (`update::correct_shared`): the report and the
    /// lower Cholesky factor of the new P.
    #[inline(always)]
    pub(crate) fn correct(&mut self, m: &Measurement) -> Result<(UpdateReport, ErrorMatrix), FilterError> {
        correct_shared(&mut self.state, &mut self.p, self.t_s, m, &mut self.gate, linear_update)
    }

    /// [`Common::correct`] with another update rule in place of `linear_update` (the
    /// robust MEKF's), called as `update(P⁻, ν, R, gate)`.
    #[inline(always)]
    pub(crate) fn correct_with<U>(&mut self, m: &Measurement, update: U) -> Result<(UpdateReport, ErrorMatrix), FilterError>
    where
        U: FnOnce(&ErrorMatrix, &Vector6, &Matrix6, Option<f64>) -> Result<LinearUpdate, FilterError>,
    {
        correct_shared(&mut self.state, &mut self.p, self.t_s, m, &mut self.gate, update)
    }
}

/// The four [`Filter`](crate::filter::Filter) accessors that read [`Common`] as it is
/// (`state`, `covariance`, `time_s`, `config`), for a filter that keeps it in a field `c`;
/// invoked inside each filter's `impl Filter` block, so the three filters write them one way.
macro_rules! common_accessors {
    () => {
        fn state(&self) -> $crate::dynamics::RigidState {
            self.c.state
        }

        fn covariance(&self) -> $crate::dynamics::ErrorMatrix {
            self.c.p
        }

        fn time_s(&self) -> f64 {
            self.c.t_s
        }

        fn config(&self) -> &$crate::filter::config::FilterConfig {
            &self.c.config
        }
    };
}
pub(crate) use common_accessors;
