//! The JSON test record (`record.json`), in the spirit of OpenHTF's: who, what, with which
//! devices and profile, phases with start and end, every measurement with value, unit, limits
//! and outcome, every run (also one that ended early) and the overall outcome.
//!
//! A record is self-contained: the profile and the calibration it applied are copied into the
//! record directory (with their SHA-256), and every path in `record.json` is relative to that
//! directory, so a record that is moved or copied replays from itself alone. It is written
//! atomically (a temporary file, synced, renamed), never truncated. It is also user input for
//! `replay`: [`TestRecord::read`] refuses unknown keys, paths that leave the record directory
//! and malformed hashes, with the file, the line and the key. The format is documented in
//! `docs/procedures.md` (The record).

use super::profile::{Limit, Profile};
use super::{ProcedureError, RunContext, RunPlan, RunRecording};
use crate::input::InputError;
use crate::model::EncoderError;
use crate::session::WriteError;
use crate::solve::Solution;
use crate::time::utc_now;
use serde::{Deserialize, Deserializer, Serialize};
use std::path::{Component, Path};

/// The record's file name in the record directory.
pub const RECORD_FILE: &str = "record.json";
/// The report's file name in the record directory.
pub const REPORT_FILE: &str = "report.html";
/// The copy of the profile in the record directory.
pub const PROFILE_COPY: &str = "profile.toml";
/// The copy of the calibration the profile applied (`procedure.calibration_file`).
pub const APPLIED_CALIBRATION_COPY: &str = "applied-calibration.toml";
/// The copy of the DUT characterization file the profile names (`procedure.dut_file`).
pub const APPLIED_DUT_COPY: &str = "applied-dut.toml";
/// The calibration a turntable-calibration procedure writes.
pub const WRITTEN_CALIBRATION: &str = "calibration.toml";
/// The DUT characterization file a gyro characterization writes into its record folder.
pub const WRITTEN_DUT: &str = "dut.toml";
/// The `record_format` this version writes and reads. 2: self-contained records (copies with
/// hashes, relative paths, interrupted runs listed).
pub const RECORD_FORMAT: u32 = 2;

/// Outcome of a measurement, a phase or the whole procedure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum Outcome {
    Pass,
    /// Within the limit but outside the marginal band: passes, flagged.
    Marginal,
    Fail,
    Aborted,
    Error,
    /// Recorded for information, no limit.
    Info,
    /// The record of a procedure still going on (written after every run, so a killed
    /// process leaves a record that says how far it got); never a final outcome.
    Running,
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Outcome::Pass => "PASS",
            Outcome::Marginal => "MARGINAL",
            Outcome::Fail => "FAIL",
            Outcome::Aborted => "ABORTED",
            Outcome::Error => "ERROR",
            Outcome::Info => "INFO",
            Outcome::Running => "RUNNING",
        })
    }
}

/// A number that JSON writes as `null` when it is not finite (a run not solved, a value that
/// came out NaN) and reads back as NaN: never a made-up value.
fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn nan_pairs_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<(f64, f64)>, D::Error> {
    let v = Vec::<(Option<f64>, Option<f64>)>::deserialize(d)?;
    Ok(v.into_iter()
        .map(|(a, b)| (a.unwrap_or(f64::NAN), b.unwrap_or(f64::NAN)))
        .collect())
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Measurement {
    pub name: String,
    /// In `unit`; `null` in JSON when not a number (then the outcome is FAIL or INFO).
    #[serde(deserialize_with = "nan_if_null")]
    pub value: f64,
    pub unit: String,
    /// Applies to |value|.
    pub limit: Option<Limit>,
    pub outcome: Outcome,
}

impl Measurement {
    pub fn judged(name: String, value: f64, unit: &str, limit: &Limit) -> Self {
        Measurement {
            name,
            value,
            unit: unit.into(),
            limit: Some(*limit),
            outcome: super::judge(value, limit),
        }
    }

    pub fn info(name: String, value: f64, unit: &str) -> Self {
        Measurement {
            name,
            value,
            unit: unit.into(),
            limit: None,
            outcome: Outcome::Info,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Phase {
    pub name: String,
    /// UTC, RFC 3339.
    pub start_utc: String,
    pub end_utc: Option<String>,
    pub outcome: Outcome,
    pub measurements: Vec<Measurement>,
}

impl Phase {
    pub fn start(name: String) -> Self {
        Phase {
            name,
            start_utc: utc_now(),
            end_utc: None,
            outcome: Outcome::Pass,
            measurements: Vec::new(),
        }
    }

    pub fn finish(&mut self) {
        self.end_utc = Some(utc_now());
        self.outcome = worst(self.measurements.iter().map(|m| m.outcome));
    }
}

/// The worst of several outcomes (ERROR beats ABORTED beats FAIL beats MARGINAL beats PASS;
/// INFO counts as PASS).
pub fn worst(outcomes: impl Iterator<Item = Outcome>) -> Outcome {
    let rank = |o: Outcome| match o {
        Outcome::Pass | Outcome::Info => 0,
        Outcome::Marginal => 1,
        Outcome::Fail => 2,
        Outcome::Aborted => 3,
        Outcome::Error | Outcome::Running => 4,
    };
    outcomes.fold(Outcome::Pass, |a, b| if rank(b) > rank(a) { b } else { a })
}

/// How the recording of a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunEnd {
    /// Still recording (a record written while the run goes on; left so by a killed process).
    Running,
    /// Recorded to the end.
    Recorded,
    /// Stopped by the operator (the first Ctrl-C or SIGTERM); what was recorded is kept.
    Aborted,
    /// Ended by a failure: a device error, a failed write.
    Error,
    /// Ended by the emergency stop (the second Ctrl-C): the process exited 130.
    EmergencyStop,
}

impl RunEnd {
    /// The word for `[run] outcome` in the run's `session.toml`.
    pub fn as_str(self) -> &'static str {
        match self {
            RunEnd::Running => "running",
            RunEnd::Recorded => "recorded",
            RunEnd::Aborted => "aborted",
            RunEnd::Error => "error",
            RunEnd::EmergencyStop => "emergency-stop",
        }
    }
}

/// The session directory of run `index` (0-based), relative to the record directory.
pub fn run_dir_name(index: usize) -> String {
    format!("run-{:02}", index + 1)
}

/// One run: what was planned, what was recorded and how it ended, and its solution. Values
/// that do not exist for the run (not solved, ended early) are `null` in JSON.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSummary {
    /// 1-based run number over the procedure.
    pub run: usize,
    /// The session directory, relative to the record directory (`run-01`, …).
    pub session: String,
    /// `"cw"` or `"ccw"`, as commanded.
    pub direction: String,
    /// Commanded table rate magnitude, °/s.
    pub rate_dps: f64,
    /// Base angle of the run's position, degrees.
    pub base_angle_deg: f64,
    /// UTC, RFC 3339.
    pub started_utc: String,
    pub ended_utc: Option<String>,
    /// How the recording ended.
    pub ended: RunEnd,
    /// Why it ended early (the error as reported), when it did.
    pub end_reason: Option<String>,
    /// Rows in the session's `samples.csv` (as the recorder counted them; for a run that
    /// ended early, the whole rows on disk).
    pub samples: u64,
    /// Whole revolutions planned from the zero pulse (the profile's duration rounded up).
    pub revolutions: u64,
    /// Their nominal time, `revolutions × 360 / rate`, s.
    pub recorded_duration_s: f64,
    /// `"latched"`, `"timestamped"` (the weaker mode) or `"replayed"`; null for a run that
    /// ended early.
    pub sync_mode: Option<String>,
    /// Fitted azimuth, degrees in [0, 360); null when not solved.
    #[serde(deserialize_with = "nan_if_null")]
    pub azimuth_deg: f64,
    /// Its formal 1σ, arcsec; null when not solved.
    #[serde(deserialize_with = "nan_if_null")]
    pub azimuth_sigma_arcsec: f64,
    /// Reference + base angle, degrees in [0, 360).
    pub expected_azimuth_deg: Option<f64>,
    /// Azimuth − expected, arcsec, wrapped to ±180°.
    pub error_arcsec: Option<f64>,
    /// Fitted / expected Earth-rate amplitude; null when not solved.
    #[serde(deserialize_with = "nan_if_null")]
    pub earth_amplitude_ratio: f64,
    pub gyro_bias_deg_per_h: Option<f64>,
    /// The ARW the solve used, °/√h, and where it came from (`"stated"`, `"estimated"`,
    /// `"characterized"`, …); null when not solved.
    #[serde(default)]
    pub arw_deg_per_sqrt_h: Option<f64>,
    #[serde(default)]
    pub noise_source: Option<String>,
    /// The table axis' lean: `"compensated: …"` or `"not compensated"`; null when not solved.
    #[serde(default)]
    pub tilt: Option<String>,
    /// The base inclinometer's readings before and after the run (benches with one).
    #[serde(default)]
    pub inclinometer: Option<super::InclinometerReadings>,
    /// True when the run was recorded to the end and solved from complete data.
    pub complete: bool,
    pub integrity_notes: Vec<String>,
    pub warnings: Vec<String>,
    /// Unexplained gyro angle as encoder-equivalent error (arcsec) against table angle
    /// (degrees, bin centres).
    #[serde(deserialize_with = "nan_pairs_if_null")]
    pub residual_profile: Vec<(f64, f64)>,
}

impl RunSummary {
    /// A run that has just started recording.
    pub fn running(plan: &RunPlan, started_utc: String) -> Self {
        RunSummary {
            run: plan.index + 1,
            session: run_dir_name(plan.index),
            direction: plan.direction.as_str().into(),
            rate_dps: plan.rate_dps,
            base_angle_deg: plan.base_angle_deg,
            started_utc,
            ended_utc: None,
            ended: RunEnd::Running,
            end_reason: None,
            samples: 0,
            revolutions: plan.revolutions(),
            recorded_duration_s: plan.recorded_duration_s(),
            sync_mode: None,
            azimuth_deg: f64::NAN,
            azimuth_sigma_arcsec: f64::NAN,
            expected_azimuth_deg: None,
            error_arcsec: None,
            earth_amplitude_ratio: f64::NAN,
            gyro_bias_deg_per_h: None,
            arw_deg_per_sqrt_h: None,
            noise_source: None,
            tilt: None,
            inclinometer: None,
            complete: false,
            integrity_notes: Vec::new(),
            warnings: Vec::new(),
            residual_profile: Vec::new(),
        }
    }

    /// The run was recorded to the end (not yet solved).
    pub fn recorded(&mut self, rec: &RunRecording) {
        self.ended = RunEnd::Recorded;
        self.ended_utc = Some(utc_now());
        self.samples = rec.samples;
        self.sync_mode = Some(rec.sync_mode.clone());
        self.integrity_notes = rec.integrity_notes.clone();
        self.inclinometer = rec.inclinometer.clone();
        self.complete = true;
    }

    /// The run ended early with `error`; `rows` whole rows are on disk.
    pub fn interrupted(&mut self, error: &ProcedureError, rows: u64) {
        self.ended = match error {
            ProcedureError::Aborted(_) => RunEnd::Aborted,
            _ => RunEnd::Error,
        };
        self.ended_utc = Some(utc_now());
        self.end_reason = Some(error.to_string());
        self.samples = rows;
        self.complete = false;
        self.warnings
            .push("not solved: the recording ended early".into());
    }

    /// The run's solution; `expected` is the expected azimuth (reference + base), degrees.
    pub fn solved(&mut self, sol: &Solution, expected: Option<f64>) {
        self.azimuth_deg = sol.azimuth_deg;
        self.azimuth_sigma_arcsec = sol.azimuth_sigma_arcsec;
        self.expected_azimuth_deg = expected.map(crate::model::wrap_deg_0_360);
        self.error_arcsec =
            expected.map(|e| crate::model::wrap_deg_pm180(sol.azimuth_deg - e) * 3600.0);
        self.earth_amplitude_ratio = sol.earth_amplitude_ratio;
        self.gyro_bias_deg_per_h = sol.sessions.first().and_then(|s| s.gyro_bias_deg_per_h);
        self.arw_deg_per_sqrt_h = sol.sessions.first().map(|s| s.noise.arw_deg_per_sqrt_h);
        self.noise_source = sol.sessions.first().map(|s| s.noise.source.to_string());
        self.tilt = Some(sol.tilt.summary());
        self.complete = sol.complete();
        self.warnings.extend(sol.warnings.iter().cloned());
        self.residual_profile = sol
            .sessions
            .first()
            .map(|s| s.residual_profile.clone())
            .unwrap_or_default();
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TestRecord {
    /// [`RECORD_FORMAT`].
    pub record_format: u32,
    pub station: String,
    pub dut_serial: Option<String>,
    pub operator: Option<String>,
    /// What recorded the runs (the acquirer's one-line description; text, not a path the
    /// record uses).
    pub devices: String,
    /// The copy of the profile, relative to the record directory ([`PROFILE_COPY`]).
    pub profile: String,
    /// SHA-256 of that copy (and of the profile file it was copied from), lowercase hex.
    pub profile_sha256: String,
    pub profile_name: String,
    pub software_version: String,
    pub start_utc: String,
    pub end_utc: Option<String>,
    /// `"PASS"`, `"FAIL"`, `"ABORTED"` or `"ERROR"` (a MARGINAL measurement still passes);
    /// `"RUNNING"` while the procedure goes on.
    pub outcome: Outcome,
    pub phases: Vec<Phase>,
    /// Every run started, in order, also one that ended early.
    pub runs: Vec<RunSummary>,
    pub reference_azimuth_deg: Option<f64>,
    /// The copy of the calibration the profile applied (`procedure.calibration_file`),
    /// relative to the record directory ([`APPLIED_CALIBRATION_COPY`]); null when none.
    pub calibration_file: Option<String>,
    /// SHA-256 of that copy, lowercase hex.
    pub calibration_sha256: Option<String>,
    /// The copy of the DUT characterization file the profile names (`procedure.dut_file`),
    /// relative ([`APPLIED_DUT_COPY`]); null when none.
    #[serde(default)]
    pub dut_file: Option<String>,
    /// SHA-256 of that copy, lowercase hex.
    #[serde(default)]
    pub dut_sha256: Option<String>,
    /// Calibration procedures: the calibration written ([`WRITTEN_CALIBRATION`]), relative.
    pub written_calibration_file: Option<String>,
    pub written_calibration_sha256: Option<String>,
    /// Calibration procedures: the encoder error estimated (what that file holds).
    pub calibration: Option<EncoderError>,
    /// Gyro characterizations: the DUT file written ([`WRITTEN_DUT`]), relative, and its hash.
    #[serde(default)]
    pub written_dut_file: Option<String>,
    #[serde(default)]
    pub written_dut_sha256: Option<String>,
    /// Gyro characterizations: the Allan deviation of the runs pooled and its fitted terms
    /// (also `allan.csv`, `allan.svg` in the record folder).
    #[serde(default)]
    pub allan: Option<crate::allan::AllanReport>,
    /// Why the procedure ended early (ABORTED or ERROR).
    pub error: Option<String>,
}

impl TestRecord {
    /// A new record of `profile` (its copy and hash are filled in by the procedure).
    pub fn new(profile: &Profile, ctx: &RunContext, devices: String) -> Self {
        TestRecord {
            record_format: RECORD_FORMAT,
            station: ctx
                .station
                .clone()
                .unwrap_or_else(|| std::env::var("HOSTNAME").unwrap_or_else(|_| "unknown".into())),
            dut_serial: ctx.dut_serial.clone(),
            operator: ctx.operator.clone(),
            devices,
            profile: PROFILE_COPY.into(),
            profile_sha256: String::new(),
            profile_name: profile.procedure.name.clone(),
            software_version: env!("CARGO_PKG_VERSION").into(),
            start_utc: utc_now(),
            end_utc: None,
            outcome: Outcome::Running,
            phases: Vec::new(),
            runs: Vec::new(),
            reference_azimuth_deg: profile.site.reference_azimuth_deg,
            calibration_file: None,
            calibration_sha256: None,
            dut_file: None,
            dut_sha256: None,
            written_calibration_file: None,
            written_calibration_sha256: None,
            calibration: None,
            written_dut_file: None,
            written_dut_sha256: None,
            allan: None,
            error: None,
        }
    }

    /// Close the record: the overall outcome is the worst phase outcome, MARGINAL counting as
    /// PASS.
    pub fn finish(&mut self) {
        self.end_utc = Some(utc_now());
        self.outcome = match worst(self.phases.iter().map(|p| p.outcome)) {
            Outcome::Marginal | Outcome::Info => Outcome::Pass,
            o => o,
        };
    }

    /// Write as JSON to `path`, atomically (never a truncated record; a failed write leaves
    /// the previous version).
    pub fn write(&self, path: &Path) -> Result<(), WriteError> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| WriteError::new(path, std::io::Error::other(e)))?;
        crate::session::write_atomically(path, text.as_bytes())
            .map_err(|e| WriteError::new(path, e))
    }

    /// Read and check a record (`DIR/record.json`): unknown keys, a `record_format` other
    /// than [`RECORD_FORMAT`], paths that leave the record directory and malformed hashes
    /// are errors naming the file, the line and the key.
    pub fn read(path: &Path) -> Result<Self, InputError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            InputError::file(
                path,
                format!("cannot read: {e} (is this a directory written by `northbench run`?)"),
            )
        })?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| json_error(path, &text, &e))?;
        match value.get("record_format").and_then(|v| v.as_u64()) {
            Some(f) if f == u64::from(RECORD_FORMAT) => {}
            Some(f) => {
                return Err(InputError::key(
                    path,
                    "record_format",
                    format!("{f}: this northbench reads records of format {RECORD_FORMAT}"),
                ))
            }
            None => {
                return Err(InputError::key(
                    path,
                    "record_format",
                    format!(
                        "missing: written by a northbench before self-contained records (format {RECORD_FORMAT}); such a record names files outside itself and cannot be replayed safely"
                    ),
                ))
            }
        }
        let rec: TestRecord =
            serde_json::from_str(&text).map_err(|e| json_error(path, &text, &e))?;
        rec.validate(path)?;
        Ok(rec)
    }

    fn validate(&self, path: &Path) -> Result<(), InputError> {
        check_inside(path, "profile", &self.profile)?;
        check_sha256(path, "profile_sha256", &self.profile_sha256)?;
        match (&self.calibration_file, &self.calibration_sha256) {
            (Some(f), Some(h)) => {
                check_inside(path, "calibration_file", f)?;
                check_sha256(path, "calibration_sha256", h)?;
            }
            (None, None) => {}
            _ => {
                return Err(InputError::key(
                    path,
                    "calibration_sha256",
                    "`calibration_file` and `calibration_sha256` go together",
                ))
            }
        }
        if let Some(f) = &self.written_calibration_file {
            check_inside(path, "written_calibration_file", f)?;
        }
        if let Some(h) = &self.written_calibration_sha256 {
            check_sha256(path, "written_calibration_sha256", h)?;
        }
        let mut seen = std::collections::BTreeSet::new();
        for (i, r) in self.runs.iter().enumerate() {
            let key = |k: &str| format!("runs[{i}].{k}");
            if r.run == 0 || !seen.insert(r.run) {
                return Err(InputError::key(
                    path,
                    &key("run"),
                    format!("{}: run numbers start at 1 and appear once", r.run),
                ));
            }
            check_inside(path, &key("session"), &r.session)?;
            if !matches!(r.direction.as_str(), "cw" | "ccw") {
                return Err(InputError::key(
                    path,
                    &key("direction"),
                    format!("`{}`: expected \"cw\" or \"ccw\"", r.direction),
                ));
            }
        }
        Ok(())
    }
}

/// A `record.json` path must stay inside the record directory: relative, no `..`.
fn check_inside(file: &Path, key: &str, p: &str) -> Result<(), InputError> {
    let path = Path::new(p);
    let inside = !p.is_empty()
        && path
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
    if inside {
        Ok(())
    } else {
        Err(InputError::key(
            file,
            key,
            format!("`{p}` is not a path inside the record directory (relative, without `..`): a record reads nothing outside itself"),
        ))
    }
}

fn check_sha256(file: &Path, key: &str, h: &str) -> Result<(), InputError> {
    if h.len() == 64
        && h.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
    {
        Ok(())
    } else {
        Err(InputError::key(
            file,
            key,
            format!("`{h}` is not a SHA-256 (64 lowercase hex digits)"),
        ))
    }
}

/// SHA-256 of `bytes`, lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest as _;
    use std::fmt::Write as _;
    let digest = sha2::Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// Check that `file` (a copy inside a record) still has the hash `record.json` gives for it
/// under `key`.
pub fn check_copy(record: &Path, key: &str, file: &Path, sha256: &str) -> Result<(), InputError> {
    let bytes =
        std::fs::read(file).map_err(|e| InputError::file(file, format!("cannot read: {e}")))?;
    let got = sha256_hex(&bytes);
    if got == sha256 {
        Ok(())
    } else {
        Err(InputError::key(
            record,
            key,
            format!(
                "{} has SHA-256 {got}, the record says {sha256}: the copy was changed after it was recorded",
                file.display()
            ),
        ))
    }
}

/// A JSON error with the file, the line and the key: the field the message names, else the
/// `"key":` on the offending line.
fn json_error(path: &Path, text: &str, e: &serde_json::Error) -> InputError {
    let full = e.to_string();
    let message = match full.rfind(" at line ") {
        Some(i) => full[..i].to_string(),
        None => full,
    };
    let line = e.line();
    let named = (message.starts_with("unknown field") || message.starts_with("missing field"))
        .then(|| {
            let start = message.find('`')? + 1;
            let len = message[start..].find('`')?;
            Some(message[start..start + len].to_string())
        })
        .flatten();
    let key = named.or_else(|| {
        let l = text.lines().nth(line.checked_sub(1)?)?.trim_start();
        let rest = l.strip_prefix('"')?;
        let end = rest.find('"')?;
        rest[end + 1..]
            .trim_start()
            .starts_with(':')
            .then(|| rest[..end].to_string())
    });
    if line == 0 {
        return InputError {
            file: path.to_owned(),
            line: None,
            key,
            message,
        };
    }
    InputError {
        file: path.to_owned(),
        line: Some(line),
        key,
        message,
    }
}

/// A failed write to a recording is a recording failure (exit 3), except a session already
/// there, which is the user's choice of `--out` (bad input).
impl From<WriteError> for ProcedureError {
    fn from(e: WriteError) -> Self {
        if e.is_existing_recording() {
            ProcedureError::Input(e.into())
        } else {
            ProcedureError::Recording {
                path: e.path,
                source: e.source,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_outcome() {
        use Outcome::*;
        assert_eq!(worst([Pass, Marginal, Info].into_iter()), Marginal);
        assert_eq!(worst([Pass, Fail, Marginal].into_iter()), Fail);
        assert_eq!(worst([Fail, Aborted].into_iter()), Aborted);
        assert_eq!(worst(std::iter::empty()), Pass);
    }

    #[test]
    fn sha256_of_known_text() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn paths_must_stay_inside_the_record() {
        let f = Path::new("record.json");
        for ok in ["profile.toml", "run-01", "./run-02", "a/b.toml"] {
            assert!(check_inside(f, "k", ok).is_ok(), "{ok}");
        }
        for bad in [
            "",
            "/tmp/profile.toml",
            "../calibrations/x.toml",
            "run-01/../../x",
        ] {
            let e = check_inside(f, "k", bad).unwrap_err();
            assert_eq!(e.key.as_deref(), Some("k"), "{bad}");
        }
    }

    #[test]
    fn json_errors_name_line_and_key() {
        let text = "{\n  \"record_format\": 2,\n  \"bogus\": 1\n}";
        let e = serde_json::from_str::<TestRecord>(text).unwrap_err();
        let e = json_error(Path::new("record.json"), text, &e);
        assert_eq!(e.key.as_deref(), Some("bogus"), "{e}");
        assert_eq!(e.line, Some(3), "{e}");
        let text = "{\n  \"record_format\": \"two\"\n}";
        let e = serde_json::from_str::<TestRecord>(text).unwrap_err();
        let e = json_error(Path::new("record.json"), text, &e);
        assert_eq!(e.key.as_deref(), Some("record_format"), "{e}");
        assert_eq!(e.line, Some(2), "{e}");
    }
}
