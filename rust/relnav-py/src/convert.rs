//! The one coercion rule at the boundary, and numpy ↔ nalgebra conversions with shape
//! checks that name the argument.
//!
//! # The rule
//!
//! Every array argument is taken as `numpy.asarray(a, dtype=numpy.float64)` takes it
//! (`dtype=bool` for masks such as `valid`): lists, tuples, nested sequences, Python and
//! numpy ints, float32, non-contiguous views and any other array-like numpy converts are
//! accepted, as numpy functions accept them. A float64 array is read where it is (any
//! strides); anything else is converted once. Then its shape is checked: a wrong shape
//! or number of dimensions is a `ValueError` naming the argument and the shape wanted.
//! Something numpy cannot convert to float64 (a string, `None` where an array is
//! required) is a `TypeError` naming the argument. Noise intensities (`psd3`) are a number
//! or such an array of shape (3,) or (3, 3).

use std::ops::Deref;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use numpy::ndarray::{ArrayView1, ArrayView2, ArrayView3, Ix1, Ix2, Ix3};
use numpy::{AllowTypeChange, Element, PyArrayLikeDyn, PyReadonlyArrayDyn};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;

use crate::error::{BindingError, BindingResult};
use crate::memory;

/// An array argument under the module's rule: `numpy.asarray(a, dtype=T)`. Whatever numpy
/// refuses becomes a `TypeError`, which pyo3 prefixes with the argument's name.
pub struct ArrayArg<'py, T: Element>(PyArrayLikeDyn<'py, T, AllowTypeChange>);

impl<'py, T: Element> Deref for ArrayArg<'py, T> {
    type Target = PyReadonlyArrayDyn<'py, T>;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl<'a, 'py, T> FromPyObject<'a, 'py> for ArrayArg<'py, T>
where
    T: Element + 'py,
    Vec<T>: FromPyObject<'a, 'py>,
{
    type Error = PyErr;
    fn extract(ob: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        ob.extract::<PyArrayLikeDyn<'py, T, AllowTypeChange>>().map(Self).map_err(|e| {
            let dtype = if std::any::type_name::<T>() == "bool" { "bool" } else { "float64" };
            PyTypeError::new_err(format!("expected an array (anything numpy.asarray(a, dtype={dtype}) takes): {e}"))
        })
    }
}

/// An array argument of float64 values (module doc).
pub type F64Like<'py> = ArrayArg<'py, f64>;
/// An array argument of booleans (module doc).
pub type BoolLike<'py> = ArrayArg<'py, bool>;

/// A shape as Python writes it: `(3,)`, `(4, 3)`.
fn py_shape(s: &[usize]) -> String {
    match s {
        [n] => format!("({n},)"),
        _ => format!("({})", s.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

/// `want` with `None` dimensions shown as `N`.
fn want_shape(want: &[Option<usize>]) -> String {
    let dims: Vec<String> = want.iter().map(|d| d.map_or("N".to_string(), |n| n.to_string())).collect();
    if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    }
}

fn check_shape(name: &str, got: &[usize], want: &[Option<usize>]) -> BindingResult<()> {
    let ok = got.len() == want.len() && got.iter().zip(want).all(|(g, w)| w.is_none_or(|w| *g == w));
    if ok {
        Ok(())
    } else {
        Err(BindingError::Argument(format!("{name} must have shape {}, got {}", want_shape(want), py_shape(got))))
    }
}

/// A 1-D view of length `n` (any length if `None`).
pub fn view1<'a>(name: &str, a: &'a F64Like<'_>, n: Option<usize>) -> BindingResult<ArrayView1<'a, f64>> {
    let v = a.as_array();
    check_shape(name, v.shape(), &[n])?;
    Ok(v.into_dimensionality::<Ix1>().expect("checked"))
}

/// A 2-D view `(rows, cols)` (any number of rows if `None`).
pub fn view2<'a>(name: &str, a: &'a F64Like<'_>, rows: Option<usize>, cols: usize) -> BindingResult<ArrayView2<'a, f64>> {
    let v = a.as_array();
    check_shape(name, v.shape(), &[rows, Some(cols)])?;
    Ok(v.into_dimensionality::<Ix2>().expect("checked"))
}

/// A 3-D view `(n, rows, cols)` (any `n` if `None`).
pub fn view3<'a>(
    name: &str,
    a: &'a F64Like<'_>,
    n: Option<usize>,
    rows: usize,
    cols: usize,
) -> BindingResult<ArrayView3<'a, f64>> {
    let v = a.as_array();
    check_shape(name, v.shape(), &[n, Some(rows), Some(cols)])?;
    Ok(v.into_dimensionality::<Ix3>().expect("checked"))
}

/// A (N,) array as a fixed-size vector.
pub fn vector<const N: usize>(name: &str, a: &F64Like<'_>) -> BindingResult<SVector<f64, N>> {
    Ok(SVector::<f64, N>::from_iterator(view1(name, a, Some(N))?.iter().copied()))
}

/// A (N,) array as a plain array.
pub fn array<const N: usize>(name: &str, a: &F64Like<'_>) -> BindingResult<[f64; N]> {
    Ok(vector::<N>(name, a)?.into())
}

/// An (N, N) array as a fixed-size matrix (row-major in numpy, as written).
pub fn square<const N: usize>(name: &str, a: &F64Like<'_>) -> BindingResult<SMatrix<f64, N, N>> {
    let m = view2(name, a, Some(N), N)?;
    Ok(SMatrix::<f64, N, N>::from_fn(|i, j| m[[i, j]]))
}

/// A (3, 3) array as a matrix.
pub fn matrix3(name: &str, a: &F64Like<'_>) -> BindingResult<Matrix3<f64>> {
    square::<3>(name, a)
}

/// An (n, n) matrix as a flat row-major array of `M = n²` elements.
pub fn row_major<const M: usize>(name: &str, n: usize, a: &F64Like<'_>) -> BindingResult<[f64; M]> {
    let m = view2(name, a, Some(n), n)?;
    let mut out = [0.0; M];
    for (o, x) in out.iter_mut().zip(m.iter()) {
        *o = *x; // logical (row-major) order
    }
    Ok(out)
}

/// An optional (rows, 3) array as a list of vectors; `None` gives `rows` zeros.
pub fn rows3(name: &str, a: Option<&F64Like<'_>>, rows: usize) -> BindingResult<Vec<Vector3<f64>>> {
    let Some(a) = a else {
        return memory::filled(name, rows, Vector3::zeros());
    };
    let m = view2(name, a, Some(rows), 3)?;
    Ok(m.outer_iter().map(|r| Vector3::new(r[0], r[1], r[2])).collect())
}

/// An optional (n,) boolean mask; `None` gives `n` times `true`.
pub fn mask(name: &str, a: Option<&BoolLike<'_>>, n: usize) -> BindingResult<Vec<bool>> {
    let Some(a) = a else {
        return memory::filled(name, n, true);
    };
    let v = a.as_array();
    check_shape(name, v.shape(), &[Some(n)])?;
    Ok(v.iter().copied().collect())
}

/// A noise intensity given as a number (`s I`), a (3,) diagonal or a (3, 3) matrix, each
/// under the module's coercion rule.
pub fn psd3(name: &str, obj: &Bound<'_, PyAny>) -> BindingResult<Matrix3<f64>> {
    if let Ok(s) = obj.extract::<f64>() {
        return Ok(Matrix3::identity() * s);
    }
    let arr: F64Like<'_> = obj
        .extract()
        .map_err(|_| BindingError::Argument(format!("{name} must be a number, a (3,) or a (3, 3) array of floats")))?;
    let a = arr.as_array();
    match a.shape() {
        [3] => Ok(Matrix3::from_diagonal(&Vector3::new(a[[0]], a[[1]], a[[2]]))),
        [3, 3] => Ok(Matrix3::from_fn(|i, j| a[[i, j]])),
        other => Err(BindingError::Argument(format!(
            "{name} must be a number, a (3,) or a (3, 3) array, got shape {}",
            py_shape(other)
        ))),
    }
}
