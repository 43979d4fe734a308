//! `history import`: the record folders under a directory, indexed one by one. A folder that
//! cannot be read is reported and skipped; the others still land.

use super::rows::RecordRows;
use super::{ResultsDb, ResultsError};
use crate::procedure::record::RECORD_FILE;
use std::path::{Path, PathBuf};

/// What an import did.
#[derive(Debug, Default)]
pub struct ImportReport {
    /// Record folders indexed, with their ids.
    pub indexed: Vec<(PathBuf, i64)>,
    /// Record folders that could not be read or indexed, with why.
    pub failed: Vec<(PathBuf, String)>,
}

/// Record folders (holding `record.json`) at or under `root`, sorted. A record folder's own
/// subfolders are searched too (a replay writes its record inside the one it replays).
pub fn find_record_dirs(root: &Path) -> Result<Vec<PathBuf>, ResultsError> {
    let mut found = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        if dir.join(RECORD_FILE).is_file() {
            found.push(dir.clone());
        }
        let entries = std::fs::read_dir(&dir).map_err(|e| {
            crate::input::InputError::file(&dir, format!("cannot list the folder: {e}"))
        })?;
        for entry in entries.flatten() {
            let is_dir = entry.file_type().map(|t| t.is_dir()).unwrap_or(false);
            if is_dir {
                stack.push(entry.path());
            }
        }
    }
    found.sort();
    Ok(found)
}

/// Index every record folder under each of `roots`.
pub fn import_records(db: &mut ResultsDb, roots: &[PathBuf]) -> Result<ImportReport, ResultsError> {
    let mut report = ImportReport::default();
    for root in roots {
        for dir in find_record_dirs(root)? {
            match RecordRows::from_folder(&dir) {
                Ok(rows) => match db.index(&rows) {
                    Ok(id) => report.indexed.push((dir, id)),
                    // The database itself failing is not a per-record problem: stop.
                    Err(e) => return Err(e),
                },
                Err(e) => report.failed.push((dir, e.to_string())),
            }
        }
    }
    Ok(report)
}
