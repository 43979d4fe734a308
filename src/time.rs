//! Wall-clock time for records and file names: UTC, RFC 3339 to the second.

/// Now, UTC, RFC 3339 to the second (`YYYY-MM-DDTHH:MM:SSZ`).
pub(crate) fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    format_utc(secs)
}

/// The UTC time for a file or folder name: `YYYYMMDDTHHMMSSZ`.
pub(crate) fn utc_stamp() -> String {
    utc_now().replace([':', '-'], "")
}

/// Seconds since the Unix epoch as `YYYY-MM-DDTHH:MM:SSZ` (civil-from-days, proleptic
/// Gregorian).
pub(crate) fn format_utc(secs: u64) -> String {
    let days = (secs / 86400) as i64;
    let rem = secs % 86400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// [`format_utc`]'s inverse: `YYYY-MM-DDTHH:MM:SSZ`, or a date `YYYY-MM-DD` (midnight), as
/// seconds since the epoch (negative before 1970); None for any other text.
pub(crate) fn parse_utc(t: &str) -> Option<i64> {
    let b = t.as_bytes();
    let date = b.len() >= 10 && b[4] == b'-' && b[7] == b'-';
    let time = b.len() == 20 && b[10] == b'T' && b[13] == b':' && b[16] == b':' && b[19] == b'Z';
    if !(date && (b.len() == 10 || time)) {
        return None;
    }
    if b.len() == 10 {
        return parse_utc(&format!("{t}T00:00:00Z"));
    }
    let n = |r: std::ops::Range<usize>| {
        let d = t.get(r)?;
        d.bytes()
            .all(|c| c.is_ascii_digit())
            .then(|| d.parse::<i64>().ok())?
    };
    let (y, m, d) = (n(0..4)?, n(5..7)?, n(8..10)?);
    let (hh, mm, ss) = (n(11..13)?, n(14..16)?, n(17..19)?);
    if !((1..=12).contains(&m) && (1..=31).contains(&d) && hh < 24 && mm < 60 && ss < 61) {
        return None;
    }
    // Days from civil (proleptic Gregorian).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some(days * 86400 + hh * 3600 + mm * 60 + ss)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_formatting() {
        assert_eq!(format_utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(format_utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(format_utc(1_797_206_400 + 61), "2026-12-14T00:01:01Z");
    }
    #[test]
    fn epoch_seconds_round_trip_the_record_time_format() {
        for secs in [0u64, 951_782_400, 1_797_000_000, 4_102_444_799] {
            let t = format_utc(secs);
            assert_eq!(parse_utc(&t), Some(secs as i64), "{t}");
        }
        assert_eq!(parse_utc("2026-12-17"), parse_utc("2026-12-17T00:00:00Z"));
        assert_eq!(parse_utc("2011"), None);
        assert_eq!(parse_utc("2026-12-17T10:00Z"), None);
        assert_eq!(parse_utc("2026-13-01"), None);
        assert_eq!(parse_utc("2026-12-17T24:00:00Z"), None);
        assert_eq!(parse_utc("2026-1a-01"), None);
    }
}
