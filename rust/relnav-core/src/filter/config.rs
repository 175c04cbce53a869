//! The filter configuration: the model the filter assumes (mass properties, process
//! noise intensities), the optional chi-square gate, the longest prediction substep, how
//! the MEKF propagates its mean, and the settings of the robust MEKF's update (its noise
//! model, Student-t or a two-component outlier mixture, and its iterations).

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

/// Default degrees of freedom `ν` of the robust MEKF's Student-t noise model.
pub const DEFAULT_STUDENT_T_DOF: f64 = 20.0;

/// Default cap on the robust MEKF's variational iterations per update.
pub const DEFAULT_STUDENT_T_MAX_ITERATIONS: u32 = 10;

/// Default tolerance of the robust MEKF's iterations (relative change of `E[λ]`).
pub const DEFAULT_STUDENT_T_TOLERANCE: f64 = 1e-3;

/// Largest accepted iteration cap of the robust MEKF (one byte on the bus).
pub const MAX_STUDENT_T_ITERATIONS: u32 = 100;

/// The robust MEKF's measurement-noise model and its iterations (`filter::rmekf`): the
/// noise is Student-t, `v | λ ~ N(0, Σ/λ)`, `λ ~ Gamma(ν/2, ν/2)`, one `λ` per image, with
/// the scale `Σ = R` (the measurement's `R` is the covariance of an ordinary image; heavier
/// images come on top), or, with `r_is_covariance`, `Σ = (ν − 2)/ν · R` (`R` is the
/// covariance of the whole Student-t noise). The other filters ignore it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StudentT {
    /// Degrees of freedom `ν > 0` (`> 2` with `r_is_covariance`: a finite covariance);
    /// large `ν` tends to the Gaussian (the MEKF's update).
    pub dof: f64,
    /// Whether `R` is the covariance of the Student-t noise (`Σ = (ν − 2)/ν R`) rather than
    /// its scale matrix (`Σ = R`, the default).
    pub r_is_covariance: bool,
    /// Most variational iterations per update, 1 to [`MAX_STUDENT_T_ITERATIONS`].
    pub max_iterations: u32,
    /// Stop when `|E[λ]ₖ − E[λ]ₖ₋₁| ≤ tolerance · E[λ]ₖ`; in (0, 1).
    pub tolerance: f64,
}

impl Default for StudentT {
    fn default() -> Self {
        Self {
            dof: DEFAULT_STUDENT_T_DOF,
            r_is_covariance: false,
            max_iterations: DEFAULT_STUDENT_T_MAX_ITERATIONS,
            tolerance: DEFAULT_STUDENT_T_TOLERANCE,
        }
    }
}

impl StudentT {
    /// `dof` finite and > 0 (> 2 with `r_is_covariance`), `max_iterations` in
    /// 1..=[`MAX_STUDENT_T_ITERATIONS`], `tolerance` in (0, 1).
    pub fn validate(&self) -> Result<(), FilterError> {
        if !(self.dof.is_finite() && self.dof > 0.0) {
            return Err(FilterError::BadSetting { what: "rmekf_dof", allowed: "finite and > 0", value: self.dof });
        }
        if self.r_is_covariance && self.dof <= 2.0 {
            return Err(FilterError::BadSetting {
                what: "rmekf_dof",
                allowed: "> 2 with rmekf_r_is_covariance (the noise must have the covariance R)",
                value: self.dof,
            });
        }
        if !(1..=MAX_STUDENT_T_ITERATIONS).contains(&self.max_iterations) {
            return Err(FilterError::BadSetting {
                what: "rmekf_max_iterations",
                allowed: "an integer from 1 to 100",
                value: f64::from(self.max_iterations),
            });
        }
        if !(self.tolerance > 0.0 && self.tolerance < 1.0) {
            return Err(FilterError::BadSetting { what: "rmekf_tolerance", allowed: "in (0, 1)", value: self.tolerance });
        }
        Ok(())
    }
}

/// Default prior probability of the robust MEKF's outlier component (the paper's Type I rate).
pub const DEFAULT_OUTLIER_RATE: f64 = 0.05;

/// Default variance factor of the robust MEKF's outlier component (the paper's Type I factor).
pub const DEFAULT_OUTLIER_FACTOR: f64 = 5.0;

/// The two-component scale mixture of the robust MEKF (`filter::rmekf`): an image's noise is
/// `N(0, Σ)` (ordinary) or, with prior probability `rate`, `N(0, factor · Σ)` (an outlier),
/// one choice per image for all six components; the contaminated normal of Tukey (1960) and
/// Huber (1964), and the paper's Type I errors when `rate` and `factor` are the camera's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutlierMixture {
    /// Prior probability of an outlier image, in [0, 1); 0 is the MEKF's Gaussian.
    pub rate: f64,
    /// Variance factor of an outlier image (dimensionless), finite and > 1.
    pub factor: f64,
}

impl Default for OutlierMixture {
    fn default() -> Self {
        Self { rate: DEFAULT_OUTLIER_RATE, factor: DEFAULT_OUTLIER_FACTOR }
    }
}

impl OutlierMixture {
    /// `rate` in [0, 1), `factor` finite and > 1.
    pub fn validate(&self) -> Result<(), FilterError> {
        if !(self.rate >= 0.0 && self.rate < 1.0) {
            return Err(FilterError::BadSetting { what: "rmekf_outlier_rate", allowed: "in [0, 1)", value: self.rate });
        }
        if !(self.factor.is_finite() && self.factor > 1.0) {
            return Err(FilterError::BadSetting {
                what: "rmekf_outlier_factor",
                allowed: "finite and > 1 (a variance factor)",
                value: self.factor,
            });
        }
        Ok(())
    }
}

/// The robust MEKF's prior on an image's noise precision multiplier `λ` (`filter::rmekf`);
/// the MEKF and the UKF ignore it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum RmekfNoise {
    /// `λ ~ Gamma(ν/2, ν/2)` with the [`StudentT`] settings' `ν`: Student-t noise (the default).
    #[default]
    StudentT,
    /// `λ ∈ {1, 1/factor}` with probabilities `1 − rate, rate` ([`OutlierMixture`]).
    Mixture(OutlierMixture),
}

impl RmekfNoise {
    /// `"student_t"` or `"mixture"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::StudentT => "student_t",
            Self::Mixture(_) => "mixture",
        }
    }

    /// The model named `name` (`"student_t"` or `"mixture"`, the latter with `mixture`).
    pub fn from_name(name: &str, mixture: OutlierMixture) -> Result<Self, FilterError> {
        match name {
            "student_t" => Ok(Self::StudentT),
            "mixture" => Ok(Self::Mixture(mixture)),
            other => Err(FilterError::UnknownOption {
                what: "rmekf_noise",
                got: other.to_string(),
                expected: "\"student_t\" or \"mixture\"",
            }),
        }
    }

    /// The mixture's settings ([`OutlierMixture::validate`]); nothing for the Student-t.
    pub fn validate(&self) -> Result<(), FilterError> {
        match self {
            Self::StudentT => Ok(()),
            Self::Mixture(m) => m.validate(),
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
    /// The robust MEKF's Student-t update (default [`StudentT::default`]; its `ν` is used
    /// by the Student-t noise model, its R reading and iteration settings by both); the MEKF
    /// and the UKF ignore it.
    pub student_t: StudentT,
    /// The robust MEKF's noise model (default [`RmekfNoise::StudentT`]).
    pub rmekf_noise: RmekfNoise,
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
            student_t: StudentT::default(),
            rmekf_noise: RmekfNoise::StudentT,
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

    /// The same configuration with other robust-MEKF settings (validated).
    pub fn with_student_t(self, student_t: StudentT) -> Result<Self, FilterError> {
        let c = Self { student_t, ..self };
        c.validate()?;
        Ok(c)
    }

    /// The same configuration with another robust-MEKF noise model (validated).
    pub fn with_rmekf_noise(self, rmekf_noise: RmekfNoise) -> Result<Self, FilterError> {
        let c = Self { rmekf_noise, ..self };
        c.validate()?;
        Ok(c)
    }

    /// PSDs symmetric positive semi-definite, gate probability in (0, 1), `max_dt_s > 0`,
    /// the Student-t settings ([`StudentT::validate`]) and the noise model's
    /// ([`RmekfNoise::validate`]).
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
        self.student_t.validate()?;
        self.rmekf_noise.validate()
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
        assert_eq!("rmekf".parse::<FilterKind>().unwrap(), FilterKind::Rmekf);
    }

    #[test]
    fn student_t_settings_are_validated() {
        let c = FilterConfig::new(spheres(), Matrix3::zeros(), Matrix3::zeros()).unwrap();
        assert_eq!(c.student_t, StudentT::default());
        let ok = StudentT { dof: 2.5, r_is_covariance: true, max_iterations: 100, tolerance: 1e-9 };
        assert_eq!(c.with_student_t(ok).unwrap().student_t, ok);
        let bad = |s: StudentT, what: &str| match c.with_student_t(s) {
            Err(FilterError::BadSetting { what: w, .. }) => assert_eq!(w, what),
            other => panic!("{s:?}: {other:?}"),
        };
        for dof in [2.0, 1.0, 0.0, -3.0, f64::NAN, f64::INFINITY] {
            bad(StudentT { dof, ..ok }, "rmekf_dof");
        }
        // as a scale matrix R needs no finite covariance: any ν > 0
        assert!(c.with_student_t(StudentT { dof: 1.0, r_is_covariance: false, ..ok }).is_ok());
        for dof in [0.0, -1.0, f64::NAN] {
            bad(StudentT { dof, r_is_covariance: false, ..ok }, "rmekf_dof");
        }
        for max_iterations in [0, 101] {
            bad(StudentT { max_iterations, ..ok }, "rmekf_max_iterations");
        }
        for tolerance in [0.0, 1.0, -1e-3, f64::NAN] {
            bad(StudentT { tolerance, ..ok }, "rmekf_tolerance");
        }
        let e = c.with_student_t(StudentT { dof: 2.0, ..ok }).unwrap_err().to_string();
        assert!(e.contains("rmekf_dof") && e.contains("> 2") && e.contains('2'), "{e}");
    }

    #[test]
    fn mixture_settings_are_validated() {
        let c = FilterConfig::new(spheres(), Matrix3::zeros(), Matrix3::zeros()).unwrap();
        assert_eq!(c.rmekf_noise, RmekfNoise::StudentT);
        let ok = OutlierMixture { rate: 0.15, factor: 25.0 };
        assert_eq!(c.with_rmekf_noise(RmekfNoise::Mixture(ok)).unwrap().rmekf_noise, RmekfNoise::Mixture(ok));
        assert!(c.with_rmekf_noise(RmekfNoise::Mixture(OutlierMixture { rate: 0.0, ..ok })).is_ok(), "rate 0: the MEKF");
        let bad = |m: OutlierMixture, what: &str| match c.with_rmekf_noise(RmekfNoise::Mixture(m)) {
            Err(FilterError::BadSetting { what: w, .. }) => assert_eq!(w, what, "{m:?}"),
            other => panic!("{m:?}: {other:?}"),
        };
        for rate in [1.0, -0.01, 1.5, f64::NAN] {
            bad(OutlierMixture { rate, ..ok }, "rmekf_outlier_rate");
        }
        for factor in [1.0, 0.5, 0.0, -2.0, f64::NAN, f64::INFINITY] {
            bad(OutlierMixture { factor, ..ok }, "rmekf_outlier_factor");
        }
        assert_eq!(RmekfNoise::from_name("mixture", ok).unwrap(), RmekfNoise::Mixture(ok));
        assert_eq!(RmekfNoise::from_name("student_t", ok).unwrap().name(), "student_t");
        let e = RmekfNoise::from_name("gauss", ok).unwrap_err().to_string();
        assert!(e.contains("rmekf_noise") && e.contains("gauss") && e.contains("mixture"), "{e}");
    }
}
