//! Parser fuzzing: every shipped input (profiles, device files, a simulated session, the
//! `record.json` of a ci-smoke run) mutated — a line deleted or duplicated, the file cut at a
//! byte, garbage bytes (invalid UTF-8, NUL) inserted, a number replaced by an extreme one. For
//! each mutant the library parser must answer Ok or Err within [`PARSE_LIMIT`] without
//! panicking; an Err names the file (and, for a syntax error, a line inside the text); and the
//! CLI a user would run on the same file exits within [`CLI_LIMIT`], never with 0 when the
//! parser refused the file. Numbers that no physical key can hold (±1e308, ±inf, nan) must be
//! refused by validation wherever the parser would otherwise accept them.
//!
//! Case counts keep the file well under a minute in CI (≈ 15 s here); `PROPTEST_CASES=N`
//! sets them all (400 each: ≈ 40 s).

use northbench::device::file::DeviceFile;
use northbench::procedure::profile::Profile;
use northbench::procedure::record::TestRecord;
use northbench::{InputError, Session};
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// A parse is a hang beyond this (the machine is loaded: generous).
const PARSE_LIMIT: Duration = Duration::from_secs(10);
/// A CLI invocation is a hang beyond this.
const CLI_LIMIT: Duration = Duration::from_secs(60);

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn shipped(dir: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(repo(dir))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    v.sort();
    assert!(!v.is_empty(), "no shipped files in {dir}");
    v
}

// ---------------------------------------------------------------------------------------------
// Mutations

/// Numbers no physical key should accept (plus some that are valid somewhere: -0, 0, 1e-308).
const EXTREMES: &[&str] = &[
    "1e308",
    "-1e308",
    "1e-308",
    "nan",
    "inf",
    "-inf",
    "-0",
    "0",
    "1000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000",
];

#[derive(Debug, Clone)]
enum Mutation {
    /// Delete line `n % lines`.
    DeleteLine(usize),
    /// Repeat line `n % lines` after itself.
    DuplicateLine(usize),
    /// Keep the first `n % len` bytes.
    Truncate(usize),
    /// Insert the bytes before byte `n % (len + 1)`.
    InsertGarbage(usize, Vec<u8>),
    /// Replace number literal `n % numbers` with the text.
    ReplaceNumber(usize, &'static str),
}

fn garbage_byte() -> impl Strategy<Value = u8> {
    prop_oneof![
        any::<u8>(),
        Just(0u8),
        Just(0xff),
        Just(0xc3), // a UTF-8 lead byte without its continuation
        Just(0x80), // a lone continuation byte
        Just(b'\n'),
        Just(b'"'),
        Just(b'['),
        Just(b'='),
        Just(b','),
        Just(b'{'),
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<usize>().prop_map(Mutation::DeleteLine),
        any::<usize>().prop_map(Mutation::DuplicateLine),
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), prop::collection::vec(garbage_byte(), 1..8))
            .prop_map(|(i, g)| Mutation::InsertGarbage(i, g)),
        (any::<usize>(), prop::sample::select(EXTREMES))
            .prop_map(|(i, x)| Mutation::ReplaceNumber(i, x)),
    ]
}

/// Byte ranges of the lines of `b`, each with its `\n`.
fn lines(b: &[u8]) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    let mut start = 0;
    for (i, &c) in b.iter().enumerate() {
        if c == b'\n' {
            v.push((start, i + 1));
            start = i + 1;
        }
    }
    if start < b.len() {
        v.push((start, b.len()));
    }
    v
}

/// Byte ranges of the number literals in `b` (`-12.5e-3`, `7`, `0x1F` counts as `0`).
fn numbers(b: &[u8]) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts_number = b[i].is_ascii_digit()
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'));
        if !starts_number {
            i += 1;
            continue;
        }
        let start = if i > 0 && (b[i - 1] == b'-' || b[i - 1] == b'+') {
            i - 1
        } else {
            i
        };
        let mut j = i;
        while j < b.len() && (b[j].is_ascii_digit() || b[j] == b'.' || b[j] == b'_') {
            j += 1;
        }
        if j < b.len() && (b[j] == b'e' || b[j] == b'E') {
            let mut k = j + 1;
            if k < b.len() && (b[k] == b'-' || b[k] == b'+') {
                k += 1;
            }
            if k < b.len() && b[k].is_ascii_digit() {
                while k < b.len() && b[k].is_ascii_digit() {
                    k += 1;
                }
                j = k;
            }
        }
        v.push((start, j));
        i = j;
    }
    v
}

/// Apply `m` to `orig`; `None` when it does not apply (no number to replace).
fn apply(orig: &[u8], m: &Mutation) -> Option<Vec<u8>> {
    let mut b = orig.to_vec();
    match m {
        Mutation::DeleteLine(i) => {
            let l = lines(orig);
            let (s, e) = l[i % l.len()];
            b.drain(s..e);
        }
        Mutation::DuplicateLine(i) => {
            let l = lines(orig);
            let (s, e) = l[i % l.len()];
            let mut line = orig[s..e].to_vec();
            if !line.ends_with(b"\n") {
                line.insert(0, b'\n');
            }
            let at = e;
            b.splice(at..at, line);
        }
        Mutation::Truncate(i) => b.truncate(i % orig.len()),
        Mutation::InsertGarbage(i, g) => {
            let at = i % (orig.len() + 1);
            b.splice(at..at, g.iter().copied());
        }
        Mutation::ReplaceNumber(i, x) => {
            let n = numbers(orig);
            if n.is_empty() {
                return None;
            }
            let (s, e) = n[i % n.len()];
            b.splice(s..e, x.bytes());
        }
    }
    Some(b)
}

// ---------------------------------------------------------------------------------------------
// Bounded, panic-catching parsing and CLI runs

/// Run `f` on its own thread: `Ok(value)`, or `Err` saying it panicked or hung.
fn bounded<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
        let _ = tx.send(r);
    });
    match rx.recv_timeout(PARSE_LIMIT) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(p)) => Err(format!(
            "PANIC: {}",
            p.downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default()
        )),
        Err(_) => Err(format!("HANG: no answer within {PARSE_LIMIT:?}")),
    }
}

/// Exit code of the CLI (`None`: killed by a signal), failing the test on a hang.
fn cli(cwd: &Path, args: &[&str]) -> (Option<i32>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_northbench"))
        .current_dir(cwd)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stderr, &mut s);
        s
    });
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return (status.code(), reader.join().unwrap());
        }
        if t0.elapsed() > CLI_LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("HANG: northbench {args:?} still running after {CLI_LIMIT:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// What a parse said, with what was mutated (for the messages).
fn describe(m: &Mutation, orig: &[u8], mutant: &[u8]) -> String {
    let first_diff = orig
        .iter()
        .zip(mutant)
        .position(|(a, b)| a != b)
        .unwrap_or(orig.len().min(mutant.len()));
    let line = mutant[..first_diff].iter().filter(|&&c| c == b'\n').count() + 1;
    let ls = lines(mutant);
    let text = ls
        .get(line - 1)
        .map(|&(s, e)| String::from_utf8_lossy(&mutant[s..e]).into_owned())
        .unwrap_or_default();
    format!("{m:?}; first change at line {line}: {text:?}")
}

/// The checks every parser error must pass: it names the file; a line, when given, is in the
/// text; a syntax error (`syntax_ok` false) has one.
fn check_error(e: &InputError, file: &Path, text: &[u8], syntax_ok: bool, what: &str) {
    let shown = e.to_string();
    let name = file.file_name().unwrap().to_str().unwrap();
    assert!(
        e.file.ends_with(name) && shown.contains(name),
        "{what}: error does not name {name}: {shown}"
    );
    let n_lines = lines(text).len().max(1);
    if let Some(l) = e.line {
        assert!(
            l >= 1 && l <= n_lines + 1,
            "{what}: line {l} outside the text ({n_lines} lines): {shown}"
        );
    }
    if !syntax_ok && std::str::from_utf8(text).is_ok() {
        assert!(
            e.line.is_some(),
            "{what}: syntax error without a line: {shown}"
        );
    }
}

fn toml_syntax_ok(b: &[u8]) -> bool {
    std::str::from_utf8(b).is_ok_and(|s| s.parse::<toml::Table>().is_ok())
}

fn json_syntax_ok(b: &[u8]) -> bool {
    serde_json::from_slice::<serde_json::Value>(b).is_ok()
}

// ---------------------------------------------------------------------------------------------
// The subjects: the shipped files, a simulated session, a ci-smoke record

/// A session written by `northbench simulate --duration-s 2` (once per test binary).
fn session_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap().keep();
        let out = tmp.join("session");
        let (code, err) = cli(
            &tmp,
            &[
                "simulate",
                "--out",
                out.to_str().unwrap(),
                "--duration-s",
                "2",
            ],
        );
        assert_eq!(code, Some(0), "simulate failed: {err}");
        out
    })
}

/// A record of `northbench run profiles/ci-smoke.toml` on the embedded simulator (once).
fn record_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap().keep();
        let out = tmp.join("record");
        let (code, err) = cli(
            &repo("."),
            &[
                "run",
                "profiles/ci-smoke.toml",
                "--non-interactive",
                "--out",
                out.to_str().unwrap(),
            ],
        );
        assert_eq!(code, Some(0), "ci-smoke run failed: {err}");
        out
    })
}

/// Copy a directory tree (flat files and one level of subdirectories suffice here).
fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dest = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &dest);
        } else {
            std::fs::copy(e.path(), &dest).unwrap();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// One check per kind of file

/// Profile mutant: parser verdict, error checks, and (when refused) `run` must not exit 0.
fn check_profile(src: &Path, m: &Mutation) -> Result<(), TestCaseError> {
    let orig = std::fs::read(src).unwrap();
    let Some(mutant) = apply(&orig, m) else {
        return Ok(());
    };
    let what = format!("{}: {}", src.display(), describe(m, &orig, &mutant));
    // The layout of the repository: the profile's relative calibration path resolves.
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(tmp.path().join("profiles")).unwrap();
    copy_tree(&repo("calibrations"), &tmp.path().join("calibrations"));
    let file = tmp.path().join("profiles").join(src.file_name().unwrap());
    std::fs::write(&file, &mutant).unwrap();
    let f = file.clone();
    let verdict = bounded(move || Profile::read(&f)).map_err(|e| fail(&what, e))?;
    if let Err(e) = &verdict {
        check_error(e, &file, &mutant, toml_syntax_ok(&mutant), &what);
        let out = tmp.path().join("out");
        let (code, err) = cli(
            tmp.path(),
            &[
                "run",
                file.to_str().unwrap(),
                "--non-interactive",
                "--out",
                out.to_str().unwrap(),
            ],
        );
        prop_assert!(
            code.is_some_and(|c| c != 0),
            "{what}: parser refused ({e}) but `run` exited {code:?}: {err}"
        );
    }
    Ok(())
}

/// Device-file mutant: `DeviceFile::load` and `parse` agree; when refused, `check --devices`
/// (which loads the file before any device I/O) must not exit 0.
fn check_device_file(src: &Path, m: &Mutation) -> Result<(), TestCaseError> {
    let orig = std::fs::read(src).unwrap();
    let Some(mutant) = apply(&orig, m) else {
        return Ok(());
    };
    let what = format!("{}: {}", src.display(), describe(m, &orig, &mutant));
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join(src.file_name().unwrap());
    std::fs::write(&file, &mutant).unwrap();
    // What the file names relative to its folder (a replay's logs) is there beside the mutant.
    for entry in std::fs::read_dir(src.parent().unwrap()).unwrap() {
        let sibling = entry.unwrap().path();
        if sibling.is_dir() {
            std::os::unix::fs::symlink(&sibling, tmp.path().join(sibling.file_name().unwrap()))
                .unwrap();
        }
    }
    let f = file.clone();
    let text = mutant.clone();
    let (loaded, parsed) = bounded(move || {
        let loaded = DeviceFile::load(&f);
        let parsed = std::str::from_utf8(&text)
            .ok()
            .map(|s| DeviceFile::parse(s, &f));
        (loaded, parsed)
    })
    .map_err(|e| fail(&what, e))?;
    if let Some(parsed) = &parsed {
        // `load` is `parse` and then a look into the replay logs the file names: it refuses
        // all `parse` refuses, and more only for those logs.
        match (&loaded, parsed) {
            (Ok(_), Err(e)) => prop_assert!(false, "{what}: load took what parse refused: {e}"),
            (Err(e), Ok(_)) => {
                let m = e.to_string();
                prop_assert!(
                    m.contains("rlg.replay.path")
                        || m.contains("turntable.replay.path")
                        || m.contains("rlg.frame.can_id"),
                    "{what}: load refused what parse took, not for a replay log: {m}"
                );
            }
            _ => {}
        }
    }
    if let Err(e) = &loaded {
        check_error(e, &file, &mutant, toml_syntax_ok(&mutant), &what);
        let (code, err) = cli(tmp.path(), &["check", "--devices", file.to_str().unwrap()]);
        prop_assert!(
            code.is_some_and(|c| c != 0),
            "{what}: parser refused ({e}) but `check` exited {code:?}: {err}"
        );
    }
    Ok(())
}

/// Session mutant (of `session.toml` or `samples.csv`): `Session::open` + reading every
/// sample; `solve DIR` must not exit 0 when that fails. Accepted mutants are solved too.
fn check_session(mutate_samples: bool, m: &Mutation) -> Result<(), TestCaseError> {
    let src_dir = session_dir();
    let name = if mutate_samples {
        "samples.csv"
    } else {
        "session.toml"
    };
    let orig = std::fs::read(src_dir.join(name)).unwrap();
    let Some(mutant) = apply(&orig, m) else {
        return Ok(());
    };
    let what = format!("{name}: {}", describe(m, &orig, &mutant));
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("session");
    copy_tree(src_dir, &dir);
    std::fs::write(dir.join(name), &mutant).unwrap();
    let d = dir.clone();
    let verdict = bounded(move || Session::open(&d).and_then(|s| s.read_all()))
        .map_err(|e| fail(&what, e))?;
    let (code, err) = cli(tmp.path(), &["solve", dir.to_str().unwrap()]);
    if let Err(e) = &verdict {
        let syntax_ok = mutate_samples || toml_syntax_ok(&mutant);
        check_error(e, &dir.join(name), &mutant, syntax_ok, &what);
        prop_assert!(
            code.is_some_and(|c| c != 0),
            "{what}: parser refused ({e}) but `solve` exited {code:?}: {err}"
        );
    } else {
        prop_assert!(code.is_some(), "{what}: `solve` killed by a signal: {err}");
    }
    Ok(())
}

/// `record.json` mutant: `TestRecord::read` (what `replay` reads first); when refused,
/// `replay` must not exit 0. A sample of accepted mutants is replayed too.
fn check_record(m: &Mutation, replay_accepted: bool) -> Result<(), TestCaseError> {
    let src = record_dir().join("record.json");
    let orig = std::fs::read(&src).unwrap();
    let Some(mutant) = apply(&orig, m) else {
        return Ok(());
    };
    let what = format!("record.json: {}", describe(m, &orig, &mutant));
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("record");
    copy_tree(record_dir(), &dir);
    let file = dir.join("record.json");
    std::fs::write(&file, &mutant).unwrap();
    let f = file.clone();
    let verdict = bounded(move || TestRecord::read(&f)).map_err(|e| fail(&what, e))?;
    if verdict.is_ok() && !replay_accepted {
        return Ok(());
    }
    let out = tmp.path().join("replayed");
    let (code, err) = cli(
        tmp.path(),
        &[
            "replay",
            dir.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    );
    match &verdict {
        Err(e) => {
            check_error(e, &file, &mutant, json_syntax_ok(&mutant), &what);
            prop_assert!(
                code.is_some_and(|c| c != 0),
                "{what}: parser refused ({e}) but `replay` exited {code:?}: {err}"
            );
        }
        Ok(_) => prop_assert!(code.is_some(), "{what}: `replay` killed by a signal: {err}"),
    }
    Ok(())
}

fn fail(what: &str, e: String) -> TestCaseError {
    TestCaseError::fail(format!("{what}: {e}"))
}

fn cases(n: u32) -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(n);
    ProptestConfig {
        cases,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(cases(128))]

    #[test]
    fn mutated_profiles_are_refused_or_accepted_never_a_panic(
        file in prop::sample::select(shipped("profiles")),
        m in mutation(),
    ) {
        check_profile(&file, &m)?;
    }

    #[test]
    fn mutated_device_files_are_refused_or_accepted_never_a_panic(
        file in prop::sample::select(shipped("devices")),
        m in mutation(),
    ) {
        check_device_file(&file, &m)?;
    }
}

proptest! {
    #![proptest_config(cases(96))]

    #[test]
    fn mutated_sessions_are_refused_or_solved_never_a_panic(
        samples in any::<bool>(),
        m in mutation(),
    ) {
        check_session(samples, &m)?;
    }
}

proptest! {
    #![proptest_config(cases(64))]

    #[test]
    fn mutated_records_are_refused_or_replayed_never_a_panic(
        m in mutation(),
        replay_accepted in prop::bool::weighted(0.15),
    ) {
        check_record(&m, replay_accepted)?;
    }
}

// ---------------------------------------------------------------------------------------------
// Sweep: every number of every shipped file replaced by a value no physical key can hold

/// Numbers that are nonsense for every key (TOML spells the infinities `inf`).
const NONSENSE: &[&str] = &["1e308", "-1e308", "nan", "inf", "-inf"];

/// Validation gaps found by this sweep and reported (not fixed here: src/ is not ours):
/// `kind:table.key` that accept at least one of [`NONSENSE`]. Another engineer is adding range
/// validation to device files; when a gap closes, the sweep says so and it leaves this list.
const KNOWN_GAPS: &[&str] = &[
    // Device files: no range checks yet on these (being added by another engineer).
    "device:turntable.max_rate_dps",
    "device:turntable.max_accel_dps2",
    "device:turntable.rate_tolerance_dps",
    "device:turntable.settle_timeout_s",
    "device:turntable.request_timeout_s",
    "device:turntable.reconnect_backoff_s",
    "device:turntable.modbus.registers.rate_setpoint.scale",
    "device:turntable.modbus.registers.accel_setpoint.scale",
    "device:turntable.modbus.registers.rate.scale",
    "device:turntable.modbus.registers.angle.scale",
    "device:turntable.modbus.registers.capture_data.scale",
    "device:rlg.sample_rate_hz",
    "device:rlg.receive_timeout_s",
    "device:rlg.frame.latched_angle.scale_deg_per_lsb",
    "device:instrument.latitude_deg",
    "device:instrument.reference_azimuth_deg",
    "device:instrument.scale_factor_arcsec_per_pulse",
    "device:instrument.sensitive_axis_elevation_deg",
    "device:sim.latitude_deg",
    "device:sim.tilt_deg",
    "device:sim.azimuth_deg",
    "device:sim.scale_arcsec_per_count",
    "device:sim.arw_deg_per_sqrt_h",
    "device:sim.encoder.a0_arcsec",
    // Sessions: the `[run]` provenance rate is not checked (nan, inf, -1e308 pass).
    "session:run.rate_dps",
];

/// The number literals of a TOML text that are values: after a `=` on their line, outside
/// strings and comments. Each with its `table.key` (the `[table]` above, the key before it).
fn toml_values(b: &[u8]) -> Vec<((usize, usize), String)> {
    let text = String::from_utf8_lossy(b);
    let mut out = Vec::new();
    for (s, e) in numbers(b) {
        let line_start = b[..s]
            .iter()
            .rposition(|&c| c == b'\n')
            .map_or(0, |i| i + 1);
        let before = &text[line_start..s];
        if before.contains('#') || before.matches('"').count() % 2 == 1 {
            continue;
        }
        let Some(eq) = before.rfind('=') else {
            continue;
        };
        let key = before[..eq]
            .rsplit(['{', ',', ' '])
            .find(|k| !k.trim().is_empty())
            .unwrap_or("")
            .trim()
            .to_string();
        let table = text[..line_start]
            .lines()
            .rev()
            .find_map(|l| {
                let l = l.trim();
                (l.starts_with('[') && !l.contains('='))
                    .then(|| l.trim_matches(['[', ']']).to_string())
            })
            .unwrap_or_default();
        let (outer, _) = before.split_once('=').unwrap_or(("", ""));
        let outer = outer.trim();
        let dotted = if outer == key || outer.is_empty() {
            format!("{table}.{key}")
        } else {
            format!("{table}.{outer}.{key}")
        };
        out.push(((s, e), dotted.trim_start_matches('.').to_string()));
    }
    out
}

/// `kind:table.key` → the values of [`NONSENSE`] the parser accepted there.
type Gaps = std::collections::BTreeMap<String, Vec<String>>;

fn sweep(kind: &str, file: &Path, parse: impl Fn(&Path) -> bool, gaps: &mut Gaps) {
    let orig = std::fs::read(file).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(tmp.path().join("profiles")).unwrap();
    copy_tree(&repo("calibrations"), &tmp.path().join("calibrations"));
    let mutant_path = tmp.path().join("profiles").join(file.file_name().unwrap());
    for ((s, e), key) in toml_values(&orig) {
        for x in NONSENSE {
            let mut b = orig.clone();
            b.splice(s..e, x.bytes());
            std::fs::write(&mutant_path, &b).unwrap();
            if parse(&mutant_path) {
                let line = orig[..s].iter().filter(|&&c| c == b'\n').count() + 1;
                gaps.entry(format!("{kind}:{key}"))
                    .or_default()
                    .push(format!(
                        "{}:{line} = {x}",
                        file.file_name().unwrap().to_string_lossy()
                    ));
            }
        }
    }
}

/// Every key of every shipped TOML file given ±1e308, ±inf or nan: each one the parser accepts
/// is a validation gap. Known gaps (reported) are listed; any other fails.
#[test]
fn nonsense_numbers_are_refused_by_validation() {
    let mut gaps = Gaps::new();
    for p in shipped("profiles") {
        sweep("profile", &p, |f| Profile::read(f).is_ok(), &mut gaps);
    }
    for d in shipped("devices") {
        sweep("device", &d, |f| DeviceFile::load(f).is_ok(), &mut gaps);
    }
    let session = session_dir();
    let check_session = |f: &Path| {
        let dir = f.parent().unwrap().join("s");
        copy_tree(session, &dir);
        std::fs::copy(f, dir.join("session.toml")).unwrap();
        let ok = Session::open(&dir).and_then(|s| s.read_all()).is_ok();
        std::fs::remove_dir_all(&dir).unwrap();
        ok
    };
    sweep(
        "session",
        &session.join("session.toml"),
        check_session,
        &mut gaps,
    );
    let mut unknown = Vec::new();
    for (key, where_) in &gaps {
        let known = KNOWN_GAPS.contains(&key.as_str());
        eprintln!(
            "{} {key}: accepts {}",
            if known { "KNOWN GAP" } else { "NEW GAP" },
            where_.join(", ")
        );
        if !known {
            unknown.push(key.clone());
        }
    }
    for k in KNOWN_GAPS {
        if !gaps.contains_key(*k) {
            eprintln!("CLOSED GAP {k}: no longer accepts nonsense; remove it from KNOWN_GAPS");
        }
    }
    assert!(
        unknown.is_empty(),
        "keys that accept ±1e308, ±inf or nan: {unknown:?}"
    );
}

#[test]
fn the_toml_values_are_found_with_their_keys() {
    let text = b"[a]\nx = 1 # 2\ns = \"3\"\n[b.c]\nh = [ { k = 1, v = -2.5 } ]\n";
    let v: Vec<String> = toml_values(text).into_iter().map(|(_, k)| k).collect();
    assert_eq!(v, ["a.x", "b.c.h.k", "b.c.h.v"]);
}

#[test]
fn the_mutations_do_what_they_say() {
    let text = b"a = 1\nb = -2.5e-3\n";
    assert_eq!(numbers(text), vec![(4, 5), (10, 17)]);
    let first = 0;
    assert_eq!(
        apply(text, &Mutation::DeleteLine(first)).unwrap(),
        b"b = -2.5e-3\n"
    );
    assert_eq!(
        apply(text, &Mutation::DuplicateLine(first)).unwrap(),
        b"a = 1\na = 1\nb = -2.5e-3\n"
    );
    assert_eq!(
        apply(text, &Mutation::ReplaceNumber(first, "nan")).unwrap(),
        b"a = nan\nb = -2.5e-3\n"
    );
    assert_eq!(apply(text, &Mutation::Truncate(first)).unwrap(), b"");
    assert_eq!(
        apply(text, &Mutation::InsertGarbage(first, vec![0, 0xff])).unwrap(),
        b"\0\xffa = 1\nb = -2.5e-3\n"
    );
    assert!(apply(b"x = \"y\"\n", &Mutation::ReplaceNumber(first, "0")).is_none());
}
