//! Attitude math: Hamilton quaternions and the small-angle parameterisations the filters use.
//!
//! Conventions (see `docs/conventions.md`, enforced by tests against MuJoCo):
//!
//! * Hamilton product, `i² = j² = k² = ijk = -1`.
//! * Scalar-first `[w, x, y, z]` at every boundary, as nalgebra's `Quaternion::new(w, i, j, k)`
//!   and MuJoCo's `qpos[3..7]`.
//! * `q_obs_from_body` rotates target-body vectors into the observer frame:
//!   `v_obs = q ⊗ [0, v_body] ⊗ q*`, i.e. `v_obs = R(q) v_body`.
//! * Attitude errors are body-frame ("right") errors: `q_true = q_est ⊗ δq`.
//!
//! Every function here is allocation-free and works on fixed-size nalgebra types.

use nalgebra::{Matrix3, Quaternion, Vector3};

/// A quaternion in relnav's convention (Hamilton, `w` scalar). Unit norm where it is an attitude.
pub type Quat = Quaternion<f64>;

/// Below this angle (rad) the series expansions are used in the exp/log maps.
const SMALL_ANGLE_RAD: f64 = 1e-6;

/// Hamilton product `a ⊗ b` (paper eq. 84, there written scalar-last).
#[inline]
pub fn quat_mul(a: &Quat, b: &Quat) -> Quat {
    // nalgebra's `*` on `Quaternion` is the Hamilton product; named here so that a reader
    // never has to wonder which product is meant.
    a * b
}

/// Conjugate `q* = [w, -x, -y, -z]` (the inverse of a unit quaternion).
#[inline]
pub fn quat_conj(q: &Quat) -> Quat {
    q.conjugate()
}

/// Rotation matrix `R(q)` with `v_obs = R(q) v_body` for `q = q_obs_from_body`.
#[inline]
pub fn rotation_matrix(q: &Quat) -> Matrix3<f64> {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// Rotate a body-frame vector into the observer frame: `R(q) v`.
#[inline]
pub fn rotate(q: &Quat, v_body: &Vector3<f64>) -> Vector3<f64> {
    rotation_matrix(q) * v_body
}

/// Cross-product matrix `[v×]` with `[v×] u = v × u` (paper eq. 12).
#[inline]
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Unit quaternion of a rotation vector `theta` (rad): `exp(θ/2)` = `[cos(|θ|/2), sin(|θ|/2) θ/|θ|]`.
pub fn quat_from_rotvec(theta_rad: &Vector3<f64>) -> Quat {
    let angle = theta_rad.norm();
    let half = 0.5 * angle;
    // sin(x/2)/x, with its Taylor series near zero.
    let k = if angle < SMALL_ANGLE_RAD { 0.5 - angle * angle / 48.0 } else { half.sin() / angle };
    Quaternion::new(half.cos(), k * theta_rad.x, k * theta_rad.y, k * theta_rad.z)
}

/// Rotation vector (rad) of a unit quaternion, the shortest one (angle in `[0, π]`).
///
/// `q` and `-q` give the same rotation vector.
pub fn rotvec_from_quat(q: &Quat) -> Vector3<f64> {
    // Work with the representative whose scalar part is non-negative.
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    let w = s * q.w;
    let v = Vector3::new(s * q.i, s * q.j, s * q.k);
    let vn = v.norm();
    // angle = 2 atan2(|v|, w); factor = angle / |v|, series near zero.
    let factor = if vn < SMALL_ANGLE_RAD {
        // 2/w * (1 - vn²/(3 w²)) to second order; w ≈ 1 here.
        2.0 / w * (1.0 - vn * vn / (3.0 * w * w))
    } else {
        2.0 * vn.atan2(w) / vn
    };
    v * factor
}

/// Generalized Rodrigues parameters `p = f q_v / (a + q_w)` (Crassidis & Markley 2003).
///
/// `a = 1, f = 1` are the modified Rodrigues parameters; `a = 0, f = 1` the Gibbs vector;
/// USQUE uses `a = 1, f = 2(a + 1) = 4`, for which `|p| ≈ rotation angle` when small.
/// The representative with `q_w ≥ 0` is used, so that `p` stays finite for `a ≥ 0`
/// (angles up to π).
pub fn grp_from_quat(q: &Quat, a: f64, f: f64) -> Vector3<f64> {
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    Vector3::new(q.i, q.j, q.k) * (s * f / (a + s * q.w))
}

/// Unit quaternion of generalized Rodrigues parameters `p` (inverse of [`grp_from_quat`]):
///
/// `q_w = (-a |p|² + f sqrt(f² + (1 - a²)|p|²)) / (f² + |p|²)`, `q_v = (a + q_w) p / f`.
///
/// For `a = 1` (MRPs and relnav's filters) the root is `sqrt(f²) = f` and `q_w` is
/// `(f² − |p|²) / (f² + |p|²)`: evaluated so, without the square root (on the UKF's
/// sigma-point path: 12 roots per step). That is the general formula bit for bit whenever
/// `f²` is exact (f = 1, 4, …), and otherwise more accurate by the root's rounding.
#[inline]
pub fn quat_from_grp(p: &Vector3<f64>, a: f64, f: f64) -> Quat {
    let p2 = p.norm_squared();
    let w = if a == 1.0 && f > 0.0 {
        (f * f - p2) / (f * f + p2)
    } else {
        (-a * p2 + f * (f * f + (1.0 - a * a) * p2).sqrt()) / (f * f + p2)
    };
    let v = p * ((a + w) / f);
    Quaternion::new(w, v.x, v.y, v.z)
}

/// Modified Rodrigues parameters `p = q_v / (1 + q_w)` (`|p| = tan(angle/4)`).
#[inline]
pub fn mrp_from_quat(q: &Quat) -> Vector3<f64> {
    grp_from_quat(q, 1.0, 1.0)
}

/// Unit quaternion of modified Rodrigues parameters:
/// `q_w = (1 - |p|²)/(1 + |p|²)`, `q_v = 2 p / (1 + |p|²)`.
#[inline]
pub fn quat_from_mrp(p: &Vector3<f64>) -> Quat {
    let p2 = p.norm_squared();
    let d = 1.0 + p2;
    Quaternion::new((1.0 - p2) / d, 2.0 * p.x / d, 2.0 * p.y / d, 2.0 * p.z / d)
}

/// The paper's eq. (85) (Diebel's "1-2-3" sequence), written scalar-first.
///
/// As printed, it equals `q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)` in the Hamilton convention: a rotation
/// by `φ` about x, then `θ` about y, then `ψ` about z, all about fixed axes, so that
/// `R(q) = R_z(ψ) R_y(θ) R_x(φ)`. The test `euler123_is_zyx_product` keeps that true.
pub fn quat_from_euler123(phi_rad: f64, theta_rad: f64, psi_rad: f64) -> Quat {
    let (sp, cp) = (0.5 * phi_rad).sin_cos();
    let (st, ct) = (0.5 * theta_rad).sin_cos();
    let (ss, cs) = (0.5 * psi_rad).sin_cos();
    Quaternion::new(
        cp * ct * cs + sp * st * ss,
        -cp * st * ss + sp * ct * cs,
        cp * st * cs + sp * ct * ss,
        cp * ct * ss - sp * st * cs,
    )
}

/// Inverse of [`quat_from_euler123`]: `(φ, θ, ψ)` with `θ ∈ [-π/2, π/2]`.
pub fn euler123_from_quat(q: &Quat) -> (f64, f64, f64) {
    let r = rotation_matrix(q);
    // R = Rz(ψ) Ry(θ) Rx(φ): R[2,0] = -sin θ, R[2,1] = cos θ sin φ, R[2,2] = cos θ cos φ,
    // R[1,0] = sin ψ cos θ, R[0,0] = cos ψ cos θ.
    let theta = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let phi = r[(2, 1)].atan2(r[(2, 2)]);
    let psi = r[(1, 0)].atan2(r[(0, 0)]);
    (phi, theta, psi)
}

/// Sign continuity: return `q` or `-q`, whichever is closer to `reference` (`q · ref ≥ 0`).
///
/// Both describe the same attitude; filters and plots need the one on the same side as the
/// previous value, or a residual becomes a ~2-radian "shadow" jump.
#[inline]
pub fn sign_continuous(q: &Quat, reference: &Quat) -> Quat {
    if q.coords.dot(&reference.coords) < 0.0 {
        -q
    } else {
        *q
    }
}

/// Normalise a quaternion to unit length.
#[inline]
pub fn normalized(q: &Quat) -> Quat {
    q / q.norm()
}

/// Body-frame attitude error `δθ` with `q_true = q_est ⊗ exp(δθ)`.
#[inline]
pub fn attitude_error(q_est: &Quat, q_true: &Quat) -> Vector3<f64> {
    rotvec_from_quat(&quat_mul(&quat_conj(q_est), q_true))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn unit_quat() -> impl Strategy<Value = Quat> {
        (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64)
            .prop_filter("not too small", |(w, x, y, z)| w * w + x * x + y * y + z * z > 1e-3)
            .prop_map(|(w, x, y, z)| normalized(&Quaternion::new(w, x, y, z)))
    }

    fn same_rotation(a: &Quat, b: &Quat) -> f64 {
        // distance that ignores the sign ambiguity
        (a.coords - b.coords).norm().min((a.coords + b.coords).norm())
    }

    #[test]
    fn hamilton_basis_products() {
        let i = Quaternion::new(0.0, 1.0, 0.0, 0.0);
        let j = Quaternion::new(0.0, 0.0, 1.0, 0.0);
        let k = Quaternion::new(0.0, 0.0, 0.0, 1.0);
        assert_eq!(quat_mul(&i, &j), k, "Hamilton: i j = k");
        assert_eq!(quat_mul(&j, &k), i, "Hamilton: j k = i");
        assert_eq!(quat_mul(&quat_mul(&i, &j), &k), Quaternion::new(-1.0, 0.0, 0.0, 0.0));
    }

    #[test]
    fn rotation_matrix_is_active_body_to_observer() {
        // A quarter turn about z takes body x onto observer y.
        let q = quat_from_rotvec(&Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        let v = rotate(&q, &Vector3::x());
        assert!((v - Vector3::y()).norm() < 1e-15, "R(q) x = {v:?}, expected y");
        // and equals q ⊗ [0, v] ⊗ q*
        let vb = Vector3::new(0.3, -1.2, 0.7);
        let p = quat_mul(&quat_mul(&q, &Quaternion::from_imag(vb)), &quat_conj(&q));
        assert!((p.imag() - rotate(&q, &vb)).norm() < 1e-15);
    }

    #[test]
    fn euler123_is_zyx_product() {
        let (phi, theta, psi) = (0.3, -0.7, 1.9);
        let qx = quat_from_rotvec(&Vector3::new(phi, 0.0, 0.0));
        let qy = quat_from_rotvec(&Vector3::new(0.0, theta, 0.0));
        let qz = quat_from_rotvec(&Vector3::new(0.0, 0.0, psi));
        let expected = quat_mul(&quat_mul(&qz, &qy), &qx);
        let got = quat_from_euler123(phi, theta, psi);
        assert!((got.coords - expected.coords).norm() < 1e-15, "eq. 85 = qz qy qx, got {got:?}");
    }

    #[test]
    fn paper_initial_attitude_is_half_turn_about_z() {
        // The paper's q0 = [0 0 1 0] (scalar last) is [0, 0, 0, 1] scalar-first.
        let q0 = Quaternion::new(0.0, 0.0, 0.0, 1.0);
        let r = rotation_matrix(&q0);
        assert!((r - Matrix3::new(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0)).norm() < 1e-15);
    }

    #[test]
    fn small_angle_branches_are_continuous() {
        for &a in &[1e-9, 9.9e-7, 1.01e-6, 1e-4] {
            let th = Vector3::new(a, -0.5 * a, 0.25 * a);
            let back = rotvec_from_quat(&quat_from_rotvec(&th));
            assert!((back - th).norm() <= 1e-14 * th.norm().max(1e-300) + 1e-22, "angle {a}");
            let q = quat_from_rotvec(&th);
            assert!((q.norm() - 1.0).abs() < 1e-15);
        }
    }

    proptest! {
        #[test]
        fn rotvec_round_trip(x in -3.0..3.0f64, y in -3.0..3.0f64, z in -3.0..3.0f64) {
            let th = Vector3::new(x, y, z);
            prop_assume!(th.norm() < std::f64::consts::PI - 1e-6);
            let back = rotvec_from_quat(&quat_from_rotvec(&th));
            prop_assert!((back - th).norm() < 1e-12, "{:?} -> {:?}", th, back);
        }

        #[test]
        fn quat_rotvec_round_trip(q in unit_quat()) {
            let back = quat_from_rotvec(&rotvec_from_quat(&q));
            prop_assert!(same_rotation(&q, &back) < 1e-12);
        }

        #[test]
        fn mrp_round_trip(q in unit_quat()) {
            let p = mrp_from_quat(&q);
            prop_assert!(p.norm() <= 1.0 + 1e-12, "shadow set avoided: |p| = {}", p.norm());
            prop_assert!(same_rotation(&q, &quat_from_mrp(&p)) < 1e-12);
        }

        #[test]
        fn grp_round_trip(q in unit_quat(), a in 0.0..1.0f64, f in 0.5..4.0f64) {
            let p = grp_from_quat(&q, a, f);
            let back = quat_from_grp(&p, a, f);
            prop_assert!((back.norm() - 1.0).abs() < 1e-12);
            prop_assert!(same_rotation(&q, &back) < 1e-10, "a={} f={} {:?} {:?}", a, f, q, back);
        }

        #[test]
        fn grp_with_mrp_parameters_equals_mrp(q in unit_quat()) {
            prop_assert!((grp_from_quat(&q, 1.0, 1.0) - mrp_from_quat(&q)).norm() < 1e-15);
            let p = mrp_from_quat(&q);
            prop_assert!((quat_from_grp(&p, 1.0, 1.0).coords - quat_from_mrp(&p).coords).norm() < 1e-14);
        }

        /// The `a = 1` branch of `quat_from_grp` (no square root) is the general formula bit
        /// for bit when `f²` is exact, and round-trips with `grp_from_quat` (USQUE's f = 4).
        #[test]
        fn grp_a1_branch_is_the_general_formula(x in -3.0..3.0f64, y in -3.0..3.0f64, z in -3.0..3.0f64, q in unit_quat()) {
            let p = Vector3::new(x, y, z);
            for f in [1.0, 2.0, 4.0] {
                let (a, p2) = (1.0_f64, p.norm_squared());
                let w = (-a * p2 + f * (f * f + (1.0 - a * a) * p2).sqrt()) / (f * f + p2);
                let v = p * ((a + w) / f);
                prop_assert_eq!(quat_from_grp(&p, a, f), Quaternion::new(w, v.x, v.y, v.z), "f = {}", f);
            }
            let back = quat_from_grp(&grp_from_quat(&q, 1.0, 4.0), 1.0, 4.0);
            prop_assert!(same_rotation(&q, &back) < 1e-12);
        }

        #[test]
        fn usque_grp_is_angle_for_small_rotations(x in -1e-3..1e-3f64, y in -1e-3..1e-3f64, z in -1e-3..1e-3f64) {
            let th = Vector3::new(x, y, z);
            let p = grp_from_quat(&quat_from_rotvec(&th), 1.0, 4.0);
            // |p| = 4 tan(angle/4) = angle + angle³/48 + ...
            prop_assert!((p - th).norm() <= th.norm().powi(3) / 40.0 + 1e-18);
        }

        #[test]
        fn euler123_round_trip(phi in -3.1..3.1f64, theta in -1.5..1.5f64, psi in -3.1..3.1f64) {
            let (a, b, c) = euler123_from_quat(&quat_from_euler123(phi, theta, psi));
            prop_assert!((a - phi).abs() < 1e-9 && (b - theta).abs() < 1e-9 && (c - psi).abs() < 1e-9,
                "({}, {}, {}) -> ({}, {}, {})", phi, theta, psi, a, b, c);
        }

        #[test]
        fn rotation_matrix_is_orthonormal_and_matches_product(q in unit_quat()) {
            let r = rotation_matrix(&q);
            prop_assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
            prop_assert!((r.determinant() - 1.0).abs() < 1e-12);
            let a = unit_quat_fixed();
            let ra = rotation_matrix(&quat_mul(&q, &a));
            prop_assert!((ra - r * rotation_matrix(&a)).norm() < 1e-12, "R(q a) = R(q) R(a)");
        }

        #[test]
        fn sign_continuity_picks_near_side(q in unit_quat(), r in unit_quat()) {
            let s = sign_continuous(&q, &r);
            prop_assert!(s.coords.dot(&r.coords) >= 0.0);
            prop_assert!(same_rotation(&s, &q) < 1e-15);
        }

        #[test]
        fn attitude_error_composes(q in unit_quat(), x in -1.0..1.0f64, y in -1.0..1.0f64, z in -1.0..1.0f64) {
            let th = Vector3::new(x, y, z);
            let q_true = quat_mul(&q, &quat_from_rotvec(&th));
            prop_assert!((attitude_error(&q, &q_true) - th).norm() < 1e-12);
        }
    }

    fn unit_quat_fixed() -> Quat {
        normalized(&Quaternion::new(0.3, -0.4, 0.5, 0.7))
    }
}
