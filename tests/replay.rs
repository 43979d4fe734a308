//! Record a live (sim) acquisition's raw streams — CAN frames as a candump -L log (epoch time
//! stamps), the turntable answers as a text log — and replay them: on the recording's time
//! base (its epoch anchor) the replayed acquisition is bit-identical to the live one.
mod common;
use common::bounded;
use northbench::device::acquire::{acquire, AcquireConfig, Acquisition};
use northbench::device::file::{DeviceFile, FrameLayout};
use northbench::device::replay::{
    candump_tap_anchored, EpochAnchor, Pace, RecordingTurntable, ReplayRlg, ReplayTurntable,
};
use northbench::device::{open_devices, Direction, RlgSource};
use std::time::Duration;

async fn live_and_replay(f: &DeviceFile, cfg: &AcquireConfig) -> (Acquisition, Acquisition) {
    let dir = tempfile::tempdir().unwrap();
    let can_log = dir.path().join("rlg.log");
    let tt_log = dir.path().join("turntable.log");
    let d = open_devices(f).unwrap();
    let mut rlg = d.rlg;
    let anchor = EpochAnchor::new();
    let (tap, _errors) = candump_tap_anchored(
        std::fs::File::create(&can_log).unwrap(),
        "can0",
        anchor.clone(),
    );
    rlg.set_frame_tap(tap);
    let mut tt = RecordingTurntable::new(
        d.turntable,
        Box::new(std::fs::File::create(&tt_log).unwrap()),
    );
    let live = bounded(acquire(&mut tt, &mut *rlg, cfg, std::future::pending()))
        .await
        .unwrap();
    drop(rlg); // flush the tap
    drop(tt);
    let layout = f
        .rlg
        .frame
        .clone()
        .unwrap_or_else(FrameLayout::default_virtual);
    let connect_us = anchor.epoch_us().expect("frames were logged");
    let mut rrlg = ReplayRlg::from_file(
        &can_log,
        layout,
        1.0 / f.rlg.sample_rate_hz,
        f.rlg.sync,
        Pace::AsFastAsPossible,
    )
    .unwrap()
    .with_time_origin_us(connect_us);
    let mut rtt = ReplayTurntable::from_file(&tt_log, &f.turntable).unwrap();
    let replay = bounded(acquire(&mut rtt, &mut rrlg, cfg, std::future::pending()))
        .await
        .unwrap();
    (live, replay)
}

fn cfg() -> AcquireConfig {
    let mut c = AcquireConfig::new(10.0, Direction::Ccw, 1.0);
    c.rate_tolerance_dps = 0.01;
    c
}

#[tokio::test]
async fn replay_is_bit_identical_latched() {
    let f = common::load("sim.toml");
    let (live, replay) = live_and_replay(&f, &cfg()).await;
    assert_eq!(live.samples.len(), 1001);
    assert_eq!(live.samples, replay.samples);
    assert_eq!(live.stats, replay.stats);
}

#[tokio::test]
async fn replay_is_bit_identical_timestamped_with_faults() {
    let f = common::load_edited("sim.toml", |t| {
        t.replace("sync = \"latched\"", "sync = \"timestamped\"")
            .replace(
                "[faults]\n",
                "[faults]\ndrop_every_n = 37\nduplicate_every_n = 41\nreorder_every_n = 43\n",
            )
    });
    let (live, replay) = live_and_replay(&f, &cfg()).await;
    assert!(live.stats.dropped > 0 && live.stats.duplicates > 0 && live.stats.out_of_order > 0);
    assert!(live.samples.len() > 900);
    assert_eq!(live.samples, replay.samples);
    assert_eq!(live.stats, replay.stats);
}

#[tokio::test]
async fn recorded_pace_follows_the_log_timing() {
    let frames: Vec<_> = (0..300u64)
        .map(|i| {
            (
                i * 1000,
                FrameLayout::default_virtual().encode(i * 40, i, 1, i as f64 * 0.01),
            )
        })
        .collect();
    let mut r = ReplayRlg::from_frames(
        frames,
        FrameLayout::default_virtual(),
        0.001,
        northbench::device::SyncMode::Latched,
        Pace::Recorded,
        "mem".into(),
    );
    let t0 = std::time::Instant::now();
    let mut n = 0;
    while let Some(s) = bounded(r.next_sample()).await.unwrap() {
        assert_eq!(s.counts, if n == 0 { 0 } else { 40 });
        n += 1;
    }
    assert_eq!(n, 300);
    let el = t0.elapsed();
    assert!(el >= Duration::from_millis(290), "{el:?}");
    assert!(el < Duration::from_secs(5), "{el:?}");
}
