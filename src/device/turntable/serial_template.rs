//! Command/response templates of the serial ASCII turntable protocol, and its checksum.
//!
//! A template is literal text with `{name}` or `{name:.N}` fields (`{{`/`}}` for braces).
//! Formatting substitutes values; matching a response captures each field as the text up to
//! the next literal (two fields must be separated by a literal).

use crate::device::file::Checksum;
use std::collections::BTreeMap;

#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Segment {
    Literal(String),
    Field {
        name: String,
        precision: Option<usize>,
    },
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Template {
    pub segments: Vec<Segment>,
}

impl Template {
    /// Parse a template; the error is a human-readable message.
    pub(crate) fn parse(s: &str) -> Result<Template, String> {
        let mut segments = Vec::new();
        let mut lit = String::new();
        let mut chars = s.chars().peekable();
        while let Some(c) = chars.next() {
            match c {
                '{' if chars.peek() == Some(&'{') => {
                    chars.next();
                    lit.push('{');
                }
                '}' if chars.peek() == Some(&'}') => {
                    chars.next();
                    lit.push('}');
                }
                '{' => {
                    let mut inner = String::new();
                    let mut closed = false;
                    for c in chars.by_ref() {
                        if c == '}' {
                            closed = true;
                            break;
                        }
                        inner.push(c);
                    }
                    if !closed {
                        return Err(format!("unclosed `{{` in template {s:?}"));
                    }
                    let (name, precision) = match inner.split_once(':') {
                        Some((n, spec)) => {
                            let p = spec
                                .strip_prefix('.')
                                .and_then(|d| d.parse::<usize>().ok())
                                .filter(|&p| p <= 12)
                                .ok_or_else(|| {
                                    format!("field `{{{inner}}}`: format must be `:.N` with N ≤ 12")
                                })?;
                            (n.to_string(), Some(p))
                        }
                        None => (inner.clone(), None),
                    };
                    if name.is_empty()
                        || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                    {
                        return Err(format!("field `{{{inner}}}`: name must be [A-Za-z0-9_]+"));
                    }
                    if !lit.is_empty() {
                        segments.push(Segment::Literal(std::mem::take(&mut lit)));
                    }
                    if matches!(segments.last(), Some(Segment::Field { .. })) {
                        return Err(format!(
                            "fields must be separated by literal text in template {s:?}"
                        ));
                    }
                    segments.push(Segment::Field { name, precision });
                }
                '}' => return Err(format!("unmatched `}}` in template {s:?}")),
                c => lit.push(c),
            }
        }
        if !lit.is_empty() {
            segments.push(Segment::Literal(lit));
        }
        Ok(Template { segments })
    }

    /// The names of its fields, in order.
    pub(crate) fn field_names(&self) -> Vec<String> {
        self.segments
            .iter()
            .filter_map(|s| match s {
                Segment::Field { name, .. } => Some(name.clone()),
                Segment::Literal(_) => None,
            })
            .collect()
    }

    /// Substitute values. Numeric values are given as f64 and honour `:.N`; a missing value is
    /// an error naming the field.
    pub(crate) fn format(&self, values: &BTreeMap<&str, Value>) -> Result<String, String> {
        let mut out = String::new();
        for seg in &self.segments {
            match seg {
                Segment::Literal(l) => out.push_str(l),
                Segment::Field { name, precision } => {
                    let v = values
                        .get(name.as_str())
                        .ok_or_else(|| format!("no value for template field `{name}`"))?;
                    match (v, precision) {
                        (Value::Num(x), Some(p)) => out.push_str(&format!("{x:.p$}", p = *p)),
                        (Value::Num(x), None) => out.push_str(&format!("{x}")),
                        (Value::Text(t), _) => out.push_str(t),
                    }
                }
            }
        }
        Ok(out)
    }

    /// Match `s` against the template, returning the captured fields.
    pub(crate) fn capture<'a>(&self, s: &'a str) -> Option<BTreeMap<String, &'a str>> {
        let mut out = BTreeMap::new();
        let mut rest = s;
        let mut i = 0;
        while i < self.segments.len() {
            match &self.segments[i] {
                Segment::Literal(l) => {
                    rest = rest.strip_prefix(l.as_str())?;
                }
                Segment::Field { name, .. } => {
                    let value = match self.segments.get(i + 1) {
                        Some(Segment::Literal(next)) => {
                            let at = rest.find(next.as_str())?;
                            let (v, r) = rest.split_at(at);
                            rest = r;
                            v
                        }
                        _ => std::mem::take(&mut rest),
                    };
                    out.insert(name.clone(), value);
                }
            }
            i += 1;
        }
        if rest.is_empty() {
            Some(out)
        } else {
            None
        }
    }
}

/// A value to substitute into a template.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Value {
    Num(f64),
    Text(String),
}

/// Checksum of a message as two upper-case hex digits (None for [`Checksum::None`]).
pub(crate) fn checksum_hex(kind: Checksum, msg: &str) -> Option<String> {
    match kind {
        Checksum::None => None,
        Checksum::Xor8 => Some(format!("{:02X}", msg.bytes().fold(0u8, |a, b| a ^ b))),
        Checksum::Sum8 => Some(format!(
            "{:02X}",
            msg.bytes().fold(0u8, |a, b| a.wrapping_add(b))
        )),
    }
}

/// Append the checksum (if any) to a message.
pub(crate) fn seal(kind: Checksum, separator: &str, msg: &str) -> String {
    match checksum_hex(kind, msg) {
        Some(h) => format!("{msg}{separator}{h}"),
        None => msg.to_string(),
    }
}

/// Verify and strip the checksum of a received line. Err carries a message.
pub(crate) fn unseal<'a>(
    kind: Checksum,
    separator: &str,
    line: &'a str,
) -> Result<&'a str, String> {
    if kind == Checksum::None {
        return Ok(line);
    }
    let Some((msg, hex)) = line.rsplit_once(separator) else {
        return Err(format!("no checksum separator {separator:?} in {line:?}"));
    };
    let want = checksum_hex(kind, msg).unwrap_or_default();
    if hex.eq_ignore_ascii_case(&want) {
        Ok(msg)
    } else {
        Err(format!(
            "checksum mismatch in {line:?}: got {hex}, computed {want}"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn format_and_capture_roundtrip() {
        let t = Template::parse("RATE {rate_dps:.4} {dir}").unwrap();
        let mut v = BTreeMap::new();
        v.insert("rate_dps", Value::Num(10.0));
        v.insert("dir", Value::Text("CCW".into()));
        let s = t.format(&v).unwrap();
        assert_eq!(s, "RATE 10.0000 CCW");
        let c = t.capture(&s).unwrap();
        assert_eq!(c["rate_dps"], "10.0000");
        assert_eq!(c["dir"], "CCW");
        assert!(t.capture("RATE 10").is_none());
    }

    #[test]
    fn parse_errors() {
        assert!(Template::parse("A {x").is_err());
        assert!(Template::parse("A {x}{y}").is_err());
        assert!(Template::parse("A {x:3}").is_err());
        assert!(Template::parse("A }").is_err());
        assert_eq!(
            Template::parse("{{lit}}").unwrap().segments,
            vec![Segment::Literal("{lit}".into())]
        );
    }

    #[test]
    fn checksums() {
        let sealed = seal(Checksum::Xor8, "*", "STOP");
        assert_eq!(unseal(Checksum::Xor8, "*", &sealed), Ok("STOP"));
        assert!(unseal(Checksum::Xor8, "*", "STOP*00").is_err());
        assert!(unseal(Checksum::Sum8, "*", "STOP").is_err());
    }

    proptest! {
        #[test]
        fn parse_and_capture_never_panic(tpl in "\\PC{0,40}", s in "\\PC{0,60}") {
            if let Ok(t) = Template::parse(&tpl) {
                let _ = t.capture(&s);
            }
            let _ = unseal(Checksum::Xor8, "*", &s);
            let _ = unseal(Checksum::Sum8, "\u{e9}", &s);
        }

        #[test]
        fn status_roundtrip(rate in -100.0f64..100.0, angle in 0.0f64..360.0, z in 0u8..2, f in any::<u16>()) {
            let t = Template::parse("STAT {rate_dps:.6} {angle_deg:.6} {zero_pulse} {faults}").unwrap();
            let mut v = BTreeMap::new();
            v.insert("rate_dps", Value::Num(rate));
            v.insert("angle_deg", Value::Num(angle));
            v.insert("zero_pulse", Value::Text(z.to_string()));
            v.insert("faults", Value::Text(f.to_string()));
            let s = t.format(&v).unwrap();
            let c = t.capture(&s).unwrap();
            let r: f64 = c["rate_dps"].parse().unwrap();
            prop_assert!((r - rate).abs() < 1e-6);
            prop_assert_eq!(c["faults"].parse::<u16>().unwrap(), f);
        }
    }
}
