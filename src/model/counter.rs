//! Fixed-width up/down counters: the wrap arithmetic (one definition, used by the simulated
//! RLG that produces wrapped raw values and by the device decoders that unwrap them) and the
//! RLG pulse counter `⌊G/Q⌋`.

use super::RAD_PER_ARCSEC;

/// Mask with the low `bits` bits set (all 64 for `bits` ≥ 64).
pub fn mask(bits: u32) -> u64 {
    if bits >= 64 {
        u64::MAX
    } else {
        (1u64 << bits) - 1
    }
}

/// The raw value of a `bits`-wide counter that started at `start_raw` and moved by `count`
/// (signed), wrapped to `[0, 2^bits)`.
#[inline]
pub fn wrap_raw(start_raw: u64, count: i64, bits: u32) -> u64 {
    start_raw.wrapping_add(count as u64) & mask(bits)
}

/// Signed change from `prev_raw` to `raw` of a `bits`-wide counter that wraps, taking the
/// shortest way round: the result is in `[-2^(bits-1), 2^(bits-1))`. Bits above the width are
/// ignored; `bits` is clamped to 1..=64.
#[inline]
pub fn wrap_delta(prev_raw: u64, raw: u64, bits: u32) -> i64 {
    let shift = 64 - bits.clamp(1, 64);
    // Sign-extend the low `bits` bits of the difference.
    ((raw.wrapping_sub(prev_raw) << shift) as i64) >> shift
}

/// The RLG's cumulative up/down pulse counter: `⌊G/Q⌋` from a sub-pulse start phase, its raw
/// value wrapped at the counter width.
#[derive(Debug, Clone)]
pub struct RlgCounter {
    q_rad: f64,
    /// Accumulated angle in pulses (fractional), as the optics see it.
    phase_pulses: f64,
    last_count: i64,
    width_bits: u32,
    start_raw: u64,
}

impl RlgCounter {
    /// Pulse weight `q_arcsec` (Q, arcsec/pulse); `start_phase` in [0, 1) pulses; `start_raw`
    /// the counter's power-on value (wrapped to `width_bits`).
    pub fn new(q_arcsec: f64, width_bits: u32, start_phase: f64, start_raw: u64) -> Self {
        RlgCounter {
            q_rad: q_arcsec * RAD_PER_ARCSEC,
            phase_pulses: start_phase,
            last_count: 0,
            width_bits,
            start_raw: start_raw & mask(width_bits),
        }
    }

    /// Add a gyro angle increment (rad); returns the pulses counted since the last call.
    #[inline]
    pub fn advance(&mut self, dg_rad: f64) -> i64 {
        self.phase_pulses += dg_rad / self.q_rad;
        let count = self.phase_pulses.floor() as i64;
        let d = count - self.last_count;
        self.last_count = count;
        d
    }

    /// The raw hardware counter value, wrapped to the counter width.
    pub fn raw(&self) -> u64 {
        wrap_raw(self.start_raw, self.last_count, self.width_bits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn examples() {
        assert_eq!(wrap_delta(0xFFFF, 0x0002, 16), 3);
        assert_eq!(wrap_delta(0x0002, 0xFFFF, 16), -3);
        assert_eq!(wrap_delta(0, 0x8000, 16), -0x8000);
        assert_eq!(wrap_delta(u64::MAX, 1, 64), 2);
        assert_eq!(wrap_raw(0xFFF0, 0x20, 16), 0x10);
        assert_eq!(wrap_raw(5, -6, 8), 0xFF);
        assert_eq!(mask(0), 0);
        assert_eq!(mask(99), u64::MAX);
    }

    proptest! {
        #[test]
        fn delta_inverts_wrap(start in any::<u64>(), d in -30000i64..30000, width in 16u32..=64) {
            let a = start & mask(width);
            prop_assert_eq!(wrap_delta(a, wrap_raw(a, d, width), width), d);
        }
    }
}
