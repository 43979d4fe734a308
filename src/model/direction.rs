//! The turntable's rotation direction, one type for files, protocols and the physics.

use serde::{Deserialize, Serialize};

/// Rotation direction, named after the encoder's counting sense (not the view from above):
/// `Cw` makes the encoder angle *increase*, `Ccw` makes it decrease.
///
/// Spelled `cw` / `ccw` in session files, profiles and JSON ([`Direction::as_str`]), `CW` /
/// `CCW` on device protocols ([`Direction::as_protocol_str`]); [`Direction::parse`] takes
/// either, in any case.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    Cw,
    Ccw,
}

impl Direction {
    /// +1 for `Cw`, −1 for `Ccw`: the sign of the encoder angle's rate.
    pub fn sign(self) -> f64 {
        match self {
            Direction::Cw => 1.0,
            Direction::Ccw => -1.0,
        }
    }

    /// The file spelling: `cw` / `ccw`.
    pub fn as_str(self) -> &'static str {
        match self {
            Direction::Cw => "cw",
            Direction::Ccw => "ccw",
        }
    }

    /// The protocol spelling: `CW` / `CCW`.
    pub fn as_protocol_str(self) -> &'static str {
        match self {
            Direction::Cw => "CW",
            Direction::Ccw => "CCW",
        }
    }

    /// `cw` / `ccw` in any case; `None` for anything else.
    pub fn parse(s: &str) -> Option<Direction> {
        if s.eq_ignore_ascii_case("cw") {
            Some(Direction::Cw)
        } else if s.eq_ignore_ascii_case("ccw") {
            Some(Direction::Ccw)
        } else {
            None
        }
    }

    /// The direction of an encoder-angle change: `Cw` for a rise (or no change), `Ccw` for a
    /// fall.
    pub fn of_change(delta_deg: f64) -> Direction {
        if delta_deg >= 0.0 {
            Direction::Cw
        } else {
            Direction::Ccw
        }
    }

    /// The other direction.
    pub fn reversed(self) -> Self {
        match self {
            Direction::Cw => Direction::Ccw,
            Direction::Ccw => Direction::Cw,
        }
    }
}

impl std::fmt::Display for Direction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spellings_round_trip() {
        for d in [Direction::Cw, Direction::Ccw] {
            assert_eq!(Direction::parse(d.as_str()), Some(d));
            assert_eq!(Direction::parse(d.as_protocol_str()), Some(d));
            assert_eq!(d.reversed().reversed(), d);
            assert_eq!(d.sign(), -d.reversed().sign());
        }
        assert_eq!(Direction::parse("up"), None);
        assert_eq!(Direction::of_change(-1e-9), Direction::Ccw);
    }
}
