//! The SQLite store: opened in WAL mode with a busy timeout, so benches that finish at the
//! same moment all land (each index is one `BEGIN IMMEDIATE` transaction, retried while
//! another process holds the write lock), and queried for `northbench history`.

use super::rows::{CalibrationRow, HarmonicRow, MeasurementRow, RecordRows, RunRow};
use super::schema::{MIGRATIONS, SCHEMA_VERSION};
use super::{DbTarget, ResultsError};
use rusqlite::{
    params, Connection, ErrorCode, OptionalExtension, Transaction, TransactionBehavior,
};
use serde::Serialize;
use std::path::Path;
use std::time::{Duration, Instant};

/// How long a write waits for another process's lock before it is an error.
const BUSY_TIMEOUT: Duration = Duration::from_secs(30);

/// An open results database.
pub struct ResultsDb {
    conn: Connection,
    /// How messages name it.
    name: String,
}

/// What `history` selects; `None` selects all.
#[derive(Debug, Clone, Default)]
pub struct HistoryFilter {
    pub dut_serial: Option<String>,
    pub turntable_id: Option<String>,
    pub profile_name: Option<String>,
    /// `PASS`, `FAIL`, … (upper case, as in the record).
    pub outcome: Option<String>,
    /// Records started at or after this UTC date or time (`YYYY-MM-DD` or RFC 3339).
    pub since_utc: Option<String>,
}

/// One record as `history` lists it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HistoryRecord {
    pub id: i64,
    pub dut_serial: Option<String>,
    pub profile: String,
    pub outcome: String,
    pub start_utc: String,
    pub end_utc: Option<String>,
    /// The record folder.
    pub path: String,
    pub station: String,
    pub operator: Option<String>,
    pub software_version: String,
    pub turntable_id: Option<String>,
    pub reference_azimuth_deg: Option<f64>,
    pub mean_azimuth_error_arcsec: Option<f64>,
    pub runs: i64,
}

impl ResultsDb {
    /// Open (creating the file, its folder and the tables when missing) and bring the schema
    /// up to date.
    pub fn open(target: &DbTarget) -> Result<ResultsDb, ResultsError> {
        match target {
            DbTarget::Sqlite(path) => ResultsDb::open_sqlite(path),
            DbTarget::Postgres(_) => Err(ResultsError::Unsupported {
                db: target.display(),
                reason: "this northbench does not reach PostgreSQL yet: give a SQLite file".into(),
            }),
        }
    }

    fn open_sqlite(path: &Path) -> Result<ResultsDb, ResultsError> {
        let name = path.display().to_string();
        let open_err = |reason: String| ResultsError::Open {
            db: name.clone(),
            reason,
        };
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .map_err(|e| open_err(format!("cannot create {}: {e}", parent.display())))?;
        }
        let conn = Connection::open(path).map_err(|e| open_err(e.to_string()))?;
        let mut db = ResultsDb { conn, name };
        db.conn
            .busy_timeout(BUSY_TIMEOUT)
            .map_err(|e| db.error("setting the busy timeout", e))?;
        db.retrying("switching to WAL", |c| {
            c.query_row("PRAGMA journal_mode = WAL", [], |r| r.get::<_, String>(0))
        })?;
        db.conn
            .execute_batch("PRAGMA foreign_keys = ON")
            .map_err(|e| db.error("enabling foreign keys", e))?;
        db.migrate()?;
        Ok(db)
    }

    /// The schema version check and the migrations still to run, in one write transaction.
    fn migrate(&mut self) -> Result<(), ResultsError> {
        let name = self.name.clone();
        self.write("migrating the schema", |tx| {
            tx.execute_batch(
                "CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)",
            )?;
            let found: i64 = tx.query_row(
                "SELECT coalesce(max(version), 0) FROM schema_version",
                [],
                |r| r.get(0),
            )?;
            if found > SCHEMA_VERSION {
                return Ok(Err(ResultsError::NewerSchema {
                    db: name.clone(),
                    found,
                    supported: SCHEMA_VERSION,
                }));
            }
            for (i, sql) in MIGRATIONS.iter().enumerate().skip(found as usize) {
                tx.execute_batch(sql)?;
                tx.execute(
                    "INSERT INTO schema_version (version) VALUES (?1)",
                    [i as i64 + 1],
                )?;
            }
            Ok(Ok(()))
        })?
    }

    /// The schema version of the open database.
    pub fn schema_version(&self) -> Result<i64, ResultsError> {
        self.conn
            .query_row("SELECT max(version) FROM schema_version", [], |r| r.get(0))
            .map_err(|e| self.error("reading the schema version", e))
    }

    /// Index a record folder's rows, replacing what was indexed from the same folder before;
    /// returns the record's id.
    pub fn index(&mut self, rows: &RecordRows) -> Result<i64, ResultsError> {
        self.write("indexing a record", |tx| {
            tx.execute("DELETE FROM records WHERE path = ?1", [&rows.path])?;
            tx.execute(
                "INSERT INTO records (path, record_format, station, dut_serial, operator,
                    profile_name, profile_sha256, devices, software_version, start_utc, end_utc,
                    outcome, error, turntable_id, reference_azimuth_deg,
                    mean_azimuth_error_arcsec, indexed_utc)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17)",
                params![
                    rows.path,
                    rows.record_format,
                    rows.station,
                    rows.dut_serial,
                    rows.operator,
                    rows.profile_name,
                    rows.profile_sha256,
                    rows.devices,
                    rows.software_version,
                    rows.start_utc,
                    rows.end_utc,
                    rows.outcome,
                    rows.error,
                    rows.turntable_id,
                    rows.reference_azimuth_deg,
                    rows.mean_azimuth_error_arcsec,
                    crate::time::utc_now(),
                ],
            )?;
            let id = tx.last_insert_rowid();
            for r in &rows.runs {
                tx.execute(
                    "INSERT INTO runs (record_id, run, session, direction, ended, samples,
                        revolutions, azimuth_deg, azimuth_sigma_arcsec, error_arcsec,
                        earth_amplitude_ratio, arw_deg_per_sqrt_h, noise_source, complete)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
                    params![
                        id,
                        r.run,
                        r.session,
                        r.direction,
                        r.ended,
                        r.samples as i64,
                        r.revolutions as i64,
                        r.azimuth_deg,
                        r.azimuth_sigma_arcsec,
                        r.error_arcsec,
                        r.earth_amplitude_ratio,
                        r.arw_deg_per_sqrt_h,
                        r.noise_source,
                        r.complete,
                    ],
                )?;
            }
            for m in &rows.measurements {
                tx.execute(
                    "INSERT INTO measurements (record_id, seq, phase, name, value, unit,
                        limit_max, limit_marginal, outcome)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                    params![
                        id,
                        m.seq,
                        m.phase,
                        m.name,
                        m.value,
                        m.unit,
                        m.limit_max,
                        m.limit_marginal,
                        m.outcome
                    ],
                )?;
            }
            if let Some(c) = &rows.calibration {
                insert_calibration(tx, Some(id), c)?;
            }
            Ok(id)
        })
    }

    /// Index a calibration file written outside a procedure (`northbench calibrate`).
    pub fn index_calibration(&mut self, cal: &CalibrationRow) -> Result<i64, ResultsError> {
        self.write("indexing a calibration", |tx| {
            insert_calibration(tx, None, cal)
        })
    }

    /// The records `filter` selects, oldest first.
    pub fn history(&self, filter: &HistoryFilter) -> Result<Vec<HistoryRecord>, ResultsError> {
        let run = || -> rusqlite::Result<Vec<HistoryRecord>> {
            let mut st = self.conn.prepare(
                "SELECT r.id, r.dut_serial, r.profile_name, r.outcome, r.start_utc, r.end_utc,
                        r.path, r.station, r.operator, r.software_version, r.turntable_id,
                        r.reference_azimuth_deg, r.mean_azimuth_error_arcsec,
                        (SELECT count(*) FROM runs WHERE runs.record_id = r.id)
                 FROM records r
                 WHERE (?1 IS NULL OR r.dut_serial = ?1)
                   AND (?2 IS NULL OR r.turntable_id = ?2)
                   AND (?3 IS NULL OR r.profile_name = ?3)
                   AND (?4 IS NULL OR r.outcome = ?4)
                   AND (?5 IS NULL OR r.start_utc >= ?5)
                 ORDER BY r.start_utc, r.id",
            )?;
            let rows = st.query_map(
                params![
                    filter.dut_serial,
                    filter.turntable_id,
                    filter.profile_name,
                    filter.outcome,
                    filter.since_utc
                ],
                |r| {
                    Ok(HistoryRecord {
                        id: r.get(0)?,
                        dut_serial: r.get(1)?,
                        profile: r.get(2)?,
                        outcome: r.get(3)?,
                        start_utc: r.get(4)?,
                        end_utc: r.get(5)?,
                        path: r.get(6)?,
                        station: r.get(7)?,
                        operator: r.get(8)?,
                        software_version: r.get(9)?,
                        turntable_id: r.get(10)?,
                        reference_azimuth_deg: r.get(11)?,
                        mean_azimuth_error_arcsec: r.get(12)?,
                        runs: r.get(13)?,
                    })
                },
            )?;
            rows.collect()
        };
        run().map_err(|e| self.error("reading the records", e))
    }

    /// Everything indexed for record `id`, as [`RecordRows`] (None when there is no such
    /// record).
    pub fn record_rows(&self, id: i64) -> Result<Option<RecordRows>, ResultsError> {
        let run = || -> rusqlite::Result<Option<RecordRows>> {
            let head = self
                .conn
                .query_row(
                    "SELECT path, record_format, station, dut_serial, operator, profile_name,
                        profile_sha256, devices, software_version, start_utc, end_utc, outcome,
                        error, turntable_id, reference_azimuth_deg, mean_azimuth_error_arcsec
                     FROM records WHERE id = ?1",
                    [id],
                    |r| {
                        Ok(RecordRows {
                            path: r.get(0)?,
                            record_format: r.get(1)?,
                            station: r.get(2)?,
                            dut_serial: r.get(3)?,
                            operator: r.get(4)?,
                            profile_name: r.get(5)?,
                            profile_sha256: r.get(6)?,
                            devices: r.get(7)?,
                            software_version: r.get(8)?,
                            start_utc: r.get(9)?,
                            end_utc: r.get(10)?,
                            outcome: r.get(11)?,
                            error: r.get(12)?,
                            turntable_id: r.get(13)?,
                            reference_azimuth_deg: r.get(14)?,
                            mean_azimuth_error_arcsec: r.get(15)?,
                            runs: Vec::new(),
                            measurements: Vec::new(),
                            calibration: None,
                        })
                    },
                )
                .optional()?;
            let Some(mut rows) = head else {
                return Ok(None);
            };
            let mut st = self.conn.prepare(
                "SELECT run, session, direction, ended, samples, revolutions, azimuth_deg,
                    azimuth_sigma_arcsec, error_arcsec, earth_amplitude_ratio,
                    arw_deg_per_sqrt_h, noise_source, complete
                 FROM runs WHERE record_id = ?1 ORDER BY run",
            )?;
            rows.runs = st
                .query_map([id], |r| {
                    Ok(RunRow {
                        run: r.get(0)?,
                        session: r.get(1)?,
                        direction: r.get(2)?,
                        ended: r.get(3)?,
                        samples: r.get::<_, i64>(4)? as u64,
                        revolutions: r.get::<_, i64>(5)? as u64,
                        azimuth_deg: r.get(6)?,
                        azimuth_sigma_arcsec: r.get(7)?,
                        error_arcsec: r.get(8)?,
                        earth_amplitude_ratio: r.get(9)?,
                        arw_deg_per_sqrt_h: r.get(10)?,
                        noise_source: r.get(11)?,
                        complete: r.get(12)?,
                    })
                })?
                .collect::<rusqlite::Result<_>>()?;
            let mut st = self.conn.prepare(
                "SELECT seq, phase, name, value, unit, limit_max, limit_marginal, outcome
                 FROM measurements WHERE record_id = ?1 ORDER BY seq",
            )?;
            rows.measurements = st
                .query_map([id], |r| {
                    Ok(MeasurementRow {
                        seq: r.get(0)?,
                        phase: r.get(1)?,
                        name: r.get(2)?,
                        value: r.get(3)?,
                        unit: r.get(4)?,
                        limit_max: r.get(5)?,
                        limit_marginal: r.get(6)?,
                        outcome: r.get(7)?,
                    })
                })?
                .collect::<rusqlite::Result<_>>()?;
            rows.calibration = self.calibration_of(Some(id))?;
            Ok(Some(rows))
        };
        run().map_err(|e| self.error("reading a record", e))
    }

    /// The calibration indexed with record `record_id`.
    fn calibration_of(&self, record_id: Option<i64>) -> rusqlite::Result<Option<CalibrationRow>> {
        let head = self
            .conn
            .query_row(
                "SELECT id, file, turntable_id, date_utc, method, residual_rms_arcsec
                 FROM calibrations WHERE record_id IS ?1",
                [record_id],
                |r| {
                    Ok((
                        r.get::<_, i64>(0)?,
                        CalibrationRow {
                            file: r.get(1)?,
                            turntable_id: r.get(2)?,
                            date_utc: r.get(3)?,
                            method: r.get(4)?,
                            residual_rms_arcsec: r.get(5)?,
                            harmonics: Vec::new(),
                        },
                    ))
                },
            )
            .optional()?;
        let Some((id, mut cal)) = head else {
            return Ok(None);
        };
        let mut st = self.conn.prepare(
            "SELECT k, sin_arcsec, cos_arcsec, sin_sigma_arcsec, cos_sigma_arcsec
             FROM calibration_harmonics WHERE calibration_id = ?1 ORDER BY k",
        )?;
        cal.harmonics = st
            .query_map([id], |r| {
                Ok(HarmonicRow {
                    k: r.get(0)?,
                    sin_arcsec: r.get(1)?,
                    cos_arcsec: r.get(2)?,
                    sin_sigma_arcsec: r.get(3)?,
                    cos_sigma_arcsec: r.get(4)?,
                })
            })?
            .collect::<rusqlite::Result<_>>()?;
        Ok(Some(cal))
    }

    /// One write transaction (`BEGIN IMMEDIATE`: the write lock is taken at the start, so a
    /// transaction never fails half-way for another writer), retried while the database is
    /// busy, up to [`BUSY_TIMEOUT`].
    fn write<T>(
        &mut self,
        what: &str,
        f: impl Fn(&Transaction<'_>) -> rusqlite::Result<T>,
    ) -> Result<T, ResultsError> {
        let started = Instant::now();
        loop {
            let attempt = (|| {
                let tx = self
                    .conn
                    .transaction_with_behavior(TransactionBehavior::Immediate)?;
                let out = f(&tx)?;
                tx.commit()?;
                Ok(out)
            })();
            match attempt {
                Err(e) if is_busy(&e) && started.elapsed() < BUSY_TIMEOUT => {
                    std::thread::sleep(Duration::from_millis(20));
                }
                other => return other.map_err(|e| self.error(what, e)),
            }
        }
    }

    /// A statement outside a transaction, retried while the database is busy.
    fn retrying<T>(
        &self,
        what: &str,
        f: impl Fn(&Connection) -> rusqlite::Result<T>,
    ) -> Result<T, ResultsError> {
        let started = Instant::now();
        loop {
            match f(&self.conn) {
                Err(e) if is_busy(&e) && started.elapsed() < BUSY_TIMEOUT => {
                    std::thread::sleep(Duration::from_millis(20));
                }
                other => return other.map_err(|e| self.error(what, e)),
            }
        }
    }

    fn error(&self, what: &str, e: rusqlite::Error) -> ResultsError {
        if is_busy(&e) {
            ResultsError::Locked {
                db: self.name.clone(),
                seconds: BUSY_TIMEOUT.as_secs(),
                reason: e.to_string(),
            }
        } else {
            ResultsError::Sql {
                db: self.name.clone(),
                what: what.to_owned(),
                reason: e.to_string(),
            }
        }
    }
}

fn is_busy(e: &rusqlite::Error) -> bool {
    matches!(
        e.sqlite_error_code(),
        Some(ErrorCode::DatabaseBusy | ErrorCode::DatabaseLocked)
    )
}

/// A calibration and its harmonics, replacing one indexed from the same file.
fn insert_calibration(
    tx: &Transaction<'_>,
    record_id: Option<i64>,
    c: &CalibrationRow,
) -> rusqlite::Result<i64> {
    tx.execute("DELETE FROM calibrations WHERE file = ?1", [&c.file])?;
    tx.execute(
        "INSERT INTO calibrations (record_id, file, turntable_id, date_utc, method,
            residual_rms_arcsec, indexed_utc)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
        params![
            record_id,
            c.file,
            c.turntable_id,
            c.date_utc,
            c.method,
            c.residual_rms_arcsec,
            crate::time::utc_now()
        ],
    )?;
    let id = tx.last_insert_rowid();
    for h in &c.harmonics {
        tx.execute(
            "INSERT INTO calibration_harmonics (calibration_id, k, sin_arcsec, cos_arcsec,
                sin_sigma_arcsec, cos_sigma_arcsec)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![
                id,
                h.k,
                h.sin_arcsec,
                h.cos_arcsec,
                h.sin_sigma_arcsec,
                h.cos_sigma_arcsec
            ],
        )?;
    }
    Ok(id)
}
