//! Wrap-aware arithmetic on fixed-width up/down counters and sequence numbers, and the
//! stateful tracker that turns raw (sequence, counter) pairs into accepted samples.

/// The wrap arithmetic is the core's, shared with the simulated RLG: `mask(bits)` and
/// `wrap_delta(prev_raw, raw, bits)` (shortest way round, in `[-2^(bits-1), 2^(bits-1))`).
pub(crate) use crate::model::counter::{mask, wrap_delta};

/// Counters of what happened on an RLG stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Samples delivered.
    pub accepted: u64,
    /// Sequence numbers skipped (frames never seen in order).
    pub dropped: u64,
    /// Frames with a sequence number equal to the previous one (discarded).
    pub duplicates: u64,
    /// Frames older than the last accepted one (discarded; their counts are not lost, the
    /// counter is cumulative).
    pub out_of_order: u64,
    /// Frames or lines that could not be decoded.
    pub decode_errors: u64,
    /// Frames with another CAN id (not ours), ignored.
    pub ignored: u64,
    /// Probable lost turns of the sequence number: the latency floor stepped up by more than
    /// half the sequence range and stayed up (`can_frame::SampleClock`), so the times and
    /// counts across the step cannot be trusted. An integrity event.
    pub possible_lost_wraps: u64,
}

/// Outcome of offering a frame to the [`SampleTracker`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Accept {
    /// A new sample: unwrapped sequence number and wrap-corrected counter delta.
    New {
        seq: u64,
        counts: i64,
        gap: u64,
    },
    Duplicate,
    OutOfOrder,
}

/// Unwraps sequence numbers and counter values of one stream.
///
/// The first frame is the reference: it is accepted with `counts = 0`. Later frames are
/// accepted only if their sequence number is ahead of the last accepted one (modulo the
/// sequence width, shortest way round); their `counts` is the counter change since the last
/// accepted frame, so counts over a gap are kept whole as long as the counter moved less than
/// half its range.
#[derive(Debug, Clone)]
pub(crate) struct SampleTracker {
    seq_bits: u32,
    counter_bits: u32,
    last: Option<(u64, u64, u64)>, // (raw seq, unwrapped seq, raw counter)
    pub stats: StreamStats,
}

impl SampleTracker {
    pub(crate) fn new(seq_bits: u32, counter_bits: u32) -> Self {
        Self {
            seq_bits: seq_bits.clamp(1, 64),
            counter_bits: counter_bits.clamp(1, 64),
            last: None,
            stats: StreamStats::default(),
        }
    }

    /// Offer a frame's raw sequence number and raw counter.
    pub(crate) fn offer(&mut self, raw_seq: u64, raw_counter: u64) -> Accept {
        let raw_seq = raw_seq & mask(self.seq_bits);
        let raw_counter = raw_counter & mask(self.counter_bits);
        match self.last {
            None => {
                self.last = Some((raw_seq, raw_seq, raw_counter));
                self.stats.accepted += 1;
                Accept::New {
                    seq: raw_seq,
                    counts: 0,
                    gap: 0,
                }
            }
            Some((last_raw, last_seq, last_counter)) => {
                let ds = wrap_delta(last_raw, raw_seq, self.seq_bits);
                if ds == 0 {
                    self.stats.duplicates += 1;
                    Accept::Duplicate
                } else if ds < 0 {
                    self.stats.out_of_order += 1;
                    Accept::OutOfOrder
                } else {
                    let seq = last_seq.saturating_add(ds as u64);
                    let counts = wrap_delta(last_counter, raw_counter, self.counter_bits);
                    let gap = ds as u64 - 1;
                    self.stats.dropped += gap;
                    self.stats.accepted += 1;
                    self.last = Some((raw_seq, seq, raw_counter));
                    Accept::New { seq, counts, gap }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn delta_examples() {
        assert_eq!(wrap_delta(0xFFFF, 0x0002, 16), 3);
        assert_eq!(wrap_delta(0x0002, 0xFFFF, 16), -3);
        assert_eq!(wrap_delta(10, 10, 16), 0);
        assert_eq!(wrap_delta(u64::MAX, 1, 64), 2);
        assert_eq!(wrap_delta(0, 0x8000, 16), -0x8000);
    }

    #[test]
    fn tracker_gap_duplicate_reorder() {
        let mut t = SampleTracker::new(8, 16);
        assert_eq!(
            t.offer(254, 100),
            Accept::New {
                seq: 254,
                counts: 0,
                gap: 0
            }
        );
        assert_eq!(
            t.offer(255, 0xFFF0),
            Accept::New {
                seq: 255,
                counts: 0xFFF0 - 100 - 0x10000,
                gap: 0
            }
        );
        assert_eq!(t.offer(255, 0xFFF0), Accept::Duplicate);
        // 0 is dropped, 1 arrives: seq wraps 255 -> 1, counter wraps 0xFFF0 -> 0x0010.
        assert_eq!(
            t.offer(1, 0x0010),
            Accept::New {
                seq: 257,
                counts: 0x20,
                gap: 1
            }
        );
        assert_eq!(t.offer(0, 0x0000), Accept::OutOfOrder);
        assert_eq!(t.stats.dropped, 1);
        assert_eq!(t.stats.duplicates, 1);
        assert_eq!(t.stats.out_of_order, 1);
        assert_eq!(t.stats.accepted, 3);
    }

    proptest! {
        /// Summing wrap-corrected deltas of a masked counter reproduces the true total, for any
        /// width and any walk whose steps stay below half the range.
        #[test]
        fn delta_sum_recovers_total(bits in 2u32..=64, start in any::<u64>(),
                                    steps in proptest::collection::vec(any::<i64>(), 0..200)) {
            let half = if bits == 64 { i64::MAX } else { (1i64 << (bits - 1)) - 1 };
            let mut total: i128 = 0;
            let mut prev = start & mask(bits);
            let mut sum: i128 = 0;
            for s in steps {
                let step = if half == i64::MAX { s / 2 } else { s.rem_euclid(2 * half + 1) - half };
                total += step as i128;
                let raw = ((start as i128 + total).rem_euclid(1i128 << bits.min(64))) as u64 & mask(bits);
                sum += wrap_delta(prev, raw, bits) as i128;
                prev = raw;
            }
            prop_assert_eq!(sum, total);
        }

        /// The tracker never panics and its counts add up to the counter change between the
        /// first and the last accepted frame, whatever drops/duplicates/reorders happen.
        #[test]
        fn tracker_counts_are_conserved(ops in proptest::collection::vec((0u8..4, 0i64..300), 1..300)) {
            let mut t = SampleTracker::new(8, 16);
            let mut seq: u64 = 0;
            let mut counter: i64 = 0;
            let mut first: Option<i64> = None;
            let mut last_acc = 0i64;
            let mut sum = 0i64;
            let mut prev_frame: Option<(u64, i64)> = None;
            for (op, step) in ops {
                seq += 1;
                counter += step - 150;
                let frame = (seq, counter);
                let to_send: Vec<(u64, i64)> = match op {
                    0 => vec![],                       // drop
                    1 => vec![frame, frame],           // duplicate
                    2 => match prev_frame { Some(p) => vec![frame, p], None => vec![frame] }, // late
                    _ => vec![frame],
                };
                prev_frame = Some(frame);
                for (s, c) in to_send {
                    if let Accept::New { counts, .. } = t.offer(s, c as u64) {
                        if first.is_none() { first = Some(c); } else { sum += counts; }
                        last_acc = c;
                    }
                }
            }
            if let Some(f) = first {
                prop_assert_eq!(sum, last_acc - f);
            }
        }
    }
}
