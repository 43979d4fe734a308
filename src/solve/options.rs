//! What to solve: the estimator and its options ([`SolveOptions`]), and the sessions
//! ([`SessionInput`]).

use crate::input::InputError;
use crate::model::EncoderError;
use crate::session::{Session, SessionMeta, SessionSamples};
use serde::Serialize;

/// Which estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The paper's plain least squares, eqs. (5)–(7).
    Paper,
    /// Generalized least squares with quantization + ARW covariance (default).
    Gls,
}

/// How to solve.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveOptions {
    pub method: Method,
    /// Use only whole revolutions of each session (from its first sample). `None`: yes for a
    /// joint solve over both directions (unmodelled harmonics would leak over partial
    /// revolutions), no otherwise.
    pub whole_revolutions: Option<bool>,
    /// Fit a linear gyro drift besides the bias (GLS).
    pub drift: bool,
    /// Encoder error to compensate in every reading before solving.
    pub calibration: Option<EncoderError>,
    /// Encoder harmonics (1..=K) to estimate jointly with the azimuth. `None`: 8 (as
    /// `calibrate`) when the sessions include both directions, else 0.
    pub harmonics: Option<usize>,
    /// Also compute each session's mean residual against table angle (one more pass).
    pub residual_profile: bool,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            method: Method::Gls,
            whole_revolutions: None,
            drift: true,
            calibration: None,
            harmonics: None,
            residual_profile: false,
        }
    }
}

/// Most encoder harmonics a solve or a calibration estimates (`harmonics` here, `--harmonics`,
/// a calibration profile's `harmonics`): 12 sin/cos pairs with Earth, bias and drift are the
/// longest row the solver compiles (28 columns), and the row builder holds as many.
pub const MAX_HARMONICS: usize = 12;

/// Encoder harmonics 1..=K a bidirectional solve and `calibrate` fit unless told otherwise.
pub const DEFAULT_HARMONICS: usize = 8;

/// One session to solve: its metadata, its samples, a name for messages.
pub struct SessionInput<S> {
    pub name: String,
    pub meta: SessionMeta,
    pub source: S,
}

impl SessionInput<SessionSamples> {
    /// Open a session for solving: its samples read once into memory (up to
    /// [`crate::session::IN_MEMORY_MAX_FILE_BYTES`]; beyond, streamed on each pass).
    pub fn open(dir: &std::path::Path) -> Result<Self, InputError> {
        let s = SessionInput::open_streaming(dir)?;
        Ok(SessionInput {
            name: s.name,
            meta: s.meta,
            source: SessionSamples::load(s.source)?,
        })
    }

    /// [`open`](Self::open) each of `dirs`, side by side (a core each), in their order; the
    /// first that fails (in that order) is the error.
    pub fn open_all<P: AsRef<std::path::Path> + Sync>(dirs: &[P]) -> Result<Vec<Self>, InputError> {
        crate::cores::each(dirs.len(), |i| Self::open(dirs[i].as_ref()))
            .into_iter()
            .collect()
    }
}

impl SessionInput<Session> {
    /// Open a session whose samples stream from disk afresh on every pass (O(1) memory).
    pub fn open_streaming(dir: &std::path::Path) -> Result<Self, InputError> {
        let s = Session::open(dir)?;
        let mut meta = s.meta.clone();
        // A last line cut short (a recording killed mid-write) makes the session incomplete.
        if !ends_with_newline(&s.samples_path()) {
            meta.run.get_or_insert_with(Default::default).complete = Some(false);
        }
        Ok(SessionInput {
            name: dir.display().to_string(),
            meta,
            source: s,
        })
    }
}

/// True when the file's last byte is a newline (or the file is empty).
fn ends_with_newline(path: &std::path::Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(mut f) = std::fs::File::open(path) else {
        return true;
    };
    if f.seek(SeekFrom::End(-1)).is_err() {
        return true;
    }
    let mut b = [0u8; 1];
    f.read_exact(&mut b).map_or(true, |_| b[0] == b'\n')
}
