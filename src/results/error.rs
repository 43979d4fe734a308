//! What can go wrong with the results database, each error naming the database.

use crate::input::InputError;

/// A results-database failure. The record folders are never touched by one.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    /// The database could not be opened or created (a missing folder, no permission).
    #[error("results database {db}: cannot open: {reason}")]
    Open { db: String, reason: String },
    /// Another process held the database longer than the busy timeout.
    #[error(
        "results database {db}: locked by another process for more than {seconds} s: {reason}"
    )]
    Locked {
        db: String,
        seconds: u64,
        reason: String,
    },
    /// A read or write failed (a full disk, a read-only file, a corrupt database).
    #[error("results database {db}: {what}: {reason}")]
    Sql {
        db: String,
        what: String,
        reason: String,
    },
    /// The database was written by a newer northbench.
    #[error("results database {db}: schema version {found}, this northbench knows up to {supported}: use the newer northbench, or a new database file and `history import`")]
    NewerSchema {
        db: String,
        found: i64,
        supported: i64,
    },
    /// This build cannot reach that kind of database.
    #[error("results database {db}: {reason}")]
    Unsupported { db: String, reason: String },
    /// A record folder that could not be read (import).
    #[error("{0}")]
    Record(#[from] InputError),
}
