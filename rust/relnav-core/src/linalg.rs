//! Small dense linear algebra on fixed-size matrices, hand-written for the filters' hot
//! paths: the lower Cholesky factor, the triangular substitutions and solves built on it,
//! and the symmetry helpers (exact symmetry tests, symmetrisation, mirroring a triangle).
//!
//! These are plain loops on nalgebra's fixed-size storage, no allocation. They are kept
//! instead of `nalgebra::Cholesky` because they are measurably faster at the sizes used
//! here (6×6 innovation covariances, 12×12 error covariances): the side-by-side timing is
//! `examples/step_parts.rs`, its numbers in `docs/filters.md`. Every function is checked
//! against a dense textbook evaluation in the tests that use it.
//!
//! Nothing here knows about filters; the named checks that turn a failure into a
//! [`crate::error::FilterError`] are in `filter::health`.

use nalgebra::SMatrix;

use crate::error::ModelError;

/// A zero matrix of any fixed size, built at compile time (nalgebra's `zeros()` fills
/// through an iterator, which shows up in the filters' profiles).
#[inline(always)]
pub(crate) const fn zero<const R: usize, const C: usize>() -> SMatrix<f64, R, C> {
    SMatrix::from_array_storage(nalgebra::ArrayStorage([[0.0; R]; C]))
}

/// First non-finite element (column-major index and value), if any.
fn first_non_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Option<(usize, f64)> {
    m.iter().position(|v| !v.is_finite()).map(|i| (i, m[i]))
}

/// Reject a matrix with a NaN or infinite element.
pub fn check_finite<const R: usize, const C: usize>(what: &'static str, m: &SMatrix<f64, R, C>) -> Result<(), ModelError> {
    match first_non_finite(m) {
        Some((index, value)) => Err(ModelError::NonFinite { what, index, value }),
        None => Ok(()),
    }
}

/// Whether `p` is diagonal with every diagonal element positive and finite.
#[inline]
pub(crate) fn positive_diagonal<const N: usize>(p: &SMatrix<f64, N, N>) -> bool {
    let mut ok = true;
    for (j, col) in p.data.0.iter().enumerate() {
        for (i, &v) in col.iter().enumerate() {
            ok &= if i == j { v > 0.0 && v.is_finite() } else { v == 0.0 };
        }
    }
    ok
}

/// `A == Aᵀ` element by element (false with any NaN).
#[inline]
pub(crate) fn exactly_symmetric<const N: usize>(p: &SMatrix<f64, N, N>) -> bool {
    let a = p.as_slice();
    let mut ok = true;
    for j in 0..N {
        for i in (j + 1)..N {
            ok &= a[i + j * N] == a[j + i * N];
        }
    }
    ok
}

/// Lower Cholesky factor `L` (`A = L Lᵀ`, upper triangle zero) of a symmetric matrix, reading
/// its lower triangle; `None` unless every pivot is positive and finite, i.e. unless `A` is
/// numerically positive definite. Plain loops on the fixed size: the filters' hot path.
#[inline]
pub fn cholesky<const N: usize>(a: &SMatrix<f64, N, N>) -> Option<SMatrix<f64, N, N>> {
    let mut l = zero();
    for j in 0..N {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= l[(j, k)] * l[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        // 1/√d as √d · (1/d): the square root and the division both wait only for d and
        // overlap, instead of the division waiting for the root (the factorisation is a
        // chain of these, so this is its critical path). Not for a subnormal d, whose
        // reciprocal overflows.
        let djj = d.sqrt();
        let inv_d = 1.0 / d;
        l[(j, j)] = djj;
        let inv = if d >= f64::MIN_POSITIVE { djj * inv_d } else { 1.0 / djj };
        for i in (j + 1)..N {
            let mut v = a[(i, j)];
            for k in 0..j {
                v -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = v * inv;
        }
    }
    Some(l)
}

/// The reciprocals of `L`'s diagonal, shared by the two substitutions.
#[inline(always)]
pub(crate) fn inverse_diagonal<const N: usize>(l: &SMatrix<f64, N, N>) -> [f64; N] {
    std::array::from_fn(|i| 1.0 / l[(i, i)])
}

/// Forward substitution: `Y` with `L Y = B`, for lower triangular `L` with reciprocal
/// diagonal `inv_diag`.
#[inline(always)]
pub(crate) fn forward_substitute<const N: usize, const C: usize>(
    l: &SMatrix<f64, N, N>,
    inv_diag: &[f64; N],
    b: &SMatrix<f64, N, C>,
) -> SMatrix<f64, N, C> {
    let mut x = *b;
    for c in 0..C {
        for i in 0..N {
            let mut v = x[(i, c)];
            for k in 0..i {
                v -= l[(i, k)] * x[(k, c)];
            }
            x[(i, c)] = v * inv_diag[i];
        }
    }
    x
}

/// Solve `L Lᵀ X = B` for `X` given the lower Cholesky factor `L`.
#[inline]
pub fn cholesky_solve<const N: usize, const C: usize>(l: &SMatrix<f64, N, N>, b: &SMatrix<f64, N, C>) -> SMatrix<f64, N, C> {
    let inv_diag = inverse_diagonal(l);
    // forward: L y = b
    let mut x = forward_substitute(l, &inv_diag, b);
    // backward: Lᵀ x = y
    for c in 0..C {
        for i in (0..N).rev() {
            let mut v = x[(i, c)];
            for k in (i + 1)..N {
                v -= l[(k, i)] * x[(k, c)];
            }
            x[(i, c)] = v * inv_diag[i];
        }
    }
    x
}

/// `(A + Aᵀ) / 2`.
#[inline]
pub fn symmetrize<const N: usize>(a: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (a + a.transpose()) * 0.5
}

/// Copy the lower triangle of a column-major N×N array onto its upper triangle, making it
/// exactly symmetric.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // (i, j) ↔ (j, i) reads clearest with indices
pub(crate) fn mirror_lower<const N: usize>(c: &mut [[f64; N]; N]) {
    for j in 0..N {
        for i in (j + 1)..N {
            c[i][j] = c[j][i];
        }
    }
}
#[cfg(test)]
mod tests {
    use super::*;

    /// The factorisation at the ends of the double range: a subnormal pivot (whose reciprocal
    /// overflows) and a huge one still give the exact factor of a diagonal-plus-coupling matrix.
    #[test]
    fn cholesky_handles_tiny_and_huge_pivots() {
        for d0 in [1e-310, 1e-300, 1e300] {
            let a = nalgebra::Matrix3::new(d0, 0.0, 0.0, 0.0, 4.0, 2.0, 0.0, 2.0, 5.0);
            let l = cholesky(&a).unwrap_or_else(|| panic!("pivot {d0:e} refused"));
            assert_eq!(l[(0, 0)], d0.sqrt());
            assert_eq!(l[(1, 0)], 0.0);
            let back = l * l.transpose();
            for (x, y) in back.iter().zip(a.iter()) {
                assert!((x - y).abs() <= 1e-15 * y.abs().max(1.0), "pivot {d0:e}: L Lᵀ = {back}");
            }
        }
    }
}
