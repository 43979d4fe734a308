//! The store: a SQLite file (WAL mode, a busy timeout) or a PostgreSQL server, written so
//! that benches finishing at the same moment all land (each index is one transaction that
//! takes the write lock at its start, retried while another writer holds it or conflicts),
//! and queried for `northbench history`.

use super::rows::{CalibrationRow, HarmonicRow, MeasurementRow, RecordRows, RunRow};
use super::schema::{migration, SCHEMA_VERSION, VERSION_TABLE};
use super::sql::{sqlite_error, Conn, SqlError, Value};
use super::{DbTarget, ResultsError};
use serde::Serialize;
use std::path::Path;
use std::time::{Duration, Instant};

/// How long a write waits for another process's lock before it is an error (and how long a
/// server may take to answer a connection).
const BUSY_TIMEOUT: Duration = Duration::from_secs(30);

/// PostgreSQL: the advisory lock key that serializes schema migrations between benches.
const MIGRATION_LOCK: i64 = 0x6e62_7265_7375_6c74; // "nbresult"

/// An open results database.
pub struct ResultsDb {
    conn: Conn,
    /// How messages name it (a URL without its password).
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

/// One calibration as the trend of a turntable shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationPoint {
    pub turntable_id: Option<String>,
    /// As the calibration file gives it (a UTC time, a date, or another text).
    pub date_utc: Option<String>,
    pub file: String,
    /// k = 1 (None when the calibration has no first harmonic).
    pub first_harmonic: Option<HarmonicRow>,
}

impl ResultsDb {
    /// Open (creating a SQLite file, its folder and the tables when missing) and bring the
    /// schema up to date.
    pub fn open(target: &DbTarget) -> Result<ResultsDb, ResultsError> {
        let name = target.display();
        let open_err = |reason: String| ResultsError::Open {
            db: name.clone(),
            reason,
        };
        let conn = match target {
            DbTarget::Sqlite(path) => open_sqlite(path).map_err(open_err)?,
            DbTarget::Postgres(url) => {
                Conn::postgres(url, BUSY_TIMEOUT).map_err(|e| open_err(e.message))?
            }
        };
        let mut db = ResultsDb {
            conn,
            name: name.clone(),
        };
        db.migrate()?;
        Ok(db)
    }

    /// The schema version check and the migrations still to run, in one write transaction.
    fn migrate(&mut self) -> Result<(), ResultsError> {
        let postgres = self.conn.is_postgres();
        let found = self.write("migrating the schema", |c| {
            if postgres {
                c.batch(&format!("SELECT pg_advisory_xact_lock({MIGRATION_LOCK})"))?;
            }
            c.batch(VERSION_TABLE)?;
            let found = c
                .scalar("SELECT coalesce(max(version), 0) FROM schema_version", &[])?
                .int()
                .unwrap_or(0);
            if found > SCHEMA_VERSION {
                return Ok(found);
            }
            for from in found as usize..SCHEMA_VERSION as usize {
                c.batch(&migration(from, postgres))?;
                c.query(
                    "INSERT INTO schema_version (version) VALUES ($1)",
                    &[(from as i64 + 1).into()],
                )?;
            }
            Ok(found)
        })?;
        if found > SCHEMA_VERSION {
            return Err(ResultsError::NewerSchema {
                db: self.name.clone(),
                found,
                supported: SCHEMA_VERSION,
            });
        }
        Ok(())
    }

    /// The schema version of the open database.
    pub fn schema_version(&mut self) -> Result<i64, ResultsError> {
        let v = self
            .conn
            .scalar("SELECT max(version) FROM schema_version", &[])
            .map_err(|e| self.error("reading the schema version", e))?;
        Ok(v.int().unwrap_or(0))
    }

    /// Index a record folder's rows, replacing what was indexed from the same folder before;
    /// returns the record's id.
    pub fn index(&mut self, rows: &RecordRows) -> Result<i64, ResultsError> {
        self.write("indexing a record", |c| {
            c.query(
                "DELETE FROM records WHERE path = $1",
                &[(&rows.path).into()],
            )?;
            let id = c
                .scalar(
                    "INSERT INTO records (path, record_format, station, dut_serial, operator,
                        profile_name, profile_sha256, devices, software_version, start_utc,
                        end_utc, outcome, error, turntable_id, reference_azimuth_deg,
                        mean_azimuth_error_arcsec, indexed_utc)
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15,
                        $16, $17)
                     RETURNING id",
                    &[
                        (&rows.path).into(),
                        rows.record_format.into(),
                        (&rows.station).into(),
                        (&rows.dut_serial).into(),
                        (&rows.operator).into(),
                        (&rows.profile_name).into(),
                        (&rows.profile_sha256).into(),
                        (&rows.devices).into(),
                        (&rows.software_version).into(),
                        (&rows.start_utc).into(),
                        (&rows.end_utc).into(),
                        (&rows.outcome).into(),
                        (&rows.error).into(),
                        (&rows.turntable_id).into(),
                        (&rows.reference_azimuth_deg).into(),
                        (&rows.mean_azimuth_error_arcsec).into(),
                        crate::time::utc_now().into(),
                    ],
                )?
                .int()
                .unwrap_or(0);
            for r in &rows.runs {
                c.query(
                    "INSERT INTO runs (record_id, run, session, direction, ended, samples,
                        revolutions, azimuth_deg, azimuth_sigma_arcsec, error_arcsec,
                        earth_amplitude_ratio, arw_deg_per_sqrt_h, noise_source, complete)
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14)",
                    &[
                        id.into(),
                        r.run.into(),
                        (&r.session).into(),
                        (&r.direction).into(),
                        (&r.ended).into(),
                        r.samples.into(),
                        r.revolutions.into(),
                        (&r.azimuth_deg).into(),
                        (&r.azimuth_sigma_arcsec).into(),
                        (&r.error_arcsec).into(),
                        (&r.earth_amplitude_ratio).into(),
                        (&r.arw_deg_per_sqrt_h).into(),
                        (&r.noise_source).into(),
                        r.complete.into(),
                    ],
                )?;
            }
            for m in &rows.measurements {
                c.query(
                    "INSERT INTO measurements (record_id, seq, phase, name, value, unit,
                        limit_max, limit_marginal, outcome)
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
                    &[
                        id.into(),
                        m.seq.into(),
                        (&m.phase).into(),
                        (&m.name).into(),
                        (&m.value).into(),
                        (&m.unit).into(),
                        (&m.limit_max).into(),
                        (&m.limit_marginal).into(),
                        (&m.outcome).into(),
                    ],
                )?;
            }
            if let Some(cal) = &rows.calibration {
                insert_calibration(c, Some(id), cal)?;
            }
            Ok(id)
        })
    }

    /// Index a calibration file written outside a procedure (`northbench calibrate`).
    pub fn index_calibration(&mut self, cal: &CalibrationRow) -> Result<i64, ResultsError> {
        self.write("indexing a calibration", |c| {
            insert_calibration(c, None, cal)
        })
    }

    /// The records `filter` selects, oldest first.
    pub fn history(&mut self, filter: &HistoryFilter) -> Result<Vec<HistoryRecord>, ResultsError> {
        let rows = self
            .conn
            .query(
                "SELECT r.id, r.dut_serial, r.profile_name, r.outcome, r.start_utc, r.end_utc,
                        r.path, r.station, r.operator, r.software_version, r.turntable_id,
                        r.reference_azimuth_deg, r.mean_azimuth_error_arcsec,
                        (SELECT count(*) FROM runs WHERE runs.record_id = r.id)
                 FROM records r
                 WHERE (CAST($1 AS TEXT) IS NULL OR r.dut_serial = $1)
                   AND (CAST($2 AS TEXT) IS NULL OR r.turntable_id = $2)
                   AND (CAST($3 AS TEXT) IS NULL OR r.profile_name = $3)
                   AND (CAST($4 AS TEXT) IS NULL OR r.outcome = $4)
                   AND (CAST($5 AS TEXT) IS NULL OR r.start_utc >= $5)
                 ORDER BY r.start_utc, r.id",
                &[
                    (&filter.dut_serial).into(),
                    (&filter.turntable_id).into(),
                    (&filter.profile_name).into(),
                    (&filter.outcome).into(),
                    (&filter.since_utc).into(),
                ],
            )
            .map_err(|e| self.error("reading the records", e))?;
        Ok(rows
            .iter()
            .map(|r| HistoryRecord {
                id: r[0].int().unwrap_or(0),
                dut_serial: r[1].text(),
                profile: r[2].text().unwrap_or_default(),
                outcome: r[3].text().unwrap_or_default(),
                start_utc: r[4].text().unwrap_or_default(),
                end_utc: r[5].text(),
                path: r[6].text().unwrap_or_default(),
                station: r[7].text().unwrap_or_default(),
                operator: r[8].text(),
                software_version: r[9].text().unwrap_or_default(),
                turntable_id: r[10].text(),
                reference_azimuth_deg: r[11].real(),
                mean_azimuth_error_arcsec: r[12].real(),
                runs: r[13].int().unwrap_or(0),
            })
            .collect())
    }

    /// Every calibration indexed (of turntable `turntable_id`, when given), oldest first,
    /// with its first harmonic.
    pub fn calibration_history(
        &mut self,
        turntable_id: Option<&str>,
    ) -> Result<Vec<CalibrationPoint>, ResultsError> {
        let rows = self
            .conn
            .query(
                "SELECT c.turntable_id, c.date_utc, c.file, h.sin_arcsec, h.cos_arcsec,
                        h.sin_sigma_arcsec, h.cos_sigma_arcsec
                 FROM calibrations c
                 LEFT JOIN calibration_harmonics h ON h.calibration_id = c.id AND h.k = 1
                 WHERE (CAST($1 AS TEXT) IS NULL OR c.turntable_id = $1)
                 ORDER BY c.date_utc, c.id",
                &[turntable_id.map_or(Value::Null, Value::from)],
            )
            .map_err(|e| self.error("reading the calibrations", e))?;
        Ok(rows
            .iter()
            .map(|r| CalibrationPoint {
                turntable_id: r[0].text(),
                date_utc: r[1].text(),
                file: r[2].text().unwrap_or_default(),
                first_harmonic: match (r[3].real(), r[4].real()) {
                    (Some(sin_arcsec), Some(cos_arcsec)) => Some(HarmonicRow {
                        k: 1,
                        sin_arcsec,
                        cos_arcsec,
                        sin_sigma_arcsec: r[5].real(),
                        cos_sigma_arcsec: r[6].real(),
                    }),
                    _ => None,
                },
            })
            .collect())
    }

    /// The folder of record `id`, as indexed (None when there is no such record).
    pub fn record_path(&mut self, id: i64) -> Result<Option<String>, ResultsError> {
        let rows = self
            .conn
            .query("SELECT path FROM records WHERE id = $1", &[id.into()])
            .map_err(|e| self.error("reading a record", e))?;
        Ok(rows.first().and_then(|r| r[0].text()))
    }

    /// Everything indexed for record `id`, as [`RecordRows`] (None when there is no such
    /// record).
    pub fn record_rows(&mut self, id: i64) -> Result<Option<RecordRows>, ResultsError> {
        let read = |c: &mut Conn| -> Result<Option<RecordRows>, SqlError> {
            let head = c.query(
                "SELECT path, record_format, station, dut_serial, operator, profile_name,
                    profile_sha256, devices, software_version, start_utc, end_utc, outcome,
                    error, turntable_id, reference_azimuth_deg, mean_azimuth_error_arcsec
                 FROM records WHERE id = $1",
                &[id.into()],
            )?;
            let Some(h) = head.first() else {
                return Ok(None);
            };
            let runs = c.query(
                "SELECT run, session, direction, ended, samples, revolutions, azimuth_deg,
                    azimuth_sigma_arcsec, error_arcsec, earth_amplitude_ratio,
                    arw_deg_per_sqrt_h, noise_source, complete
                 FROM runs WHERE record_id = $1 ORDER BY run",
                &[id.into()],
            )?;
            let measurements = c.query(
                "SELECT seq, phase, name, value, unit, limit_max, limit_marginal, outcome
                 FROM measurements WHERE record_id = $1 ORDER BY seq",
                &[id.into()],
            )?;
            let calibration = calibration_of(c, id)?;
            let int = |v: &Value| v.int().unwrap_or(0);
            let text = |v: &Value| v.text().unwrap_or_default();
            Ok(Some(RecordRows {
                path: text(&h[0]),
                record_format: int(&h[1]) as u32,
                station: text(&h[2]),
                dut_serial: h[3].text(),
                operator: h[4].text(),
                profile_name: text(&h[5]),
                profile_sha256: text(&h[6]),
                devices: text(&h[7]),
                software_version: text(&h[8]),
                start_utc: text(&h[9]),
                end_utc: h[10].text(),
                outcome: text(&h[11]),
                error: h[12].text(),
                turntable_id: h[13].text(),
                reference_azimuth_deg: h[14].real(),
                mean_azimuth_error_arcsec: h[15].real(),
                runs: runs
                    .iter()
                    .map(|r| RunRow {
                        run: int(&r[0]) as u32,
                        session: text(&r[1]),
                        direction: text(&r[2]),
                        ended: text(&r[3]),
                        samples: int(&r[4]) as u64,
                        revolutions: int(&r[5]) as u64,
                        azimuth_deg: r[6].real(),
                        azimuth_sigma_arcsec: r[7].real(),
                        error_arcsec: r[8].real(),
                        earth_amplitude_ratio: r[9].real(),
                        arw_deg_per_sqrt_h: r[10].real(),
                        noise_source: r[11].text(),
                        complete: r[12].boolean(),
                    })
                    .collect(),
                measurements: measurements
                    .iter()
                    .map(|m| MeasurementRow {
                        seq: int(&m[0]) as u32,
                        phase: text(&m[1]),
                        name: text(&m[2]),
                        value: m[3].real(),
                        unit: text(&m[4]),
                        limit_max: m[5].real(),
                        limit_marginal: m[6].real(),
                        outcome: text(&m[7]),
                    })
                    .collect(),
                calibration,
            }))
        };
        read(&mut self.conn).map_err(|e| self.error("reading a record", e))
    }

    /// One write transaction, retried while another writer holds the lock or conflicts, up
    /// to [`BUSY_TIMEOUT`]. SQLite: `BEGIN IMMEDIATE` (the write lock from the start, so a
    /// transaction never fails half-way for another writer).
    fn write<T>(
        &mut self,
        what: &str,
        f: impl Fn(&mut Conn) -> Result<T, SqlError>,
    ) -> Result<T, ResultsError> {
        let begin = if self.conn.is_postgres() {
            "BEGIN"
        } else {
            "BEGIN IMMEDIATE"
        };
        let started = Instant::now();
        loop {
            let attempt = self.conn.batch(begin).and_then(|()| {
                let done =
                    f(&mut self.conn).and_then(|out| self.conn.batch("COMMIT").map(|()| out));
                if done.is_err() {
                    // Whatever failed (a statement, the commit), the transaction ends here.
                    let _ = self.conn.batch("ROLLBACK");
                }
                done
            });
            match attempt {
                Err(e) if e.busy && started.elapsed() < BUSY_TIMEOUT => {
                    std::thread::sleep(Duration::from_millis(20));
                }
                other => return other.map_err(|e| self.error(what, e)),
            }
        }
    }

    fn error(&self, what: &str, e: SqlError) -> ResultsError {
        if e.busy {
            ResultsError::Locked {
                db: self.name.clone(),
                seconds: BUSY_TIMEOUT.as_secs(),
                reason: e.message,
            }
        } else {
            ResultsError::Sql {
                db: self.name.clone(),
                what: what.to_owned(),
                reason: e.message,
            }
        }
    }
}

/// A SQLite file opened for several processes: WAL, the busy timeout, foreign keys.
fn open_sqlite(path: &Path) -> Result<Conn, String> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .map_err(|e| format!("cannot create {}: {e}", parent.display()))?;
    }
    let conn = rusqlite::Connection::open(path).map_err(|e| e.to_string())?;
    conn.busy_timeout(BUSY_TIMEOUT).map_err(|e| e.to_string())?;
    // Switching to WAL takes a lock too: again while another process holds it.
    let started = Instant::now();
    loop {
        match conn
            .query_row("PRAGMA journal_mode = WAL", [], |r| r.get::<_, String>(0))
            .map_err(sqlite_error)
        {
            Ok(_) => break,
            Err(e) if e.busy && started.elapsed() < BUSY_TIMEOUT => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => return Err(format!("switching to WAL: {}", e.message)),
        }
    }
    conn.execute_batch("PRAGMA foreign_keys = ON")
        .map_err(|e| e.to_string())?;
    Ok(Conn::Sqlite(conn))
}

/// The calibration indexed with record `record_id`.
fn calibration_of(c: &mut Conn, record_id: i64) -> Result<Option<CalibrationRow>, SqlError> {
    let head = c.query(
        "SELECT id, file, turntable_id, date_utc, method, residual_rms_arcsec
         FROM calibrations WHERE record_id = $1",
        &[record_id.into()],
    )?;
    let Some(h) = head.first() else {
        return Ok(None);
    };
    let harmonics = c.query(
        "SELECT k, sin_arcsec, cos_arcsec, sin_sigma_arcsec, cos_sigma_arcsec
         FROM calibration_harmonics WHERE calibration_id = $1 ORDER BY k",
        &[h[0].clone()],
    )?;
    Ok(Some(CalibrationRow {
        file: h[1].text().unwrap_or_default(),
        turntable_id: h[2].text(),
        date_utc: h[3].text(),
        method: h[4].text(),
        residual_rms_arcsec: h[5].real(),
        harmonics: harmonics
            .iter()
            .map(|r| HarmonicRow {
                k: r[0].int().unwrap_or(0) as u32,
                sin_arcsec: r[1].real().unwrap_or(f64::NAN),
                cos_arcsec: r[2].real().unwrap_or(f64::NAN),
                sin_sigma_arcsec: r[3].real(),
                cos_sigma_arcsec: r[4].real(),
            })
            .collect(),
    }))
}

/// A calibration and its harmonics, replacing one indexed from the same file.
fn insert_calibration(
    c: &mut Conn,
    record_id: Option<i64>,
    cal: &CalibrationRow,
) -> Result<i64, SqlError> {
    c.query(
        "DELETE FROM calibrations WHERE file = $1",
        &[(&cal.file).into()],
    )?;
    let id = c
        .scalar(
            "INSERT INTO calibrations (record_id, file, turntable_id, date_utc, method,
                residual_rms_arcsec, indexed_utc)
             VALUES ($1, $2, $3, $4, $5, $6, $7)
             RETURNING id",
            &[
                record_id.into(),
                (&cal.file).into(),
                (&cal.turntable_id).into(),
                (&cal.date_utc).into(),
                (&cal.method).into(),
                (&cal.residual_rms_arcsec).into(),
                crate::time::utc_now().into(),
            ],
        )?
        .int()
        .unwrap_or(0);
    for h in &cal.harmonics {
        c.query(
            "INSERT INTO calibration_harmonics (calibration_id, k, sin_arcsec, cos_arcsec,
                sin_sigma_arcsec, cos_sigma_arcsec)
             VALUES ($1, $2, $3, $4, $5, $6)",
            &[
                id.into(),
                h.k.into(),
                h.sin_arcsec.into(),
                h.cos_arcsec.into(),
                (&h.sin_sigma_arcsec).into(),
                (&h.cos_sigma_arcsec).into(),
            ],
        )?;
    }
    Ok(id)
}
