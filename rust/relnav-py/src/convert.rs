//! numpy ↔ nalgebra conversions with shape checks that name the argument.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use numpy::{PyReadonlyArray1, PyReadonlyArray2};

use crate::error::{BindingError, BindingResult};

/// A 1-D float64 array of length `N` as a fixed-size vector.
pub fn vector<const N: usize>(name: &str, a: &PyReadonlyArray1<'_, f64>) -> BindingResult<SVector<f64, N>> {
    let v = a.as_array();
    if v.len() != N {
        return Err(BindingError::Argument(format!("{name} must have shape ({N},), got ({},)", v.len())));
    }
    Ok(SVector::<f64, N>::from_iterator(v.iter().copied()))
}

/// A (3, 3) float64 array as a matrix (row-major in numpy, as written).
pub fn matrix3(name: &str, a: &PyReadonlyArray2<'_, f64>) -> BindingResult<Matrix3<f64>> {
    let m = a.as_array();
    if m.shape() != [3, 3] {
        return Err(BindingError::Argument(format!("{name} must have shape (3, 3), got {:?}", m.shape())));
    }
    Ok(Matrix3::from_fn(|i, j| m[[i, j]]))
}

/// A (N, N) float64 array as a fixed-size matrix.
pub fn square<const N: usize>(name: &str, a: &PyReadonlyArray2<'_, f64>) -> BindingResult<SMatrix<f64, N, N>> {
    let m = a.as_array();
    if m.shape() != [N, N] {
        return Err(BindingError::Argument(format!("{name} must have shape ({N}, {N}), got {:?}", m.shape())));
    }
    Ok(SMatrix::<f64, N, N>::from_fn(|i, j| m[[i, j]]))
}

/// An optional (rows, 3) array as a list of vectors; `None` gives `rows` zeros.
pub fn rows3(name: &str, a: Option<&PyReadonlyArray2<'_, f64>>, rows: usize) -> BindingResult<Vec<Vector3<f64>>> {
    let Some(a) = a else {
        return Ok(vec![Vector3::zeros(); rows]);
    };
    let m = a.as_array();
    if m.shape() != [rows, 3] {
        return Err(BindingError::Argument(format!("{name} must have shape ({rows}, 3), got {:?}", m.shape())));
    }
    Ok(m.outer_iter().map(|r| Vector3::new(r[0], r[1], r[2])).collect())
}
