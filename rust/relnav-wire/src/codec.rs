//! Little-endian field writer and bounds-checked reader, plus the shared field checks.

use crate::error::WireError;
use crate::target::{TargetId, TARGET_FIELD_LEN};

/// Appends little-endian fields to a byte vector.
pub(crate) struct Writer {
    pub(crate) buf: Vec<u8>,
}

impl Writer {
    pub(crate) fn with_capacity(n: usize) -> Self {
        Self { buf: Vec::with_capacity(n) }
    }
    pub(crate) fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub(crate) fn zeros(&mut self, n: usize) {
        self.buf.resize(self.buf.len() + n, 0);
    }
    pub(crate) fn u16(&mut self, v: u16) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.f64(*x);
        }
    }
    pub(crate) fn target(&mut self, t: &TargetId) {
        self.buf.extend_from_slice(&t.to_field());
    }
}

/// Reads little-endian fields from a slice whose length has already been checked against
/// the layout; every read is still bounds-checked and returns `Truncated` rather than
/// panicking, so a layout mistake can never turn into a panic on untrusted bytes.
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, pos: 0 }
    }
    fn take<const N: usize>(&mut self) -> Result<[u8; N], WireError> {
        let end = self.pos.checked_add(N).ok_or(WireError::Truncated { needed: usize::MAX, got: self.bytes.len() })?;
        let s = self.bytes.get(self.pos..end).ok_or(WireError::Truncated { needed: end, got: self.bytes.len() })?;
        let mut out = [0u8; N];
        out.copy_from_slice(s);
        self.pos = end;
        Ok(out)
    }
    pub(crate) fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.take::<1>()?[0])
    }
    pub(crate) fn u16(&mut self) -> Result<u16, WireError> {
        Ok(u16::from_le_bytes(self.take::<2>()?))
    }
    pub(crate) fn u64(&mut self) -> Result<u64, WireError> {
        Ok(u64::from_le_bytes(self.take::<8>()?))
    }
    /// A float that may be anything (checked by the caller).
    pub(crate) fn f64_raw(&mut self) -> Result<f64, WireError> {
        Ok(f64::from_le_bytes(self.take::<8>()?))
    }
    /// `N` floats, each required to be finite.
    pub(crate) fn f64s<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], WireError> {
        let mut out = [0.0; N];
        for (index, o) in out.iter_mut().enumerate() {
            let value = self.f64_raw()?;
            if !value.is_finite() {
                return Err(WireError::NonFinite { field, index, value });
            }
            *o = value;
        }
        Ok(out)
    }
    /// One finite float.
    pub(crate) fn f64(&mut self, field: &'static str) -> Result<f64, WireError> {
        Ok(self.f64s::<1>(field)?[0])
    }
    /// Reserved bytes: must be zero, so that a later version can give them meaning.
    pub(crate) fn reserved(&mut self, n: usize) -> Result<(), WireError> {
        for _ in 0..n {
            let b = self.u8()?;
            if b != 0 {
                return Err(WireError::BadEnum { field: "reserved", value: u64::from(b) });
            }
        }
        Ok(())
    }
    pub(crate) fn target(&mut self) -> Result<TargetId, WireError> {
        TargetId::from_field(&self.take::<TARGET_FIELD_LEN>()?)
    }
}

/// A unit quaternion `[w, x, y, z]`: not zero, norm 1 to 1e-6.
pub(crate) fn check_unit_quaternion(field: &'static str, q: &[f64; 4]) -> Result<(), WireError> {
    let n2: f64 = q.iter().map(|c| c * c).sum();
    if n2 == 0.0 {
        return Err(WireError::ZeroQuaternion { field });
    }
    let norm = n2.sqrt();
    if (norm - 1.0).abs() > 1e-6 {
        return Err(WireError::QuaternionNotUnit { field, norm });
    }
    Ok(())
}

/// A row-major `N x N` covariance: symmetric (relative 1e-9 of its largest element) and
/// positive definite (a Cholesky factorisation succeeds with positive pivots).
pub(crate) fn check_covariance<const N: usize>(field: &'static str, c: &[f64]) -> Result<(), WireError> {
    debug_assert_eq!(c.len(), N * N);
    let scale = c.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let mut worst = (0, 0, 0.0_f64);
    for i in 0..N {
        for j in (i + 1)..N {
            let a = (c[i * N + j] - c[j * N + i]).abs();
            if a > worst.2 {
                worst = (i, j, a);
            }
        }
    }
    if worst.2 > 1e-9 * scale {
        return Err(WireError::NotSymmetric { field, row: worst.0, col: worst.1, asymmetry: worst.2 });
    }
    // Cholesky on the lower triangle, L L^T = C (row i of L in l[i]).
    let mut l = [[0.0_f64; N]; N];
    for j in 0..N {
        let lj = l[j];
        let d = c[j * N + j] - lj[..j].iter().map(|v| v * v).sum::<f64>();
        // NaN cannot occur (finite checked first) but would also land here.
        if d.is_nan() || d <= 0.0 {
            return Err(WireError::NotPositiveDefinite { field, pivot: j, value: d });
        }
        let djj = d.sqrt();
        l[j][j] = djj;
        for i in (j + 1)..N {
            let s = c[i * N + j] - l[i][..j].iter().zip(&lj[..j]).map(|(a, b)| a * b).sum::<f64>();
            l[i][j] = s / djj;
        }
    }
    Ok(())
}

/// A finite number that must be strictly positive.
pub(crate) fn check_positive(field: &'static str, v: f64) -> Result<(), WireError> {
    if v > 0.0 {
        Ok(())
    } else {
        Err(WireError::OutOfRange { field, allowed: "must be > 0", value: v })
    }
}
