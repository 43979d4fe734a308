//! The embedded sim through the device traits: each injected fault leads to its documented
//! behaviour (clear error kind, table commanded to stop, no panic, no hang).
mod common;
use common::bounded;
use northbench::device::acquire::{acquire, AcquireConfig, AcquireError, Acquisition};
use northbench::device::file::DeviceFile;
use northbench::device::sim::BenchPhysics;
use northbench::device::{open_devices, Devices, Direction, ErrorKind};

fn sim_with(faults: &str, extra_sim: &str) -> DeviceFile {
    let base = std::fs::read_to_string(common::devices_dir().join("sim.toml")).unwrap();
    let base = base
        .replace("[sim]\n", &format!("[sim]\n{extra_sim}\n"))
        .replace("[faults]\n", &format!("[faults]\n{faults}\n"));
    DeviceFile::parse(&base, std::path::Path::new("sim-faults.toml")).unwrap()
}

/// Open the file's devices and acquire once with `c`, to completion (bounded in time);
/// the devices come back for a look at the bench afterwards.
async fn acquire_for(
    f: &DeviceFile,
    c: &AcquireConfig,
) -> (Result<Acquisition, AcquireError>, Devices) {
    let mut d = open_devices(f).unwrap();
    let r = common::acquire_once(&mut d, c).await;
    (r, d)
}

fn cfg(duration_s: f64) -> AcquireConfig {
    let mut c = AcquireConfig::new(10.0, Direction::Cw, duration_s);
    c.settle_timeout_s = 5.0;
    c.rate_tolerance_dps = 0.01;
    c
}

#[tokio::test]
async fn clean_run_records_latched_samples_and_stops() {
    let f = sim_with("", "");
    let (r, d) = acquire_for(&f, &cfg(2.0)).await;
    let a = r.unwrap();
    assert_eq!(a.samples.len(), 2001);
    assert_eq!(
        a.stats.dropped + a.stats.duplicates + a.stats.out_of_order,
        0
    );
    // Counts per sample ≈ 10 °/s · sin 30° · 1 ms / 0.466″ = 38.6.
    let mean = a.samples.iter().map(|s| s.counts as f64).sum::<f64>() / a.samples.len() as f64;
    assert!((mean - 38.63).abs() < 0.1, "mean counts {mean}");
    // Consecutive angles advance by 0.01° (10 °/s · 1 ms).
    let w = &a.samples[100..102];
    let da = (w[1].angle_deg - w[0].angle_deg).rem_euclid(360.0);
    assert!((da - 0.01).abs() < 1e-4, "{da}");
    let bench = d.bench.unwrap();
    assert_eq!(bench.target_dps(), 0.0, "table commanded to stop");
    assert_eq!(bench.stop_commands(), 1);
}

#[tokio::test]
async fn dropped_duplicated_reordered_frames_are_counted_and_counts_conserved() {
    let f = sim_with(
        "drop_every_n = 50\nduplicate_every_n = 70\nreorder_every_n = 90",
        "",
    );
    let (r, _devices) = acquire_for(&f, &cfg(2.0)).await;
    let a = r.unwrap();
    assert!(a.stats.dropped >= 30, "{:?}", a.stats);
    assert!(a.stats.duplicates >= 20, "{:?}", a.stats);
    assert!(a.stats.out_of_order >= 15, "{:?}", a.stats);
    // Sequence numbers strictly increase; counts over a gap are whole: the sum of counts
    // matches a clean run of the same span (same physics, noise-free).
    for w in a.samples.windows(2) {
        assert!(w[1].seq > w[0].seq);
    }
    // Ground truth: the same physics stepped directly (the rate is commanded before sample 0).
    let mut p = BenchPhysics::new(
        &f.sim,
        f.turntable.max_accel_dps2,
        f.rlg.sample_rate_hz,
        false,
    );
    p.set_target(10.0);
    let last = a.samples.last().unwrap().seq;
    let totals: Vec<i64> = (0..=last).map(|_| p.step().counter_total).collect();
    let first = a.samples[0].seq;
    let sum_a: i64 = a.samples.iter().skip(1).map(|s| s.counts).sum();
    assert_eq!(sum_a, totals[last as usize] - totals[first as usize]);
}

#[tokio::test]
async fn counter_wrap_is_corrected() {
    // Start 100 counts below the 16-bit wrap: the counter wraps within 3 ms and then every ~1.7 s.
    let f = sim_with("", "counter_start_raw = 65436");
    let (r, _devices) = acquire_for(&f, &cfg(4.0)).await;
    let a = r.unwrap();
    assert!(
        a.samples.iter().all(|s| (30..=48).contains(&s.counts)),
        "a wrap leaked into the counts"
    );
}

#[tokio::test]
async fn stall_is_a_device_fault_and_the_table_is_stopped() {
    let f = sim_with("stall = true", "");
    let (r, d) = acquire_for(&f, &cfg(1.0)).await;
    let e = r.unwrap_err();
    assert_eq!(e.error.kind(), ErrorKind::DeviceFault, "{e}");
    assert!(
        e.to_string().contains("faults") || e.to_string().contains("stalled"),
        "{e}"
    );
    assert!(e.stop_error.is_none());
    assert_eq!(d.bench.unwrap().target_dps(), 0.0);
}

#[tokio::test]
async fn modbus_exception_names_the_register_and_stops() {
    let f = sim_with("modbus_exception_register = \"angle\"", "");
    let (r, d) = acquire_for(&f, &cfg(1.0)).await;
    let e = r.unwrap_err();
    assert_eq!(e.error.kind(), ErrorKind::DeviceFault);
    assert!(e.to_string().contains("`angle`"), "{e}");
    assert_eq!(d.bench.unwrap().target_dps(), 0.0);
}

#[tokio::test]
async fn disconnect_is_reported_and_the_watchdog_stops_the_table() {
    let f = sim_with("disconnect_after_s = 3.0", "");
    let (r, d) = acquire_for(&f, &cfg(10.0)).await;
    let e = r.unwrap_err();
    assert_eq!(e.error.kind(), ErrorKind::Disconnected, "{e}");
    // stop could not be sent over the dead link: reported, not hidden.
    assert_eq!(
        e.stop_error.as_ref().map(|s| s.kind()),
        Some(ErrorKind::Disconnected)
    );
    assert!(!e.partial.is_empty());
    assert_eq!(
        d.bench.unwrap().target_dps(),
        0.0,
        "controller watchdog stopped the table"
    );
}

#[tokio::test]
async fn jitter_delays_but_completes() {
    let f = sim_with("jitter_max_s = 0.002", "");
    let (r, _devices) = acquire_for(&f, &cfg(0.5)).await;
    let a = r.unwrap();
    assert!(a.samples.len() >= 495, "{}", a.samples.len());
    // Receive timestamps are late by up to 2 ms but never earlier than the sample.
    for s in &a.samples {
        let nominal = (s.seq + 1) as f64 * 1e-3;
        assert!(
            s.t_s >= nominal - 1e-6 && s.t_s <= nominal + 0.002 + 1e-6,
            "{} vs {nominal}",
            s.t_s
        );
    }
}

#[tokio::test]
async fn rate_beyond_limit_is_refused_before_sending() {
    let f = sim_with("", "");
    let mut d = open_devices(&f).unwrap();
    let e = d
        .turntable
        .command_rate(25.0, Direction::Ccw)
        .await
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::LimitExceeded);
    assert_eq!(d.bench.as_ref().unwrap().target_dps(), 0.0);
    let e = d
        .turntable
        .command_rate(f64::NAN, Direction::Ccw)
        .await
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::LimitExceeded);
}

#[tokio::test]
async fn abort_stops_the_table() {
    let f = sim_with("", "");
    let mut d = open_devices(&f).unwrap();
    let abort = tokio::time::sleep(std::time::Duration::from_millis(1));
    let mut c = cfg(1e6);
    c.duration_s = 1e6;
    let e = bounded(acquire(&mut *d.turntable, &mut *d.rlg, &c, abort))
        .await
        .unwrap_err();
    assert!(e.to_string().contains("aborted"), "{e}");
    assert_eq!(d.bench.unwrap().target_dps(), 0.0);
}

#[tokio::test]
async fn timestamped_mode_interpolates_polled_angles() {
    let text = std::fs::read_to_string(common::devices_dir().join("sim.toml"))
        .unwrap()
        .replace("sync = \"latched\"", "sync = \"timestamped\"");
    let f = DeviceFile::parse(&text, std::path::Path::new("t.toml")).unwrap();
    let (r, _devices) = acquire_for(&f, &cfg(1.0)).await;
    let a = r.unwrap();
    assert_eq!(a.sync, northbench::device::SyncMode::Timestamped);
    assert!(a.samples.len() >= 990, "{}", a.samples.len());
    assert!(a
        .samples
        .iter()
        .all(|s| s.source == northbench::device::pairing::AngleSource::Interpolated));
    for w in a.samples.windows(2) {
        let da = (w[1].angle_deg - w[0].angle_deg).rem_euclid(360.0);
        assert!((da - 0.01).abs() < 2e-4, "{da}");
    }
}

#[tokio::test]
async fn acceleration_is_limited_and_applied() {
    let f = sim_with("", "");
    let mut d = open_devices(&f).unwrap();
    let e = d.turntable.set_acceleration(10.5).await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::LimitExceeded);
    let mut c = cfg(0.2);
    c.accel_dps2 = Some(2.0);
    let a = common::acquire_once(&mut d, &c).await.unwrap();
    let bench = d.bench.unwrap();
    assert_eq!(bench.accel_dps2(), 2.0);
    // Ramp 0 → 10 °/s at 2 °/s² takes 5 s: the recording starts after ≈ 5 s of samples.
    assert!(
        a.samples[0].t_s > 4.9 && a.samples[0].t_s < 5.3,
        "{}",
        a.samples[0].t_s
    );
    // An acquisition whose acceleration is beyond the limit sends nothing.
    c.accel_dps2 = Some(11.0);
    let (r, d2) = acquire_for(&f, &c).await;
    let e = r.unwrap_err();
    assert_eq!(e.error.kind(), ErrorKind::LimitExceeded);
    assert_eq!(d2.bench.unwrap().accel_dps2(), 10.0);
}

#[tokio::test]
async fn real_time_clock_paces_samples() {
    let f = sim_with("", "");
    let text = std::fs::read_to_string(common::devices_dir().join("sim.toml"))
        .unwrap()
        .replace("clock = \"as-fast-as-possible\"", "clock = \"real-time\"");
    let f2 = DeviceFile::parse(&text, std::path::Path::new("rt.toml")).unwrap();
    assert_ne!(f.sim.clock, f2.sim.clock);
    let mut d = open_devices(&f2).unwrap();
    let t0 = std::time::Instant::now();
    for _ in 0..300 {
        bounded(d.rlg.next_sample()).await.unwrap().unwrap();
    }
    let el = t0.elapsed().as_secs_f64();
    assert!(
        (0.28..2.0).contains(&el),
        "300 samples at 1 kHz took {el} s"
    );
}

/// Streaming keeps only what the sink has not had: nothing is returned after a clean end,
/// blocks stay near SINK_BLOCK, and on an abort the unhanded tail plus the handed count give
/// every sample recorded.
#[tokio::test]
async fn streaming_hands_samples_on_and_keeps_none() {
    use northbench::device::acquire::{acquire_streaming, SINK_BLOCK};
    let f = sim_with("", "");
    let mut d = open_devices(&f).unwrap();
    let (mut blocks, mut total, mut largest) = (0u64, 0u64, 0usize);
    let a = bounded(acquire_streaming(
        &mut *d.turntable,
        &mut *d.rlg,
        &cfg(20.0),
        std::future::pending(),
        &mut |b| {
            blocks += 1;
            total += b.len() as u64;
            largest = largest.max(b.len());
            Ok(())
        },
    ))
    .await
    .unwrap();
    assert!(a.samples.is_empty(), "{} samples kept", a.samples.len());
    assert_eq!((a.handed, total), (20_001, 20_001));
    assert!(
        blocks >= 20 && largest <= SINK_BLOCK,
        "{blocks} blocks, largest {largest}"
    );

    // Aborted mid-run: what the sink had plus what is returned is everything recorded.
    let mut d = open_devices(&f).unwrap();
    let seen = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let s2 = seen.clone();
    let abort = async move {
        while s2.load(std::sync::atomic::Ordering::SeqCst) < 5_500 {
            tokio::task::yield_now().await;
        }
    };
    let (mut total, mut last_seq) = (0u64, 0u64);
    let e = bounded(acquire_streaming(
        &mut *d.turntable,
        &mut *d.rlg,
        &cfg(20.0),
        abort,
        &mut |b| {
            total += b.len() as u64;
            last_seq = b.last().map_or(last_seq, |s| s.seq);
            seen.store(total, std::sync::atomic::Ordering::SeqCst);
            Ok(())
        },
    ))
    .await
    .unwrap_err();
    assert_eq!(e.handed, total);
    assert!(e.handed >= 5_500 && e.handed < 20_001, "{}", e.handed);
    assert!(e.partial.len() < SINK_BLOCK, "{} kept", e.partial.len());
    // The unhanded tail follows the last handed sample without a gap.
    if let Some(first) = e.partial.first() {
        assert_eq!(first.seq, last_seq + 1);
    }
    assert_eq!(d.bench.unwrap().target_dps(), 0.0);
}
