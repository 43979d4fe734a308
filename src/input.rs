//! User input and its errors (session files, scenarios, calibration files, profiles): each says
//! which file, which line and which key or column, so a technician can go and fix it.

use std::fmt;
use std::path::{Path, PathBuf};

/// A problem with something the user gave us. Maps to exit code 2.
#[derive(Debug, Clone, PartialEq)]
pub struct InputError {
    /// The file at fault (or the command-line flag, written as `--flag`).
    pub file: PathBuf,
    /// 1-based line, when the problem sits on one line.
    pub line: Option<usize>,
    /// The key, table or column at fault, when there is one.
    pub key: Option<String>,
    /// What is wrong, in plain words.
    pub message: String,
}

impl InputError {
    /// A problem with a whole file (it is missing, empty, unreadable).
    pub fn file(file: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        InputError {
            file: file.into(),
            line: None,
            key: None,
            message: message.into(),
        }
    }

    /// A problem at one line, optionally with the key or column at fault.
    pub fn at(
        file: impl Into<PathBuf>,
        line: usize,
        key: Option<&str>,
        message: impl Into<String>,
    ) -> Self {
        InputError {
            file: file.into(),
            line: Some(line),
            key: key.map(str::to_owned),
            message: message.into(),
        }
    }

    /// A problem with a key whose line is not known (e.g. a cross-check between two keys).
    pub fn key(file: impl Into<PathBuf>, key: &str, message: impl Into<String>) -> Self {
        InputError {
            file: file.into(),
            line: None,
            key: Some(key.to_owned()),
            message: message.into(),
        }
    }

    /// Wrap a TOML parse/deserialize error, with the line computed from its byte span and the
    /// key taken from its message where it names one.
    pub fn from_toml(file: &Path, text: &str, err: &toml::de::Error) -> Self {
        let start = err.span().map(|span| span.start.min(text.len()));
        let line = start.map(|s| text[..s].matches('\n').count() + 1);
        let message = err.message().trim().to_string();
        // Prefer the key the message names; else the `key = value` on the offending line.
        let names_field =
            message.starts_with("unknown field") || message.starts_with("missing field");
        let from_message = if names_field {
            backticked(&message)
        } else {
            None
        };
        let key = from_message.or_else(|| {
            let s = start?;
            let line_start = text[..s].rfind('\n').map_or(0, |i| i + 1);
            let line_text = text[line_start..].lines().next()?;
            let (k, _) = line_text.split_once('=')?;
            let k = k.trim();
            (!k.is_empty() && !k.starts_with('[')).then(|| k.to_string())
        });
        InputError {
            file: file.to_owned(),
            line,
            key,
            message,
        }
    }
}

/// The first `name` in a message like "unknown field `name`, expected …".
fn backticked(message: &str) -> Option<String> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(message[start..start + len].to_string())
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if let Some(key) = &self.key {
            write!(f, ": key `{key}`")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for InputError {}

/// Read a TOML file into `T`, with errors naming the file, line and key.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, InputError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| InputError::file(path, format!("cannot read: {e}")))?;
    if text.trim().is_empty() {
        return Err(InputError::file(path, "the file is empty"));
    }
    toml::from_str(&text).map_err(|e| InputError::from_toml(path, &text, &e))
}

/// Check that a value read from `key` is finite and within `[min, max]`.
pub fn check_range(
    file: &Path,
    key: &str,
    value: f64,
    min: f64,
    max: f64,
    unit: &str,
) -> Result<(), InputError> {
    if !value.is_finite() || value < min || value > max {
        return Err(InputError::key(
            file,
            key,
            format!("{value} {unit} is outside the allowed range [{min}, {max}] {unit}"),
        ));
    }
    Ok(())
}

/// Check a latitude (degrees) read from `key`: the north-finder needs |L| < 89°.
pub fn check_latitude(file: &Path, key: &str, latitude_deg: f64) -> Result<(), InputError> {
    check_range(file, key, latitude_deg, -89.0, 89.0, "deg")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct T {
        a_deg: f64,
    }

    #[test]
    fn toml_error_has_line_and_key() {
        let text = "a_deg = 1.0\nbogus = 2\n";
        let err = toml::from_str::<T>(text).unwrap_err();
        let e = InputError::from_toml(Path::new("x.toml"), text, &err);
        assert_eq!(e.line, Some(2));
        assert_eq!(e.key.as_deref(), Some("bogus"));
        let shown = e.to_string();
        assert!(shown.starts_with("x.toml:2: key `bogus`"), "{shown}");
    }

    #[test]
    fn wrong_type_names_the_key() {
        let text = "\n\na_deg = \"ten\"\n";
        let err = toml::from_str::<T>(text).unwrap_err();
        let e = InputError::from_toml(Path::new("x.toml"), text, &err);
        assert_eq!(e.line, Some(3));
        assert!(e.to_string().contains("x.toml:3"), "{e}");
        assert_eq!(e.key.as_deref(), Some("a_deg"));
    }
}
