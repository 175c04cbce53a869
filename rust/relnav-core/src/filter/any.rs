//! Any filter, chosen at run time: what the estimator process and the Python bindings
//! hold. The one module that names all three implementations; every call is delegated to the
//! concrete filter, the provided time-path methods too (so that the transactional backup
//! is the concrete filter's own clone).

use nalgebra::Vector3;

use crate::dynamics::{ErrorMatrix, Inputs, RigidState, StateVector};
use crate::error::FilterError;
use crate::filter::config::FilterConfig;
use crate::filter::measurement::{init_from_measurement, Measurement};
use crate::filter::mekf::Mekf;
use crate::filter::rmekf::Rmekf;
use crate::filter::ukf::Ukf;
use crate::filter::{Filter, FilterKind, UpdateReport};

/// Any filter, chosen at run time (the estimator and the bindings hold one of these).
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)] // all are ~2 kB, held by value: no allocation
pub enum AnyFilter {
    /// A [`Mekf`].
    Mekf(Mekf),
    /// A [`Ukf`].
    Ukf(Ukf),
    /// An [`Rmekf`].
    Rmekf(Rmekf),
}

impl AnyFilter {
    /// A filter of `kind` at time `t0_s` with estimate `state` and error covariance `p0`
    /// (see [`Mekf::new`], [`Ukf::new`], [`Rmekf::new`]).
    pub fn new_kind(
        kind: FilterKind,
        config: &FilterConfig,
        state: &RigidState,
        p0: &ErrorMatrix,
        t0_s: f64,
    ) -> Result<Self, FilterError> {
        Ok(match kind {
            FilterKind::Mekf => Self::Mekf(Mekf::new(config, state, p0, t0_s)?),
            FilterKind::Ukf => Self::Ukf(Ukf::new(config, state, p0, t0_s)?),
            FilterKind::Rmekf => Self::Rmekf(Rmekf::new(config, state, p0, t0_s)?),
        })
    }

    /// A filter of `kind` continuing from one of its own estimates `(x, p, t_s)` (published
    /// by the estimator, say): taken bit for bit, not renormalised or symmetrised, so that
    /// its predictions are those the filter that made the estimate would make, bit for bit
    /// (what `Track::predicted` makes on the rows between measurements). Only the gate's
    /// lock-out count is not carried over, which no prediction uses.
    pub fn resume(
        kind: FilterKind,
        config: &FilterConfig,
        x: &StateVector,
        p: &ErrorMatrix,
        t_s: f64,
    ) -> Result<Self, FilterError> {
        Ok(match kind {
            FilterKind::Mekf => Self::Mekf(Mekf::resume(config, x, p, t_s)?),
            FilterKind::Ukf => Self::Ukf(Ukf::resume(config, x, p, t_s)?),
            FilterKind::Rmekf => Self::Rmekf(Rmekf::resume(config, x, p, t_s)?),
        })
    }

    /// A filter of `kind` started at the first measurement (see [`init_from_measurement`]).
    pub fn from_measurement(
        kind: FilterKind,
        config: &FilterConfig,
        m: &Measurement,
        p0: &ErrorMatrix,
        omega0_b_rad_s: Option<Vector3<f64>>,
    ) -> Result<Self, FilterError> {
        let s = init_from_measurement(m, omega0_b_rad_s)?;
        Self::new_kind(kind, config, &s, p0, m.t_s)
    }
}

macro_rules! delegate {
    ($self:ident, $f:ident => $e:expr) => {
        match $self {
            AnyFilter::Mekf($f) => $e,
            AnyFilter::Ukf($f) => $e,
            AnyFilter::Rmekf($f) => $e,
        }
    };
}

impl Filter for AnyFilter {
    fn kind(&self) -> FilterKind {
        delegate!(self, f => f.kind())
    }
    fn step_to(&mut self, t_end_s: f64, u: &Inputs) -> Result<(), FilterError> {
        delegate!(self, f => f.step_to(t_end_s, u))
    }
    fn correct(&mut self, m: &Measurement) -> Result<UpdateReport, FilterError> {
        delegate!(self, f => f.correct(m))
    }
    fn check_health(&mut self) -> Result<(), FilterError> {
        delegate!(self, f => f.check_health())
    }
    fn state(&self) -> RigidState {
        delegate!(self, f => f.state())
    }
    fn covariance(&self) -> ErrorMatrix {
        delegate!(self, f => f.covariance())
    }
    fn time_s(&self) -> f64 {
        delegate!(self, f => f.time_s())
    }
    fn config(&self) -> &FilterConfig {
        delegate!(self, f => f.config())
    }
    // Delegate the provided methods too, so that the concrete filter's clone is backed up.
    fn predict_to(&mut self, t_s: f64, u: &Inputs) -> Result<usize, FilterError> {
        delegate!(self, f => f.predict_to(t_s, u))
    }
    fn update(&mut self, m: &Measurement) -> Result<UpdateReport, FilterError> {
        delegate!(self, f => f.update(m))
    }
    fn process(&mut self, m: &Measurement, u: &Inputs) -> Result<UpdateReport, FilterError> {
        delegate!(self, f => f.process(m, u))
    }
}
