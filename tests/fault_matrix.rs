//! The fault matrix of "Bench reliability": every fault the bench can meet, run the way a user
//! runs it (`northbench virtual` and `northbench run` as separate processes over real TCP
//! sockets and ptys, with a CPU hog per core), each case asserting the exit code, that the
//! table was commanded to stop (read back from the virtual server by the test's own client,
//! and the session's `turntable.log` ending in `stop`), that the recorded sessions solve (or
//! are refused with a clear error), and what `record.json` says.
//!
//! Runs are short: a private copy of `profiles/ci-smoke.toml` with one run of one 20 °/s
//! revolution (18 s), the table starting at 300° so the zero pulse comes right after the
//! settle (see `common/fault_bench.rs`).
#[path = "common/fault_bench.rs"]
mod fault_bench;

use fault_bench::*;
use std::time::{Duration, Instant};

/// Every run of a case ends within this (the spin-up, 18 s recorded, the solve, the stop).
const RUN_LIMIT: Duration = Duration::from_secs(90);

/// Rows recorded before a fault is injected mid-run (3 s at 1 kHz).
const MID_RUN_ROWS: u64 = 3000;

/// The loaded host: this case's turn ([`one_bench`]) and a CPU hog per core.
fn loaded() -> (std::sync::MutexGuard<'static, ()>, CpuHog) {
    (one_bench(), CpuHog::start())
}

fn code(s: std::process::ExitStatus) -> Option<i32> {
    s.code()
}

fn run_entry(rec: &serde_json::Value) -> &serde_json::Value {
    let runs = rec["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 1, "{rec:#}");
    &runs[0]
}

fn notes(run: &serde_json::Value) -> String {
    run["integrity_notes"]
        .as_array()
        .map(|v| {
            v.iter()
                .map(|n| n.as_str().unwrap_or("").to_string())
                .collect::<Vec<_>>()
                .join("\n")
        })
        .unwrap_or_default()
}

/// The run's record entry lists what is on disk: its samples are the whole rows of its
/// session, and the session says it is incomplete with `[run] outcome` = `ended`.
fn assert_listed_with_rows(b: &Bench, ended: &str) -> u64 {
    let rec = b.record();
    let run = run_entry(&rec);
    assert_eq!(run["ended"], ended, "{rec:#}");
    let rows = rows_on_disk(&b.session(1));
    assert_eq!(run["samples"].as_u64(), Some(rows), "{rec:#}");
    let meta = northbench::session::SessionMeta::read(&b.session(1)).unwrap();
    assert!(!meta.is_complete(), "{ended}: session marked complete");
    rows
}

/// The table was commanded to stop: the session's turntable log ends in `stop`, and the
/// virtual controller, read back, holds run = 0 and setpoint 0 (Modbus) and the table comes
/// to rest (both transports).
fn assert_table_stopped(b: &Bench) {
    let last = last_turntable_log_line(&b.session(1));
    assert_eq!(last, "stop", "turntable.log does not end in stop");
    if b.transport == Transport::ModbusTcp {
        assert_eq!(b.modbus_commanded(), Ok((0, 0.0)), "run / rate_setpoint");
    }
    b.assert_table_comes_to_rest(Duration::from_secs(5));
}

/// Exit 0, PASS, the run complete and solved in the record, its session solving from disk.
fn assert_pass(b: &Bench, run: &mut Proc) -> serde_json::Value {
    let status = run.wait(RUN_LIMIT);
    let stderr = joined(&run.stderr);
    assert_eq!(code(status), Some(0), "{stderr}");
    let rec = b.record();
    assert_eq!(rec["outcome"], "PASS", "{rec:#}");
    let r = run_entry(&rec);
    assert_eq!(r["ended"], "recorded", "{rec:#}");
    assert_eq!(r["complete"], true, "{rec:#}");
    assert!(r["azimuth_deg"].is_number(), "{rec:#}");
    assert_eq!(
        r["samples"].as_u64(),
        Some(rows_on_disk(&b.session(1))),
        "{rec:#}"
    );
    let cal = root().join("calibrations/paper-eq12.toml");
    let v = solve_json_with(&b.session(1), &["--calibration", cal.to_str().unwrap()]).unwrap();
    assert_eq!(v["sessions"][0]["complete"], true, "{v:#}");
    // Solved from disk as in the record (bit for bit: the same solver, the profile's
    // calibration, the same file).
    assert_eq!(v["azimuth_deg"], r["azimuth_deg"], "{v:#}");
    assert_table_stopped(b);
    r.clone()
}

/// Exit 3, ERROR, the error naming `kind` (the adapter's `[kind]`) and containing `says`.
fn assert_error(b: &Bench, status: std::process::ExitStatus, run: &Proc, says: &[&str]) {
    let stderr = joined(&run.stderr);
    assert_eq!(code(status), Some(3), "{stderr}");
    let rec = b.record();
    assert_eq!(rec["outcome"], "ERROR", "{rec:#}");
    let err = rec["error"].as_str().unwrap_or_default();
    for s in says {
        assert!(err.contains(s), "record error lacks {s:?}: {err}");
        assert!(stderr.contains(s), "stderr lacks {s:?}: {stderr}");
    }
}

// --- Frame faults: what the policy makes of them -------------------------------------------

/// What a frame-fault case must end with.
enum Expect {
    /// PASS, with these integrity notes (all of them) and no others if the list is empty.
    Pass(&'static [&'static str]),
    /// ERROR from the integrity policy: the run unsolved, its session still solving.
    IntegrityError,
}

struct FrameCase {
    transport: Transport,
    faults: &'static str,
    expect: Expect,
}

fn frame_case(c: FrameCase) {
    let _loaded = loaded();
    let b = Bench::new(
        c.transport,
        &Edits {
            faults: c.faults,
            ..Edits::default()
        },
    );
    let _virt = b.start_virtual();
    let mut run = b.start_run();
    match c.expect {
        Expect::Pass(want) => {
            let r = assert_pass(&b, &mut run);
            let n = notes(&r);
            if want.is_empty() {
                assert_eq!(n, "", "{}: integrity notes", c.faults);
            }
            for w in want {
                assert!(n.contains(w), "{}: notes lack {w:?}:\n{n}", c.faults);
            }
        }
        Expect::IntegrityError => {
            let status = run.wait(RUN_LIMIT);
            assert_error(&b, status, &run, &["data integrity"]);
            let rec = b.record();
            let r = run_entry(&rec);
            // The recording itself ended; the policy refused to solve it.
            assert_eq!(r["ended"], "recorded", "{rec:#}");
            assert!(r["azimuth_deg"].is_null(), "{rec:#}");
            assert_eq!(r["complete"], false, "{rec:#}");
            assert!(
                r["warnings"].to_string().contains("integrity policy"),
                "{rec:#}"
            );
            assert!(notes(r).contains("RLG frames missing"), "{rec:#}");
            assert!(notes(r).contains("samples-lost"), "{rec:#}");
            // What was recorded is kept and solves: the counts across the gaps are whole.
            let v = solve_json(&b.session(1)).unwrap();
            assert!(v["azimuth_deg"].is_number(), "{v:#}");
            assert_table_stopped(&b);
        }
    }
}

/// A frame dropped every 5000: each is one `samples-lost` event (a two-period time step on
/// the RLG clock), about 4 in the 18-s run, within the default policy (`mark`, at most 10):
/// PASS, the events listed; the cumulative counter keeps the counts whole, so it solves.
#[test]
fn frames_dropped_now_and_then_pass_with_the_events_listed() {
    frame_case(FrameCase {
        transport: Transport::ModbusTcp,
        faults: "drop_every_n = 5000",
        expect: Expect::Pass(&["RLG frames missing", "samples-lost"]),
    });
}

/// A frame dropped every 500: about 36 `samples-lost` events, over the default policy's 10:
/// ERROR (exit 3), the run listed unsolved; its session on disk still solves.
#[test]
fn frames_dropped_often_fail_the_integrity_policy() {
    frame_case(FrameCase {
        transport: Transport::ModbusTcp,
        faults: "drop_every_n = 500",
        expect: Expect::IntegrityError,
    });
}

/// A frame duplicated every 1000: the copy repeats a sequence number and is discarded; no
/// sample is missing, so no integrity event, only the stream statistic: PASS.
#[test]
fn frames_duplicated_pass_with_the_duplicates_counted() {
    frame_case(FrameCase {
        transport: Transport::ModbusTcp,
        faults: "duplicate_every_n = 1000",
        expect: Expect::Pass(&["duplicated RLG frames discarded"]),
    });
}

/// A frame swapped with the next every 5000: the late one is older than the frame accepted
/// before it and is discarded, so its slot is a lost sample (`samples-lost`), about 4 in the
/// run, within the default policy: PASS with the events listed.
#[test]
fn frames_reordered_pass_with_the_late_frames_counted() {
    frame_case(FrameCase {
        transport: Transport::ModbusTcp,
        faults: "reorder_every_n = 5000",
        expect: Expect::Pass(&["late (out-of-order) RLG frames discarded", "samples-lost"]),
    });
}

/// Every RLG frame and every turntable answer delayed by up to 2 ms: sample times are on the
/// RLG clock, so jitter is not data loss: PASS with no integrity note at all.
#[test]
fn jitter_on_every_frame_passes_clean() {
    frame_case(FrameCase {
        transport: Transport::ModbusTcp,
        faults: "jitter_max_s = 0.002",
        expect: Expect::Pass(&[]),
    });
}

/// A garbage line every 500 lines on both serial links (the turntable's and the SLCAN
/// dongle's): skipped and counted, nothing lost: PASS.
#[test]
fn garbage_lines_on_the_serial_links_are_skipped() {
    frame_case(FrameCase {
        transport: Transport::Serial,
        faults: "garbage_every_n = 500",
        expect: Expect::Pass(&["undecodable frames or lines skipped"]),
    });
}

// --- Device faults ---------------------------------------------------------------------------

/// A table that never gets up to rate: DeviceFault within the settle timeout (here 5 s), the
/// table commanded to stop, the run listed as ended by an error with nothing recorded.
#[test]
fn a_stalled_turntable_is_a_device_fault_and_is_stopped() {
    let _loaded = loaded();
    let b = Bench::new(
        Transport::ModbusTcp,
        &Edits {
            faults: "stall = true",
            turntable: "settle_timeout_s = 5.0",
        },
    );
    let _virt = b.start_virtual();
    let mut run = b.start_run();
    let status = run.wait(RUN_LIMIT);
    assert_error(&b, status, &run, &["[device fault]"]);
    assert_eq!(assert_listed_with_rows(&b, "error"), 0);
    assert_table_stopped(&b);
}

/// A Modbus exception on every access to the `faults` register (read with the status): exit 3,
/// DeviceFault, the register named; the table, already commanded to rate, is stopped.
#[test]
fn a_modbus_exception_names_the_register_and_the_table_is_stopped() {
    let _loaded = loaded();
    let b = Bench::new(
        Transport::ModbusTcp,
        &Edits {
            faults: "modbus_exception_register = \"faults\"",
            ..Edits::default()
        },
    );
    let _virt = b.start_virtual();
    let mut run = b.start_run();
    let status = run.wait(RUN_LIMIT);
    assert_error(&b, status, &run, &["[device fault]", "faults"]);
    assert_listed_with_rows(&b, "error");
    assert_table_stopped(&b);
}

// --- The server killed, stalled and resumed --------------------------------------------------

/// `virtual` SIGKILLed 3 s into the recording: exit 3 (the links are gone), the record lists
/// run 1 ended by the error with the rows it has on disk, its session marked incomplete;
/// those rows still solve (3 s of a revolution: an incomplete solve, not a refusal).
#[test]
fn server_killed_mid_run_lists_what_was_recorded() {
    let _loaded = loaded();
    let b = Bench::new(Transport::ModbusTcp, &Edits::default());
    let mut virt = b.start_virtual();
    let mut run = b.start_run();
    b.wait_rows(&mut run, 1, MID_RUN_ROWS, RUN_LIMIT);
    virt.signal(libc::SIGKILL);
    virt.wait(Duration::from_secs(10));
    let status = run.wait(RUN_LIMIT);
    let stderr = joined(&run.stderr);
    assert_eq!(code(status), Some(3), "{stderr}");
    let rec = b.record();
    assert_eq!(rec["outcome"], "ERROR", "{rec:#}");
    let rows = assert_listed_with_rows(&b, "error");
    assert!(rows >= MID_RUN_ROWS, "{rows} rows");
    assert!(run_entry(&rec)["azimuth_deg"].is_null(), "{rec:#}");
    // The stop was commanded (to a server that is gone: the log says so, nobody can answer).
    assert_eq!(last_turntable_log_line(&b.session(1)), "stop");
    let v = solve_json(&b.session(1)).unwrap();
    assert_eq!(v["sessions"][0]["complete"], false, "{v:#}");
    assert_eq!(v["samples"].as_u64(), Some(rows), "{v:#}");
}

/// `virtual` SIGSTOPped for 1 s (under the timeouts: 2 s requests, RLG_SILENCE_LIMIT_S) mid-recording, then SIGCONT: the
/// bench catches up with every due frame, nothing is lost, and the run PASSes.
#[test]
fn server_stalled_shorter_than_the_timeout_survives() {
    let _loaded = loaded();
    let b = Bench::new(Transport::ModbusTcp, &Edits::default());
    let virt = b.start_virtual();
    let mut run = b.start_run();
    b.wait_rows(&mut run, 1, MID_RUN_ROWS, RUN_LIMIT);
    virt.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(1));
    virt.signal(libc::SIGCONT);
    let status = run.wait(RUN_LIMIT);
    assert_eq!(
        code(status),
        Some(0),
        "run:\n{}\nvirtual:\n{}",
        joined(&run.stderr),
        joined(&virt.stderr)
    );
    assert_pass(&b, &mut run);
}

/// `virtual` SIGSTOPped for 6 s (over the timeouts: 2 s requests, RLG_SILENCE_LIMIT_S) mid-recording: exit 3, Timeout, the
/// rows kept. Once it resumes, the stop the run sent is served: the table comes to rest.
#[test]
fn server_stalled_longer_than_the_timeout_is_a_timeout() {
    let _loaded = loaded();
    let b = Bench::new(Transport::ModbusTcp, &Edits::default());
    let virt = b.start_virtual();
    let mut run = b.start_run();
    b.wait_rows(&mut run, 1, MID_RUN_ROWS, RUN_LIMIT);
    virt.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(6));
    virt.signal(libc::SIGCONT);
    let status = run.wait(RUN_LIMIT);
    assert_error(&b, status, &run, &["[timeout]"]);
    assert!(assert_listed_with_rows(&b, "error") >= MID_RUN_ROWS);
    assert_table_stopped(&b);
    let v = solve_json(&b.session(1)).unwrap();
    assert_eq!(v["sessions"][0]["complete"], false, "{v:#}");
}

// --- Signals to `run` ------------------------------------------------------------------------

fn sigint_once(transport: Transport) {
    let _loaded = loaded();
    let b = Bench::new(transport, &Edits::default());
    let _virt = b.start_virtual();
    let mut run = b.start_run();
    b.wait_rows(&mut run, 1, MID_RUN_ROWS, RUN_LIMIT);
    run.signal(libc::SIGINT);
    let status = run.wait(Duration::from_secs(30));
    let stderr = joined(&run.stderr);
    assert_eq!(code(status), Some(3), "{stderr}");
    let rec = b.record();
    assert_eq!(rec["outcome"], "ABORTED", "{rec:#}");
    let err = rec["error"].as_str().unwrap_or_default();
    assert!(err.contains("commanded to stop"), "{err}");
    assert!(assert_listed_with_rows(&b, "aborted") >= MID_RUN_ROWS);
    assert_table_stopped(&b);
    let v = solve_json(&b.session(1)).unwrap();
    assert_eq!(v["sessions"][0]["complete"], false, "{v:#}");
}

/// The first Ctrl-C mid-run over Modbus TCP: ABORTED, exit 3, the table stopped.
#[test]
fn sigint_once_aborts_and_stops_the_table_modbus() {
    sigint_once(Transport::ModbusTcp);
}

/// The first Ctrl-C mid-run over the serial protocol: ABORTED, exit 3, the table stopped.
#[test]
fn sigint_once_aborts_and_stops_the_table_serial() {
    sigint_once(Transport::Serial);
}

/// Two Ctrl-C while the run's Modbus link is stuck (`unresponsive_after_s`: the graceful stop
/// cannot get through, so the second one is what stops the table): exit 130, the table
/// stopped on a connection of its own, and the record written after that stop.
#[test]
fn sigint_twice_is_the_emergency_stop() {
    let hang_after_s = 8.0;
    let _loaded = loaded();
    let b = Bench::new(
        Transport::ModbusTcp,
        &Edits {
            faults: "unresponsive_after_s = 8.0",
            ..Edits::default()
        },
    );
    let _virt = b.start_virtual();
    let served = Instant::now();
    let mut run = b.start_run();
    run.wait_line("waiting for the zero pulse", Duration::from_secs(30));
    assert!(
        served.elapsed().as_secs_f64() < hang_after_s,
        "the spin-up took past the link's hang; the case cannot be set up on this host"
    );
    while served.elapsed() < Duration::from_secs_f64(hang_after_s + 0.5) {
        assert!(run.running(), "{}", joined(&run.stderr));
        std::thread::sleep(Duration::from_millis(20));
    }
    run.signal(libc::SIGINT);
    std::thread::sleep(Duration::from_millis(300));
    run.signal(libc::SIGINT);
    let status = run.wait(Duration::from_secs(10));
    run.wait_line("exiting now", Duration::from_secs(2));
    let stderr = joined(&run.stderr);
    assert_eq!(code(status), Some(130), "{stderr}");
    let stopped_at = stderr.find("commanded to stop").expect(&stderr);
    let recorded_at = stderr.find("record written").expect(&stderr);
    assert!(stopped_at < recorded_at, "{stderr}");
    let rec = b.record();
    assert_eq!(rec["outcome"], "ABORTED", "{rec:#}");
    assert!(
        rec["error"]
            .as_str()
            .unwrap_or("")
            .contains("emergency stop"),
        "{rec:#}"
    );
    assert!(run_entry(&rec)["samples"].as_u64().unwrap() <= rows_on_disk(&b.session(1)));
    assert_eq!(run_entry(&rec)["ended"], "emergency-stop", "{rec:#}");
    assert_eq!(b.modbus_commanded(), Ok((0, 0.0)), "run / rate_setpoint");
    b.assert_table_comes_to_rest(Duration::from_secs(5));
}

/// `run` SIGKILLed mid-run: nothing can close the record, which says RUNNING with the run
/// `running`; the rows on disk solve (incomplete).
#[test]
fn sigkill_of_run_leaves_a_running_record_whose_rows_solve() {
    let _loaded = loaded();
    let b = Bench::new(Transport::ModbusTcp, &Edits::default());
    let _virt = b.start_virtual();
    let mut run = b.start_run();
    b.wait_rows(&mut run, 1, MID_RUN_ROWS, RUN_LIMIT);
    run.signal(libc::SIGKILL);
    let status = run.wait(Duration::from_secs(10));
    assert_eq!(code(status), None, "killed by a signal");
    let rec = b.record();
    assert_eq!(rec["outcome"], "RUNNING", "{rec:#}");
    assert_eq!(run_entry(&rec)["ended"], "running", "{rec:#}");
    assert!(rec["end_utc"].is_null(), "{rec:#}");
    let v = solve_json(&b.session(1)).unwrap();
    assert_eq!(v["sessions"][0]["complete"], false, "{v:#}");
    assert!(v["samples"].as_u64().unwrap() >= MID_RUN_ROWS, "{v:#}");
}

// --- Peers of the test's own: silent and garbage ---------------------------------------------
//
// `virtual` serves the bench; `run`'s device file points one device at the peer, so the error
// is that device's (the turntable connects first, then the RLG, then the turntable is
// commanded).

/// A silent or garbage peer ends `run` with exit 3 and an error saying `says`, promptly.
fn peer_case(b: &Bench, says: &[&str]) {
    let _turn = one_bench();
    let _virt = b.start_virtual();
    let t0 = Instant::now();
    let mut run = b.start_run();
    // Promptly: the 2-s timeouts and a few reconnects (backoff 0.1 s doubling), not a hang.
    let status = run.wait(Duration::from_secs(45));
    assert_error(b, status, &run, says);
    assert!(t0.elapsed() < Duration::from_secs(45));
}

/// Modbus TCP to a port where the peer accepts and never answers: Timeout.
#[test]
fn silent_tcp_peer_is_a_timeout() {
    let mut b = Bench::new(Transport::ModbusTcp, &Edits::default());
    let (_peer, addr) = Peer::tcp(PeerMode::Silent);
    b.turntable_elsewhere_for_run(Some(addr));
    peer_case(&b, &["Modbus", "[timeout]"]);
}

/// The serial turntable on a pty nobody answers: Timeout.
#[test]
fn silent_serial_peer_is_a_timeout() {
    let mut b = Bench::new(Transport::Serial, &Edits::default());
    let link = b.turntable_elsewhere_for_run(None);
    let _tt = Peer::pty(PeerMode::Silent, &link);
    peer_case(&b, &["serial turntable", "[timeout]"]);
}

/// The SLCAN RLG on a pty nobody answers: Timeout.
#[test]
fn silent_slcan_peer_is_a_timeout() {
    let mut b = Bench::new(Transport::ModbusTcp, &Edits::default());
    b.rlg_elsewhere_for_virtual();
    let _rlg = Peer::pty(PeerMode::Silent, &b.endpoints.rlg_link);
    peer_case(&b, &["SLCAN", "[timeout]"]);
}

/// Modbus TCP to a peer that sends random bytes: a protocol error naming the register and
/// showing the first bytes, not "no answer" (no reply frame ever matches the request).
#[test]
fn garbage_tcp_peer_is_a_protocol_error() {
    let mut b = Bench::new(Transport::ModbusTcp, &Edits::default());
    let (_peer, addr) = Peer::tcp(PeerMode::Garbage);
    b.turntable_elsewhere_for_run(Some(addr));
    peer_case(
        &b,
        &[
            "Modbus",
            "garbled answer",
            "make no Modbus reply",
            "[protocol error]",
        ],
    );
}

/// The serial turntable on a pty spewing random bytes: a protocol error, not "no answer".
#[test]
fn garbage_serial_peer_is_a_protocol_error() {
    let mut b = Bench::new(Transport::Serial, &Edits::default());
    let link = b.turntable_elsewhere_for_run(None);
    let _tt = Peer::pty(PeerMode::Garbage, &link);
    peer_case(&b, &["serial turntable", "[protocol error]"]);
}

/// The SLCAN RLG on a pty spewing random bytes. The SLCAN adapter takes the first BEL (0x07)
/// among the random bytes as the dongle refusing its `S6`: the error is a device fault
/// ("device refused"), which is what the SLCAN protocol's BEL means; it is not "no answer".
#[test]
fn garbage_slcan_peer_is_refused_not_silent() {
    let mut b = Bench::new(Transport::ModbusTcp, &Edits::default());
    b.rlg_elsewhere_for_virtual();
    let _rlg = Peer::pty(PeerMode::Garbage, &b.endpoints.rlg_link);
    peer_case(&b, &["SLCAN", "refused", "[device fault]"]);
}
