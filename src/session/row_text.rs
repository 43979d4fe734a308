//! The fast path for one row of `samples.csv`: three plain fields (`-?digits[.digits]` for the
//! decimals, `-?digits` for the counts), split and converted without a `str` in between.
//!
//! [`fast_row`] either gives exactly the sample the general parser (`str::parse`) gives for
//! the same text, or `None`, and the caller then takes the general path, which also words the
//! error. So the errors (file, line, column) are the general path's, and every value is the
//! correctly rounded one: a decimal of at most 2⁵³ in its digits and at most 22 places is
//! converted by one division of two exact doubles (Clinger's fast path, exact by IEEE 754);
//! one of up to 19 digits (the recorder's 17-digit angles) by that quotient corrected with an
//! exact check in 128-bit integers; anything longer by the standard library's converter.

use super::Sample;

/// Largest integer a double holds exactly: 2⁵³.
const MAX_EXACT_MANTISSA: u64 = 1 << 53;

/// 10^k as doubles, exact for k ≤ 22.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// The row `t_s,angle_deg,counts` (line ending already removed; spaces around a field
/// allowed), when every field is in the plain form; `None` sends the row to the general
/// parser.
#[inline]
pub(crate) fn fast_row(line: &[u8]) -> Option<Sample> {
    let (t, rest) = split_field(line)?;
    let (a, c) = split_field(rest)?;
    if c.contains(&b',') {
        return None;
    }
    Some(Sample {
        t_s: decimal(t.trim_ascii())?,
        angle_deg: decimal(a.trim_ascii())?,
        counts: integer(c.trim_ascii())?,
    })
}

/// The text before the first comma and the text after it. (A plain loop: fields are a few
/// bytes, shorter than a vectorised search needs to pay off.)
#[inline]
fn split_field(s: &[u8]) -> Option<(&[u8], &[u8])> {
    let i = s.iter().position(|&c| c == b',')?;
    Some((&s[..i], &s[i + 1..]))
}

/// `-?digits[.digits]` as the correctly rounded double; `None` for any other form.
#[inline]
fn decimal(b: &[u8]) -> Option<f64> {
    let (negative, digits) = match b.first()? {
        b'-' => (true, &b[1..]),
        _ => (false, b),
    };
    let mut mantissa: u64 = 0;
    let mut i = digit_run(digits, 0, &mut mantissa);
    let whole = i;
    let mut places = 0;
    if digits.get(i) == Some(&b'.') {
        let from = i + 1;
        i = digit_run(digits, from, &mut mantissa);
        places = i - from;
        if places == 0 {
            return None;
        }
    }
    if whole == 0 || i != digits.len() {
        return None;
    }
    // Up to 19 digits fit a u64 (10¹⁹ − 1 < 2⁶⁴): the mantissa is exact.
    let exact = whole + places <= 19 && places < POW10.len();
    if exact && mantissa <= MAX_EXACT_MANTISSA {
        let v = mantissa as f64 / POW10[places];
        return Some(if negative { -v } else { v });
    }
    let v = match exact.then(|| nearest_double(mantissa, places)).flatten() {
        Some(v) => v,
        // Too many digits, or out of the checked range: the standard converter. (A value
        // beyond the doubles is the general parser's, which words it from the text.)
        None => {
            let v: f64 = std::str::from_utf8(b).ok()?.parse().ok()?;
            return v.is_finite().then_some(v);
        }
    };
    Some(if negative { -v } else { v })
}

/// Append the digits of `s` from `from` to `mantissa` (wrapping: the caller counts them);
/// returns where they end. Eight at a time while eight are there.
#[inline(always)]
fn digit_run(s: &[u8], from: usize, mantissa: &mut u64) -> usize {
    let mut i = from;
    while let Some(v) = s.get(i..i + 8).and_then(eight_digits) {
        *mantissa = mantissa.wrapping_mul(100_000_000).wrapping_add(v);
        i += 8;
    }
    while let Some(d) = s.get(i).and_then(|c| digit(*c)) {
        *mantissa = mantissa.wrapping_mul(10).wrapping_add(d);
        i += 1;
    }
    i
}

/// Eight ASCII digits (first digit first) as their value, or `None` if any is not a digit:
/// the bytes taken as one little-endian word, combined in pairs, fours, eights by three
/// multiplications (the "SWAR" method of simdjson and fast_float).
#[inline(always)]
fn eight_digits(bytes: &[u8]) -> Option<u64> {
    let v = u64::from_le_bytes(bytes.try_into().ok()?);
    let all_digits = (v & 0xF0F0_F0F0_F0F0_F0F0)
        | ((v.wrapping_add(0x0606_0606_0606_0606) & 0xF0F0_F0F0_F0F0_F0F0) >> 4)
        == 0x3333_3333_3333_3333;
    if !all_digits {
        return None;
    }
    const MASK: u64 = 0x0000_00FF_0000_00FF;
    const MUL1: u64 = 100 + (1_000_000 << 32);
    const MUL2: u64 = 1 + (10_000 << 32);
    let v = v - 0x3030_3030_3030_3030;
    let v = v * 10 + (v >> 8);
    Some(
        ((v & MASK)
            .wrapping_mul(MUL1)
            .wrapping_add(((v >> 16) & MASK).wrapping_mul(MUL2)))
            >> 32,
    )
}

/// The double nearest `w / 10^places` (ties to even) for a `w` beyond 2⁵³, found exactly:
/// the quotient of the rounded operands is within an ulp or two of it, and the candidate's
/// rounding interval is checked against `w` in 128-bit integers. `None` outside the range
/// where those fit (the caller then takes the standard converter).
fn nearest_double(w: u64, places: usize) -> Option<f64> {
    let ten_p = 10u128.checked_pow(places as u32)?;
    let mut d = w as f64 / POW10[places];
    for _ in 0..4 {
        let bits = d.to_bits();
        let e = ((bits >> 52) & 0x7FF) as i32;
        let m = (bits & ((1 << 52) - 1)) | (1 << 52);
        // A normal double m·2^q, q = e − 1075, not the first of its binade (there the ulp
        // below is half the ulp above), and below 2⁵³·2 (q ≤ 0).
        let q = e - 1075;
        if e == 0 || m == 1 << 52 || q > 0 {
            return None;
        }
        // x = w/10^p lies in [(2m−1)·2^(q−1), (2m+1)·2^(q−1)] ⇔
        // (2m−1)·10^p ≤ w·2^(1−q) ≤ (2m+1)·10^p.
        let shift = (1 - q) as u32;
        if shift > 63 {
            return None;
        }
        let scaled = (w as u128) << shift;
        let low = (2 * m as u128 - 1) * ten_p;
        let high = (2 * m as u128 + 1) * ten_p;
        let even = m.is_multiple_of(2);
        d = match (scaled.cmp(&low), scaled.cmp(&high)) {
            (std::cmp::Ordering::Less, _) => f64::from_bits(bits - 1),
            (_, std::cmp::Ordering::Greater) => f64::from_bits(bits + 1),
            (std::cmp::Ordering::Equal, _) if !even => f64::from_bits(bits - 1),
            (_, std::cmp::Ordering::Equal) if !even => f64::from_bits(bits + 1),
            _ => return Some(d),
        };
    }
    None
}

/// `-?digits` (at most 18 digits, so no overflow) as an integer; `None` for any other form.
#[inline]
fn integer(b: &[u8]) -> Option<i64> {
    let (negative, digits) = match b.first()? {
        b'-' => (true, &b[1..]),
        _ => (false, b),
    };
    if digits.is_empty() || digits.len() > 18 {
        return None;
    }
    let mut v: i64 = 0;
    for &c in digits {
        v = v * 10 + digit(c)? as i64;
    }
    Some(if negative { -v } else { v })
}

#[inline(always)]
fn digit(c: u8) -> Option<u64> {
    let d = c.wrapping_sub(b'0');
    (d < 10).then_some(d as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// What the general parser makes of a row (`None` where it refuses a field).
    fn general(t: &str, a: &str, c: &str) -> Option<Sample> {
        Some(Sample {
            t_s: t.trim().parse().ok()?,
            angle_deg: a.trim().parse().ok()?,
            counts: c.trim().parse().ok()?,
        })
    }

    #[test]
    fn plain_rows_convert_and_other_forms_go_to_the_general_parser() {
        let s = fast_row(b"0.001,12.510011629723158,39").unwrap();
        assert_eq!(s.t_s, 0.001);
        assert_eq!(s.angle_deg, 12.510011629723158);
        assert_eq!(s.counts, 39);
        let s = fast_row(b" -0.0 , -3 ,-7 ").unwrap();
        assert!(s.t_s == 0.0 && s.t_s.is_sign_negative());
        assert_eq!((s.angle_deg, s.counts), (-3.0, -7));
        for other in [
            "1e-3,0,0",
            "+1,0,0",
            ".5,0,0",
            "5.,0,0",
            "1,2",
            "1,2,3,4",
            "1,2,+3",
            "1,2,3.0",
            "inf,0,0",
            "1,,0",
            ",1,0",
            "1,2,",
            "1,2,9999999999999999999",
            "1,2,３",
            &format!("1{},0,0", "0".repeat(309)),
            &format!("0,-1{},0", "0".repeat(309)),
        ] {
            assert_eq!(fast_row(other.as_bytes()), None, "{other}");
        }
    }

    #[test]
    fn long_decimals_round_as_the_standard_parser_does() {
        for text in [
            "3012.4804124019197",
            "9007199254740993",
            "9007199254740995",
            "18014398509481987.0",
            "0.30000000000000004",
            "123456789012345678901234567890.5",
            "0.0000000000000000000000123",
            "-179769313486231570000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000",
        ] {
            let want: f64 = text.parse().unwrap();
            assert_eq!(decimal(text.as_bytes()).map(f64::to_bits), Some(want.to_bits()));
        }
    }

    proptest! {
        /// Every double written as the recorder writes it (shortest round trip) comes back
        /// bit for bit, as from the standard parser.
        #[test]
        fn recorder_text_round_trips(t in 0.0f64..1e6, a in -1e7f64..1e7, c in -100000i64..100000) {
            let (mut bt, mut ba) = (ryu::Buffer::new(), ryu::Buffer::new());
            let row = format!("{},{},{c}", bt.format(t), ba.format(a));
            let s = fast_row(row.as_bytes());
            // Exponent forms (ryu writes 1e-7 so) are the general parser's.
            if !row.contains('e') {
                prop_assert!(s.is_some(), "{}", row);
            }
            if let Some(s) = s {
                prop_assert_eq!(s.t_s.to_bits(), t.to_bits());
                prop_assert_eq!(s.angle_deg.to_bits(), a.to_bits());
                prop_assert_eq!(s.counts, c);
            }
        }

        /// Mantissas beyond 2⁵³ at every scale: the checked quotient is the standard
        /// parser's double, bit for bit (or declined).
        #[test]
        fn long_mantissas_round_exactly(w in (1u64 << 53)..10_000_000_000_000_000_000u64, places in 0usize..=22) {
            let digits = w.to_string();
            let text = if places == 0 {
                digits.clone()
            } else if places < digits.len() {
                format!("{}.{}", &digits[..digits.len() - places], &digits[digits.len() - places..])
            } else {
                format!("0.{}{}", "0".repeat(places - digits.len()), digits)
            };
            let want: f64 = text.parse().unwrap();
            if let Some(v) = nearest_double(w, places) {
                prop_assert_eq!(v.to_bits(), want.to_bits(), "{}", text);
            }
            prop_assert_eq!(decimal(text.as_bytes()).map(f64::to_bits), Some(want.to_bits()), "{}", text);
        }

        /// Any decimal text: the fast path agrees with the general parser or declines.
        #[test]
        fn agrees_with_the_general_parser_or_declines(
            t in "-?[0-9]{1,12}(\\.[0-9]{1,12})?",
            a in "-?[0-9]{1,25}(\\.[0-9]{0,25})?",
            c in "-?[0-9]{1,20}",
        ) {
            let row = format!("{t},{a},{c}");
            if let Some(s) = fast_row(row.as_bytes()) {
                let g = general(&t, &a, &c).expect("the general parser refuses what the fast path took");
                prop_assert_eq!(s.t_s.to_bits(), g.t_s.to_bits());
                prop_assert_eq!(s.angle_deg.to_bits(), g.angle_deg.to_bits());
                prop_assert_eq!(s.counts, g.counts);
            }
        }
    }
}
