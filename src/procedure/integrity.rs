//! Data-integrity scan of a recorded session: lost samples and angle/count mismatches (a
//! duplicated RLG frame, a wrong counter wrap) — the RLG pulses of each sample must match the
//! table motion `Δα·sinθ/Q` to within a tolerance, since the Earth term is a small fraction of
//! a pulse per sample.
//!
//! Sample times are on the RLG's clock (sequence number × period, see the device layer's
//! `SampleClock`), so a time step of k periods means k − 1 frames never arrived: data lost,
//! counted in samples. Host scheduling jitter never reaches the session and is not an event.

use crate::input::InputError;
use crate::session::Session;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What the profile says to do about integrity events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegrityPolicy {
    /// `"abort"`: any event ends the procedure (ERROR); `"mark"`: events are recorded and the
    /// procedure goes on while a run has at most `max_events`.
    #[serde(default = "default_action")]
    pub on_event: IntegrityAction,
    /// Events a run may have under `"mark"`.
    #[serde(default = "default_max")]
    pub max_events: usize,
    /// A sample interval longer than this many nominal periods means samples were lost.
    #[serde(default = "default_jump")]
    pub timestamp_jump_periods: f64,
    /// |counts − Δα·sinθ/Q| above this many pulses is an angle/count mismatch.
    #[serde(default = "default_mismatch")]
    pub mismatch_pulses: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IntegrityAction {
    Abort,
    Mark,
}

fn default_action() -> IntegrityAction {
    IntegrityAction::Mark
}
fn default_max() -> usize {
    10
}
fn default_jump() -> f64 {
    1.5
}
fn default_mismatch() -> f64 {
    10.0
}

impl Default for IntegrityPolicy {
    fn default() -> Self {
        IntegrityPolicy {
            on_event: default_action(),
            max_events: default_max(),
            timestamp_jump_periods: default_jump(),
            mismatch_pulses: default_mismatch(),
        }
    }
}

/// One integrity event, with where it happened.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IntegrityEvent {
    /// 1-based line of samples.csv.
    pub line: usize,
    pub t_s: f64,
    /// `"samples-lost"`, `"irregular-time-step"` or `"angle-count-mismatch"`.
    pub kind: String,
    pub detail: String,
}

impl IntegrityEvent {
    /// An event the RLG adapter saw during the run (no line of samples.csv shows it).
    pub fn stream(detail: &str) -> Self {
        IntegrityEvent {
            line: 0,
            t_s: f64::NAN,
            kind: "rlg-stream".into(),
            detail: detail.into(),
        }
    }
}

impl std::fmt::Display for IntegrityEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.line == 0 {
            return write!(f, "{}: {}", self.kind, self.detail);
        }
        write!(
            f,
            "samples.csv:{} (t = {} s): {}: {}",
            self.line, self.t_s, self.kind, self.detail
        )
    }
}

/// Scan a session directory. At most 1000 events are listed (the count is exact).
pub fn scan(
    dir: &Path,
    policy: &IntegrityPolicy,
) -> Result<(Vec<IntegrityEvent>, usize), InputError> {
    let session = Session::open(dir)?;
    let meta = &session.meta;
    let q = meta.rlg.scale_factor_arcsec_per_pulse;
    let sin_theta = meta.rlg.sensitive_axis_elevation_deg.to_radians().sin();
    let period = meta.sampling.period_s;
    let mut events = Vec::new();
    let mut count = 0usize;
    let mut prev: Option<crate::session::Sample> = None;
    for (i, s) in session.samples()?.enumerate() {
        let s = s?;
        let line = i + 2;
        if let Some(p) = prev {
            let dt = s.t_s - p.t_s;
            let mut push = |kind: &str, detail: String| {
                count += 1;
                if events.len() < 1000 {
                    events.push(IntegrityEvent {
                        line,
                        t_s: s.t_s,
                        kind: kind.into(),
                        detail,
                    });
                }
            };
            let periods = dt / period;
            let whole = periods.round();
            if (periods - whole).abs() > 0.01 {
                // Not a whole number of periods: not the RLG's clock (a hand-edited or
                // foreign session).
                push(
                    "irregular-time-step",
                    format!(
                        "{} s since the previous sample: {periods:.3} periods of {period} s",
                        fmt_s(dt)
                    ),
                );
            } else if periods > policy.timestamp_jump_periods {
                push(
                    "samples-lost",
                    format!(
                        "{} sample(s) missing: {} s since the previous sample (period {period} s)",
                        whole as u64 - 1,
                        fmt_s(dt)
                    ),
                );
            }
            let expected = (s.angle_deg - p.angle_deg) * 3600.0 * sin_theta / q;
            let off = s.counts as f64 - expected;
            if off.abs() > policy.mismatch_pulses {
                push(
                    "angle-count-mismatch",
                    format!(
                        "{} pulses where the table motion gives {expected:.1}",
                        s.counts
                    ),
                );
            }
        }
        prev = Some(s);
    }
    Ok((events, count))
}

/// A time difference to the microsecond (the difference of two times carries their rounding).
fn fmt_s(dt: f64) -> String {
    format!("{:.6}", dt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::{Sample, SessionWriter};
    use crate::simulate::{Scenario, Simulator};

    #[test]
    fn finds_injected_gaps_and_glitches_where_they_are() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("s");
        let mut sc = Scenario::default();
        sc.sampling.duration_s = 5.0;
        let mut w = SessionWriter::create(&out, &sc.session_meta()).unwrap();
        for (i, s) in Simulator::new(&sc).enumerate() {
            if i == 1000 {
                continue; // a lost sample: t jumps by 2 ms at row 1001
            }
            let mut x: Sample = s.sample();
            if i == 3000 {
                x.counts += 40; // a duplicated frame's pulses
            }
            w.push(&x).unwrap();
        }
        w.finish(None).unwrap();
        let (events, n) = scan(&out, &IntegrityPolicy::default()).unwrap();
        assert_eq!(n, 3, "{events:?}"); // the gap also doubles that row's counts
        assert_eq!(events[0].kind, "samples-lost");
        assert_eq!(events[0].line, 1001 + 1);
        assert!(
            events[0].detail.starts_with("1 sample(s) missing"),
            "{}",
            events[0]
        );
        assert!(events
            .iter()
            .any(|e| e.kind == "angle-count-mismatch" && e.line == 3000 + 1));
        // A clean session has none.
        let clean = dir.path().join("c");
        Simulator::new(&sc).write_session(&clean).unwrap();
        assert_eq!(scan(&clean, &IntegrityPolicy::default()).unwrap().1, 0);
    }
}
