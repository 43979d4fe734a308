//! The tables, versioned. Each entry of [`MIGRATIONS`] takes the schema from version `i` to
//! `i + 1`; a database records its version in `schema_version` and is brought up to
//! [`SCHEMA_VERSION`] when opened, inside one write transaction (two benches opening a new
//! file at once build it once). The tables are documented in `docs/results-database.md`.
//!
//! Units are in the column names, as in the record; a value that is not a number in the
//! record (a run not solved) is NULL, never a made-up number.

/// The schema version this northbench writes.
pub const SCHEMA_VERSION: i64 = 1;

/// Migration `i` builds version `i + 1` from version `i` (0: an empty file).
pub(super) const MIGRATIONS: [&str; SCHEMA_VERSION as usize] = [r#"
CREATE TABLE records (
    id INTEGER PRIMARY KEY,
    path TEXT NOT NULL UNIQUE,          -- the record folder, absolute
    record_format INTEGER NOT NULL,
    station TEXT NOT NULL,
    dut_serial TEXT,
    operator TEXT,
    profile_name TEXT NOT NULL,
    profile_sha256 TEXT NOT NULL,
    devices TEXT NOT NULL,
    software_version TEXT NOT NULL,
    start_utc TEXT NOT NULL,            -- RFC 3339, UTC
    end_utc TEXT,
    outcome TEXT NOT NULL,              -- PASS, FAIL, ABORTED, ERROR, RUNNING
    error TEXT,
    turntable_id TEXT,                  -- from the calibration applied or written
    reference_azimuth_deg REAL,
    mean_azimuth_error_arcsec REAL,     -- mean over the solved runs of (azimuth - reference)
    indexed_utc TEXT NOT NULL
);
CREATE INDEX records_by_dut ON records (dut_serial, start_utc);
CREATE INDEX records_by_profile ON records (profile_name, start_utc);
CREATE TABLE runs (
    record_id INTEGER NOT NULL REFERENCES records (id) ON DELETE CASCADE,
    run INTEGER NOT NULL,
    session TEXT NOT NULL,              -- relative to the record folder
    direction TEXT NOT NULL,            -- cw, ccw
    ended TEXT NOT NULL,                -- recorded, aborted, error, emergency-stop, running
    samples INTEGER NOT NULL,
    revolutions INTEGER NOT NULL,
    azimuth_deg REAL,
    azimuth_sigma_arcsec REAL,
    error_arcsec REAL,                  -- azimuth - reference
    earth_amplitude_ratio REAL,
    arw_deg_per_sqrt_h REAL,
    noise_source TEXT,                  -- stated, estimated, characterized, ...
    complete INTEGER NOT NULL,          -- 1: recorded to the end
    PRIMARY KEY (record_id, run)
);
CREATE TABLE measurements (
    record_id INTEGER NOT NULL REFERENCES records (id) ON DELETE CASCADE,
    seq INTEGER NOT NULL,               -- order in the record
    phase TEXT NOT NULL,
    name TEXT NOT NULL,
    value REAL,
    unit TEXT NOT NULL,
    limit_max REAL,                     -- applies to |value|
    limit_marginal REAL,
    outcome TEXT NOT NULL,              -- PASS, MARGINAL, FAIL, INFO, ...
    PRIMARY KEY (record_id, seq)
);
CREATE TABLE calibrations (
    id INTEGER PRIMARY KEY,
    record_id INTEGER REFERENCES records (id) ON DELETE CASCADE,
    file TEXT NOT NULL UNIQUE,          -- the calibration file, absolute
    turntable_id TEXT,
    date_utc TEXT,
    method TEXT,
    residual_rms_arcsec REAL,
    indexed_utc TEXT NOT NULL
);
CREATE INDEX calibrations_by_turntable ON calibrations (turntable_id, date_utc);
CREATE TABLE calibration_harmonics (
    calibration_id INTEGER NOT NULL REFERENCES calibrations (id) ON DELETE CASCADE,
    k INTEGER NOT NULL,
    sin_arcsec REAL NOT NULL,
    cos_arcsec REAL NOT NULL,
    sin_sigma_arcsec REAL,
    cos_sigma_arcsec REAL,
    PRIMARY KEY (calibration_id, k)
);
"#];
