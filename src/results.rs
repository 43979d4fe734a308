//! The results database: an index of the record folders, so a lab can ask what a DUT
//! measured before, which DUTs failed a profile, how a turntable's calibration drifts.
//!
//! `record.json` stays the source of truth. The database holds what is needed to search and
//! plot, rebuilt from the folders by [`import_records`]; a failed write to it never changes a
//! record folder. Files:
//!
//! | file | what |
//! |---|---|
//! | `target.rs` | where the database is ([`DbTarget`]: `--db`, `NORTHBENCH_DB`, the default file) |
//! | `schema.rs` | the tables, versioned, and the migrations that build them |
//! | `rows.rs` | a record folder as rows ([`RecordRows`]): the record, its runs, measurements and calibration |
//! | `sql.rs` | SQLite and PostgreSQL behind one statement-and-rows interface |
//! | `store.rs` | the store ([`ResultsDb`]): open (SQLite: WAL, busy timeout), migrate, index, query |
//! | `import.rs` | record folders found under a directory, indexed one by one |
//! | `pending.rs` | a finished procedure's record indexed, or listed as not indexed for `history import` |
//! | `junit.rs` | a record as JUnit XML, one test case per measurement |
//! | `trends.rs` | the `history --html` page: the records and their trend plots (SVG) |

mod error;
mod import;
mod junit;
mod pending;
mod rows;
mod schema;
mod sql;
mod store;
mod target;
mod trends;

pub use error::ResultsError;
pub use import::{find_record_dirs, import_records, ImportReport};
pub use junit::{junit_xml, write_junit};
pub use pending::{clear_not_indexed, index_finished_record, not_indexed_list, read_not_indexed};
pub use rows::{CalibrationRow, HarmonicRow, MeasurementRow, RecordRows, RunRow};
pub use schema::SCHEMA_VERSION;
pub use store::{CalibrationPoint, HistoryFilter, HistoryRecord, ResultsDb};
pub use target::{DbTarget, DB_ENV, DEFAULT_DB};
pub use trends::{history_html, AzimuthLimit};
