//! The candump log a device run writes goes through can-utils' own converters: `log2asc` then
//! `asc2log` give back the same frames at the same spacing, in order (with time stamps from
//! t = 0, `log2asc` lost the first second). The tools are the Debian package `can-utils`
//! (`.ci/run` installs it); without them this test fails, it does not skip.
mod common;
use common::bounded;
use northbench::device::acquire::{acquire, AcquireConfig};
use northbench::device::replay::{candump_tap_anchored, read_candump, EpochAnchor};
use northbench::device::{open_devices, Direction};
use std::process::{Command, Stdio};

/// Run a can-utils tool with `input` on stdin; its stdout.
fn can_utils(tool: &str, args: &[&str], input: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut child = Command::new(tool)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| {
            panic!("cannot run `{tool}` ({e}): install can-utils (`apt-get install can-utils`; .ci/run does)")
        });
    // Fed from a thread: the tool writes as it reads, and a full stdout pipe would block it.
    let mut stdin = child.stdin.take().unwrap();
    let input = input.to_vec();
    let feeder = std::thread::spawn(move || stdin.write_all(&input));
    let out = child.wait_with_output().unwrap();
    feeder.join().unwrap().unwrap();
    assert!(
        out.status.success(),
        "{tool}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

fn wall_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

#[tokio::test]
async fn a_recorded_log_round_trips_through_log2asc_and_asc2log() {
    // Two seconds of a spinning simulated bench, its raw frames logged as a recording does.
    let f = common::load("sim.toml");
    let dir = tempfile::tempdir().unwrap();
    let log_path = dir.path().join("rlg.candump.log");
    let mut d = open_devices(&f).unwrap();
    let anchor = EpochAnchor::new();
    let (tap, errors) = candump_tap_anchored(
        std::fs::File::create(&log_path).unwrap(),
        "can0",
        anchor.clone(),
    );
    d.rlg.set_frame_tap(tap);
    let mut cfg = AcquireConfig::new(10.0, Direction::Cw, 2.0);
    cfg.rate_tolerance_dps = 0.01;
    let before = wall_us();
    bounded(acquire(
        &mut *d.turntable,
        &mut *d.rlg,
        &cfg,
        std::future::pending(),
    ))
    .await
    .unwrap();
    let after = wall_us();
    drop(d);
    assert_eq!(*errors.lock().unwrap(), 0);

    let log = std::fs::read(&log_path).unwrap();
    let frames = read_candump(&log[..], "log").unwrap();
    assert!(frames.len() > 2000, "{} frames", frames.len());
    // Epoch time stamps: the first frame at the wall time of the run (connect + 1 ms).
    let (t0, _) = frames[0];
    assert!(
        t0 >= before.saturating_sub(10_000) && t0 <= after,
        "first stamp {t0} not within the run [{before}, {after}]"
    );
    assert_eq!(
        Some(t0 - 1000),
        anchor.epoch_us(),
        "the sim's first frame is 1 ms in"
    );

    let asc = can_utils("log2asc", &["can0"], &log);
    let asc_text = String::from_utf8_lossy(&asc);
    // One header for the whole log (time stamps from 0 gave one per frame for a second).
    assert_eq!(asc_text.matches("date ").count(), 1, "{}", &asc_text[..400]);
    let back = can_utils("asc2log", &[], &asc);
    let again = read_candump(&back[..], "asc2log output").unwrap();

    assert_eq!(again.len(), frames.len());
    let mut out_of_order = 0;
    for (i, ((ta, fa), (tb, fb))) in frames.iter().zip(&again).enumerate() {
        assert_eq!(fa, fb, "frame {i}");
        assert_eq!(ta - t0, tb - again[0].0, "spacing of frame {i}");
        if i > 0 && *tb < again[i - 1].0 {
            out_of_order += 1;
        }
    }
    assert_eq!(out_of_order, 0);
}
