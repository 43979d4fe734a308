//! The folders the panel serves from, and the only way a request names a file in them: a
//! profile or device file by its bare name (listed in its folder), a record by its id in the
//! results database. No path from a request is ever joined to a folder unchecked.

use crate::procedure::profile::Profile;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A profile as `GET /api/profiles` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct ProfileEntry {
    /// The file name in the profiles folder (what `POST /api/runs` takes).
    pub file: String,
    /// `[procedure] name`, or null when the profile does not read.
    pub name: Option<String>,
    /// `[procedure] kind` (`acceptance`, `turntable-calibration`, …), or null.
    pub kind: Option<String>,
    /// Why the profile does not read (file, line, key), or null.
    pub error: Option<String>,
}

/// A file name a request may use: letters, digits, `-`, `_`, `.`, not starting with a dot,
/// ending in `.toml`; no separator, so nothing can name a file outside the folder.
pub fn is_plain_toml_name(name: &str) -> bool {
    name.len() <= 128
        && name.ends_with(".toml")
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'))
}

/// The `.toml` files directly in `dir` (a link to a file counts), sorted by name: those a
/// request may name, and those whose names it may not (listed so a user sees why).
fn toml_files_and_misnamed(dir: &Path) -> std::io::Result<(Vec<String>, Vec<String>)> {
    let (mut names, mut misnamed) = (Vec::new(), Vec::new());
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        let name = e.file_name().to_string_lossy().into_owned();
        if !name.ends_with(".toml") || !std::fs::metadata(e.path()).is_ok_and(|m| m.is_file()) {
            continue;
        }
        if is_plain_toml_name(&name) {
            names.push(name);
        } else {
            misnamed.push(name);
        }
    }
    names.sort();
    misnamed.sort();
    Ok((names, misnamed))
}

fn toml_files(dir: &Path) -> std::io::Result<Vec<String>> {
    Ok(toml_files_and_misnamed(dir)?.0)
}

/// Every profile in `dir`, each read (one that does not read is listed with its error).
pub fn list_profiles(dir: &Path) -> std::io::Result<Vec<ProfileEntry>> {
    let (names, misnamed) = toml_files_and_misnamed(dir)?;
    let refused = misnamed.into_iter().map(|file| ProfileEntry {
        error: Some(format!(
            "{}: the panel takes profile names of letters, digits, '-', '_' and '.' only: rename the file",
            dir.join(&file).display()
        )),
        file,
        name: None,
        kind: None,
    });
    Ok(names
        .into_iter()
        .map(|file| match Profile::read(&dir.join(&file)) {
            Ok(p) => ProfileEntry {
                file,
                name: Some(p.procedure.name.clone()),
                kind: serde_json::to_value(p.procedure.kind)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string)),
                error: None,
            },
            Err(e) => ProfileEntry {
                file,
                name: None,
                kind: None,
                error: Some(e.to_string()),
            },
        })
        .chain(refused)
        .collect())
}

/// `name` in `dir`, when it is a plain name listed there; else why not (for a 400 or 404).
pub(super) fn resolve_in(dir: &Path, name: &str, what: &str) -> Result<PathBuf, Refusal> {
    if !is_plain_toml_name(name) {
        return Err(Refusal::BadRequest(format!(
            "{what} {name:?}: give the bare file name of a .toml file in {} (no path)",
            dir.display()
        )));
    }
    let listed = toml_files(dir)
        .map_err(|e| Refusal::Internal(format!("cannot list {what}s in {}: {e}", dir.display())))?;
    if !listed.iter().any(|n| n == name) {
        return Err(Refusal::NotFound(format!(
            "{what} {name:?} is not in {}",
            dir.display()
        )));
    }
    Ok(dir.join(name))
}

/// `dir`'s `report.html` when `dir` lies inside `root` (both resolved); else a 404.
pub(super) fn report_inside(root: &Path, dir: &Path) -> Result<PathBuf, Refusal> {
    let not_found = || Refusal::NotFound(format!("no report of {} here", dir.display()));
    let root = std::fs::canonicalize(root).map_err(|_| not_found())?;
    let dir = std::fs::canonicalize(dir).map_err(|_| not_found())?;
    if !dir.starts_with(&root) {
        return Err(Refusal::NotFound(format!(
            "record folder {} is outside the served records folder {}",
            dir.display(),
            root.display()
        )));
    }
    let report = dir.join(crate::procedure::record::REPORT_FILE);
    if report.is_file() {
        Ok(report)
    } else {
        Err(not_found())
    }
}

/// Why a request is refused: the status and what to say.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// 400.
    BadRequest(String),
    /// 401.
    Unauthorized(String),
    /// 404.
    NotFound(String),
    /// 409: one bench, one run.
    Conflict(String),
    /// 500.
    Internal(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_bare_toml_names_pass() {
        for ok in ["ci-smoke.toml", "a_b.c.toml", "X1.toml"] {
            assert!(is_plain_toml_name(ok), "{ok}");
        }
        for bad in [
            "../ci-smoke.toml",
            "..",
            ".hidden.toml",
            "a/b.toml",
            "a\\b.toml",
            "ci-smoke",
            "%2e%2e%2fx.toml",
            "/etc/passwd",
            "a b.toml",
            "",
        ] {
            assert!(!is_plain_toml_name(bad), "{bad}");
        }
    }

    #[test]
    fn a_name_resolves_only_when_listed_and_reports_only_inside_the_root() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("a.toml"), "").unwrap();
        std::fs::create_dir(d.path().join("sub.toml")).unwrap();
        assert_eq!(
            resolve_in(d.path(), "a.toml", "profile").unwrap(),
            d.path().join("a.toml")
        );
        assert!(matches!(
            resolve_in(d.path(), "b.toml", "profile"),
            Err(Refusal::NotFound(_))
        ));
        assert!(matches!(
            resolve_in(d.path(), "sub.toml", "profile"),
            Err(Refusal::NotFound(_))
        ));
        assert!(matches!(
            resolve_in(d.path(), "../a.toml", "profile"),
            Err(Refusal::BadRequest(_))
        ));
        let root = d.path().join("records");
        let rec = root.join("r1");
        std::fs::create_dir_all(&rec).unwrap();
        std::fs::write(rec.join("report.html"), "x").unwrap();
        let outside = d.path().join("elsewhere");
        std::fs::create_dir_all(&outside).unwrap();
        std::fs::write(outside.join("report.html"), "x").unwrap();
        assert!(report_inside(&root, &rec).is_ok());
        assert!(report_inside(&root, &root.join("r1/../../elsewhere")).is_err());
        assert!(report_inside(&root, &outside).is_err());
    }
}
