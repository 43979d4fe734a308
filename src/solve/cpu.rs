//! Which vector kernels this CPU can run: the one place the solver asks it.
//!
//! The kernels come in two widths ([`simd`](super::simd)): 4 lanes, compiled for AVX2 and
//! FMA; 8 lanes, compiled for those and AVX-512F and AVX-512VL. Elsewhere the portable loops
//! run (on another architecture, always: this module is x86-64's). The answer is cached by the
//! standard library after the first call: asking per pass costs an atomic load.

/// The widest vector kernels the CPU can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Vectors {
    /// None: the portable loops.
    Portable,
    /// 4-lane kernels: AVX2 and FMA.
    Avx2,
    /// 8-lane kernels too: AVX2, FMA, AVX-512F and AVX-512VL.
    Avx512,
}

impl Vectors {
    /// True when the 4-lane kernels can run (the 8-lane ones' CPUs run them too).
    #[inline]
    pub(super) fn avx2(self) -> bool {
        self >= Vectors::Avx2
    }

    /// True when the 8-lane kernels can run.
    #[inline]
    pub(super) fn avx512(self) -> bool {
        self == Vectors::Avx512
    }
}

/// The vector kernels this CPU can run.
#[inline]
pub(super) fn vectors() -> Vectors {
    use std::arch::is_x86_feature_detected as has;
    if !(has!("avx2") && has!("fma")) {
        Vectors::Portable
    } else if has!("avx512f") && has!("avx512vl") {
        Vectors::Avx512
    } else {
        Vectors::Avx2
    }
}
