//! Lawicel SLCAN: the ASCII CAN protocol of USB-CAN dongles, over a serial port.
//!
//! Lines end with `\r`; the device answers a good command with an empty line and a bad one
//! with BEL (`\x07`). Frames: `tIIILDD…` (11-bit), `TIIIIIIIILDD…` (29-bit), `rIIIL`/`RIIIIIIIIL`
//! (remote), optionally followed by a 4-hex-digit millisecond timestamp. Commands used here:
//! `C` close, `S0`…`S8` bit rate, `O` open, `V` version, `N` serial number.

use super::counter::StreamStats;
use crate::device::awake_timeout::within_awake;
use crate::device::file::{FrameLayout, RlgConfig, SlcanConfig};
use crate::device::rlg::can_frame::{CanFrame, RlgDecoder};
use crate::device::{BoxError, DeviceError, ErrorKind, Identity, RlgSample, RlgSource, SyncMode};
use async_trait::async_trait;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::time::Instant;

/// Longest line accepted; longer input is garbage and is dropped up to the next `\r`.
pub(crate) const MAX_LINE: usize = 64;
const BEL: u8 = 0x07;

/// One token from the device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Incoming {
    /// A received frame, with the device timestamp (ms, 0..60000) when present.
    Frame(CanFrame, Option<u16>),
    /// Empty line: the last command succeeded.
    Ack,
    /// BEL: the last command failed.
    Nack,
    /// `z`/`Z`: a transmit succeeded.
    TransmitAck,
    /// `Vhhss` version answer.
    Version(String),
    /// `Nxxxx` serial-number answer.
    Serial(String),
}

/// A command sent to the device (parsed by the virtual dongle).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Command {
    Open,
    Close,
    Bitrate(u8),
    Version,
    Serial,
    Timestamps(bool),
    Transmit(CanFrame),
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SlcanError {
    #[error("SLCAN: malformed line {0:?}")]
    Malformed(String),
    #[error("SLCAN: line longer than {MAX_LINE} characters")]
    TooLong,
    #[error("SLCAN: device refused `{0}` (BEL)")]
    Refused(String),
    #[error("SLCAN: no answer to `{0}` within {1:?}")]
    Timeout(String, Duration),
    /// Silence for `limit` of awake time (see `device::awake_timeout`); `wall` is the wall
    /// time waited for the sample (longer when this process was starved of the CPU).
    #[error("SLCAN: no frame within {limit:?} (awake; {wall:.1?} of wall time)")]
    NoFrame { limit: Duration, wall: Duration },
    /// The line was busy but carried nothing the RLG decoder could use (frames of other ids,
    /// repeated or late frames, undecodable lines), for longer than 4× the receive timeout.
    #[error("SLCAN: {lines} lines in {wall:?} but no new sample of the RLG ({ignored} of other ids, {repeated} repeated or late, {undecodable} undecodable)")]
    NoUsableFrame {
        wall: Duration,
        lines: u64,
        ignored: u64,
        repeated: u64,
        undecodable: u64,
    },
    #[error("SLCAN: port closed")]
    Closed,
    #[error("SLCAN: I/O error on {path}: {message}")]
    Io { path: String, message: String },
    #[error("SLCAN frame: {0}")]
    Frame(#[from] crate::device::rlg::can_frame::FrameError),
    #[error("SLCAN: {0}")]
    Config(String),
}

impl DeviceError for SlcanError {
    fn kind(&self) -> ErrorKind {
        match self {
            SlcanError::Frame(e) => e.kind(),
            SlcanError::Malformed(_) | SlcanError::TooLong => ErrorKind::Protocol,
            SlcanError::Refused(_) => ErrorKind::DeviceFault,
            SlcanError::Timeout(..)
            | SlcanError::NoFrame { .. }
            | SlcanError::NoUsableFrame { .. } => ErrorKind::Timeout,
            SlcanError::Closed | SlcanError::Io { .. } => ErrorKind::Disconnected,
            SlcanError::Config(_) => ErrorKind::Configuration,
        }
    }
}

fn hex_val(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

fn hex_num(s: &[u8]) -> Option<u32> {
    if s.is_empty() || s.len() > 8 {
        return None;
    }
    s.iter()
        .try_fold(0u32, |acc, &b| Some((acc << 4) | u32::from(hex_val(b)?)))
}

/// Parse a frame line (`t`, `T`, `r`, `R`), without the terminating `\r`.
pub(crate) fn parse_frame(line: &[u8]) -> Result<(CanFrame, Option<u16>), SlcanError> {
    let bad = || SlcanError::Malformed(String::from_utf8_lossy(line).into_owned());
    let (&kind, rest) = line.split_first().ok_or_else(bad)?;
    let (extended, rtr) = match kind {
        b't' => (false, false),
        b'T' => (true, false),
        b'r' => (false, true),
        b'R' => (true, true),
        _ => return Err(bad()),
    };
    let id_len = if extended { 8 } else { 3 };
    if rest.len() < id_len + 1 {
        return Err(bad());
    }
    let id = hex_num(&rest[..id_len]).ok_or_else(bad)?;
    if id > if extended { 0x1FFF_FFFF } else { 0x7FF } {
        return Err(bad());
    }
    let len = hex_val(rest[id_len]).filter(|&l| l <= 8).ok_or_else(bad)?;
    let mut body = &rest[id_len + 1..];
    let mut data = [0u8; 8];
    if !rtr {
        let n = usize::from(len) * 2;
        if body.len() < n {
            return Err(bad());
        }
        for (i, pair) in body[..n].chunks(2).enumerate() {
            data[i] =
                (hex_val(pair[0]).ok_or_else(bad)? << 4) | hex_val(pair[1]).ok_or_else(bad)?;
        }
        body = &body[n..];
    }
    let ts = match body.len() {
        0 => None,
        4 => Some(hex_num(body).ok_or_else(bad)? as u16),
        _ => return Err(bad()),
    };
    Ok((
        CanFrame {
            id,
            extended,
            rtr,
            len,
            data,
        },
        ts,
    ))
}

/// Parse one line (without `\r`) from the device.
pub fn parse_incoming(line: &[u8]) -> Result<Incoming, SlcanError> {
    if line.len() > MAX_LINE {
        return Err(SlcanError::TooLong);
    }
    match line.first() {
        None => Ok(Incoming::Ack),
        Some(b't' | b'T' | b'r' | b'R') => parse_frame(line).map(|(f, ts)| Incoming::Frame(f, ts)),
        Some(b'z' | b'Z') if line.len() == 1 => Ok(Incoming::TransmitAck),
        Some(b'V') if line.len() == 5 && line[1..].iter().all(|b| hex_val(*b).is_some()) => Ok(
            Incoming::Version(String::from_utf8_lossy(&line[1..]).into_owned()),
        ),
        Some(b'N') if line.len() == 5 && line[1..].iter().all(|b| b.is_ascii_alphanumeric()) => Ok(
            Incoming::Serial(String::from_utf8_lossy(&line[1..]).into_owned()),
        ),
        _ => Err(SlcanError::Malformed(
            String::from_utf8_lossy(line).into_owned(),
        )),
    }
}

/// Parse one command line (without `\r`) sent by the host.
pub(crate) fn parse_command(line: &[u8]) -> Result<Command, SlcanError> {
    let bad = || SlcanError::Malformed(String::from_utf8_lossy(line).into_owned());
    if line.len() > MAX_LINE {
        return Err(SlcanError::TooLong);
    }
    match line {
        b"O" => Ok(Command::Open),
        b"C" => Ok(Command::Close),
        b"V" => Ok(Command::Version),
        b"N" => Ok(Command::Serial),
        b"Z0" => Ok(Command::Timestamps(false)),
        b"Z1" => Ok(Command::Timestamps(true)),
        [b'S', d] if (b'0'..=b'8').contains(d) => Ok(Command::Bitrate(d - b'0')),
        [b't' | b'T' | b'r' | b'R', ..] => {
            let (f, ts) = parse_frame(line)?;
            if ts.is_some() {
                return Err(bad());
            }
            Ok(Command::Transmit(f))
        }
        _ => Err(bad()),
    }
}

/// Encode a frame as an SLCAN line including the `\r`.
pub fn encode_frame(f: &CanFrame, timestamp_ms: Option<u16>) -> String {
    use std::fmt::Write;
    let mut s = String::with_capacity(32);
    let kind = match (f.extended, f.rtr) {
        (false, false) => 't',
        (true, false) => 'T',
        (false, true) => 'r',
        (true, true) => 'R',
    };
    s.push(kind);
    let len = f.len.min(8);
    if f.extended {
        let _ = write!(s, "{:08X}{len:X}", f.id & 0x1FFF_FFFF);
    } else {
        let _ = write!(s, "{:03X}{len:X}", f.id & 0x7FF);
    }
    if !f.rtr {
        for b in &f.data[..usize::from(len)] {
            let _ = write!(s, "{b:02X}");
        }
    }
    if let Some(ts) = timestamp_ms {
        let _ = write!(s, "{:04X}", ts % 60000);
    }
    s.push('\r');
    s
}

/// Splits a byte stream into SLCAN lines: `\r` ends a line, BEL is a token of its own, `\n` is
/// ignored (some dongles send `\r\n`), and an over-long line is reported once then skipped.
#[derive(Debug, Default)]
pub struct LineSplitter {
    buf: Vec<u8>,
    overflow: bool,
}

/// A token out of the [`LineSplitter`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Token {
    Line(Vec<u8>),
    Bel,
    TooLong,
}

impl LineSplitter {
    /// Feed bytes; completed tokens are appended to `out`.
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<Token>) {
        for &b in bytes {
            match b {
                b'\r' => {
                    if self.overflow {
                        self.overflow = false;
                    } else {
                        out.push(Token::Line(std::mem::take(&mut self.buf)));
                    }
                    self.buf.clear();
                }
                BEL => {
                    self.buf.clear();
                    self.overflow = false;
                    out.push(Token::Bel);
                }
                b'\n' => {}
                _ => {
                    if self.overflow {
                        continue;
                    }
                    if self.buf.len() >= MAX_LINE {
                        self.overflow = true;
                        self.buf.clear();
                        out.push(Token::TooLong);
                    } else {
                        self.buf.push(b);
                    }
                }
            }
        }
    }
}

/// RLG over an SLCAN dongle. Generic over the byte stream so tests can use a pty pair.
pub struct SlcanRlg<S> {
    stream: Option<S>,
    endpoint: String,
    bitrate_code: u8,
    decoder: RlgDecoder,
    splitter: LineSplitter,
    pending: std::collections::VecDeque<Token>,
    receive_timeout: Duration,
    sync: SyncMode,
    t0: Instant,
    identity: Option<Identity>,
    opened: bool,
    opener: Option<Box<dyn Fn() -> Result<S, SlcanError> + Send>>,
}

impl SlcanRlg<tokio_serial::SerialStream> {
    /// An adapter that opens the serial port named in the device file on `connect`.
    pub fn from_config(rlg: &RlgConfig) -> Result<Self, SlcanError> {
        let cfg: &SlcanConfig = rlg
            .slcan
            .as_ref()
            .ok_or_else(|| SlcanError::Config("missing [rlg.slcan]".into()))?;
        let layout = rlg
            .frame
            .clone()
            .ok_or_else(|| SlcanError::Config("missing [rlg.frame]".into()))?;
        let path = cfg.path.clone();
        let baud = cfg.baud;
        let opener = move || {
            use tokio_serial::SerialPortBuilderExt;
            tokio_serial::new(&path, baud)
                .open_native_async()
                .map_err(|e| SlcanError::Io {
                    path: path.clone(),
                    message: e.to_string(),
                })
        };
        let mut me = Self::new(
            None,
            cfg.path.clone(),
            layout,
            1.0 / rlg.sample_rate_hz,
            cfg.bitrate_code,
            Duration::from_secs_f64(rlg.receive_timeout_s),
            rlg.sync,
        );
        me.opener = Some(Box::new(opener));
        Ok(me)
    }
}

impl<S: AsyncRead + AsyncWrite + Unpin + Send> SlcanRlg<S> {
    /// An adapter over an already open stream (e.g. one end of a pty pair), for an RLG
    /// sampling every `period_s` seconds.
    pub fn from_stream(
        stream: S,
        endpoint: impl Into<String>,
        layout: FrameLayout,
        period_s: f64,
        bitrate_code: u8,
        receive_timeout: Duration,
        sync: SyncMode,
    ) -> Self {
        Self::new(
            Some(stream),
            endpoint.into(),
            layout,
            period_s,
            bitrate_code,
            receive_timeout,
            sync,
        )
    }

    fn new(
        stream: Option<S>,
        endpoint: String,
        layout: FrameLayout,
        period_s: f64,
        bitrate_code: u8,
        receive_timeout: Duration,
        sync: SyncMode,
    ) -> Self {
        Self {
            stream,
            endpoint,
            bitrate_code,
            decoder: RlgDecoder::new(layout, period_s),
            splitter: LineSplitter::default(),
            pending: Default::default(),
            receive_timeout,
            sync,
            t0: Instant::now(),
            identity: None,
            opened: false,
            opener: None,
        }
    }

    /// The next token; `Ok(None)` after `receive_timeout` of silence counted in awake time
    /// (see [`within_awake`]: a stall of this process is not the device's silence), or once
    /// `hard_deadline` (wall time) has passed with bytes but no token wanted by the caller.
    async fn read_token(&mut self, hard_deadline: Instant) -> Result<Option<Token>, SlcanError> {
        loop {
            if let Some(t) = self.pending.pop_front() {
                return Ok(Some(t));
            }
            if Instant::now() >= hard_deadline {
                return Ok(None);
            }
            let stream = self.stream.as_mut().ok_or(SlcanError::Closed)?;
            let mut buf = [0u8; 512];
            let n = match within_awake(self.receive_timeout, stream.read(&mut buf)).await {
                Err(_) => return Ok(None),
                Ok(Ok(0)) => return Err(SlcanError::Closed),
                Ok(Ok(n)) => n,
                Ok(Err(e)) => {
                    return Err(SlcanError::Io {
                        path: self.endpoint.clone(),
                        message: e.to_string(),
                    })
                }
            };
            let mut out = Vec::new();
            self.splitter.push(&buf[..n], &mut out);
            self.pending.extend(out);
        }
    }

    async fn send(&mut self, line: &str) -> Result<(), SlcanError> {
        let stream = self.stream.as_mut().ok_or(SlcanError::Closed)?;
        let io = |e: std::io::Error| SlcanError::Io {
            path: String::new(),
            message: e.to_string(),
        };
        stream.write_all(line.as_bytes()).await.map_err(io)?;
        stream.write_all(b"\r").await.map_err(io)?;
        stream.flush().await.map_err(io)
    }

    /// Send a command and wait for its answer, skipping frames that stream in meanwhile.
    async fn command(
        &mut self,
        cmd: &str,
        want: fn(&Incoming) -> bool,
    ) -> Result<Incoming, SlcanError> {
        self.send(cmd).await?;
        let deadline = Instant::now() + self.receive_timeout * 4;
        loop {
            match self.read_token(deadline).await? {
                None => return Err(SlcanError::Timeout(cmd.into(), self.receive_timeout)),
                Some(Token::Bel) => return Err(SlcanError::Refused(cmd.into())),
                Some(Token::TooLong) => self.decoder.note_decode_error(),
                Some(Token::Line(l)) => match parse_incoming(&l) {
                    Ok(inc) if want(&inc) => return Ok(inc),
                    Ok(_) => {}
                    Err(_) => self.decoder.note_decode_error(),
                },
            }
        }
    }
}

#[async_trait]
impl<S: AsyncRead + AsyncWrite + Unpin + Send> RlgSource for SlcanRlg<S> {
    async fn connect(&mut self) -> Result<(), BoxError> {
        if self.opened {
            return Ok(());
        }
        if self.stream.is_none() {
            let open = self
                .opener
                .as_ref()
                .ok_or_else(|| SlcanError::Config("no port to open".into()))?;
            self.stream = Some(open()?);
        }
        // Close first (the dongle may be open from a previous run); its answer may be a BEL
        // if it was closed already, which is fine.
        let _ = self.command("C", |i| matches!(i, Incoming::Ack)).await;
        let code = self.bitrate_code;
        self.command(&format!("S{code}"), |i| matches!(i, Incoming::Ack))
            .await?;
        let v = match self
            .command("V", |i| matches!(i, Incoming::Version(_)))
            .await?
        {
            Incoming::Version(v) => v,
            _ => String::new(),
        };
        let n = match self
            .command("N", |i| matches!(i, Incoming::Serial(_)))
            .await
        {
            Ok(Incoming::Serial(n)) => n,
            _ => "unknown".into(),
        };
        self.command("O", |i| matches!(i, Incoming::Ack)).await?;
        self.identity = Some(Identity {
            adapter: "slcan".into(),
            endpoint: self.endpoint.clone(),
            description: format!("SLCAN version {v}, serial {n}"),
        });
        self.t0 = Instant::now();
        self.opened = true;
        Ok(())
    }

    async fn identify(&mut self) -> Result<Identity, BoxError> {
        self.connect().await?;
        Ok(self.identity.clone().unwrap_or_default())
    }

    async fn next_sample(&mut self) -> Result<Option<RlgSample>, BoxError> {
        if !self.opened {
            self.connect().await?;
        }
        // Frames of other ids or garbage keep the line busy: give up on them after 4× the
        // receive timeout of wall time, saying what the line carried instead.
        let start = Instant::now();
        let deadline = start + self.receive_timeout * 4;
        let before = self.decoder.stats();
        let mut lines = 0u64;
        loop {
            let tok = self.read_token(deadline).await?;
            match tok {
                None if lines == 0 => {
                    return Err(SlcanError::NoFrame {
                        limit: self.receive_timeout,
                        wall: start.elapsed(),
                    }
                    .into())
                }
                None => {
                    let now = self.decoder.stats();
                    return Err(SlcanError::NoUsableFrame {
                        wall: start.elapsed(),
                        lines,
                        ignored: now.ignored - before.ignored,
                        repeated: (now.duplicates + now.out_of_order)
                            - (before.duplicates + before.out_of_order),
                        undecodable: now.decode_errors - before.decode_errors,
                    }
                    .into());
                }
                Some(Token::Bel) | Some(Token::TooLong) => {
                    lines += 1;
                    self.decoder.note_decode_error();
                }
                Some(Token::Line(l)) => {
                    lines += 1;
                    match parse_incoming(&l) {
                        // The dongle's own `Z1` timestamp has 1 ms resolution and wraps each
                        // minute: no use at 1 kHz. The sample time comes from the RLG's
                        // sequence number (the decoder's clock); the receive time goes to the
                        // raw log.
                        Ok(Incoming::Frame(f, _ts)) => {
                            let t = self.t0.elapsed().as_secs_f64();
                            if let Some(s) = self.decoder.push(&f, t)? {
                                return Ok(Some(s));
                            }
                        }
                        Ok(_) => {}
                        Err(_) => self.decoder.note_decode_error(),
                    }
                }
            }
        }
    }

    fn stats(&self) -> StreamStats {
        self.decoder.stats()
    }

    fn sync_mode(&self) -> SyncMode {
        self.sync
    }

    fn set_frame_tap(&mut self, tap: crate::device::rlg::can_frame::FrameTap) {
        self.decoder.set_tap(tap);
    }

    async fn close(&mut self) -> Result<(), BoxError> {
        if !self.opened {
            return Ok(());
        }
        self.opened = false;
        // Frames keep streaming until the dongle takes the `C`; `command` skips them.
        self.command("C", |i| matches!(i, Incoming::Ack)).await?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parse_examples() {
        let (f, ts) = parse_frame(b"t101834120701000000000040").unwrap();
        assert_eq!(f.id, 0x101);
        assert_eq!(
            f.payload(),
            &[0x34, 0x12, 0x07, 0x01, 0x00, 0x00, 0x00, 0x00]
        );
        assert_eq!(ts, Some(0x0040));
        let (f, ts) = parse_frame(b"t101834120701000000000040"[..21].as_ref()).unwrap();
        assert_eq!(f.payload()[..2], [0x34, 0x12]);
        assert_eq!(ts, None);
        let (f, ts) = parse_frame(b"T1ABCDEF02A1B2EA60").unwrap();
        assert!(f.extended);
        assert_eq!(f.id, 0x1ABCDEF0);
        assert_eq!(f.payload(), &[0xA1, 0xB2]);
        assert_eq!(ts, Some(0xEA60));
        let (f, _) = parse_frame(b"r1238").unwrap();
        assert!(f.rtr && f.len == 8);
        assert!(parse_frame(b"t8001").is_err()); // id > 0x7FF
        assert!(parse_frame(b"t1019").is_err()); // len 9
        assert!(parse_frame(b"t1012AA").is_err()); // too little data
        assert_eq!(parse_incoming(b""), Ok(Incoming::Ack));
        assert_eq!(
            parse_incoming(b"V1013"),
            Ok(Incoming::Version("1013".into()))
        );
        assert_eq!(parse_command(b"S6"), Ok(Command::Bitrate(6)));
        assert!(parse_command(b"S9").is_err());
    }

    /// A dongle that answers the opening commands and then streams only frames of another
    /// id: the adapter gives up after 4× the receive timeout with an error that says the line
    /// was busy and with what, not that it was silent (and a silent one says so).
    #[tokio::test]
    async fn a_busy_line_without_our_frames_is_not_called_silence() {
        async fn dongle(mut end: tokio::io::DuplexStream, other_ids: bool) {
            let mut buf = [0u8; 256];
            let mut splitter = LineSplitter::default();
            let mut open = false;
            let mut seq = 0u64;
            let other = FrameLayout {
                can_id: 0x102,
                ..FrameLayout::default_virtual()
            };
            loop {
                let ready = tokio::time::timeout(Duration::from_millis(2), end.read(&mut buf));
                if let Ok(r) = ready.await {
                    let Ok(n @ 1..) = r else { return };
                    let mut toks = Vec::new();
                    splitter.push(&buf[..n], &mut toks);
                    for t in toks {
                        let reply: &[u8] = match t {
                            Token::Line(l) => match parse_command(&l) {
                                Ok(Command::Version) => b"V1013\r",
                                Ok(Command::Serial) => b"NT001\r",
                                Ok(Command::Open) => {
                                    open = true;
                                    b"\r"
                                }
                                _ => b"\r",
                            },
                            _ => b"\x07",
                        };
                        if end.write_all(reply).await.is_err() {
                            return;
                        }
                    }
                } else if open && other_ids {
                    seq += 1;
                    let f = other.encode(seq, seq, 0, 0.0);
                    if end
                        .write_all(encode_frame(&f, None).as_bytes())
                        .await
                        .is_err()
                    {
                        return;
                    }
                }
            }
        }
        for other_ids in [true, false] {
            let (ours, theirs) = tokio::io::duplex(4096);
            let peer = tokio::spawn(dongle(theirs, other_ids));
            let mut rlg = SlcanRlg::from_stream(
                ours,
                "duplex",
                FrameLayout::default_virtual(),
                1e-3,
                6,
                Duration::from_millis(50),
                SyncMode::Latched,
            );
            let err = rlg.next_sample().await.expect_err("no frame of ours");
            assert_eq!(err.kind(), ErrorKind::Timeout);
            let err = err.downcast_ref::<SlcanError>().expect("an SlcanError");
            match (other_ids, err) {
                (true, SlcanError::NoUsableFrame { lines, ignored, .. }) => {
                    assert!(*lines > 10 && ignored == lines, "{err}");
                    assert!(err.to_string().contains("of other ids"), "{err}");
                }
                (false, SlcanError::NoFrame { limit, wall }) => {
                    assert_eq!(*limit, Duration::from_millis(50));
                    assert!(*wall >= *limit, "{err}");
                }
                _ => panic!("other ids {other_ids}: {err}"),
            }
            peer.abort();
        }
    }

    #[test]
    fn splitter_handles_bel_and_garbage() {
        let mut s = LineSplitter::default();
        let mut out = Vec::new();
        let mut junk = vec![b'x'; MAX_LINE + 10];
        junk.extend_from_slice(b"\rV1013\r\x07\r\n");
        s.push(&junk, &mut out);
        assert_eq!(
            out,
            vec![
                Token::TooLong,
                Token::Line(b"V1013".to_vec()),
                Token::Bel,
                Token::Line(vec![])
            ]
        );
    }

    fn arb_frame() -> impl Strategy<Value = CanFrame> {
        (
            any::<bool>(),
            any::<bool>(),
            0u32..0x2000_0000,
            proptest::collection::vec(any::<u8>(), 0..=8),
            0u8..=8,
        )
            .prop_map(|(ext, rtr, id, data, rlen)| {
                let id = if ext { id } else { id & 0x7FF };
                let mut f = CanFrame::new(id, ext, &data).unwrap();
                if rtr {
                    f.rtr = true;
                    f.len = rlen;
                    f.data = [0; 8];
                }
                f
            })
    }

    proptest! {
        #[test]
        fn encode_parse_roundtrip(f in arb_frame(), ts in proptest::option::of(0u16..60000)) {
            let line = encode_frame(&f, ts);
            let body = line.strip_suffix('\r').unwrap();
            let (g, ts2) = parse_frame(body.as_bytes()).unwrap();
            prop_assert_eq!(g, f);
            prop_assert_eq!(ts2, ts);
            prop_assert_eq!(parse_command(body.as_bytes()).is_ok(), ts.is_none());
        }

        #[test]
        fn parsers_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = parse_incoming(&bytes);
            let _ = parse_command(&bytes);
            let mut s = LineSplitter::default();
            let mut out = Vec::new();
            s.push(&bytes, &mut out);
            for t in out {
                if let Token::Line(l) = t {
                    prop_assert!(l.len() <= MAX_LINE);
                    let _ = parse_incoming(&l);
                }
            }
        }

        #[test]
        fn printable_lines_never_panic(s in "[tTrRVNzZ][0-9A-Fa-fxX]{0,30}") {
            let _ = parse_incoming(s.as_bytes());
        }
    }
}
