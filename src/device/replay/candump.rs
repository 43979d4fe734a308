//! The candump `-L` log of the raw RLG frames, as can-utils' `candump -L` writes it: one line
//! per frame, `(1700000000.123456) can0 101#0102030405060708`: the time stamp in seconds since
//! the Unix epoch with exactly six decimals (whole microseconds), the interface, the frame.
//! `log2asc`, `asc2log`, `canplayer` and python-can read it.
//!
//! Writing ([`candump_line`], [`candump_tap`]): a frame tap gets each frame with its time in
//! seconds since the source was connected (host receive time); the log gets epoch time =
//! host wall time at connect + that. The wall time at connect is taken once, at the first
//! frame, as the wall clock then less that frame's time since connect (an [`EpochAnchor`]),
//! so the log's spacing is exactly the source's and its epoch is the host clock's.
//!
//! Reading ([`read_candump`], [`parse_candump_line`], [`scan_candump_file`]) is plain text
//! and works on any OS. Classic data and remote frames are returned; CAN FD (`ID##…`) and
//! error frames (identifier with the error flag 0x20000000) are skipped; a trailing `R`/`T`
//! direction flag (as `asc2log` writes) and a `_D` raw-DLC suffix are accepted. Anything else
//! is an error naming the line.

use super::ReplayError;
use crate::device::file::FrameLayout;
use crate::device::rlg::can_frame::{quantize_us, CanFrame, FrameTap};
use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::sync::{Arc, Mutex, OnceLock};

/// Microseconds per second.
const US: u64 = 1_000_000;
/// Error-frame flag in a candump identifier (can-utils' `CAN_ERR_FLAG`).
const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// One candump `-L` line for a frame at `t_us` µs since the epoch, on `iface`.
pub fn candump_line(t_us: u64, iface: &str, f: &CanFrame) -> String {
    use std::fmt::Write as _;
    let mut s = format!("({}.{:06}) {iface} ", t_us / US, t_us % US);
    if f.extended {
        let _ = write!(s, "{:08X}#", f.id);
    } else {
        let _ = write!(s, "{:03X}#", f.id);
    }
    if f.rtr {
        s.push('R');
        if f.len > 0 {
            let _ = write!(s, "{}", f.len.min(8));
        }
    } else {
        for b in f.payload() {
            let _ = write!(s, "{b:02X}");
        }
    }
    s
}

/// The host wall time, µs since the epoch, at which a source was connected: set once (by the
/// first frame a [`candump_tap_anchored`] sees), shared by clones.
#[derive(Debug, Clone, Default)]
pub struct EpochAnchor(Arc<OnceLock<u64>>);

impl EpochAnchor {
    pub fn new() -> Self {
        Self::default()
    }

    /// µs since the epoch at connect, once a frame has been logged.
    pub fn epoch_us(&self) -> Option<u64> {
        self.0.get().copied()
    }

    /// The anchor, taken now from a frame `t_us` µs after connect if not yet set.
    fn get_or_anchor(&self, t_us: u64) -> u64 {
        *self.0.get_or_init(|| wall_clock_us().saturating_sub(t_us))
    }
}

/// The host wall clock, µs since the epoch (0 if the clock is set before 1970).
fn wall_clock_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}

/// Whole microseconds of a time since connect, s (negative and non-finite times give 0).
fn to_us(t_s: f64) -> u64 {
    let us = (quantize_us(t_s) * 1e6).round();
    if us.is_finite() && us > 0.0 {
        us as u64
    } else {
        0
    }
}

/// Frames written between two flushes of a candump tap.
const FLUSH_EVERY: u32 = 250;

/// A frame tap writing a candump `-L` log into `w`, epoch anchored at the first frame (see the
/// module doc). Write errors are counted, not fatal.
pub fn candump_tap<W: Write + Send + 'static>(w: W, iface: &str) -> (FrameTap, Arc<Mutex<u64>>) {
    candump_tap_anchored(w, iface, EpochAnchor::new())
}

/// [`candump_tap`] with a given anchor: share one between the logs of one connection, or keep
/// a clone to learn the epoch of connect (and replay the log on the same time base with
/// [`ReplayRlg::with_time_origin_us`](super::ReplayRlg::with_time_origin_us)).
pub fn candump_tap_anchored<W: Write + Send + 'static>(
    w: W,
    iface: &str,
    anchor: EpochAnchor,
) -> (FrameTap, Arc<Mutex<u64>>) {
    let errors = Arc::new(Mutex::new(0u64));
    let e2 = errors.clone();
    let iface = iface.to_string();
    let mut w = std::io::BufWriter::new(w);
    let mut unflushed = 0u32;
    let tap = Box::new(move |t_s: f64, f: &CanFrame| {
        let t_us = to_us(t_s);
        let epoch_us = anchor.get_or_anchor(t_us).saturating_add(t_us);
        // Handed to the OS every FLUSH_EVERY frames (a quarter second at 1 kHz) and when the
        // tap is dropped: a write per frame costs a system call each on a busy host.
        unflushed += 1;
        if writeln!(w, "{}", candump_line(epoch_us, &iface, f))
            .and_then(|()| {
                if unflushed >= FLUSH_EVERY {
                    unflushed = 0;
                    w.flush()
                } else {
                    Ok(())
                }
            })
            .is_err()
        {
            *e2.lock().unwrap_or_else(|p| p.into_inner()) += 1;
        }
    });
    (tap, errors)
}

/// Parse one line of a candump `-L` log: `Ok(Some((t_us, frame)))` for a classic data or
/// remote frame, `Ok(None)` for a blank line, a CAN FD or an error frame; `Err` says what is
/// wrong with the line.
pub fn parse_candump_line(line: &str) -> Result<Option<(u64, CanFrame)>, String> {
    let line = line.trim_end_matches(['\r', '\n']);
    if line.trim().is_empty() {
        return Ok(None);
    }
    let mut it = line.split_whitespace();
    let stamp = it.next().unwrap_or("");
    let t_us = parse_stamp(stamp)?;
    let _iface = it.next().ok_or(
        "no interface after the time stamp (expected `(SECONDS.MICROSECONDS) can0 ID#DATA`)",
    )?;
    let frame = it
        .next()
        .ok_or("no frame after the interface (expected `ID#DATA`)")?;
    match it.next() {
        None | Some("R" | "T") => {}
        Some(x) => {
            return Err(format!(
                "unexpected `{x}` after the frame (only a direction flag R or T may follow)"
            ))
        }
    }
    if let Some(x) = it.next() {
        return Err(format!("unexpected `{x}` at the end of the line"));
    }
    Ok(parse_frame(frame)?.map(|f| (t_us, f)))
}

/// `(SECONDS.MICROSECONDS)` → µs since the epoch.
fn parse_stamp(s: &str) -> Result<u64, String> {
    let bad = || {
        format!("time stamp `{s}` is not `(SECONDS.MICROSECONDS)` with six decimals, as candump -L writes it")
    };
    let inner = s
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or_else(bad)?;
    let (sec, frac) = inner.split_once('.').ok_or_else(bad)?;
    let digits = |d: &str| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit());
    if !digits(sec) || !digits(frac) || frac.len() != 6 || sec.len() > 12 {
        return Err(bad());
    }
    let sec: u64 = sec.parse().map_err(|_| bad())?;
    let frac: u64 = frac.parse().map_err(|_| bad())?;
    sec.checked_mul(US)
        .and_then(|v| v.checked_add(frac))
        .ok_or_else(bad)
}

/// `ID#DATA`, `ID#R[len]`, `ID##…` (CAN FD: skipped).
fn parse_frame(s: &str) -> Result<Option<CanFrame>, String> {
    let (id_text, rest) = s
        .split_once('#')
        .ok_or_else(|| format!("frame `{s}` is not `ID#DATA`"))?;
    if rest.starts_with('#') {
        return Ok(None); // CAN FD
    }
    let hex = |d: &str| !d.is_empty() && d.bytes().all(|b| b.is_ascii_hexdigit());
    if !hex(id_text) {
        return Err(format!("identifier `{id_text}` is not hexadecimal"));
    }
    let extended = match id_text.len() {
        3 => false,
        8 => true,
        n => {
            return Err(format!(
                "identifier `{id_text}` has {n} digits; candump writes 3 (11-bit) or 8 (29-bit)"
            ))
        }
    };
    let id =
        u32::from_str_radix(id_text, 16).map_err(|e| format!("identifier `{id_text}`: {e}"))?;
    if extended && id & CAN_ERR_FLAG != 0 {
        return Ok(None); // error frame
    }
    let max = if extended { 0x1FFF_FFFF } else { 0x7FF };
    if id > max {
        return Err(format!(
            "identifier {id:#X} does not fit a {} identifier",
            if extended { "29-bit" } else { "11-bit" }
        ));
    }
    if let Some(r) = rest.strip_prefix('R') {
        let r = r.split_once('_').map_or(r, |(len, _dlc)| len);
        let len = match r {
            "" => 0,
            d => match d.parse::<u8>() {
                Ok(n) if n <= 8 && d.len() == 1 => n,
                _ => return Err(format!("remote frame length `{d}` is not 0..=8")),
            },
        };
        let mut f = CanFrame::new(id, extended, &[])
            .ok_or_else(|| format!("identifier {id:#X} does not make a CAN frame"))?;
        f.rtr = true;
        f.len = len;
        return Ok(Some(f));
    }
    // Data: pairs of hex digits, optionally separated by '.', optionally `_D` (raw DLC 9..F of
    // an 8-byte frame).
    let (data_text, dlc) = match rest.split_once('_') {
        Some((d, dlc)) => (d, Some(dlc)),
        None => (rest, None),
    };
    let compact: String = data_text.chars().filter(|&c| c != '.').collect();
    if !compact.is_empty() && !hex(&compact) {
        return Err(format!("data `{data_text}` is not hexadecimal bytes"));
    }
    if !compact.len().is_multiple_of(2) {
        return Err(format!(
            "data `{data_text}` has an odd number of hex digits"
        ));
    }
    if compact.len() > 16 {
        return Err(format!(
            "data `{data_text}` has {} bytes; a classic CAN frame has at most 8",
            compact.len() / 2
        ));
    }
    if let Some(d) = dlc {
        let ok = d.len() == 1 && u8::from_str_radix(d, 16).is_ok_and(|v| v > 8);
        if !ok || compact.len() != 16 {
            return Err(format!("`_{d}` is not a raw DLC 9..F after 8 data bytes"));
        }
    }
    let data: Vec<u8> = (0..compact.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&compact[i..i + 2], 16).unwrap_or(0))
        .collect();
    CanFrame::new(id, extended, &data)
        .map(Some)
        .ok_or_else(|| format!("`{s}` does not make a CAN frame"))
}

/// Read a candump `-L` log: `(t_us, frame)` per frame line (µs since the epoch), in file order.
/// `path` names the log in errors; a line that is not UTF-8 or not a candump line is an error
/// at its line.
pub fn read_candump<R: BufRead>(r: R, path: &str) -> Result<Vec<(u64, CanFrame)>, ReplayError> {
    let mut out = Vec::new();
    for_each_frame(r, path, |t, f| out.push((t, f)))?;
    Ok(out)
}

/// Call `each` for every frame of a candump log.
fn for_each_frame<R: BufRead>(
    mut r: R,
    path: &str,
    mut each: impl FnMut(u64, CanFrame),
) -> Result<(), ReplayError> {
    let mut buf = Vec::new();
    let mut line = 0usize;
    loop {
        buf.clear();
        let n = r.read_until(b'\n', &mut buf).map_err(|e| ReplayError::Io {
            path: path.into(),
            message: e.to_string(),
        })?;
        if n == 0 {
            return Ok(());
        }
        line += 1;
        let text = std::str::from_utf8(&buf).map_err(|e| ReplayError::Parse {
            path: path.into(),
            line,
            message: format!(
                "not UTF-8 (byte {} of the line); not a candump -L log?",
                e.valid_up_to() + 1
            ),
        })?;
        match parse_candump_line(text) {
            Ok(Some((t, f))) => each(t, f),
            Ok(None) => {}
            Err(message) => {
                return Err(ReplayError::Parse {
                    path: path.into(),
                    line,
                    message,
                })
            }
        }
    }
}

/// What [`scan_candump_file`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CandumpScan {
    /// Frames read (data and remote).
    pub frames: u64,
    /// Frames per (identifier, extended).
    pub per_id: BTreeMap<(u32, bool), u64>,
}

impl CandumpScan {
    /// Frames a layout would take (its identifier).
    pub fn matching(&self, layout: &FrameLayout) -> u64 {
        self.per_id
            .get(&(layout.can_id, layout.extended))
            .copied()
            .unwrap_or(0)
    }

    /// The identifiers seen, with their frame counts (at most 8 listed).
    pub fn ids_summary(&self) -> String {
        let mut v: Vec<String> = self
            .per_id
            .iter()
            .take(8)
            .map(|(&(id, ext), n)| {
                format!("{id:#X}{} ({n} frames)", if ext { " extended" } else { "" })
            })
            .collect();
        if self.per_id.len() > 8 {
            v.push(format!("… {} more", self.per_id.len() - 8));
        }
        v.join(", ")
    }
}

/// Check a candump log line by line without keeping its frames.
pub fn scan_candump_file(path: &std::path::Path) -> Result<CandumpScan, ReplayError> {
    let p = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|e| ReplayError::Io {
        path: p.clone(),
        message: e.to_string(),
    })?;
    let mut scan = CandumpScan::default();
    for_each_frame(std::io::BufReader::new(f), &p, |_, f| {
        scan.frames += 1;
        *scan.per_id.entry((f.id, f.extended)).or_default() += 1;
    })?;
    Ok(scan)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn candump_line_roundtrips_through_the_reader() {
        let mut rtr = CanFrame::new(0x7FF, false, &[]).unwrap();
        rtr.rtr = true;
        rtr.len = 4;
        let frames = [
            CanFrame::new(0x101, false, &[0x34, 0x12, 7, 1, 0, 0, 0, 0x40]).unwrap(),
            CanFrame::new(0x1ABCDEF0, true, &[]).unwrap(),
            rtr,
        ];
        let text: String = frames
            .iter()
            .enumerate()
            .map(|(i, f)| candump_line(1_700_000_000_000_001 + i as u64 * US, "can0", f) + "\n")
            .collect();
        assert!(
            text.starts_with("(1700000000.000001) can0 101#3412070100000040\n"),
            "{text}"
        );
        let back = read_candump(text.as_bytes(), "mem").unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(back[0], (1_700_000_000_000_001, frames[0]));
        assert_eq!(back[1].1, frames[1]);
        assert_eq!(back[2].1, frames[2]);
    }

    #[test]
    fn reader_accepts_what_can_utils_write_and_skips_fd_and_error_frames() {
        let text = "(1700000000.100000) can0 101#0102 R\n\
                    (1700000000.200000) vcan1 18FF5010#DE.AD.BE.EF T\n\
                    (1700000000.300000) can0 123##1AABB\n\
                    (1700000000.400000) can0 20000004#0000000000000000\n\
                    \n\
                    (1700000000.500000) can0 101#1122334455667788_C\n";
        let back = read_candump(text.as_bytes(), "mem").unwrap();
        assert_eq!(back.len(), 3, "{back:?}");
        assert_eq!(back[0].0, 1_700_000_000_100_000);
        assert_eq!(
            back[1].1,
            CanFrame::new(0x18FF5010, true, &[0xDE, 0xAD, 0xBE, 0xEF]).unwrap()
        );
        assert_eq!(back[2].1.payload().len(), 8);
    }

    #[test]
    fn bad_lines_are_errors_at_their_line() {
        for (bad, what) in [
            ("(1.5) can0 101#00", "six decimals"),
            ("1700000000.000000 can0 101#00", "SECONDS.MICROSECONDS"),
            ("(1700000000.000000) can0", "no frame"),
            (
                "(1700000000.000000) can0 1011#00",
                "3 (11-bit) or 8 (29-bit)",
            ),
            ("(1700000000.000000) can0 800#00", "11-bit"),
            ("(1700000000.000000) can0 101#0", "odd number"),
            (
                "(1700000000.000000) can0 101#001122334455667788",
                "at most 8",
            ),
            ("(1700000000.000000) can0 101#zz", "not hexadecimal"),
            ("(1700000000.000000) can0 101#00 X", "direction flag"),
        ] {
            let text = format!("(1700000000.000000) can0 101#00\n{bad}\n");
            match read_candump(text.as_bytes(), "log") {
                Err(ReplayError::Parse {
                    path,
                    line,
                    message,
                }) => {
                    assert_eq!((path.as_str(), line), ("log", 2), "{bad}");
                    assert!(message.contains(what), "{bad}: {message}");
                }
                other => panic!("{bad}: {other:?}"),
            }
        }
        let e = read_candump(&b"(1700000000.000000) can0 101#\xff\n"[..], "log").unwrap_err();
        assert!(e.to_string().contains("log:1: not UTF-8"), "{e}");
    }

    #[test]
    fn tap_writes_epoch_time_at_the_source_spacing() {
        #[derive(Clone, Default)]
        struct Buf(Arc<Mutex<Vec<u8>>>);
        impl Write for Buf {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.0.lock().unwrap().extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let buf = Buf::default();
        let anchor = EpochAnchor::new();
        let before = wall_clock_us();
        let (mut tap, errors) = candump_tap_anchored(buf.clone(), "can0", anchor.clone());
        let f = CanFrame::new(0x101, false, &[1, 2]).unwrap();
        tap(0.25, &f);
        tap(0.250001, &f);
        tap(1.75, &f);
        drop(tap);
        let after = wall_clock_us();
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        let back = read_candump(text.as_bytes(), "mem").unwrap();
        let e = anchor.epoch_us().unwrap();
        assert!(
            e + 250_000 >= before && e + 250_000 <= after,
            "{e} {before} {after}"
        );
        let t: Vec<u64> = back.iter().map(|(t, _)| t - e).collect();
        assert_eq!(t, [250_000, 250_001, 1_750_000]);
        assert_eq!(*errors.lock().unwrap(), 0);
    }

    proptest! {
        #[test]
        fn candump_parser_never_panics(s in "\\PC{0,120}") {
            let _ = read_candump(s.as_bytes(), "mem");
        }

        #[test]
        fn candump_like_lines_never_panic(t in "[0-9.()]{0,20}", id in "[0-9A-Fa-f]{0,9}", d in "[0-9A-FR#._a-f]{0,20}") {
            let line = format!("{t} can0 {id}#{d}\n");
            let _ = read_candump(line.as_bytes(), "mem");
        }

        #[test]
        fn written_lines_read_back(t in 0u64..4_000_000_000_000_000, id in 0u32..0x800, ext in any::<bool>(), data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let id = if ext { id * 0x3FFF } else { id };
            let f = CanFrame::new(id, ext, &data).unwrap();
            let line = candump_line(t, "can0", &f);
            prop_assert_eq!(parse_candump_line(&line).unwrap(), Some((t, f)));
        }
    }
}
