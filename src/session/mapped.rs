//! The rows of a binary twin used where they lie: the file mapped read-only into memory, so a
//! solve takes its samples without copying them or zeroing fresh pages for them (the copy, and
//! the first touch of 14 MB of new memory, were two thirds of reading a 10-min session).
//!
//! A twin row is a [`Sample`] as this build lays it out in memory (`#[repr(C)]`: `t_s`,
//! `angle_deg`, `counts`, 8 bytes each, little-endian), and the rows start 64 bytes into the
//! file, so the mapped bytes are the samples themselves. Linux on little-endian CPUs only;
//! elsewhere, or when the system refuses the mapping, the twin is decoded into a vector as
//! before ([`super::twin`]). Either way the rows are checked against the row rules before use.
//!
//! The mapping is private and read-only. A finished twin is never written again (the recorder
//! writes `samples.bin.partial` and renames it into place, and never records into a session
//! that exists), so the mapped rows cannot change under a solve; a twin cut short by another
//! program while a solve reads it would end the process (SIGBUS), as for any mapped file.

use super::Sample;
use std::ffi::c_void;
use std::fs::File;

// The layout the mapped bytes are read as: the twin's row format, field by field.
const _: () = {
    assert!(size_of::<Sample>() == 24 && align_of::<Sample>() == 8);
    assert!(std::mem::offset_of!(Sample, t_s) == 0);
    assert!(std::mem::offset_of!(Sample, angle_deg) == 8);
    assert!(std::mem::offset_of!(Sample, counts) == 16);
};

/// A twin's rows, mapped read-only.
pub struct MappedRows {
    /// Start of the mapping (the file's first byte).
    base: *mut c_void,
    /// Bytes mapped (the whole file).
    len: usize,
    /// Offset of the first row, bytes.
    rows_at: usize,
    rows: usize,
}

// SAFETY: the mapping is read-only memory owned by this value alone; nothing writes it while
// it lives (see the module doc), so shared references to it may cross threads.
unsafe impl Send for MappedRows {}
// SAFETY: as above: read-only.
unsafe impl Sync for MappedRows {}

impl MappedRows {
    /// Map `file`, whose length is `rows_at + 24 × rows` (the caller checks it against the
    /// header; checked again here, as the slice's soundness rests on it), its rows starting at
    /// byte `rows_at` (a multiple of 8). `None` where mapping is not available or is refused:
    /// the caller decodes the file instead.
    pub(super) fn map(file: &File, rows_at: usize, rows: usize) -> Option<MappedRows> {
        if !cfg!(all(target_os = "linux", target_endian = "little")) || !rows_at.is_multiple_of(8) {
            return None;
        }
        let len = rows
            .checked_mul(size_of::<Sample>())?
            .checked_add(rows_at)?;
        if rows == 0 || file.metadata().ok()?.len() != len as u64 {
            return None;
        }
        Self::map_linux(file, len).map(|base| MappedRows {
            base,
            len,
            rows_at,
            rows,
        })
    }

    #[cfg(target_os = "linux")]
    fn map_linux(file: &File, len: usize) -> Option<*mut c_void> {
        use std::os::fd::AsRawFd;
        // SAFETY: a fresh private read-only mapping of an open file, its length the file's;
        // the kernel picks the address (page-aligned). MAP_POPULATE maps every page now (one
        // call rather than a fault per 4 KiB).
        let base = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ,
                libc::MAP_PRIVATE | libc::MAP_POPULATE,
                file.as_raw_fd(),
                0,
            )
        };
        (base != libc::MAP_FAILED).then_some(base.cast::<c_void>())
    }

    #[cfg(not(target_os = "linux"))]
    fn map_linux(_file: &File, _len: usize) -> Option<*mut c_void> {
        None
    }

    /// The rows.
    pub fn as_slice(&self) -> &[Sample] {
        // SAFETY: the mapping holds `rows_at + 24·rows` bytes and lives as long as `self`; it
        // is page-aligned and `rows_at` a multiple of 8, so the rows are aligned for `Sample`,
        // whose every bit pattern is valid (two f64 and an i64, laid out as the twin's rows,
        // checked above); nothing writes the mapping (module doc).
        unsafe {
            std::slice::from_raw_parts(
                self.base.cast::<u8>().add(self.rows_at).cast::<Sample>(),
                self.rows,
            )
        }
    }
}

impl Drop for MappedRows {
    fn drop(&mut self) {
        #[cfg(target_os = "linux")]
        // SAFETY: the mapping this value made, unmapped once; no slice of it outlives `self`.
        unsafe {
            libc::munmap(self.base.cast(), self.len);
        }
    }
}

impl std::fmt::Debug for MappedRows {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "MappedRows({} rows)", self.rows)
    }
}
