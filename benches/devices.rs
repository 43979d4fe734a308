//! Device-layer benchmark: SLCAN line splitting + parsing + RLG frame decoding + pairing with
//! the encoder angle, for 60 000 frames (one minute at 1 kHz). The issue asks for ≥ 10 kHz
//! sustained with zero drops; criterion prints the throughput in frames/s ("elem/s").
//! Run with `cargo bench --bench devices`.

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use northbench::device::file::{FrameLayout, SimConfig};
use northbench::device::pairing::{AngleSource, PairedSample, TimestampPairer};
use northbench::device::rlg::can_frame::RlgDecoder;
use northbench::device::rlg::slcan::{encode_frame, parse_incoming, Incoming, LineSplitter, Token};
use northbench::device::sim::{tick_frame, BenchPhysics};

const N: usize = 60_000;

/// The SLCAN byte stream of N frames of a table at 10 °/s, and the polled angles (every 10th).
fn stream() -> (Vec<u8>, Vec<(f64, f64)>) {
    let layout = FrameLayout::default_virtual();
    let mut p = BenchPhysics::new(&SimConfig::default(), 1e9, 1000.0, false);
    p.set_target(10.0);
    let mut bytes = Vec::with_capacity(N * 26);
    let mut polls = Vec::with_capacity(N / 10 + 1);
    for i in 0..N {
        let t = p.step();
        bytes.extend_from_slice(encode_frame(&tick_frame(&layout, &t, true), None).as_bytes());
        if i % 10 == 0 {
            polls.push((t.t_s, t.encoder_angle_deg));
        }
    }
    (bytes, polls)
}

fn decode_pair(bytes: &[u8], polls: Option<&[(f64, f64)]>) -> usize {
    let mut splitter = LineSplitter::default();
    let mut dec = RlgDecoder::new(FrameLayout::default_virtual(), 0.001);
    let mut pairer = TimestampPairer::new();
    let mut toks = Vec::with_capacity(4096);
    let mut out: Vec<PairedSample> = Vec::with_capacity(N);
    let mut k = 0usize;
    let mut poll_i = 0usize;
    // Feed in 4 KiB chunks as a serial port would deliver them.
    for chunk in bytes.chunks(4096) {
        toks.clear();
        splitter.push(chunk, &mut toks);
        for t in toks.drain(..) {
            let Token::Line(l) = t else { continue };
            let Ok(Incoming::Frame(f, _)) = parse_incoming(&l) else {
                continue;
            };
            let ts = k as f64 * 1e-3 + 1e-3;
            k += 1;
            let Ok(Some(s)) = dec.push(&f, ts) else {
                continue;
            };
            match polls {
                None => out.push(PairedSample::latched(
                    &s,
                    s.latched_angle_deg.unwrap_or(0.0),
                    AngleSource::Frame,
                )),
                Some(p) => {
                    while poll_i < p.len() && p[poll_i].0 <= ts + 0.0095 {
                        pairer.push_poll(p[poll_i].0, p[poll_i].1);
                        poll_i += 1;
                    }
                    pairer.push_sample(s);
                    pairer.drain(&mut out);
                }
            }
        }
    }
    let st = dec.stats();
    assert_eq!(
        st.dropped + st.duplicates + st.out_of_order + st.decode_errors,
        0,
        "{st:?}"
    );
    out.len()
}

fn bench(c: &mut Criterion) {
    let (bytes, polls) = stream();
    assert_eq!(decode_pair(&bytes, None), N, "latched: every frame paired");
    assert!(
        decode_pair(&bytes, Some(&polls)) >= N - 10,
        "timestamped: every covered frame paired"
    );
    let mut g = c.benchmark_group("slcan_60k_frames");
    g.throughput(Throughput::Elements(N as u64));
    g.sample_size(20);
    g.bench_function("decode_pair_latched", |b| {
        b.iter(|| black_box(decode_pair(black_box(&bytes), None)))
    });
    g.bench_function("decode_pair_timestamped", |b| {
        b.iter(|| black_box(decode_pair(black_box(&bytes), Some(&polls))))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
