//! The inputs held over each prediction when the camera's images and the input history
//! have different clocks: the interval mean, which keeps every thruster pulse's impulse
//! across missed frames and slow cameras.

use nalgebra::Vector3;

use crate::error::{FilterError, ModelError};

/// The inputs to hand to [`crate::filter::Filter::process`] for each image, from an input history that is
/// piecewise constant between steps.
///
/// `u_steps[k]` is held over `[t_steps[k], t_steps[k+1])` (the truth's convention;
/// `t_steps` increasing, one more entry than `u_steps`). For image `m` (time `t_images[m]`,
/// increasing) the result is the time-weighted mean of the history over the interval from
/// the previous *valid* image to `t_images[m]` (for `m = 0`: zero-length, the value held at
/// `t_images[0]`). Holding that mean over the interval preserves the impulse exactly; what
/// remains is second order (the timing of the pulses inside the interval). This is how a
/// missed frame (or a camera slower than the input rate) keeps every thruster pulse.
pub fn interval_mean_inputs(
    t_steps: &[f64],
    u_steps: &[Vector3<f64>],
    t_images: &[f64],
    valid: &[bool],
    out: &mut [Vector3<f64>],
) -> Result<(), FilterError> {
    if t_steps.len() != u_steps.len() + 1 || t_images.len() != valid.len() || out.len() != t_images.len() {
        return Err(FilterError::Model(ModelError::InputLength {
            what: "interval_mean_inputs arrays",
            got: u_steps.len(),
            expected: t_steps.len().saturating_sub(1),
        }));
    }
    for w in t_steps.windows(2) {
        // NaN fails too
        if w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater) {
            return Err(FilterError::TimeWentBackwards { filter_s: w[0], requested_s: w[1] });
        }
    }
    for w in t_images.windows(2) {
        if w[1] < w[0] {
            return Err(FilterError::TimeWentBackwards { filter_s: w[0], requested_s: w[1] });
        }
    }
    let (t_first, t_last) = (t_steps[0], t_steps[t_steps.len() - 1]);
    // the step containing t (the last one at or after the end of the history)
    let step_of = |t: f64| t_steps.partition_point(|&ts| ts <= t).saturating_sub(1).min(u_steps.len().saturating_sub(1));
    let held = |t: f64| u_steps.get(step_of(t)).copied().unwrap_or_else(Vector3::zeros);
    // cumulative ∫ u dt at each step start, then ∫ from t_first to t (piecewise linear)
    let mut cum = Vec::with_capacity(u_steps.len() + 1);
    cum.push(Vector3::zeros());
    for k in 0..u_steps.len() {
        cum.push(cum[k] + u_steps[k] * (t_steps[k + 1] - t_steps[k]));
    }
    let integral = |t: f64| -> Vector3<f64> {
        if u_steps.is_empty() {
            return Vector3::zeros();
        }
        let k = step_of(t);
        cum[k] + u_steps[k] * (t - t_steps[k])
    };
    let mut t_prev: Option<f64> = None;
    for m in 0..t_images.len() {
        let t = t_images[m];
        if !t.is_finite() || t < t_first || t > t_last {
            return Err(FilterError::BadTime(t));
        }
        out[m] = match t_prev {
            Some(tp) if t > tp => (integral(t) - integral(tp)) / (t - tp),
            _ => held(t),
        };
        if valid[m] {
            t_prev = Some(t);
        }
    }
    Ok(())
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interval_mean_inputs_preserve_the_impulse() {
        let t: Vec<f64> = (0..=10).map(|k| k as f64 * 0.01).collect();
        let u: Vec<Vector3<f64>> =
            (0..10).map(|k| Vector3::new(k as f64, -(k as f64), if k % 2 == 0 { 1.0 } else { 0.0 })).collect();
        let t_img = [0.0, 0.01, 0.02, 0.03, 0.05, 0.1];
        let valid = [true, true, false, true, true, true];
        let mut out = [Vector3::zeros(); 6];
        interval_mean_inputs(&t, &u, &t_img, &valid, &mut out).unwrap();
        assert_eq!(out[0], u[0], "first image: the value held at its time");
        assert!((out[1] - u[0]).norm() < 1e-12, "one step: that step's input");
        assert!((out[2] - u[1]).norm() < 1e-12, "a missed image still gets its own interval's mean");
        assert!((out[3] - (u[1] + u[2]) / 2.0).norm() < 1e-12, "after a missed image: the mean of both steps, {:?}", out[3]);
        assert!((out[4] - (u[3] + u[4]) / 2.0).norm() < 1e-12);
        let mean5: Vector3<f64> = (5..10).map(|k| u[k]).sum::<Vector3<f64>>() / 5.0;
        assert!((out[5] - mean5).norm() < 1e-12, "camera slower than the inputs: mean over the interval");
        assert!(matches!(interval_mean_inputs(&t, &u, &[0.0, 0.2], &[true, true], &mut out[..2]), Err(FilterError::BadTime(_))));
        assert!(matches!(
            interval_mean_inputs(&t, &u, &[0.05, 0.02], &[true, true], &mut out[..2]),
            Err(FilterError::TimeWentBackwards { .. })
        ));
    }
}
