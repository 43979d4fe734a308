//! A record as JUnit XML, as CI servers read test results (the Ant/Jenkins schema): one
//! `<testsuite>` per record, one `<testcase>` per measurement; a FAIL measurement is a
//! `<failure>` with its value and limit, a procedure that ended in ABORTED or ERROR adds an
//! `<error>` case with why.

use super::rows::RecordRows;
use std::fmt::Write;
use std::path::Path;

/// `<testsuites>` holding one `<testsuite>` for each record.
pub fn junit_xml(records: &[RecordRows]) -> String {
    let suites: Vec<Suite> = records.iter().map(Suite::of).collect();
    let total = |f: fn(&Suite) -> usize| suites.iter().map(f).sum::<usize>();
    let mut out = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    let _ = writeln!(
        out,
        "<testsuites name=\"northbench\" tests=\"{}\" failures=\"{}\" errors=\"{}\" time=\"{:.3}\">",
        total(|s| s.cases.len()),
        total(|s| s.failures),
        total(|s| s.errors),
        suites.iter().map(|s| s.time_s).sum::<f64>()
    );
    for (id, (suite, rec)) in suites.iter().zip(records).enumerate() {
        suite.write(&mut out, rec, id);
    }
    out.push_str("</testsuites>\n");
    out
}

/// Write [`junit_xml`] to `path` atomically.
pub fn write_junit(path: &Path, records: &[RecordRows]) -> std::io::Result<()> {
    crate::session::write_atomically(path, junit_xml(records).as_bytes())
}

/// One test case: its name and class, and a failure or error with its message.
struct Case {
    name: String,
    classname: String,
    failure: Option<(&'static str, &'static str, String)>,
}

struct Suite {
    cases: Vec<Case>,
    failures: usize,
    errors: usize,
    time_s: f64,
}

impl Suite {
    fn of(rec: &RecordRows) -> Suite {
        let class = |phase: &str| format!("{}.{}", rec.profile_name, phase);
        let mut cases: Vec<Case> = rec
            .measurements
            .iter()
            .map(|m| {
                let value = m
                    .value
                    .map_or("not a number".to_owned(), |v| format!("{v} {}", m.unit));
                let limit = match (m.limit_max, m.limit_marginal) {
                    (Some(max), Some(marg)) => {
                        format!("|value| ≤ {max} {} (marginal {marg})", m.unit)
                    }
                    (Some(max), None) => format!("|value| ≤ {max} {}", m.unit),
                    _ => "no limit".to_owned(),
                };
                let failure = match m.outcome.as_str() {
                    "FAIL" => Some((
                        "failure",
                        "FAIL",
                        format!("{}: {value}, limit {limit}", m.name),
                    )),
                    "ERROR" | "ABORTED" => Some(("error", "ERROR", format!("{}: {value}", m.name))),
                    _ => None,
                };
                Case {
                    name: m.name.clone(),
                    classname: class(&m.phase),
                    failure,
                }
            })
            .collect();
        if matches!(rec.outcome.as_str(), "ABORTED" | "ERROR" | "RUNNING") {
            let why = rec
                .error
                .clone()
                .unwrap_or_else(|| format!("the procedure ended {}", rec.outcome));
            cases.push(Case {
                name: "procedure".into(),
                classname: class("procedure"),
                failure: Some(("error", "ERROR", format!("{}: {why}", rec.outcome))),
            });
        }
        let count = |kind: &str| {
            cases
                .iter()
                .filter(|c| c.failure.as_ref().is_some_and(|f| f.0 == kind))
                .count()
        };
        let (failures, errors) = (count("failure"), count("error"));
        Suite {
            failures,
            errors,
            time_s: duration_s(&rec.start_utc, rec.end_utc.as_deref()),
            cases,
        }
    }

    fn write(&self, out: &mut String, rec: &RecordRows, id: usize) {
        // The schema's timestamp is an ISO 8601 date-time without a zone (UTC here).
        let timestamp = rec.start_utc.trim_end_matches('Z');
        let _ = writeln!(
            out,
            "  <testsuite name=\"{}\" package=\"northbench\" id=\"{id}\" timestamp=\"{}\" hostname=\"{}\" tests=\"{}\" failures=\"{}\" errors=\"{}\" time=\"{:.3}\">",
            esc(&rec.profile_name),
            esc(timestamp),
            esc(if rec.station.is_empty() { "unknown" } else { &rec.station }),
            self.cases.len(),
            self.failures,
            self.errors,
            self.time_s
        );
        out.push_str("    <properties>\n");
        let props = [
            ("dut_serial", rec.dut_serial.as_deref()),
            ("operator", rec.operator.as_deref()),
            ("outcome", Some(rec.outcome.as_str())),
            ("record", Some(rec.path.as_str())),
            ("profile_sha256", Some(rec.profile_sha256.as_str())),
            ("software_version", Some(rec.software_version.as_str())),
            ("turntable_id", rec.turntable_id.as_deref()),
        ];
        for (name, value) in props {
            if let Some(v) = value {
                let _ = writeln!(
                    out,
                    "      <property name=\"{name}\" value=\"{}\"/>",
                    esc(v)
                );
            }
        }
        out.push_str("    </properties>\n");
        for c in &self.cases {
            let head = format!(
                "    <testcase name=\"{}\" classname=\"{}\" time=\"0\"",
                esc(&c.name),
                esc(&c.classname)
            );
            match &c.failure {
                None => {
                    let _ = writeln!(out, "{head}/>");
                }
                Some((element, kind, message)) => {
                    let _ = writeln!(
                        out,
                        "{head}>\n      <{element} message=\"{}\" type=\"{kind}\">{}</{element}>\n    </testcase>",
                        esc(message),
                        esc(message)
                    );
                }
            }
        }
        let _ = writeln!(
            out,
            "    <system-out>record {}</system-out>\n    <system-err></system-err>\n  </testsuite>",
            esc(&rec.path)
        );
    }
}

/// Seconds from `start` to `end` (RFC 3339 UTC, to the second); 0 when either is missing or
/// not in that form.
fn duration_s(start: &str, end: Option<&str>) -> f64 {
    match (
        crate::time::parse_utc(start),
        end.and_then(crate::time::parse_utc),
    ) {
        (Some(a), Some(b)) if b >= a => (b - a) as f64,
        _ => 0.0,
    }
}

/// Text escaped for an XML attribute or element.
fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            // Characters XML 1.0 cannot hold at all.
            c if (c as u32) < 0x20 && !matches!(c, '\t' | '\n' | '\r') => out.push('?'),
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_from_record_times() {
        assert_eq!(
            duration_s("2026-12-17T10:00:00Z", Some("2026-12-17T10:01:30Z")),
            90.0
        );
        assert_eq!(duration_s("2026-12-17T10:00:00Z", None), 0.0);
    }

    #[test]
    fn escapes_markup() {
        assert_eq!(esc("a<b & \"c\"\u{1}"), "a&lt;b &amp; &quot;c&quot;?");
    }
}
