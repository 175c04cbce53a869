//! Target ids: short key-safe names that appear both in messages and in key expressions.

use std::fmt;

use crate::error::WireError;

/// Bytes a target id occupies on the wire: one length byte and up to 31 name bytes,
/// zero-padded.
pub const TARGET_FIELD_LEN: usize = 32;
/// Longest target name (bytes).
pub const TARGET_MAX_LEN: usize = TARGET_FIELD_LEN - 1;

/// A target name: 1 to 31 characters from `[A-Za-z0-9_-]`, so that it is always a single
/// chunk of a Zenoh key expression (`relnav/<target>/camera/pose`) with no wildcard.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct TargetId {
    len: u8,
    bytes: [u8; TARGET_MAX_LEN],
}

impl TargetId {
    /// Parse and check a name.
    pub fn new(name: &str) -> Result<Self, WireError> {
        let b = name.as_bytes();
        if b.is_empty() {
            return Err(WireError::BadTarget { reason: "empty" });
        }
        if b.len() > TARGET_MAX_LEN {
            return Err(WireError::BadTarget { reason: "longer than 31 bytes" });
        }
        if !b.iter().all(|c| c.is_ascii_alphanumeric() || *c == b'_' || *c == b'-') {
            return Err(WireError::BadTarget { reason: "characters outside [A-Za-z0-9_-]" });
        }
        let mut bytes = [0u8; TARGET_MAX_LEN];
        bytes[..b.len()].copy_from_slice(b);
        Ok(Self { len: b.len() as u8, bytes })
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        // Only ASCII is ever stored (checked in `new` and `from_field`).
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }

    pub(crate) fn to_field(self) -> [u8; TARGET_FIELD_LEN] {
        let mut f = [0u8; TARGET_FIELD_LEN];
        f[0] = self.len;
        f[1..].copy_from_slice(&self.bytes);
        f
    }

    pub(crate) fn from_field(f: &[u8; TARGET_FIELD_LEN]) -> Result<Self, WireError> {
        let len = usize::from(f[0]);
        if len > TARGET_MAX_LEN {
            return Err(WireError::BadTarget { reason: "length byte above 31" });
        }
        if f[1 + len..].iter().any(|b| *b != 0) {
            return Err(WireError::BadTarget { reason: "non-zero padding" });
        }
        let name = std::str::from_utf8(&f[1..1 + len]).map_err(|_| WireError::BadTarget { reason: "not UTF-8" })?;
        Self::new(name)
    }
}

impl fmt::Debug for TargetId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "TargetId({:?})", self.as_str())
    }
}

impl fmt::Display for TargetId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}
