//! The virtual SLCAN dongle: the simulated RLG's CAN frames as Lawicel SLCAN lines on a pty,
//! mirroring the adapter in `device::rlg::slcan` (same line parser and frame encoder).

use super::pty::garbage;
use crate::device::rlg::can_frame::CanFrame;
use crate::device::rlg::slcan::{encode_frame, parse_command, Command, LineSplitter, Token};
use crate::device::sim::SimBench;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::{broadcast, watch};
use tokio_serial::SerialStream;

/// A wait this long on the dongle's side is logged (a 1 kHz RLG has no such pause).
const SLOW: Duration = Duration::from_millis(500);

/// The simulated SLCAN dongle.
pub(super) struct SlcanDongle {
    pub(super) bench: SimBench,
    pub(super) frames: broadcast::Receiver<CanFrame>,
    pub(super) garbage_every_n: u64,
    pub(super) jitter_max_s: f64,
}

impl SlcanDongle {
    pub(super) async fn serve(mut self, port: SerialStream, mut shut: watch::Receiver<bool>) {
        let (mut rd, mut wr) = tokio::io::split(port);
        let mut splitter = LineSplitter::default();
        let mut chunk = [0u8; 256];
        let mut open = false;
        let mut timestamps = false;
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let mut sent: u64 = 0;
        let t0 = tokio::time::Instant::now();
        let mut out: Vec<u8> = Vec::with_capacity(4096);
        // When the last frames came from the bench's clock (or the last write ended).
        let mut last_frame = tokio::time::Instant::now();
        loop {
            if self.bench.is_disconnected() {
                return;
            }
            out.clear();
            tokio::select! {
                r = rd.read(&mut chunk) => {
                    let n = match r { Ok(0) | Err(_) => return, Ok(n) => n };
                    if self.bench.is_disconnected() {
                        return;
                    }
                    let mut toks = Vec::new();
                    splitter.push(&chunk[..n], &mut toks);
                    for t in toks {
                        let reply: &[u8] = match t {
                            Token::Line(l) => match parse_command(&l) {
                                Ok(Command::Open) if !open => { open = true; last_frame = tokio::time::Instant::now(); b"\r" }
                                Ok(Command::Close) if open => { open = false; b"\r" }
                                Ok(Command::Bitrate(_)) | Ok(Command::Timestamps(_)) if open => b"\x07",
                                Ok(Command::Bitrate(_)) => b"\r",
                                Ok(Command::Timestamps(on)) => { timestamps = on; b"\r" }
                                Ok(Command::Version) => b"V1013\r",
                                Ok(Command::Serial) => b"NNB01\r",
                                Ok(Command::Transmit(f)) if open => if f.extended { b"Z\r" } else { b"z\r" },
                                _ => b"\x07",
                            },
                            Token::Bel | Token::TooLong => b"\x07",
                        };
                        out.extend_from_slice(reply);
                    }
                }
                f = self.frames.recv() => {
                    let gap = last_frame.elapsed();
                    last_frame = tokio::time::Instant::now();
                    if open && gap > SLOW {
                        tracing::warn!("virtual SLCAN dongle: no frame from the simulated RLG for {:.2} s (the virtual bench was starved of the CPU)", gap.as_secs_f64());
                    }
                    // This frame and every other one already queued, written in one go (a
                    // USB dongle delivers bursts too; one write per frame would lose to a
                    // loaded host).
                    let mut next = Some(f);
                    while let Some(f) = next.take() {
                        match f {
                            Ok(f) if open => {
                                sent += 1;
                                if self.garbage_every_n > 0 && sent.is_multiple_of(self.garbage_every_n) {
                                    out.extend_from_slice(&garbage(&mut rng));
                                    out.push(b'\r');
                                }
                                let ts = timestamps.then(|| (t0.elapsed().as_millis() % 60000) as u16);
                                out.extend_from_slice(encode_frame(&f, ts).as_bytes());
                            }
                            Ok(_) => {}
                            Err(broadcast::error::RecvError::Lagged(n)) => {
                                tracing::warn!("virtual SLCAN dongle: {n} frames lost (writer too slow)");
                            }
                            Err(broadcast::error::RecvError::Closed) => return,
                        }
                        if out.len() < 4096 {
                            next = match self.frames.try_recv() {
                                Ok(f) => Some(Ok(f)),
                                Err(broadcast::error::TryRecvError::Lagged(n)) => Some(Err(broadcast::error::RecvError::Lagged(n))),
                                Err(_) => None,
                            };
                        }
                    }
                    // Jitter: the burst goes out late by U(0, jitter_max_s). Once per burst, not
                    // per frame: per-frame sleeps add up and a 1 kHz stream falls behind.
                    if self.jitter_max_s > 0.0 && !out.is_empty() {
                        let d = Duration::from_secs_f64(rng.random_range(0.0..self.jitter_max_s));
                        tokio::time::sleep(d).await;
                    }
                }
                _ = shut.changed() => return,
                _ = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
            if !out.is_empty() {
                let began = tokio::time::Instant::now();
                if wr.write_all(&out).await.is_err() || wr.flush().await.is_err() {
                    return;
                }
                let took = began.elapsed();
                // The frames' gap is counted from here: a slow write is not the clock's.
                last_frame = tokio::time::Instant::now();
                if took > SLOW {
                    tracing::warn!("virtual SLCAN dongle: writing {} bytes took {:.2} s (the pty was full: the client, or the kernel's delivery to it, did not keep up)", out.len(), took.as_secs_f64());
                }
            }
        }
    }
}
