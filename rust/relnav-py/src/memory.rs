//! Size checks before allocating: a binding's output that this machine cannot hold is a
//! `MemoryError`, a size that does not even fit in the address space a `ValueError`,
//! raised before anything is allocated, so the interpreter never dies of an allocation
//! failure (`relnav.propagate(x0, 0.01, 10**12, ...)` used to abort with rc 134).
//!
//! The limit is the memory the kernel reports available (`MemAvailable` in
//! `/proc/meminfo`) when it can be read; the allocation itself is then made with
//! `try_reserve_exact`, whose failure is a `MemoryError` too.

use crate::error::{BindingError, BindingResult};

/// Bytes the kernel says are available now (`None` where `/proc/meminfo` cannot be read).
fn available_bytes() -> Option<u128> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u128 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// `what` needs `count` items of `item_bytes` bytes each (`copies` times over, for outputs
/// built in two stages): a `ValueError` if that overflows, a `MemoryError` if it is more
/// than the memory available.
pub fn check_size(what: &str, count: u128, item_bytes: u128, copies: u128) -> BindingResult<()> {
    let bytes = count.saturating_mul(item_bytes).saturating_mul(copies);
    if bytes > isize::MAX as u128 {
        return Err(BindingError::Argument(format!("{what}: {count} items of {item_bytes} bytes do not fit in memory at all")));
    }
    if let Some(avail) = available_bytes() {
        if bytes > avail {
            return Err(BindingError::Memory(format!(
                "{what} needs {:.3} GB, more than the {:.3} GB of memory available",
                bytes as f64 / 1e9,
                avail as f64 / 1e9
            )));
        }
    }
    Ok(())
}

/// An empty vector with room for `n` items, after [`check_size`].
pub fn with_capacity<T>(what: &str, n: usize) -> BindingResult<Vec<T>> {
    check_size(what, n as u128, std::mem::size_of::<T>() as u128, 1)?;
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|e| BindingError::Memory(format!("{what}: {e}")))?;
    Ok(v)
}

/// `n` copies of `value`, after [`check_size`].
pub fn filled<T: Clone>(what: &str, n: usize, value: T) -> BindingResult<Vec<T>> {
    let mut v = with_capacity(what, n)?;
    v.resize(n, value);
    Ok(v)
}
