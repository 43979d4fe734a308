//! The Modbus register codec: a physical value (deg, deg/s; raw × `scale`) to and from the
//! words of a [`RegisterConfig`] (type, word order), shared by the adapter
//! ([`super::modbus`]) and the virtual server (`device::virtual_hw::modbus`).

use crate::device::file::{RegisterConfig, RegisterType, WordOrder};
use tokio_modbus::ExceptionCode;

/// Most registers one read may ask for (Modbus spec).
pub(crate) const MAX_READ_REGISTERS: u16 = 125;

fn join(words: &[u16], order: WordOrder) -> u32 {
    let (hi, lo) = match order {
        WordOrder::Big => (words[0], words[1]),
        WordOrder::Little => (words[1], words[0]),
    };
    (u32::from(hi) << 16) | u32::from(lo)
}

fn split(v: u32, order: WordOrder) -> [u16; 2] {
    let (hi, lo) = ((v >> 16) as u16, v as u16);
    match order {
        WordOrder::Big => [hi, lo],
        WordOrder::Little => [lo, hi],
    }
}

/// Physical value of one (numeric) register value; `words` must hold `ty.words()` words.
pub(crate) fn decode(reg: &RegisterConfig, words: &[u16]) -> Option<f64> {
    if words.len() < usize::from(reg.ty.words()) {
        return None;
    }
    let raw = match reg.ty {
        RegisterType::U16 => f64::from(words[0]),
        RegisterType::I16 => f64::from(words[0] as i16),
        RegisterType::U32 => f64::from(join(words, reg.word_order)),
        RegisterType::I32 => f64::from(join(words, reg.word_order) as i32),
        RegisterType::F32 => f64::from(f32::from_bits(join(words, reg.word_order))),
        RegisterType::String => return None,
    };
    Some(raw * reg.scale)
}

/// Words of a physical value; `None` when it does not fit the type.
pub(crate) fn encode(reg: &RegisterConfig, value: f64) -> Option<Vec<u16>> {
    let raw = value / reg.scale;
    if !raw.is_finite() {
        return None;
    }
    let r = raw.round();
    let in_range = |lo: f64, hi: f64| r >= lo && r <= hi;
    Some(match reg.ty {
        RegisterType::U16 if in_range(0.0, 65535.0) => vec![r as u16],
        RegisterType::I16 if in_range(-32768.0, 32767.0) => vec![(r as i16) as u16],
        RegisterType::U32 if in_range(0.0, 4_294_967_295.0) => {
            split(r as u32, reg.word_order).to_vec()
        }
        RegisterType::I32 if in_range(-2_147_483_648.0, 2_147_483_647.0) => {
            split((r as i32) as u32, reg.word_order).to_vec()
        }
        RegisterType::F32 => split((raw as f32).to_bits(), reg.word_order).to_vec(),
        _ => return None,
    })
}

/// ASCII string, two characters per register (high byte first), NULs trimmed.
pub(crate) fn decode_string(words: &[u16]) -> String {
    let bytes: Vec<u8> = words
        .iter()
        .flat_map(|w| [(w >> 8) as u8, *w as u8])
        .collect();
    String::from_utf8_lossy(&bytes)
        .trim_end_matches('\0')
        .chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

pub(crate) fn encode_string(s: &str, count: u16) -> Vec<u16> {
    let mut b: Vec<u8> = s.bytes().take(usize::from(count) * 2).collect();
    b.resize(usize::from(count) * 2, 0);
    b.chunks(2)
        .map(|c| (u16::from(c[0]) << 8) | u16::from(c[1]))
        .collect()
}

/// Name of an exception code, e.g. `ServerDeviceFailure (0x04)`.
pub(crate) fn exception_name(code: ExceptionCode) -> String {
    let n: u8 = code.into();
    format!("{code:?} ({n:#04X})")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::file::RegisterTable;
    use proptest::prelude::*;

    fn reg(ty: RegisterType, scale: f64, word_order: WordOrder) -> RegisterConfig {
        RegisterConfig {
            address: 0,
            ty,
            scale,
            word_order,
            table: RegisterTable::Holding,
            count: 1,
        }
    }

    #[test]
    fn word_orders() {
        let r = reg(RegisterType::U32, 1.0, WordOrder::Big);
        assert_eq!(encode(&r, 0x0001_0002 as f64).unwrap(), vec![1, 2]);
        let r = reg(RegisterType::U32, 1.0, WordOrder::Little);
        assert_eq!(encode(&r, 0x0001_0002 as f64).unwrap(), vec![2, 1]);
        let r = reg(RegisterType::I16, 0.01, WordOrder::Big);
        assert_eq!(decode(&r, &[0xFFFF]).unwrap(), -0.01);
        assert!(encode(&r, 400.0).is_none());
        assert_eq!(decode_string(&encode_string("NB-1", 4)), "NB-1");
    }

    proptest! {
        #[test]
        fn encode_decode_roundtrip(v in -1.0e5f64..1.0e5, ty in prop_oneof![Just(RegisterType::I32), Just(RegisterType::F32)], big in any::<bool>()) {
            let r = reg(ty, 1e-4, if big { WordOrder::Big } else { WordOrder::Little });
            let w = encode(&r, v).unwrap();
            let back = decode(&r, &w).unwrap();
            let tol = if ty == RegisterType::F32 { v.abs() * 1e-6 + 1e-4 } else { 1e-4 };
            prop_assert!((back - v).abs() <= tol, "{} vs {}", back, v);
        }

        #[test]
        fn decode_never_panics(words in proptest::collection::vec(any::<u16>(), 0..4), ty in prop_oneof![Just(RegisterType::U16), Just(RegisterType::I16), Just(RegisterType::U32), Just(RegisterType::I32), Just(RegisterType::F32), Just(RegisterType::String)]) {
            let _ = decode(&reg(ty, 1.0, WordOrder::Big), &words);
            let _ = decode_string(&words);
        }
    }
}
