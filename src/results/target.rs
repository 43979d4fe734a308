//! Where the results database is: `--db PATH|URL`, else `NORTHBENCH_DB`, else
//! [`DEFAULT_DB`] beside the default records folder.

use super::ResultsError;
use std::path::PathBuf;

/// The default database file, relative to the working directory (the default records folder
/// is `records/`).
pub const DEFAULT_DB: &str = "records/northbench.sqlite";
/// The environment variable that names the database when `--db` is not given.
pub const DB_ENV: &str = "NORTHBENCH_DB";

/// A results database to open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DbTarget {
    /// A SQLite file (created, with its folder, when missing).
    Sqlite(PathBuf),
    /// A PostgreSQL server, `postgres://user@host/db`.
    Postgres(String),
}

impl DbTarget {
    /// From `--db` (when given), else from [`DB_ENV`], else [`DEFAULT_DB`].
    pub fn resolve(flag: Option<&str>) -> Result<DbTarget, ResultsError> {
        let from_env = std::env::var(DB_ENV).ok().filter(|v| !v.is_empty());
        let (text, source) = match (flag, from_env) {
            (Some(f), _) => (f.to_owned(), "--db"),
            (None, Some(e)) => (e, DB_ENV),
            (None, None) => (DEFAULT_DB.to_owned(), "the default"),
        };
        DbTarget::parse(&text).map_err(|reason| ResultsError::Unsupported {
            db: format!("{text} (from {source})"),
            reason,
        })
    }

    /// A path, or a URL with its scheme.
    pub fn parse(text: &str) -> Result<DbTarget, String> {
        if text.starts_with("postgres://") || text.starts_with("postgresql://") {
            return Ok(DbTarget::Postgres(text.to_owned()));
        }
        if let Some((scheme, _)) = text.split_once("://") {
            return Err(format!(
                "unknown scheme `{scheme}://`: give a SQLite file path or a postgres:// URL"
            ));
        }
        if text.is_empty() {
            return Err("empty: give a SQLite file path or a postgres:// URL".into());
        }
        Ok(DbTarget::Sqlite(PathBuf::from(text)))
    }

    /// How messages name it (a URL without its password).
    pub fn display(&self) -> String {
        match self {
            DbTarget::Sqlite(p) => p.display().to_string(),
            DbTarget::Postgres(url) => redact_password(url),
        }
    }
}

/// `postgres://user:secret@host/db` → `postgres://user:***@host/db`.
fn redact_password(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_owned();
    };
    match rest.split_once('@') {
        Some((cred, host)) if cred.contains(':') => {
            let user = cred.split(':').next().unwrap_or("");
            format!("{scheme}://{user}:***@{host}")
        }
        _ => url.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_urls_and_bad_schemes() {
        assert_eq!(
            DbTarget::parse("records/x.sqlite"),
            Ok(DbTarget::Sqlite("records/x.sqlite".into()))
        );
        assert!(matches!(
            DbTarget::parse("postgres://lab@db/northbench"),
            Ok(DbTarget::Postgres(_))
        ));
        assert!(DbTarget::parse("mysql://x")
            .unwrap_err()
            .contains("mysql://"));
        assert!(DbTarget::parse("").is_err());
        assert_eq!(
            DbTarget::Postgres("postgres://lab:pw@db/nb".into()).display(),
            "postgres://lab:***@db/nb"
        );
    }
}
