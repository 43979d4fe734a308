//! User input and its errors (session files, scenarios, calibration files, profiles, device
//! files): each says which file, which line and which key or column, so a technician can go
//! and fix it. Files are read as UTF-8 or refused ([`read_text`]); range checks
//! ([`check_range`]) name the key and get their line from the TOML spans
//! ([`InputError::located_in`], [`read_toml_checked`]); numbers in messages are printed by
//! [`fmt_num`] (shortest round trip, exponent form when long).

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

    /// Fill in the line from the TOML `text` the error is about: where the file defines the
    /// error's (dotted) key, or its closest enclosing table that is there. An error that
    /// already has a line, or has no key, is returned as it is.
    pub fn located_in(mut self, text: &str) -> Self {
        if self.line.is_none() {
            if let Some(key) = &self.key {
                self.line = toml_key_line(text, key);
            }
        }
        self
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

/// Read a text file (user input) as UTF-8. Bytes that are not UTF-8 are an error naming the
/// file, the line, the byte offset and the byte, never a lossy conversion.
pub fn read_text(path: &Path) -> Result<String, InputError> {
    let bytes =
        std::fs::read(path).map_err(|e| InputError::file(path, format!("cannot read: {e}")))?;
    String::from_utf8(bytes).map_err(|e| {
        let bytes = e.as_bytes();
        let at = e.utf8_error().valid_up_to();
        let line = bytes[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        let line_start = bytes[..at]
            .iter()
            .rposition(|&b| b == b'\n')
            .map_or(0, |i| i + 1);
        InputError::at(
            path,
            line,
            None,
            format!(
                "not UTF-8: byte 0x{:02X} at byte offset {at} (line {line}, byte {} of the line) is not valid UTF-8; save the file as UTF-8",
                bytes[at],
                at - line_start + 1
            ),
        )
    })
}

/// Read a TOML file into `T`, with errors naming the file, line and key.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, InputError> {
    read_toml_checked(path, |_: &T| Ok(()))
}

/// Read a TOML file into `T` and run `check` on it (range checks, cross-checks). An error
/// `check` returns with a key but no line gets the line where the file defines that key
/// (see [`InputError::located_in`]).
pub fn read_toml_checked<T: serde::de::DeserializeOwned>(
    path: &Path,
    check: impl FnOnce(&T) -> Result<(), InputError>,
) -> Result<T, InputError> {
    let text = read_text(path)?;
    if text.trim().is_empty() {
        return Err(InputError::file(path, "the file is empty"));
    }
    let value: T = toml::from_str(&text).map_err(|e| InputError::from_toml(path, &text, &e))?;
    check(&value).map_err(|e| e.located_in(&text))?;
    Ok(value)
}

/// Write `value` as TOML under a comment `header` (its lines without the `# `) into a new
/// file at `path`: an existing file is never overwritten. The inverse of [`read_toml`].
pub fn write_new_toml<T: serde::Serialize>(
    path: &Path,
    header: &[&str],
    value: &T,
) -> Result<(), InputError> {
    let body = toml::to_string_pretty(value)
        .map_err(|e| InputError::file(path, format!("cannot encode: {e}")))?;
    let mut text: String = header.iter().map(|l| format!("# {l}\n")).collect();
    text.push('\n');
    text.push_str(&body);
    use std::io::Write as _;
    let mut file = std::fs::File::options()
        .write(true)
        .create_new(true)
        .open(path)
        .map_err(|e| InputError::file(path, format!("cannot create (exists already?): {e}")))?;
    file.write_all(text.as_bytes())
        .map_err(|e| InputError::file(path, format!("cannot write: {e}")))
}

/// 1-based line where the TOML document `text` defines the dotted key `a.b.c` (its table
/// header or its `key = …`), from the parser's spans. When the key itself is absent (a
/// defaulted field), the line of its deepest ancestor that is there; `None` if not even the
/// first part is there (or the text is not TOML).
pub fn toml_key_line(text: &str, dotted: &str) -> Option<usize> {
    let doc = toml::de::DeTable::parse(text).ok()?;
    let mut table = doc.get_ref();
    let mut start = None;
    for part in dotted.split('.') {
        let Some((key, value)) = table.iter().find(|(k, _)| k.get_ref().as_ref() == part) else {
            break;
        };
        start = Some(key.span().start);
        match value.get_ref().as_table() {
            Some(t) => table = t,
            None => break,
        }
    }
    start.map(|s| text[..s.min(text.len())].matches('\n').count() + 1)
}

/// A number for a message: shortest round-trip digits, in exponent form (`1e-308`,
/// `1.5e20`) when plain decimals would be long (|v| < 1e-4 or ≥ 1e15); `inf`, `NaN` as such.
pub fn fmt_num(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e15).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Check that a value read from `key` is finite and within `[min, max]` (`unit` goes into the
/// message after each number). The error names the key; [`InputError::located_in`] adds the
/// line.
pub fn check_range(
    file: &Path,
    key: &str,
    value: f64,
    min: f64,
    max: f64,
    unit: &str,
) -> Result<(), InputError> {
    let (lo, hi) = (fmt_num(min), fmt_num(max));
    if !value.is_finite() {
        return Err(InputError::key(
            file,
            key,
            format!(
                "{} is not a finite number: the allowed range is [{lo}, {hi}] {unit}",
                fmt_num(value)
            ),
        ));
    }
    if value < min || value > max {
        return Err(InputError::key(
            file,
            key,
            format!(
                "{} {unit} is outside the allowed range [{lo}, {hi}] {unit}",
                fmt_num(value)
            ),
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

    #[test]
    fn range_error_gets_the_line_of_its_key() {
        let text = "# a\n[rlg]\nkind = \"sim\"\n\nsample_rate_hz = 1e-308\n";
        let e = check_range(
            Path::new("d.toml"),
            "rlg.sample_rate_hz",
            1e-308,
            1.0,
            1e5,
            "Hz",
        )
        .unwrap_err()
        .located_in(text);
        assert_eq!(e.line, Some(5));
        assert_eq!(e.key.as_deref(), Some("rlg.sample_rate_hz"));
        let shown = e.to_string();
        assert_eq!(
            shown,
            "d.toml:5: key `rlg.sample_rate_hz`: 1e-308 Hz is outside the allowed range [1, 100000] Hz"
        );
        // A defaulted key: the line of the table that would hold it.
        let e = InputError::key("d.toml", "rlg.receive_timeout_s", "x").located_in(text);
        assert_eq!(e.line, Some(2));
    }

    #[test]
    fn numbers_in_messages_are_short() {
        assert_eq!(fmt_num(1e308), "1e308");
        assert_eq!(fmt_num(-1e-308), "-1e-308");
        assert_eq!(fmt_num(1000.0), "1000");
        assert_eq!(fmt_num(0.5), "0.5");
        assert_eq!(fmt_num(0.0), "0");
        assert_eq!(fmt_num(f64::INFINITY), "inf");
        assert_eq!(fmt_num(f64::NAN), "NaN");
        assert_eq!(fmt_num(123456789.25), "123456789.25");
        let e = check_range(Path::new("x"), "k", f64::NAN, -89.0, 89.0, "deg").unwrap_err();
        assert!(e.message.contains("NaN is not a finite number"), "{e}");
        assert!(e.message.contains("[-89, 89] deg"), "{e}");
        let e = check_range(Path::new("x"), "k", 1e308, 1.0, 2.0, "Hz").unwrap_err();
        assert!(e.to_string().len() < 80, "{e}");
    }

    #[test]
    fn a_file_that_is_not_utf8_says_where() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.toml");
        std::fs::write(&p, b"[rlg]\nkind = \"sim\"\nsample_rate_hz = 1\xff00\n").unwrap();
        let e = read_toml::<toml::Table>(&p).unwrap_err();
        assert_eq!(e.file, p);
        assert_eq!(e.line, Some(3));
        assert!(e.message.contains("not UTF-8"), "{e}");
        assert!(e.message.contains("byte 0xFF at byte offset 37"), "{e}");
        assert!(
            e.to_string()
                .starts_with(&format!("{}:3: not UTF-8", p.display())),
            "{e}"
        );
    }

    #[test]
    fn checked_read_locates_the_check_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.toml");
        std::fs::write(&p, "\n\na_deg = 1e300\n").unwrap();
        let e = read_toml_checked(&p, |t: &T| {
            check_range(&p, "a_deg", t.a_deg, -90.0, 90.0, "deg")
        })
        .unwrap_err();
        assert_eq!(e.line, Some(3));
        assert!(e.to_string().contains(":3: key `a_deg`: 1e300 deg"), "{e}");
    }
}
