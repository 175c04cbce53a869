//! The filter configuration: the model the filter assumes (mass properties, process
//! noise intensities), the optional chi-square gate, the longest prediction substep and
//! how the MEKF propagates its mean.

use nalgebra::Matrix3;

use crate::dynamics::RigidBody;
use crate::error::FilterError;
use crate::filter::health::check_psd3;
use crate::filter::measurement::MEAS_DIM;
use crate::stats::chi2_quantile;

/// Default longest prediction substep (s).
pub const DEFAULT_MAX_DT_S: f64 = 0.01;

/// How the MEKF propagates its mean over one substep (its `Φ` and `Qd` are the same either
/// way; see `filter::mekf`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum MeanPropagation {
    /// Classic RK4 of the full nonlinear model (the default; fourth order).
    #[default]
    Rk4,
    /// One explicit Euler step of the full nonlinear model (first order), the paper's
    /// eq. 30 (`x_k = A_d x_{k−1} + w_k`) read as a one-step linear propagation: a
    /// replication choice, docs/filters.md.
    FirstOrder,
}

impl MeanPropagation {
    /// `"rk4"` or `"first_order"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rk4 => "rk4",
            Self::FirstOrder => "first_order",
        }
    }
}

impl std::str::FromStr for MeanPropagation {
    type Err = FilterError;
    fn from_str(s: &str) -> Result<Self, FilterError> {
        match s {
            "rk4" => Ok(Self::Rk4),
            "first_order" => Ok(Self::FirstOrder),
            other => Err(FilterError::UnknownOption {
                what: "mekf_mean_propagation",
                got: other.to_string(),
                expected: "\"rk4\" or \"first_order\"",
            }),
        }
    }
}

/// Everything a filter needs besides its initial state: the model and the noise it assumes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterConfig {
    /// The target's mass properties as the filter believes them.
    pub body: RigidBody,
    /// PSD of the white force noise, observer axes (N²·s), the paper's `Wc1` (eq. 62).
    pub force_psd_n2_s: Matrix3<f64>,
    /// PSD of the white torque noise, body axes (N²·m²·s), the paper's `Wc2` (eq. 63).
    pub torque_psd_n2m2_s: Matrix3<f64>,
    /// Chi-square gate probability for the NIS (6 dof); `None` (the default): no gating.
    pub gate_probability: Option<f64>,
    /// Longest prediction substep (s), default [`DEFAULT_MAX_DT_S`].
    pub max_dt_s: f64,
    /// The MEKF's mean propagation (default RK4). The UKF ignores it: each of its sigma
    /// points goes through RK4, which is what makes it an unscented filter (`filter::ukf`).
    pub mean_propagation: MeanPropagation,
}

impl FilterConfig {
    /// A validated configuration with no gating and `max_dt_s` = [`DEFAULT_MAX_DT_S`].
    pub fn new(body: RigidBody, force_psd_n2_s: Matrix3<f64>, torque_psd_n2m2_s: Matrix3<f64>) -> Result<Self, FilterError> {
        let c = Self {
            body,
            force_psd_n2_s,
            torque_psd_n2m2_s,
            gate_probability: None,
            max_dt_s: DEFAULT_MAX_DT_S,
            mean_propagation: MeanPropagation::Rk4,
        };
        c.validate()?;
        Ok(c)
    }

    /// The same configuration with gating at `p` (or none).
    pub fn with_gate(self, gate_probability: Option<f64>) -> Result<Self, FilterError> {
        let c = Self { gate_probability, ..self };
        c.validate()?;
        Ok(c)
    }

    /// The same configuration with another longest substep.
    pub fn with_max_dt(self, max_dt_s: f64) -> Result<Self, FilterError> {
        let c = Self { max_dt_s, ..self };
        c.validate()?;
        Ok(c)
    }

    /// The same configuration with another MEKF mean propagation.
    pub fn with_mean_propagation(self, mean_propagation: MeanPropagation) -> Self {
        Self { mean_propagation, ..self }
    }

    /// PSDs symmetric positive semi-definite, gate probability in (0, 1), `max_dt_s > 0`.
    pub fn validate(&self) -> Result<(), FilterError> {
        check_psd3("force_psd_n2_s", &self.force_psd_n2_s)?;
        check_psd3("torque_psd_n2m2_s", &self.torque_psd_n2m2_s)?;
        if let Some(p) = self.gate_probability {
            if !(p > 0.0 && p < 1.0) {
                return Err(FilterError::BadGateProbability(p));
            }
        }
        if !(self.max_dt_s.is_finite() && self.max_dt_s > 0.0) {
            return Err(FilterError::BadMaxDt(self.max_dt_s));
        }
        Ok(())
    }

    /// The NIS gate `χ²₆(p)` (None without gating).
    pub fn gate_threshold(&self) -> Option<f64> {
        self.gate_probability.map(|p| chi2_quantile(p, MEAS_DIM as f64))
    }
}
#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::filter::FilterKind;
    use crate::testkit::spheres;

    #[test]
    fn config_validation() {
        let body = spheres();
        let z = Matrix3::zeros();
        assert!(FilterConfig::new(body, z, z).is_ok(), "zero noise is allowed");
        let neg = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0));
        assert!(matches!(
            FilterConfig::new(body, neg, z),
            Err(FilterError::NotPositiveSemidefinite { what: "force_psd_n2_s", .. })
        ));
        let c = FilterConfig::new(body, z, z).unwrap();
        assert!(matches!(c.with_gate(Some(1.0)), Err(FilterError::BadGateProbability(_))));
        assert!(matches!(c.with_gate(Some(f64::NAN)), Err(FilterError::BadGateProbability(_))));
        assert!(matches!(c.with_max_dt(0.0), Err(FilterError::BadMaxDt(_))));
        let g = c.with_gate(Some(0.99)).unwrap().gate_threshold().unwrap();
        assert!((g - 16.811_893_829_770_93).abs() < 1e-9);
        assert_eq!("ukf".parse::<FilterKind>().unwrap(), FilterKind::Ukf);
        assert!(matches!("ekf".parse::<FilterKind>(), Err(FilterError::UnknownKind(_))));
    }
}
