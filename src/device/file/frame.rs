//! `[rlg.frame]`: where the RLG fields sit in the 8 data bytes of a CAN frame.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    #[default]
    Little,
    Big,
}

/// Where the RLG fields sit in the 8 data bytes of its CAN frame.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FrameLayout {
    pub can_id: u32,
    /// 29-bit identifier when true, 11-bit when false.
    #[serde(default)]
    pub extended: bool,
    pub counter: CounterField,
    pub sequence: SequenceField,
    pub status: Option<StatusField>,
    pub latched_angle: Option<AngleField>,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CounterField {
    pub offset_byte: u8,
    pub width_bytes: u8,
    #[serde(default)]
    pub endian: Endian,
    /// Two's-complement field (documentation of the device; deltas are modular either way).
    #[serde(default)]
    pub signed: bool,
    /// The counter wraps at 2^wrap_bits (≤ 8 × width_bytes). Defaults to the field width.
    pub wrap_bits: Option<u32>,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceField {
    pub offset_byte: u8,
    pub width_bytes: u8,
    #[serde(default)]
    pub endian: Endian,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StatusField {
    pub offset_byte: u8,
    /// Status bits that mean a gyro fault.
    #[serde(default)]
    pub fault_mask: u8,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AngleField {
    pub offset_byte: u8,
    pub width_bytes: u8,
    #[serde(default)]
    pub endian: Endian,
    /// Degrees per least significant bit (360/2^32 for a full-range u32).
    pub scale_deg_per_lsb: f64,
}

impl FrameLayout {
    /// The layout the virtual hardware and the sim use when none is given: id 0x101,
    /// counter u16 LE at 0 (wrap 16 bits), sequence u8 at 2, status at 3, angle u32 LE at 4.
    pub fn default_virtual() -> Self {
        FrameLayout {
            can_id: 0x101,
            extended: false,
            counter: CounterField {
                offset_byte: 0,
                width_bytes: 2,
                endian: Endian::Little,
                signed: false,
                wrap_bits: Some(16),
            },
            sequence: SequenceField {
                offset_byte: 2,
                width_bytes: 1,
                endian: Endian::Little,
            },
            status: Some(StatusField {
                offset_byte: 3,
                fault_mask: 0xF0,
            }),
            latched_angle: Some(AngleField {
                offset_byte: 4,
                width_bytes: 4,
                endian: Endian::Little,
                scale_deg_per_lsb: 360.0 / 4_294_967_296.0,
            }),
        }
    }

    /// Wrap width of the counter, bits.
    pub fn counter_bits(&self) -> u32 {
        self.counter
            .wrap_bits
            .unwrap_or(u32::from(self.counter.width_bytes) * 8)
    }

    /// Width of the sequence counter, bits.
    pub fn sequence_bits(&self) -> u32 {
        u32::from(self.sequence.width_bytes) * 8
    }

    /// Smallest data length a frame must have.
    pub fn min_len(&self) -> usize {
        let mut end = self.counter.offset_byte as usize + self.counter.width_bytes as usize;
        end = end.max(self.sequence.offset_byte as usize + self.sequence.width_bytes as usize);
        if let Some(s) = &self.status {
            end = end.max(s.offset_byte as usize + 1);
        }
        if let Some(a) = &self.latched_angle {
            end = end.max(a.offset_byte as usize + a.width_bytes as usize);
        }
        end
    }

    /// Check that the layout is possible. Returns (key, message) of the first problem.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let max_id = if self.extended { 0x1FFF_FFFF } else { 0x7FF };
        if self.can_id > max_id {
            return Err((
                "rlg.frame.can_id".into(),
                format!(
                    "CAN id {:#X} does not fit a {} identifier (max {:#X})",
                    self.can_id,
                    if self.extended {
                        "29-bit extended"
                    } else {
                        "11-bit standard"
                    },
                    max_id
                ),
            ));
        }
        let mut fields: Vec<(&str, u8, u8)> = vec![
            (
                "counter",
                self.counter.offset_byte,
                self.counter.width_bytes,
            ),
            (
                "sequence",
                self.sequence.offset_byte,
                self.sequence.width_bytes,
            ),
        ];
        if let Some(s) = &self.status {
            fields.push(("status", s.offset_byte, 1));
        }
        if let Some(a) = &self.latched_angle {
            fields.push(("latched_angle", a.offset_byte, a.width_bytes));
        }
        for &(name, off, w) in &fields {
            let key = format!("rlg.frame.{name}");
            if w == 0 || w > 8 {
                return Err((key, format!("width_bytes = {w}: must be 1..=8")));
            }
            if u32::from(off) + u32::from(w) > 8 {
                return Err((
                    key,
                    format!(
                        "field at offset_byte {off} with width_bytes {w} ends at byte {} beyond the 8 data bytes of a CAN frame",
                        u32::from(off) + u32::from(w)
                    ),
                ));
            }
        }
        for i in 0..fields.len() {
            for j in i + 1..fields.len() {
                let (a, ao, aw) = fields[i];
                let (b, bo, bw) = fields[j];
                if ao < bo + bw && bo < ao + aw {
                    return Err((
                        format!("rlg.frame.{b}"),
                        format!(
                            "bytes {bo}..{} overlap field `{a}` (bytes {ao}..{})",
                            bo + bw,
                            ao + aw
                        ),
                    ));
                }
            }
        }
        if self.sequence.width_bytes > 4 {
            return Err((
                "rlg.frame.sequence".into(),
                "width_bytes must be 1..=4 for a sequence counter".into(),
            ));
        }
        let wb = self.counter_bits();
        if wb < 2 || wb > u32::from(self.counter.width_bytes) * 8 {
            return Err((
                "rlg.frame.counter.wrap_bits".into(),
                format!(
                    "wrap_bits = {wb}: must be 2..={} for a {}-byte field",
                    u32::from(self.counter.width_bytes) * 8,
                    self.counter.width_bytes
                ),
            ));
        }
        if let Some(a) = &self.latched_angle {
            if !(a.scale_deg_per_lsb.is_finite() && (1e-12..=360.0).contains(&a.scale_deg_per_lsb))
            {
                return Err((
                    "rlg.frame.latched_angle.scale_deg_per_lsb".into(),
                    format!(
                        "{} deg/LSB is outside the allowed range [1e-12, 360] deg/LSB (360/2^32 = 8.381903171539307e-8 for a full-range u32)",
                        crate::input::fmt_num(a.scale_deg_per_lsb)
                    ),
                ));
            }
        }
        Ok(())
    }
}
