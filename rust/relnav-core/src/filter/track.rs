//! A filter run that never aborts: [`Track`](crate::filter::track::Track), the one wrapper around [`AnyFilter`](crate::filter::any::AnyFilter) that
//! both `relnav.run_filter` (in-process) and the estimator process drive, so that the two
//! stay bit for bit equal through failures too.
//!
//! # Policy
//!
//! A track holds the filter (once started), the covariance `P0` and the initial body rate
//! `omega0` it was configured with, and whether the filter is *lost*. For each measurement
//! `m` with inputs `u` ([`Track::process`](crate::filter::track::Track::process)):
//!
//! 1. **Bad input is the input's fault.** `m` must be valid (finite, unit quaternion, SPD
//!    covariance), `u` finite, `m.t_s` not before the last measurement's time, and within
//!    [`MAX_SUBSTEPS`](crate::filter::MAX_SUBSTEPS) of a running filter
//!    (`filter::substeps`). Otherwise: an `Err`, and nothing changes (as for a bare
//!    filter). For a running filter these checks are made only after `process` failed
//!    (it is transactional), so a good step costs nothing extra.
//! 2. **Start or restart.** A track with no filter yet (started from the first
//!    measurement) or a lost one starts from `m`: `init_from_measurement` (`r`, `q`
//!    measured, `v = 0`, `ω = omega0`) with `P0` at `m.t_s`, exactly as the first
//!    initialisation; `m` is not also used as an update ([`TrackStep::Initialised`](crate::filter::track::TrackStep::Initialised),
//!    [`TrackStep::Reinitialised`](crate::filter::track::TrackStep::Reinitialised)).
//! 3. **Otherwise** `Filter::process(m, u)` (the one time path). If it fails and the
//!    input passes the checks of 1, the filter itself is at fault: a covariance that failed its health
//!    check, a state gone non-finite, an innovation covariance that lost definiteness. The
//!    filter is marked lost ([`TrackStep::Lost`](crate::filter::track::TrackStep::Lost)) and has no estimate until the next
//!    measurement restarts it; the failure is counted.
//!
//! A prediction to a time without a measurement ([`Track::predicted`](crate::filter::track::Track::predicted), the rows between
//! frames) is made on a copy and never changes the track; a lost track has none.

use nalgebra::Vector3;

use crate::dynamics::{ErrorMatrix, Inputs, RigidState};
use crate::error::FilterError;
use crate::filter::any::AnyFilter;
use crate::filter::config::FilterConfig;
use crate::filter::health::check_covariance;
use crate::filter::measurement::Measurement;
use crate::filter::{substeps, Filter, FilterKind, UpdateReport};
use crate::linalg::check_finite;

/// What one [`Track::process`] did with a good measurement.
#[derive(Clone, Debug, PartialEq)]
pub enum TrackStep {
    /// The filter was started from this measurement (its first start).
    Initialised,
    /// The filter had been lost and was restarted from this measurement.
    Reinitialised,
    /// A prediction and update (applied, or refused by the gate).
    Updated(UpdateReport),
    /// The filter failed on this measurement and is lost until the next one.
    Lost(FilterError),
}

/// How a [`Track`] starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrackStart {
    /// From a given state at `t0_s` (every measurement is then an update).
    Given {
        /// The initial estimate.
        state: RigidState,
        /// Its time (s).
        t0_s: f64,
    },
    /// From the first measurement (as a restart is).
    FirstMeasurement,
}

/// One filter over a run, restarted from the next measurement whenever a step fails
/// (module doc).
#[derive(Clone, Debug)]
pub struct Track {
    kind: FilterKind,
    config: FilterConfig,
    p0: ErrorMatrix,
    omega0_b_rad_s: Vector3<f64>,
    /// `None` before the first start.
    filter: Option<AnyFilter>,
    lost: bool,
    /// Time of the last good measurement (s); `−∞` before the first.
    t_last_s: f64,
    reinitialisations: u64,
    failures: u64,
}

impl Track {
    /// A track of `kind` with `config`, covariance `p0` for every (re)start and rate
    /// `omega0_b_rad_s` for starts from a measurement. Validates all of them (a given start
    /// builds its filter now).
    pub fn new(
        kind: FilterKind,
        config: &FilterConfig,
        start: TrackStart,
        p0: &ErrorMatrix,
        omega0_b_rad_s: Vector3<f64>,
    ) -> Result<Self, FilterError> {
        config.validate()?;
        check_covariance("P0", p0)?;
        check_finite("omega0_b_rad_s", &omega0_b_rad_s)?;
        let (filter, t_last_s) = match start {
            TrackStart::Given { state, t0_s } => (Some(AnyFilter::new_kind(kind, config, &state, p0, t0_s)?), t0_s),
            TrackStart::FirstMeasurement => (None, f64::NEG_INFINITY),
        };
        Ok(Self {
            kind,
            config: *config,
            p0: *p0,
            omega0_b_rad_s,
            filter,
            lost: false,
            t_last_s,
            reinitialisations: 0,
            failures: 0,
        })
    }

    /// The next measurement (module doc). `Err` only for bad input, with the track unchanged.
    pub fn process(&mut self, m: &Measurement, u: &Inputs) -> Result<TrackStep, FilterError> {
        let step = match self.filter.as_mut().filter(|_| !self.lost) {
            Some(f) => match f.process(m, u) {
                Ok(report) => TrackStep::Updated(report),
                Err(e) => {
                    // `process` left the filter as it was; whose fault was it?
                    m.validate()?;
                    substeps(f.time_s(), m.t_s, u, self.config.max_dt_s)?;
                    self.lost = true;
                    self.failures += 1;
                    TrackStep::Lost(e)
                }
            },
            None => {
                m.validate()?;
                u.check_finite()?;
                if m.t_s < self.t_last_s {
                    return Err(FilterError::TimeWentBackwards { filter_s: self.t_last_s, requested_s: m.t_s });
                }
                let restart = self.filter.is_some();
                let f = AnyFilter::from_measurement(self.kind, &self.config, m, &self.p0, Some(self.omega0_b_rad_s))?;
                self.filter = Some(f);
                self.lost = false;
                if restart {
                    self.reinitialisations += 1;
                    TrackStep::Reinitialised
                } else {
                    TrackStep::Initialised
                }
            }
        };
        self.t_last_s = m.t_s;
        Ok(step)
    }

    /// The filter's prediction to `t_s` with `u` held, made on a copy (the track is not
    /// changed): `Ok(None)` when there is no estimate (not started, lost, or the prediction
    /// failed its health check), `Err` for bad input (as [`Track::process`]).
    pub fn predicted(&self, t_s: f64, u: &Inputs) -> Result<Option<AnyFilter>, FilterError> {
        let Some(f) = self.estimate() else {
            return Ok(None);
        };
        substeps(f.time_s(), t_s, u, self.config.max_dt_s)?;
        let mut g = f.clone();
        Ok(g.predict_to(t_s, u).ok().map(|_| g))
    }

    /// The filter, when it has a valid estimate (started and not lost).
    pub fn estimate(&self) -> Option<&AnyFilter> {
        self.filter.as_ref().filter(|_| !self.lost)
    }

    /// The filter as it was before its last failure (its last valid estimate), also when
    /// lost; `None` before the first start.
    pub fn last_filter(&self) -> Option<&AnyFilter> {
        self.filter.as_ref()
    }

    /// Whether the filter is lost (its last step failed; no estimate until the next measurement).
    pub fn is_lost(&self) -> bool {
        self.lost
    }

    /// Which filter this is.
    pub fn kind(&self) -> FilterKind {
        self.kind
    }

    /// Restarts after a failure so far.
    pub fn reinitialisations(&self) -> u64 {
        self.reinitialisations
    }

    /// Failed steps so far.
    pub fn failures(&self) -> u64 {
        self.failures
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Matrix3;

    use super::*;
    use crate::attitude::quat_from_rotvec;
    use crate::dynamics::StateVector;
    use crate::filter::measurement::{CovFrame, Matrix6};
    use crate::testkit::{p0, pose_cov, spheres};

    fn config() -> FilterConfig {
        FilterConfig::new(spheres(), Matrix3::identity() * 1e-8, Matrix3::identity() * 1e-10).unwrap()
    }

    fn meas(t: f64, x: f64, cov: Matrix6) -> Measurement {
        Measurement::new(t, Vector3::new(x, 0.0, 0.0), quat_from_rotvec(&Vector3::new(0.1, 0.0, 0.0)), cov).unwrap()
    }

    /// The track starts like `AnyFilter::from_measurement`, updates like `Filter::process`,
    /// refuses bad input without changing, and restarts after a failure from the next
    /// measurement with P0 (bit for bit the first start's arithmetic).
    #[test]
    fn starts_updates_fails_and_restarts() {
        let (cfg, p0) = (config(), p0(0.01, 0.1, 0.05, 0.1));
        let w0 = Vector3::new(0.0, 0.0, 0.1);
        let cov = pose_cov(0.002, 0.02);
        for kind in FilterKind::ALL {
            let mut t = Track::new(kind, &cfg, TrackStart::FirstMeasurement, &p0, w0).unwrap();
            assert!(t.estimate().is_none() && t.predicted(0.5, &Inputs::default()).unwrap().is_none());
            assert_eq!(t.process(&meas(0.0, 1.0, cov), &Inputs::default()).unwrap(), TrackStep::Initialised);
            let mut direct = AnyFilter::from_measurement(kind, &cfg, &meas(0.0, 1.0, cov), &p0, Some(w0)).unwrap();
            let step = t.process(&meas(0.01, 1.001, cov), &Inputs::default()).unwrap();
            let want = direct.process(&meas(0.01, 1.001, cov), &Inputs::default()).unwrap();
            assert_eq!(step, TrackStep::Updated(want));
            assert_eq!(t.estimate().unwrap().covariance(), direct.covariance());
            // bad input: an error, nothing changes
            let before = t.estimate().unwrap().state();
            assert!(t.process(&meas(0.005, 1.0, cov), &Inputs::default()).is_err(), "time backwards");
            assert!(t.process(&meas(1e12, 1.0, cov), &Inputs::default()).is_err(), "gap too long");
            let mut bad = meas(0.02, 1.0, cov);
            bad.cov[(0, 0)] = -1.0;
            assert!(t.process(&bad, &Inputs::default()).is_err(), "covariance not SPD");
            assert_eq!(t.estimate().unwrap().state(), before);
            assert!(!t.is_lost() && t.failures() == 0);
            // a filter failure: an update whose P⁺ cannot stay positive definite (R far
            // below what the arithmetic resolves against P ~ 1e-4 on the roll axis)
            let mut tiny = pose_cov(0.002, 0.02);
            tiny[(3, 3)] = 1e-300;
            let mut failed = None;
            for k in 2..200 {
                match t.process(&meas(0.01 * k as f64, 1.0, tiny), &Inputs::default()).unwrap() {
                    TrackStep::Lost(e) => {
                        failed = Some((k, e));
                        break;
                    }
                    TrackStep::Updated(_) => {}
                    other => panic!("{kind}: unexpected {other:?}"),
                }
            }
            let (k, e) = failed.unwrap_or_else(|| panic!("{kind}: R = 1e-300 never broke P"));
            assert!(matches!(e, FilterError::NotPositiveDefinite { .. }), "{kind}: {e}");
            assert!(t.is_lost() && t.estimate().is_none() && t.failures() == 1);
            assert!(t.predicted(0.01 * (k + 1) as f64, &Inputs::default()).unwrap().is_none(), "lost: no prediction");
            // the next good measurement restarts it, exactly as a first start would
            let m = meas(0.01 * (k + 1) as f64, 1.002, cov);
            assert_eq!(t.process(&m, &Inputs::default()).unwrap(), TrackStep::Reinitialised);
            let fresh = AnyFilter::from_measurement(kind, &cfg, &m, &p0, Some(w0)).unwrap();
            let f = t.estimate().unwrap();
            assert_eq!((f.state(), f.covariance(), f.time_s()), (fresh.state(), fresh.covariance(), fresh.time_s()));
            assert_eq!((t.reinitialisations(), t.is_lost()), (1, false));
        }
    }

    /// A filter resumed from a track's published estimate (state, covariance, time, bit for
    /// bit) predicts exactly as `Track::predicted` does on the rows between measurements,
    /// through updates, gating, thrust and an observer-frame R; a filter rebuilt with
    /// `new_kind` (which renormalises q and symmetrises P) would not always.
    #[test]
    fn a_resumed_estimate_predicts_bit_for_bit_as_the_track() {
        let cfg = config().with_gate(Some(0.99)).unwrap();
        let (p0, w0) = (p0(0.01, 0.1, 0.05, 0.1), Vector3::new(0.05, -0.02, 0.3));
        let u = Inputs::body(Vector3::new(0.1, 0.0, -0.05), Vector3::new(0.0, 0.002, 0.001));
        let mut rebuilt_differs = 0;
        for kind in [FilterKind::Mekf, FilterKind::Ukf] {
            let mut t = Track::new(kind, &cfg, TrackStart::FirstMeasurement, &p0, w0).unwrap();
            let mut checked = 0;
            for k in 0..60 {
                let th = 0.3 * k as f64 * 0.03;
                let mut m = Measurement::new(
                    0.03 * k as f64,
                    Vector3::new(1.0 + 0.001 * (k as f64).sin(), 0.002 * k as f64, -0.5),
                    quat_from_rotvec(&Vector3::new(0.1 + 0.01 * (k as f64 * 1.7).cos(), 0.02, th)),
                    pose_cov(0.002, 0.02),
                )
                .unwrap();
                m.attitude_cov_frame = if k % 2 == 0 { CovFrame::Observer } else { CovFrame::Body };
                t.process(&m, &u).unwrap();
                let f = t.estimate().unwrap();
                let (x, p, t_s) = (f.state().to_vector(), f.covariance(), f.time_s());
                let resumed = AnyFilter::resume(kind, &cfg, &x, &p, t_s).unwrap();
                assert_eq!(resumed.state().to_vector(), x, "resume keeps the state's bits");
                for dt in [0.01, 0.025, 0.07] {
                    let want = t.predicted(t_s + dt, &u).unwrap().unwrap();
                    let mut got = resumed.clone();
                    got.predict_to(t_s + dt, &u).unwrap();
                    let bits = |g: &AnyFilter| {
                        let (x, p) = (g.state().to_vector(), g.covariance());
                        (x.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), p.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
                    };
                    assert_eq!(bits(&got), bits(&want), "{kind} k {k} dt {dt}: resumed prediction differs");
                    let mut rebuilt = AnyFilter::new_kind(kind, &cfg, &RigidState::from_vector(&x), &p, t_s).unwrap();
                    rebuilt.predict_to(t_s + dt, &u).unwrap();
                    rebuilt_differs += usize::from(bits(&rebuilt) != bits(&want));
                    checked += 1;
                }
            }
            assert!(checked > 100, "{kind}");
        }
        // (16 of 180 MEKF and 6 of 180 UKF predictions here): why the bus needs `resume`
        assert!(rebuilt_differs > 0, "a new_kind rebuild happened to predict every row bit for bit");
        // bad estimates are refused, not taken
        let x = StateVector::from_row_slice(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(AnyFilter::resume(FilterKind::Mekf, &config(), &x, &p0, 0.0).is_err(), "|q| = 2");
        let mut x1 = x;
        x1[6] = 1.0;
        assert!(AnyFilter::resume(FilterKind::Ukf, &config(), &x1, &p0, f64::NAN).is_err(), "time NaN");
        assert!(AnyFilter::resume(FilterKind::Ukf, &config(), &x1, &(-p0), 0.0).is_err(), "P not SPD");
    }
}
