//! The candump `-L` log of the raw RLG frames: one line per frame, `(t.tttttt) iface ID#DATA`,
//! timestamps in whole microseconds. Writing ([`candump_line`], [`candump_tap`]) is plain text
//! and works everywhere; reading ([`read_candump`]) uses socketcan's parser and is Linux only.

#[cfg(target_os = "linux")]
use super::ReplayError;
use crate::device::rlg::can_frame::CanFrame;
#[cfg(target_os = "linux")]
use std::io::BufRead;
use std::io::Write;
use std::sync::{Arc, Mutex};

/// One candump `-L` line for a frame at `t_s` (quantised to µs) on `iface`.
pub fn candump_line(t_s: f64, iface: &str, f: &CanFrame) -> String {
    use std::fmt::Write as _;
    let t_us = (t_s * 1e6).round().max(0.0) as u64;
    let mut s = format!("({}.{:06}) {iface} ", t_us / 1_000_000, t_us % 1_000_000);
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

/// A frame tap writing a candump log into `w` (errors are counted, not fatal).
pub fn candump_tap<W: Write + Send + 'static>(
    w: W,
    iface: &str,
) -> (crate::device::rlg::can_frame::FrameTap, Arc<Mutex<u64>>) {
    let errors = Arc::new(Mutex::new(0u64));
    let e2 = errors.clone();
    let iface = iface.to_string();
    let mut w = std::io::BufWriter::new(w);
    let tap = Box::new(move |t: f64, f: &CanFrame| {
        if writeln!(w, "{}", candump_line(t, &iface, f))
            .and_then(|()| w.flush())
            .is_err()
        {
            *e2.lock().unwrap_or_else(|p| p.into_inner()) += 1;
        }
    });
    (tap, errors)
}

/// Read a candump `-L` log (with socketcan's `dump::Reader`, hence Linux only): (t_us, frame) per line; error and CAN FD frames are skipped.
#[cfg(target_os = "linux")]
pub fn read_candump<R: BufRead>(r: R, path: &str) -> Result<Vec<(u64, CanFrame)>, ReplayError> {
    use socketcan::dump::Reader;
    use socketcan::CanAnyFrame;
    let mut rd = Reader::from_reader(r);
    let mut out = Vec::new();
    let mut line = 0usize;
    loop {
        line += 1;
        match rd.next_record() {
            Ok(None) => return Ok(out),
            Ok(Some(rec)) => {
                let f = match &rec.frame {
                    CanAnyFrame::Normal(f) => crate::device::rlg::socketcan::convert(f),
                    CanAnyFrame::Remote(f) => crate::device::rlg::socketcan::convert(f),
                    CanAnyFrame::Error(_) | CanAnyFrame::Fd(_) => None,
                };
                if let Some(f) = f {
                    out.push((rec.t_us, f));
                }
            }
            Err(e) => {
                return Err(ReplayError::Parse {
                    path: path.into(),
                    line,
                    message: e.to_string(),
                })
            }
        }
    }
}

#[cfg(test)]
#[cfg(target_os = "linux")]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn candump_line_roundtrips_through_socketcan_reader() {
        let frames = [
            CanFrame::new(0x101, false, &[0x34, 0x12, 7, 1, 0, 0, 0, 0x40]).unwrap(),
            CanFrame::new(0x1ABCDEF0, true, &[]).unwrap(),
        ];
        let text: String = frames
            .iter()
            .enumerate()
            .map(|(i, f)| candump_line(1.000001 + i as f64, "can0", f) + "\n")
            .collect();
        let back = read_candump(text.as_bytes(), "mem").unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].0, 1_000_001);
        assert_eq!(back[0].1, frames[0]);
        assert_eq!(back[1].1, frames[1]);
        assert!(read_candump("(1.5) can0 101#00\n".as_bytes(), "mem").is_err());
    }

    proptest! {
        #[test]
        fn candump_parser_never_panics(s in "\\PC{0,120}") {
            let _ = read_candump(s.as_bytes(), "mem");
        }

        #[test]
        fn candump_like_lines_never_panic(t in "[0-9.()]{0,20}", id in "[0-9A-Fa-f]{0,9}", d in "[0-9A-FR#.a-f]{0,20}") {
            let line = format!("{t} can0 {id}#{d}\n");
            let _ = read_candump(line.as_bytes(), "mem");
        }
    }
}
