//! CAN frames of the RLG electronics: decoding per the device file's [`FrameLayout`] (shared
//! by SocketCAN, SLCAN, replay and the sim), and encoding (used by the sim and the virtual
//! hardware).

use super::counter::{mask, Accept, SampleTracker, StreamStats};
use crate::device::file::{Endian, FrameLayout};
use crate::device::{DeviceError, ErrorKind, RlgSample};

/// A classic CAN frame, independent of the transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanFrame {
    /// 11- or 29-bit identifier.
    pub id: u32,
    pub extended: bool,
    /// Remote-transmission request (carries no data).
    pub rtr: bool,
    pub len: u8,
    pub data: [u8; 8],
}

impl CanFrame {
    /// A data frame; `data` longer than 8 bytes is refused.
    pub fn new(id: u32, extended: bool, data: &[u8]) -> Option<CanFrame> {
        if data.len() > 8 || id > if extended { 0x1FFF_FFFF } else { 0x7FF } {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(CanFrame {
            id,
            extended,
            rtr: false,
            len: data.len() as u8,
            data: d,
        })
    }

    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

/// Why a frame could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("frame {id:#X} has {len} data bytes, the layout needs {need}")]
    TooShort { id: u32, len: usize, need: usize },
    #[error("frame {id:#X} is a remote frame, expected data")]
    Remote { id: u32 },
    #[error(
        "RLG reports fault: status {status:#04X} has fault bits {mask:#04X} set (sample {seq})"
    )]
    GyroFault { status: u8, mask: u8, seq: u64 },
}

impl DeviceError for FrameError {
    fn kind(&self) -> ErrorKind {
        match self {
            FrameError::GyroFault { .. } => ErrorKind::DeviceFault,
            FrameError::TooShort { .. } | FrameError::Remote { .. } => ErrorKind::Protocol,
        }
    }
}

/// Raw fields of one RLG frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawFields {
    pub counter_raw: u64,
    pub seq_raw: u64,
    pub status: u8,
    pub latched_angle_deg: Option<f64>,
}

fn read_uint(data: &[u8], offset: u8, width: u8, endian: Endian) -> u64 {
    let bytes = &data[usize::from(offset)..usize::from(offset) + usize::from(width)];
    let mut v: u64 = 0;
    match endian {
        Endian::Big => {
            for &b in bytes {
                v = (v << 8) | u64::from(b);
            }
        }
        Endian::Little => {
            for &b in bytes.iter().rev() {
                v = (v << 8) | u64::from(b);
            }
        }
    }
    v
}

fn write_uint(data: &mut [u8], offset: u8, width: u8, endian: Endian, v: u64) {
    let o = usize::from(offset);
    for i in 0..usize::from(width) {
        let byte = (v >> (8 * i)) as u8;
        match endian {
            Endian::Little => data[o + i] = byte,
            Endian::Big => data[o + usize::from(width) - 1 - i] = byte,
        }
    }
}

impl FrameLayout {
    /// Whether the frame carries this layout's identifier.
    pub fn matches(&self, f: &CanFrame) -> bool {
        f.id == self.can_id && f.extended == self.extended
    }

    /// Decode the fields of a frame that [`matches`](Self::matches). The layout must have
    /// passed [`validate`](FrameLayout::validate) (offsets within 8 bytes).
    pub fn decode(&self, f: &CanFrame) -> Result<RawFields, FrameError> {
        if f.rtr {
            return Err(FrameError::Remote { id: f.id });
        }
        let data = f.payload();
        let need = self.min_len();
        if data.len() < need || need > 8 {
            return Err(FrameError::TooShort {
                id: f.id,
                len: data.len(),
                need,
            });
        }
        let c = &self.counter;
        let counter_raw =
            read_uint(data, c.offset_byte, c.width_bytes, c.endian) & mask(self.counter_bits());
        let s = &self.sequence;
        let seq_raw = read_uint(data, s.offset_byte, s.width_bytes, s.endian);
        let status = self
            .status
            .as_ref()
            .map(|st| data[usize::from(st.offset_byte)])
            .unwrap_or(0);
        let latched_angle_deg = self.latched_angle.as_ref().map(|a| {
            let raw = read_uint(data, a.offset_byte, a.width_bytes, a.endian);
            crate::device::wrap_deg(raw as f64 * a.scale_deg_per_lsb)
        });
        Ok(RawFields {
            counter_raw,
            seq_raw,
            status,
            latched_angle_deg,
        })
    }

    /// Encode fields into a frame (the inverse of [`decode`](Self::decode)): counter and
    /// sequence are masked to their widths, the angle is rounded to the nearest LSB.
    pub fn encode(&self, counter_raw: u64, seq_raw: u64, status: u8, angle_deg: f64) -> CanFrame {
        let mut data = [0u8; 8];
        let len = self.min_len();
        if len > 8 {
            // Not a valid layout (validate() refuses it): nothing sensible to write.
            return CanFrame {
                id: self.can_id,
                extended: self.extended,
                rtr: false,
                len: 0,
                data,
            };
        }
        let c = &self.counter;
        write_uint(
            &mut data,
            c.offset_byte,
            c.width_bytes,
            c.endian,
            counter_raw & mask(self.counter_bits()),
        );
        let s = &self.sequence;
        write_uint(
            &mut data,
            s.offset_byte,
            s.width_bytes,
            s.endian,
            seq_raw & mask(self.sequence_bits()),
        );
        if let Some(st) = &self.status {
            data[usize::from(st.offset_byte)] = status;
        }
        if let Some(a) = &self.latched_angle {
            let bits = u32::from(a.width_bytes) * 8;
            let lsb = (crate::device::wrap_deg(angle_deg) / a.scale_deg_per_lsb).round();
            let raw = if lsb.is_finite() && lsb >= 0.0 {
                lsb as u64
            } else {
                0
            } & mask(bits);
            write_uint(&mut data, a.offset_byte, a.width_bytes, a.endian, raw);
        }
        CanFrame {
            id: self.can_id,
            extended: self.extended,
            rtr: false,
            len: len as u8,
            data,
        }
    }
}

/// Receives every frame offered to a decoder, with its (µs-quantised) timestamp: used to
/// record the raw CAN stream as a candump log.
pub type FrameTap = Box<dyn FnMut(f64, &CanFrame) + Send>;

/// Stateful decoder of one RLG stream: layout + sequence/counter tracking + the sample clock.
///
/// A sample's time is on the RLG's own clock ([`SampleClock`]): its sequence number × the
/// nominal period, anchored once to the host receive time of the first frame. Host receive
/// times (quantised to whole microseconds, the candump resolution) go only to the frame tap,
/// i.e. the raw log, so a replay of a recorded log reproduces the sample times bit for bit.
pub struct RlgDecoder {
    layout: FrameLayout,
    tracker: SampleTracker,
    clock: SampleClock,
    tap: Option<FrameTap>,
}

/// Sample times on the RLG's clock: `t = t₀ + (seq − seq₀) · period_s`, with `(seq₀, t₀)` the
/// first accepted frame (t₀ its host receive time, s since connect). Sequence numbers only
/// ever increase (the tracker discards duplicates and late frames), so times strictly increase
/// by construction, whatever the host does: bursts of frames read at one instant, scheduling
/// jitter, a stall. A lost frame shows as a step of whole periods.
///
/// It also watches the latency floor — the smallest `host − t` over windows of
/// [`FLOOR_WINDOW_S`] — for a lost turn of the sequence number: losing 2ⁿ frames (n the
/// sequence width) leaves no trace in the sequence numbers, but puts every later `t` 2ⁿ
/// periods behind the host for good, so the floor steps up by that much and stays. A stall of
/// the host only delays frames; they arrive in a burst and the floor comes back. So a rise is
/// called a lost turn only when the next window's floor is still up: a stall that holds back
/// one whole window (any stall shorter than two windows) is not one. A turn lost in the last
/// two windows of a stream goes unflagged.
#[derive(Debug, Clone, Copy)]
pub struct SampleClock {
    period_s: f64,
    /// Half the time one turn of the sequence number spans, s: a floor rise beyond it is a
    /// probably lost turn.
    half_turn_s: f64,
    anchor: Option<(u64, f64)>,
    /// Smallest host − t in the current window, its start (t), and the previous window's.
    floor: f64,
    window_start_s: f64,
    previous_floor: Option<f64>,
    /// The floor the last window rose above by more than half a turn, until the next window
    /// tells a lost turn (still up) from a stall (back down).
    risen_from: Option<f64>,
}

/// Length of a latency-floor window, s of sample time. A stall shorter than two windows is
/// never taken for a lost turn.
pub const FLOOR_WINDOW_S: f64 = 2.0;

impl SampleClock {
    /// A clock of nominal period `period_s` (s, finite and > 0; the device file checks it) for
    /// sequence numbers `sequence_bits` wide.
    pub fn new(period_s: f64, sequence_bits: u32) -> Self {
        Self {
            period_s,
            half_turn_s: (1u128 << sequence_bits.saturating_sub(1)) as f64 * period_s,
            anchor: None,
            floor: f64::INFINITY,
            window_start_s: f64::NAN,
            previous_floor: None,
            risen_from: None,
        }
    }

    /// Time of the accepted sample `seq` received at host time `host_s` (s since connect),
    /// rounded to whole nanoseconds (so a session reads `0.123457`, not `0.12345699999999998`;
    /// periods are ≥ 1 µs, so rounding never merges two samples).
    pub fn time_of(&mut self, seq: u64, host_s: f64) -> f64 {
        let (seq0, t0) = *self.anchor.get_or_insert((seq, host_s));
        let t = t0 + seq.saturating_sub(seq0) as f64 * self.period_s;
        (t * 1e9).round() / 1e9
    }

    /// Feed the latency floor with a sample at `t` (from [`time_of`](Self::time_of)) received
    /// at `host_s`; true at the end of the second of two windows whose floors both rose above
    /// the window's before them by more than half a turn of the sequence number: a turn was
    /// probably lost.
    fn lost_a_turn(&mut self, t: f64, host_s: f64) -> bool {
        if self.window_start_s.is_nan() {
            self.window_start_s = t;
        }
        let mut lost = false;
        if t - self.window_start_s >= FLOOR_WINDOW_S {
            let up_from = |base: f64| self.floor - base > self.half_turn_s;
            match (self.risen_from.take(), self.previous_floor) {
                // Still up a window later: lost. Back down: the last window was a stall.
                (Some(base), _) => lost = up_from(base),
                (None, Some(p)) if up_from(p) => self.risen_from = Some(p),
                _ => {}
            }
            self.previous_floor = Some(self.floor);
            self.floor = f64::INFINITY;
            self.window_start_s = t;
        }
        self.floor = self.floor.min(host_s - t);
        lost
    }
}

impl std::fmt::Debug for RlgDecoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RlgDecoder")
            .field("layout", &self.layout)
            .field("stats", &self.tracker.stats)
            .finish()
    }
}

/// Quantise a timestamp to whole microseconds.
pub fn quantize_us(t_s: f64) -> f64 {
    (t_s * 1e6).round() / 1e6
}

impl RlgDecoder {
    /// A decoder for frames of `layout` from an RLG sampling every `period_s` seconds.
    pub fn new(layout: FrameLayout, period_s: f64) -> Self {
        let tracker = SampleTracker::new(layout.sequence_bits(), layout.counter_bits());
        let clock = SampleClock::new(period_s, layout.sequence_bits());
        Self {
            layout,
            tracker,
            clock,
            tap: None,
        }
    }

    /// Install a tap that sees every frame pushed (before any filtering).
    pub fn set_tap(&mut self, tap: FrameTap) {
        self.tap = Some(tap);
    }

    pub fn layout(&self) -> &FrameLayout {
        &self.layout
    }

    pub fn stats(&self) -> StreamStats {
        self.tracker.stats
    }

    /// Count a line/frame that could not even be parsed as CAN.
    pub fn note_decode_error(&mut self) {
        self.tracker.stats.decode_errors += 1;
    }

    /// Feed one frame received at host time `host_s` (s since connect). Returns a sample for
    /// a new in-order frame of our id, timed on the RLG clock ([`SampleClock`]); `Ok(None)` for
    /// frames of other ids, duplicates and late frames (counted in [`stats`](Self::stats));
    /// `Err` for a frame of our id that does not fit the layout, or whose status has a bit of
    /// the layout's `fault_mask` set (`DeviceFault`).
    pub fn push(&mut self, frame: &CanFrame, host_s: f64) -> Result<Option<RlgSample>, FrameError> {
        let host_s = quantize_us(host_s);
        if let Some(tap) = self.tap.as_mut() {
            tap(host_s, frame);
        }
        if !self.layout.matches(frame) {
            self.tracker.stats.ignored += 1;
            return Ok(None);
        }
        let raw = match self.layout.decode(frame) {
            Ok(r) => r,
            Err(e) => {
                self.tracker.stats.decode_errors += 1;
                return Err(e);
            }
        };
        match self.tracker.offer(raw.seq_raw, raw.counter_raw) {
            Accept::New { seq, .. }
                if self
                    .layout
                    .status
                    .as_ref()
                    .is_some_and(|s| raw.status & s.fault_mask != 0) =>
            {
                let mask = self
                    .layout
                    .status
                    .as_ref()
                    .map(|s| s.fault_mask)
                    .unwrap_or(0);
                Err(FrameError::GyroFault {
                    status: raw.status,
                    mask,
                    seq,
                })
            }
            Accept::New { seq, counts, .. } => {
                let t = self.clock.time_of(seq, host_s);
                // Whole turns of the sequence number probably lost (see SampleClock): counted,
                // never guessed at.
                if self.clock.lost_a_turn(t, host_s) {
                    self.tracker.stats.possible_lost_wraps += 1;
                }
                Ok(Some(RlgSample {
                    seq,
                    timestamp_s: t,
                    counter_raw: raw.counter_raw,
                    counts,
                    latched_angle_deg: raw.latched_angle_deg,
                    status: raw.status,
                }))
            }
            Accept::Duplicate | Accept::OutOfOrder => Ok(None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::file::{AngleField, CounterField, SequenceField, StatusField};
    use proptest::prelude::*;

    #[test]
    fn decode_default_layout_example() {
        let l = FrameLayout::default_virtual();
        // counter 0x1234 LE, seq 7, status 0x01, angle 0x40000000 LE = 90°.
        let f = CanFrame::new(0x101, false, &[0x34, 0x12, 7, 1, 0, 0, 0, 0x40]).unwrap();
        let r = l.decode(&f).unwrap();
        assert_eq!(r.counter_raw, 0x1234);
        assert_eq!(r.seq_raw, 7);
        assert_eq!(r.status, 1);
        assert!((r.latched_angle_deg.unwrap() - 90.0).abs() < 1e-9);
        let short = CanFrame::new(0x101, false, &[1, 2, 3]).unwrap();
        assert!(matches!(
            l.decode(&short),
            Err(FrameError::TooShort { need: 8, .. })
        ));
    }

    /// Times come from the sequence number: a burst read at one host instant, host jitter
    /// and a stall all give the exact period grid; a lost frame gives a step of two periods;
    /// only a host gap longer than half the sequence range is flagged (wraps may be lost).
    #[test]
    fn sample_times_are_on_the_rlg_clock() {
        let l = FrameLayout::default_virtual(); // 8-bit sequence: 256 × 1 ms range
        let mut d = RlgDecoder::new(l.clone(), 0.001);
        let mut times = Vec::new();
        let push = |d: &mut RlgDecoder, seq: u64, host_s: f64| {
            let f = l.encode(seq * 39, seq, 0x01, 0.0);
            d.push(&f, host_s).unwrap().map(|s| s.timestamp_s)
        };
        // Anchored once, at the first frame's receive time.
        times.push(push(&mut d, 0, 10.000_417).unwrap());
        // Ten frames in one burst, all received at the same instant.
        for seq in 1..=10 {
            times.push(push(&mut d, seq, 10.011).unwrap());
        }
        // Jitter of a few ms either way.
        for (seq, late) in
            (11..=20).zip([0.004, 0.0, 0.0058, 0.0015, 0.0, 0.003, 0.0, 0.0, 0.005, 0.0])
        {
            times.push(push(&mut d, seq, 10.000_417 + seq as f64 * 0.001 + late).unwrap());
        }
        for (k, t) in times.iter().enumerate() {
            let want = ((10.000_417 + k as f64 * 0.001) * 1e9).round() / 1e9;
            assert_eq!(*t, want, "sample {k}");
        }
        // Frame 21 lost: 22 lands two periods after 20.
        let t22 = push(&mut d, 22, 10.1).unwrap();
        assert_eq!(t22, ((10.000_417 + 22.0 * 0.001) * 1e9_f64).round() / 1e9);
        assert_eq!(d.stats().dropped, 1);
        assert_eq!(d.stats().possible_lost_wraps, 0);
        // A duplicate is discarded, never given the same time.
        assert_eq!(push(&mut d, 22, 10.1), None);
        assert_eq!(d.stats().possible_lost_wraps, 0);
    }

    /// A host stall (frames delayed, then read in one burst) is not a lost turn of the 8-bit
    /// sequence, even one of 3.9 s that holds back a whole 2-s window of the latency floor (a
    /// loaded 2-core VM stalled pty delivery that long, 2026-12-18); 256 frames really lost
    /// (the sequence looks gapless) are, before or after such a stall.
    #[test]
    fn lost_sequence_turns_are_told_from_host_stalls() {
        let l = FrameLayout::default_virtual();
        let run = |stall_s: f64, lose_turn_at: Option<u64>| {
            let mut d = RlgDecoder::new(l.clone(), 0.001);
            let mut seq = 0u64; // the true sample number
            for k in 0..14_000u64 {
                let t_true = k as f64 * 0.001;
                // Latency 0.5 ms; a stall from 3.0 s delivers everything at its end.
                let host = if (3.0..3.0 + stall_s).contains(&t_true) {
                    3.0 + stall_s
                } else {
                    t_true + 0.0005
                };
                if lose_turn_at.is_some_and(|at| (at..at + 256).contains(&k)) {
                    seq += 1;
                    continue;
                }
                d.push(&l.encode(seq * 39, seq, 0x01, 0.0), host).unwrap();
                seq += 1;
            }
            d.stats().possible_lost_wraps
        };
        for stall_s in [0.9, 2.5, 3.9] {
            assert_eq!(
                run(stall_s, None),
                0,
                "a stall of {stall_s} s is not data loss"
            );
            for at in [1000, 8000] {
                assert_eq!(
                    run(stall_s, Some(at)),
                    1,
                    "a turn lost at sample {at} is flagged once (stall {stall_s} s)"
                );
            }
        }
    }

    #[test]
    fn fault_bits_are_a_device_fault() {
        let l = FrameLayout::default_virtual(); // fault_mask 0xF0
        let mut d = RlgDecoder::new(l.clone(), 0.001);
        assert!(d.push(&l.encode(1, 0, 0x01, 0.0), 0.0).unwrap().is_some());
        let e = d.push(&l.encode(2, 1, 0x21, 0.0), 0.001).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::DeviceFault);
        assert!(e.to_string().contains("0x21"), "{e}");
    }

    #[test]
    fn big_endian_signed_counter_wraps_at_wrap_bits() {
        let l = FrameLayout {
            can_id: 0x1ABCDE,
            extended: true,
            counter: CounterField {
                offset_byte: 1,
                width_bytes: 3,
                endian: Endian::Big,
                signed: true,
                wrap_bits: Some(20),
            },
            sequence: SequenceField {
                offset_byte: 0,
                width_bytes: 1,
                endian: Endian::Big,
            },
            status: Some(StatusField {
                offset_byte: 4,
                fault_mask: 0x80,
            }),
            latched_angle: None,
        };
        l.validate().unwrap();
        let mut d = RlgDecoder::new(l.clone(), 0.001);
        let a = d
            .push(&l.encode(0xF_FFFE, 0, 0, 0.0), 0.0)
            .unwrap()
            .unwrap();
        let b = d
            .push(&l.encode(0x0_0003, 1, 0, 0.0), 0.001)
            .unwrap()
            .unwrap();
        assert_eq!(a.counts, 0);
        assert_eq!(b.counts, 5);
        assert_eq!(b.counter_raw, 3);
        // A frame of another id is ignored.
        let other = CanFrame::new(0x1ABCDF, true, &[0; 5]).unwrap();
        assert_eq!(d.push(&other, 0.0).unwrap(), None);
        assert_eq!(d.stats().ignored, 1);
    }

    fn arb_layout() -> impl Strategy<Value = FrameLayout> {
        // A permutation of field slots in 8 bytes: counter (1..=4), seq (1..=2), status (1), angle (0 or 2..=4).
        (
            1u8..=4,
            1u8..=2,
            any::<bool>(),
            prop_oneof![Just(0u8), 2u8..=4],
            any::<bool>(),
            any::<bool>(),
            2u32..=32,
        )
            .prop_filter_map("fits", |(cw, sw, st, aw, be, ext, wb)| {
                let total = cw + sw + u8::from(st) + aw;
                if total > 8 || wb > u32::from(cw) * 8 {
                    return None;
                }
                let e = if be { Endian::Big } else { Endian::Little };
                let mut off = 0u8;
                let counter = CounterField {
                    offset_byte: off,
                    width_bytes: cw,
                    endian: e,
                    signed: false,
                    wrap_bits: Some(wb),
                };
                off += cw;
                let sequence = SequenceField {
                    offset_byte: off,
                    width_bytes: sw,
                    endian: e,
                };
                off += sw;
                let status = if st {
                    let s = StatusField {
                        offset_byte: off,
                        fault_mask: 0,
                    };
                    off += 1;
                    Some(s)
                } else {
                    None
                };
                let latched_angle = if aw > 0 {
                    Some(AngleField {
                        offset_byte: off,
                        width_bytes: aw,
                        endian: e,
                        scale_deg_per_lsb: 360.0 / (1u64 << (8 * u32::from(aw))) as f64,
                    })
                } else {
                    None
                };
                Some(FrameLayout {
                    can_id: if ext { 0x1234567 } else { 0x123 },
                    extended: ext,
                    counter,
                    sequence,
                    status,
                    latched_angle,
                })
            })
    }

    proptest! {
        /// encode → decode is the identity on masked fields, for any valid layout.
        #[test]
        fn encode_decode_roundtrip(l in arb_layout(), c in any::<u64>(), s in any::<u64>(), st in any::<u8>(), a in 0.0f64..360.0) {
            prop_assert!(l.validate().is_ok());
            let f = l.encode(c, s, st, a);
            let r = l.decode(&f).unwrap();
            prop_assert_eq!(r.counter_raw, c & mask(l.counter_bits()));
            prop_assert_eq!(r.seq_raw, s & mask(l.sequence_bits()));
            if l.status.is_some() { prop_assert_eq!(r.status, st); }
            if let (Some(af), Some(ra)) = (&l.latched_angle, r.latched_angle_deg) {
                let d = (ra - a).abs();
                prop_assert!(d.min(360.0 - d) <= af.scale_deg_per_lsb);
            }
        }

        /// Decoding arbitrary frames never panics.
        #[test]
        fn decode_arbitrary_never_panics(l in arb_layout(), data in proptest::collection::vec(any::<u8>(), 0..=8), rtr in any::<bool>()) {
            let mut f = CanFrame::new(l.can_id, l.extended, &data).unwrap();
            f.rtr = rtr;
            let mut d = RlgDecoder::new(l, 0.001);
            let _ = d.push(&f, 0.0);
        }
    }
}
