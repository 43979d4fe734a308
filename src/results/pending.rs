//! What a finished procedure does with the results database: index its record folder, and when
//! the database cannot be written, list the folder as not indexed (`DB.not-indexed`, beside a
//! SQLite file) for `history import` to catch up.

use super::{DbTarget, RecordRows, ResultsDb, ResultsError};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Index the record folder a procedure just completed. A database that cannot be written is
/// reported with what to run later, and the folder is listed as not indexed (beside the
/// database file); the record folder is never changed and the exit status stays the
/// procedure's. The record's id in the database, or what was printed.
pub fn index_finished_record(db_flag: Option<&str>, record_dir: &Path) -> Result<i64, String> {
    let target = match DbTarget::resolve(db_flag) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("record not indexed: {e}");
            return Err(e.to_string());
        }
    };
    let result = RecordRows::from_folder(record_dir)
        .map_err(ResultsError::from)
        .and_then(|rows| ResultsDb::open(&target)?.index(&rows));
    match result {
        Ok(id) => {
            tracing::info!("indexed as record {id} in {}", target.display());
            Ok(id)
        }
        Err(e) => {
            let listed = list_not_indexed(&target, record_dir);
            let why = format!(
                "record not indexed (the record folder is complete): {e}; {listed}; `northbench history import {} --db {}` indexes it",
                record_dir.display(),
                target.display()
            );
            eprintln!("{why}");
            Err(why)
        }
    }
}

/// The list of record folders not indexed into a SQLite database: `DB.not-indexed`.
pub fn not_indexed_list(target: &DbTarget) -> Option<PathBuf> {
    match target {
        DbTarget::Sqlite(p) => {
            let mut name = p.file_name()?.to_os_string();
            name.push(".not-indexed");
            Some(p.with_file_name(name))
        }
        DbTarget::Postgres(_) => None,
    }
}

/// Add `dir` to the list; says where (or why not).
fn list_not_indexed(target: &DbTarget, dir: &Path) -> String {
    let Some(list) = not_indexed_list(target) else {
        return "not listed (no list beside a server database)".into();
    };
    let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    let appended = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&list)
        .and_then(|mut f| writeln!(f, "{}", dir.display()));
    match appended {
        Ok(()) => format!("listed in {}", list.display()),
        Err(e) => format!("could not be listed in {} either ({e})", list.display()),
    }
}

/// The folders on the not-indexed list (none when there is no list).
pub fn read_not_indexed(target: &DbTarget) -> Vec<PathBuf> {
    not_indexed_list(target)
        .and_then(|l| std::fs::read_to_string(l).ok())
        .map(|t| {
            t.lines()
                .filter(|l| !l.trim().is_empty())
                .map(PathBuf::from)
                .collect()
        })
        .unwrap_or_default()
}

/// Remove the not-indexed list.
pub fn clear_not_indexed(target: &DbTarget) {
    if let Some(l) = not_indexed_list(target) {
        let _ = std::fs::remove_file(l);
    }
}
