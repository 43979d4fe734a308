//! Large buffers advised onto transparent huge pages.
//!
//! A solve of a 10-min session fills ~30 MB of fresh memory (its samples, its residual
//! series). On 4-KiB pages every 4 KiB first touched is a page fault, which a virtual machine
//! makes dear (~4 µs each on the machine the README's figures come from: ~15 ms for a
//! session's samples alone); on 2-MiB pages it is a few faults. Linux only, and only where the
//! system allows it (`/sys/kernel/mm/transparent_hugepage/enabled` is `madvise` or `always`);
//! elsewhere, or when the advice is refused, the buffer is an ordinary one. The advice never
//! changes what the memory holds.

/// Buffers smaller than this are left on ordinary pages (their faults cost little).
const ADVISE_MIN_BYTES: usize = 4 << 20;

/// An empty vector with room for `capacity` items, its memory advised onto huge pages when it
/// is large (at least 4 MiB).
pub(crate) fn vec_on_huge_pages<T>(capacity: usize) -> Vec<T> {
    let mut v: Vec<T> = Vec::with_capacity(capacity);
    advise(v.as_mut_ptr().cast::<u8>(), v.capacity() * size_of::<T>());
    v
}

#[cfg(target_os = "linux")]
fn advise(start: *mut u8, bytes: usize) {
    const HUGE_PAGE: usize = 2 << 20;
    if bytes < ADVISE_MIN_BYTES {
        return;
    }
    // The whole huge pages inside the buffer (madvise wants page-aligned ranges).
    let first = (start as usize).div_ceil(HUGE_PAGE) * HUGE_PAGE;
    let end = (start as usize + bytes) / HUGE_PAGE * HUGE_PAGE;
    if end > first {
        // SAFETY: the range lies inside an allocation this function's caller owns, and
        // MADV_HUGEPAGE is advice on how to back it: it neither frees, moves nor changes its
        // contents. A refusal (EINVAL where THP is off) leaves it as it was.
        unsafe {
            libc::madvise(first as *mut libc::c_void, end - first, libc::MADV_HUGEPAGE);
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn advise(_start: *mut u8, _bytes: usize) {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn advised_vectors_are_ordinary_vectors() {
        for n in [0, 1, 1000, 3 << 20] {
            let mut v: Vec<u64> = vec_on_huge_pages(n);
            assert!(v.capacity() >= n);
            v.extend((0..n as u64).map(|i| i * 3));
            assert!(v.iter().enumerate().all(|(i, &x)| x == i as u64 * 3));
        }
    }
}
