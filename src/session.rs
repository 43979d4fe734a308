//! The session interchange format: a directory with `session.toml` and `samples.csv` (and,
//! from northbench's writer, the binary twin `samples.bin` of the CSV, see [`TWIN_FILE`]).
//!
//! This is a contract other tools rely on. The minimal form every reader must accept:
//!
//! ```toml
//! [site]
//! latitude_deg = 28.2
//! [rlg]
//! scale_factor_arcsec_per_pulse = 0.466
//! sensitive_axis_elevation_deg = 30.0
//! [sampling]
//! period_s = 0.001
//! ```
//!
//! and `samples.csv` with the header `t_s,angle_deg,counts`: row i holds the time t_i (s), the
//! encoder reading α′_i (degrees, unwrapped, full f64 precision; turning the other way means
//! decreasing angles) and the RLG pulses counted over (t_{i−1}, t_i] (row 0: 0), the paper's
//! Gy_i. Optional keys northbench adds are documented on each field below.

use crate::input::InputError;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

mod mapped;
mod meta;
mod read_parallel;
mod row_text;
mod twin;
pub use meta::{
    check_tilt, CharacterizationMeta, EncoderMeta, RlgMeta, RunMeta, SamplingMeta, SessionMeta,
    SiteMeta, TiltMeta, TiltSource, MAX_TILT_ARCSEC,
};
pub use twin::{TWIN_FILE, TWIN_VERSION};

/// Name of the metadata file in a session directory.
pub const SESSION_FILE: &str = "session.toml";
/// Name of the samples file in a session directory.
pub const SAMPLES_FILE: &str = "samples.csv";
/// The samples file header.
pub const SAMPLES_HEADER: &str = "t_s,angle_deg,counts";

/// One aligned sample: what `samples.csv` holds per row.
/// Laid out as the binary twin's rows (`#[repr(C)]`, [`TWIN_FILE`]), so a twin can be used
/// where it lies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[repr(C)]
pub struct Sample {
    /// Time, s.
    pub t_s: f64,
    /// Encoder reading α′, degrees, unwrapped.
    pub angle_deg: f64,
    /// RLG pulses counted over (t_{i−1}, t_i]; 0 on the first row.
    pub counts: i64,
}

/// A write to a recording failed: the file (or folder) it failed on and the OS error (a full
/// disk, a file-size limit, a vanished folder). Not bad input: the procedure reports it as a
/// recording failure (exit 3); converted to an [`InputError`] only where a command has no
/// other way to say it (`simulate`).
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    /// The file or folder the write failed on.
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

impl WriteError {
    pub fn new(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        WriteError {
            path: path.into(),
            source,
        }
    }

    /// True when the write was refused because a recording is already there (never
    /// overwritten): that one is the user's choice of `--out`, not a disk failure.
    pub fn is_existing_recording(&self) -> bool {
        self.source.kind() == std::io::ErrorKind::AlreadyExists
    }
}

impl From<WriteError> for InputError {
    fn from(e: WriteError) -> Self {
        if e.is_existing_recording() {
            InputError::file(e.path, e.source.to_string())
        } else {
            InputError::file(e.path, format!("cannot write: {}", e.source))
        }
    }
}

/// Write `bytes` to `path` atomically: into `NAME.tmp` in the same directory (a stale one
/// from a crash is replaced), synced, then renamed over `path`, and the directory synced.
/// Readers see the old file or the new one, never a truncated mix; on any failure the
/// temporary file is removed and `path` is left as it was.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file path"))?;
    let mut tmp_name = name.to_os_string();
    tmp_name.push(".tmp");
    let tmp = path.with_file_name(tmp_name);
    let write = || -> std::io::Result<()> {
        match std::fs::remove_file(&tmp) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        let mut f = File::options().write(true).create_new(true).open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    if let Err(e) = write() {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}

/// A session on disk: metadata plus a re-readable samples file.
#[derive(Debug, Clone)]
pub struct Session {
    pub dir: PathBuf,
    pub meta: SessionMeta,
}

impl Session {
    /// Open a session directory: reads `session.toml`, checks `samples.csv` exists.
    pub fn open(dir: &Path) -> Result<Self, InputError> {
        if !dir.is_dir() {
            return Err(InputError::file(dir, "not a directory"));
        }
        let meta = SessionMeta::read(dir)?;
        let samples = dir.join(SAMPLES_FILE);
        if !samples.is_file() {
            return Err(InputError::file(
                &samples,
                "missing: a session needs samples.csv",
            ));
        }
        Ok(Session {
            dir: dir.to_owned(),
            meta,
        })
    }

    pub fn samples_path(&self) -> PathBuf {
        self.dir.join(SAMPLES_FILE)
    }

    /// Stream the samples (a fresh pass over the file each call).
    pub fn samples(&self) -> Result<SamplesReader<BufReader<File>>, InputError> {
        SamplesReader::open(&self.samples_path())
    }

    /// Read every sample into memory (for tools that need random access; solvers stream).
    pub fn read_all(&self) -> Result<Vec<Sample>, InputError> {
        self.samples()?.collect()
    }
}

/// Streaming, validating reader of `samples.csv`.
///
/// Yields `Err` once and then stops on the first bad row. A last line without a newline that
/// does not parse is the tail of an interrupted recording: it is dropped, and
/// [`SamplesReader::truncated_tail`] says so.
pub struct SamplesReader<R> {
    path: PathBuf,
    reader: R,
    line_buf: Vec<u8>,
    line_no: usize,
    rules: RowRules,
    failed: bool,
    truncated_tail: bool,
}

/// The rules every row of `samples.csv` obeys, checked row by row in order — by the reader on
/// what it reads and by [`SessionWriter`] on what it writes (one code path: a recorder never
/// writes a row its reader would reject).
#[derive(Debug, Clone, Copy)]
pub struct RowRules {
    rows: usize,
    prev_t_s: f64,
    prev_angle_deg: f64,
}

impl Default for RowRules {
    fn default() -> Self {
        Self {
            rows: 0,
            prev_t_s: f64::NEG_INFINITY,
            prev_angle_deg: 0.0,
        }
    }
}

impl RowRules {
    /// The rules for the rows after `previous` (a row that passed them), somewhere past the
    /// first row: where a reader starts part-way through a file.
    pub(crate) fn after(previous: &Sample) -> Self {
        RowRules {
            rows: 1,
            prev_t_s: previous.t_s,
            prev_angle_deg: previous.angle_deg,
        }
    }

    /// Whether every row of `rows`, a whole file's from its first row, passes
    /// [`check`](Self::check): the same rules as one test over the slice, for a reader that
    /// holds the rows already and needs only yes or no (the binary twin).
    pub(crate) fn all_pass(rows: &[Sample]) -> bool {
        let Some(first) = rows.first() else {
            return true;
        };
        // `&` rather than `&&`: no branch per row, so the loops vectorize.
        let finite = rows.iter().fold(true, |ok, s| {
            ok & s.t_s.is_finite() & s.angle_deg.is_finite()
        });
        let ordered = rows.windows(2).fold(true, |ok, w| {
            ok & (w[1].t_s > w[0].t_s) & ((w[1].angle_deg - w[0].angle_deg).abs() <= 90.0)
        });
        first.counts == 0 && finite && ordered
    }

    /// Check the next row; `Err((column, message))` says which rule it breaks (the state does
    /// not advance then).
    pub fn check(&mut self, sample: &Sample) -> Result<(), (&'static str, String)> {
        for (key, v) in [("t_s", sample.t_s), ("angle_deg", sample.angle_deg)] {
            if !v.is_finite() {
                return Err((key, format!("`{v}` is not finite")));
            }
        }
        if self.rows == 0 && sample.counts != 0 {
            return Err((
                "counts",
                format!(
                    "the first row must count 0 pulses (nothing is counted before the first sample), found {}",
                    sample.counts
                ),
            ));
        }
        if self.rows > 0 && (sample.angle_deg - self.prev_angle_deg).abs() > 90.0 {
            return Err((
                "angle_deg",
                format!(
                    "the angle jumps by {:.3}° from the previous row ({}°): angles must be unwrapped (no wrap at 360°), and no more than 90° per sample",
                    sample.angle_deg - self.prev_angle_deg,
                    self.prev_angle_deg
                ),
            ));
        }
        if sample.t_s <= self.prev_t_s {
            return Err((
                "t_s",
                format!(
                    "time {} s does not increase (previous row: {} s)",
                    sample.t_s, self.prev_t_s
                ),
            ));
        }
        self.prev_t_s = sample.t_s;
        self.prev_angle_deg = sample.angle_deg;
        self.rows += 1;
        Ok(())
    }
}

impl SamplesReader<BufReader<File>> {
    pub fn open(path: &Path) -> Result<Self, InputError> {
        let file =
            File::open(path).map_err(|e| InputError::file(path, format!("cannot open: {e}")))?;
        SamplesReader::new(path, BufReader::with_capacity(1 << 16, file))
    }
}

impl<R: BufRead> SamplesReader<R> {
    /// Wrap a reader; reads and checks the header line.
    pub fn new(path: &Path, mut reader: R) -> Result<Self, InputError> {
        let mut header = String::new();
        let n = reader
            .read_line(&mut header)
            .map_err(|e| InputError::file(path, format!("cannot read: {e}")))?;
        if n == 0 {
            return Err(InputError::file(
                path,
                "the file is empty (expected a header line `t_s,angle_deg,counts`)",
            ));
        }
        let header = header.trim_end_matches(['\n', '\r']);
        if header != SAMPLES_HEADER {
            let columns: Vec<&str> = header.split(',').map(str::trim).collect();
            let key = columns
                .iter()
                .zip(["t_s", "angle_deg", "counts"])
                .find(|(got, want)| got != &want)
                .map(|(got, _)| got.to_string())
                .or_else(|| columns.get(3).map(|c| c.to_string()));
            return Err(InputError {
                file: path.to_owned(),
                line: Some(1),
                key,
                message: format!("header is `{header}`, expected `{SAMPLES_HEADER}`"),
            });
        }
        Ok(SamplesReader {
            path: path.to_owned(),
            reader,
            line_buf: Vec::with_capacity(64),
            line_no: 1,
            rules: RowRules::default(),
            failed: false,
            truncated_tail: false,
        })
    }

    /// True when the file ended in a partial line (an interrupted recording) that was dropped.
    pub fn truncated_tail(&self) -> bool {
        self.truncated_tail
    }

    /// Data rows returned so far.
    pub fn rows(&self) -> usize {
        self.rules.rows
    }

    fn err(&self, column: Option<&str>, message: String) -> InputError {
        InputError::at(&self.path, self.line_no, column, message)
    }
}

/// The warning for a partial last line (at `line` of `path`), dropped by every reader.
fn warn_dropped(path: &Path, line: usize) {
    tracing::warn!(
        "{}:{}: dropping a partial last line (interrupted recording?)",
        path.display(),
        line
    );
}

/// One data row of `samples.csv` (its line ending removed), line `line_no` of `path`: the
/// plain form by [`row_text::fast_row`], anything else by the general parser, which words the
/// error (file, line, column). Not the row rules ([`RowRules`]): those need the rows before.
pub(crate) fn parse_row(path: &Path, line_no: usize, bytes: &[u8]) -> Result<Sample, InputError> {
    if let Some(s) = row_text::fast_row(bytes) {
        return Ok(s);
    }
    let err =
        |column: Option<&str>, message: String| InputError::at(path, line_no, column, message);
    let line =
        std::str::from_utf8(bytes).map_err(|_| err(None, "the row is not text (UTF-8)".into()))?;
    parse_general(line, err)
}

/// A row in any form `str::parse` takes; `err` words an error at the row's line.
fn parse_general(
    line: &str,
    err: impl Fn(Option<&str>, String) -> InputError,
) -> Result<Sample, InputError> {
    let mut rest = line;
    let mut exhausted = false;
    let mut next = |name: &str| {
        if exhausted {
            return Err(err(Some(name), format!("missing field `{name}`")));
        }
        let field = match rest.as_bytes().iter().position(|&b| b == b',') {
            Some(i) => {
                let f = &rest[..i];
                rest = &rest[i + 1..];
                f
            }
            None => {
                exhausted = true;
                rest
            }
        };
        let field = field.trim_ascii();
        if field.is_empty() {
            return Err(err(Some(name), format!("missing field `{name}`")));
        }
        Ok(field)
    };
    let t_txt = next("t_s")?;
    let a_txt = next("angle_deg")?;
    let c_txt = next("counts")?;
    if !exhausted {
        return Err(err(None, "more than 3 fields on this row".into()));
    }
    let t_s: f64 = t_txt
        .parse()
        .map_err(|_| err(Some("t_s"), format!("`{t_txt}` is not a number")))?;
    let angle_deg: f64 = a_txt
        .parse()
        .map_err(|_| err(Some("angle_deg"), format!("`{a_txt}` is not a number")))?;
    let counts: i64 = c_txt.parse().map_err(|_| {
        err(
            Some("counts"),
            format!("`{c_txt}` is not a whole number of pulses"),
        )
    })?;
    if !t_s.is_finite() {
        return Err(err(Some("t_s"), format!("`{t_txt}` is not finite")));
    }
    if !angle_deg.is_finite() {
        return Err(err(Some("angle_deg"), format!("`{a_txt}` is not finite")));
    }
    Ok(Sample {
        t_s,
        angle_deg,
        counts,
    })
}

impl<R: BufRead> Iterator for SamplesReader<R> {
    type Item = Result<Sample, InputError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        self.line_buf.clear();
        let n = match self.reader.read_until(b'\n', &mut self.line_buf) {
            Ok(n) => n,
            Err(e) => {
                self.failed = true;
                return Some(Err(self.err(None, format!("cannot read: {e}"))));
            }
        };
        if n == 0 {
            if self.rules.rows == 0 {
                self.failed = true;
                return Some(Err(InputError::file(
                    &self.path,
                    "no samples after the header",
                )));
            }
            return None;
        }
        self.line_no += 1;
        let complete_line = self.line_buf.ends_with(b"\n");
        let mut end = self.line_buf.len();
        while end > 0 && matches!(self.line_buf[end - 1], b'\n' | b'\r') {
            end -= 1;
        }
        if !complete_line && self.rules.rows > 0 {
            // The tail of an interrupted write, even if what is left parses (`…,38` cut to
            // `…,3`): keep everything before it, never a half-written row.
            warn_dropped(&self.path, self.line_no);
            self.truncated_tail = true;
            self.failed = true;
            return None;
        }
        let sample = match parse_row(&self.path, self.line_no, &self.line_buf[..end]) {
            Ok(s) => s,
            Err(e) => {
                self.failed = true;
                return Some(Err(e));
            }
        };
        if let Err((key, message)) = self.rules.check(&sample) {
            self.failed = true;
            return Some(Err(self.err(Some(key), message)));
        }
        Some(Ok(sample))
    }
}

/// Samples that can be read from the start, as often as needed: each [`pass`](Self::pass) is
/// a fresh iterator over the same samples (the solvers make several passes). Shared between
/// threads: a joint solve works on its sessions side by side.
pub trait SampleSource: Sync {
    type Iter<'a>: Iterator<Item = Result<Sample, InputError>>
    where
        Self: 'a;
    fn pass(&self) -> Result<Self::Iter<'_>, InputError>;
    /// The samples as one slice, when they are held in memory (a pass can then be split
    /// between threads).
    fn as_slice(&self) -> Option<&[Sample]> {
        None
    }
}

/// Iterates an in-memory slice as a sample source.
pub struct SliceIter<'a>(std::slice::Iter<'a, Sample>);

impl Iterator for SliceIter<'_> {
    type Item = Result<Sample, InputError>;
    #[inline(always)]
    fn next(&mut self) -> Option<Self::Item> {
        self.0.next().map(|s| Ok(*s))
    }
}

impl SampleSource for &[Sample] {
    type Iter<'a>
        = SliceIter<'a>
    where
        Self: 'a;
    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        Ok(SliceIter(self.iter()))
    }
    fn as_slice(&self) -> Option<&[Sample]> {
        Some(self)
    }
}

impl SampleSource for Vec<Sample> {
    type Iter<'a> = SliceIter<'a>;
    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        Ok(SliceIter(self.iter()))
    }
    fn as_slice(&self) -> Option<&[Sample]> {
        Some(self)
    }
}

/// A session on disk streams its samples file afresh on every pass.
impl SampleSource for Session {
    type Iter<'a> = SamplesReader<BufReader<File>>;
    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        self.samples()
    }
}

/// Largest `samples.csv` a solve reads into memory, bytes: 128 MiB, about an hour at 1 kHz
/// (~100 MB of samples). Longer sessions stream from disk, one read per pass, in O(1) memory.
pub const IN_MEMORY_MAX_FILE_BYTES: u64 = 128 << 20;

/// A session's samples for the solvers: read once into memory when `samples.csv` is at most
/// [`IN_MEMORY_MAX_FILE_BYTES`] (each pass is then a walk over memory, split between threads),
/// else streamed from disk afresh on each pass. Both give the same samples and the same errors
/// (file, line, column), and both drop a row cut at the end.
#[derive(Debug)]
pub enum SessionSamples {
    InMemory(HeldSamples),
    /// The path of `samples.csv`.
    OnDisk(PathBuf),
}

impl SessionSamples {
    /// Read `session`'s samples into memory, or keep it on disk when it is beyond the bound.
    pub fn load(session: Session) -> Result<Self, InputError> {
        let size = std::fs::metadata(session.samples_path())
            .map(|m| m.len())
            .unwrap_or(u64::MAX);
        if size > IN_MEMORY_MAX_FILE_BYTES {
            return Ok(SessionSamples::OnDisk(session.samples_path()));
        }
        let started = std::time::Instant::now();
        match twin::read_current(&session.samples_path(), size) {
            Ok(samples) => {
                tracing::debug!(
                    samples = samples.len(),
                    "read the binary twin in {:.1} ms",
                    started.elapsed().as_secs_f64() * 1e3
                );
                return Ok(SessionSamples::InMemory(samples));
            }
            Err(twin::NotUsed::Absent) => {}
            Err(twin::NotUsed::RuleBroken) => {
                tracing::debug!("a row of {TWIN_FILE} breaks the row rules: reading the CSV");
            }
            Err(twin::NotUsed::Stale(why) | twin::NotUsed::Unreadable(why)) => tracing::warn!(
                "{}: not used: {why}; reading {SAMPLES_FILE}",
                session.dir.join(TWIN_FILE).display()
            ),
        }
        let samples = read_parallel::read_samples(&session.samples_path(), size)?;
        tracing::debug!(
            samples = samples.len(),
            bytes = size,
            "read into memory in {:.1} ms",
            started.elapsed().as_secs_f64() * 1e3
        );
        Ok(SessionSamples::InMemory(HeldSamples::Decoded(samples)))
    }
}

/// A session's samples held in memory: decoded into a vector (from the CSV, or from a twin
/// that could not be mapped), or a binary twin's rows mapped where they lie (`mapped.rs`).
/// Either way the same rows, bit for bit.
#[derive(Debug)]
pub enum HeldSamples {
    Decoded(Vec<Sample>),
    Mapped(mapped::MappedRows),
}

impl std::ops::Deref for HeldSamples {
    type Target = [Sample];
    fn deref(&self) -> &[Sample] {
        match self {
            HeldSamples::Decoded(v) => v,
            HeldSamples::Mapped(m) => m.as_slice(),
        }
    }
}

/// One pass of a [`SessionSamples`].
pub enum SessionSamplesIter<'a> {
    Memory(SliceIter<'a>),
    Disk(SamplesReader<BufReader<File>>),
}

impl Iterator for SessionSamplesIter<'_> {
    type Item = Result<Sample, InputError>;
    #[inline(always)]
    fn next(&mut self) -> Option<Self::Item> {
        match self {
            SessionSamplesIter::Memory(m) => m.next(),
            SessionSamplesIter::Disk(d) => d.next(),
        }
    }
}

impl SampleSource for SessionSamples {
    type Iter<'a> = SessionSamplesIter<'a>;
    fn pass(&self) -> Result<Self::Iter<'_>, InputError> {
        Ok(match self {
            SessionSamples::InMemory(v) => SessionSamplesIter::Memory(SliceIter(v.iter())),
            SessionSamples::OnDisk(p) => SessionSamplesIter::Disk(SamplesReader::open(p)?),
        })
    }
    fn as_slice(&self) -> Option<&[Sample]> {
        match self {
            SessionSamples::InMemory(v) => Some(v),
            SessionSamples::OnDisk(_) => None,
        }
    }
}

/// Writes a session directory incrementally. Refuses to overwrite an existing session.
pub struct SessionWriter {
    dir: PathBuf,
    samples: BufWriter<File>,
    line: String,
    rules: RowRules,
    /// The binary twin being written beside the CSV, until a write of it fails or the CSV
    /// outgrows the in-memory bound ([`twin`]).
    twin: Option<twin::TwinWriter>,
}

impl SessionWriter {
    /// Create `dir` (it may exist but must not already hold a session) and write the metadata.
    /// A session already there is refused ([`WriteError::is_existing_recording`]); any other
    /// error names the file the write failed on.
    pub fn create(dir: &Path, meta: &SessionMeta) -> Result<Self, WriteError> {
        if dir.join(SESSION_FILE).exists() || dir.join(SAMPLES_FILE).exists() {
            return Err(WriteError::new(
                dir,
                std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "already holds a session; northbench never overwrites a recording: choose another --out",
                ),
            ));
        }
        std::fs::create_dir_all(dir).map_err(|e| WriteError::new(dir, e))?;
        let meta_path = dir.join(SESSION_FILE);
        meta.write(&meta_path)
            .map_err(|e| WriteError::new(&meta_path, e))?;
        let samples_path = dir.join(SAMPLES_FILE);
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&samples_path)
            .map_err(|e| WriteError::new(&samples_path, e))?;
        let mut samples = BufWriter::with_capacity(1 << 16, file);
        let header = format!("{SAMPLES_HEADER}\n");
        samples
            .write_all(header.as_bytes())
            .map_err(|e| WriteError::new(&samples_path, e))?;
        let twin = match twin::TwinWriter::create(dir) {
            Ok(mut t) => {
                t.csv_written(header.as_bytes());
                Some(t)
            }
            Err(e) => {
                warn_no_twin(dir, &e);
                None
            }
        };
        Ok(SessionWriter {
            dir: dir.to_owned(),
            samples,
            line: String::with_capacity(64),
            rules: RowRules::default(),
            twin,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The samples file, which [`push`](Self::push) and [`flush`](Self::flush) write (their
    /// errors are about this file).
    pub fn samples_path(&self) -> PathBuf {
        self.dir.join(SAMPLES_FILE)
    }

    /// Append one row. f64 values are written in their shortest exact (round-trip) form. A
    /// row the reader would reject ([`RowRules`]) is refused (`InvalidData`, naming the line
    /// and the rule) and nothing is written.
    pub fn push(&mut self, s: &Sample) -> std::io::Result<()> {
        if let Err((key, message)) = self.rules.check(s) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "{}:{}: key {key}: {message} (refused: the reader would reject it)",
                    SAMPLES_FILE,
                    self.rules.rows + 2 // the header is line 1
                ),
            ));
        }
        // ryu writes the shortest representation that reads back to the same f64, as `{}` does,
        // faster; non-finite values never reach a session (the reader refuses them).
        let mut t = ryu::Buffer::new();
        let mut a = ryu::Buffer::new();
        let mut c = itoa::Buffer::new();
        self.line.clear();
        self.line.push_str(t.format(s.t_s));
        self.line.push(',');
        self.line.push_str(a.format(s.angle_deg));
        self.line.push(',');
        self.line.push_str(c.format(s.counts));
        self.line.push('\n');
        let written = self.samples.write_all(self.line.as_bytes());
        if written.is_err() {
            // The CSV may now hold part of the row: no twin can name it.
            self.abandon_twin();
        } else if let Some(twin) = &mut self.twin {
            twin.csv_written(self.line.as_bytes());
            if twin.beyond_bound() {
                tracing::debug!("samples.csv is past the in-memory bound: no binary twin");
                self.abandon_twin();
            } else if let Err(e) = twin.push(s) {
                warn_no_twin(&self.dir, &e);
                self.abandon_twin();
            }
        }
        written
    }

    fn abandon_twin(&mut self) {
        if self.twin.take().is_some() {
            twin::TwinWriter::abandon(&self.dir);
        }
    }

    /// Push buffered rows to the OS (a crash after this keeps them).
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.samples.flush()
    }

    /// Flush, sync and close; optionally rewrite the metadata (e.g. to mark it complete). The
    /// error names the file that failed (`samples.csv` or `session.toml`).
    /// The binary twin (`samples.bin`) is put in place after the CSV is synced; a failure to
    /// write it is a warning, never an error: the CSV is the recording.
    pub fn finish(mut self, final_meta: Option<&SessionMeta>) -> Result<PathBuf, WriteError> {
        let samples_path = self.samples_path();
        self.samples
            .flush()
            .and_then(|()| self.samples.get_ref().sync_all())
            .map_err(|e| WriteError::new(&samples_path, e))?;
        if let Some(twin) = self.twin.take() {
            if let Err(e) = twin.finish() {
                warn_no_twin(&self.dir, &e);
                twin::TwinWriter::abandon(&self.dir);
            }
        }
        if let Some(meta) = final_meta {
            let meta_path = self.dir.join(SESSION_FILE);
            meta.write(&meta_path)
                .map_err(|e| WriteError::new(&meta_path, e))?;
        }
        Ok(self.dir.clone())
    }
}

/// A writer dropped unfinished (a run that ended in an error) leaves its CSV as written and
/// no twin.
impl Drop for SessionWriter {
    fn drop(&mut self) {
        self.abandon_twin();
    }
}

fn warn_no_twin(dir: &Path, e: &std::io::Error) {
    tracing::warn!(
        "{}: cannot write {}: {e}; the recording is whole in {SAMPLES_FILE}, which solves then parse",
        dir.join(TWIN_FILE).display(),
        TWIN_FILE
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::io::Cursor;

    fn read(text: &str) -> Result<Vec<Sample>, InputError> {
        SamplesReader::new(
            Path::new("samples.csv"),
            Cursor::new(text.as_bytes().to_vec()),
        )?
        .collect()
    }

    #[test]
    fn reads_minimal_rows() {
        let v = read("t_s,angle_deg,counts\n0,0.5,0\n0.001,0.51,77\n").unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[1].counts, 77);
        assert_eq!(v[1].angle_deg, 0.51);
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let cases = [
            ("", None, None, "empty"),
            ("t_s,angle,counts\n", Some(1), Some("angle"), "header"),
            ("t_s,angle_deg,counts\n", None, None, "no samples"),
            (
                "t_s,angle_deg,counts\n0,0,0\n0.001,x,1\n",
                Some(3),
                Some("angle_deg"),
                "not a number",
            ),
            (
                "t_s,angle_deg,counts\n0,0,0\n0.001,NaN,1\n",
                Some(3),
                Some("angle_deg"),
                "not finite",
            ),
            (
                "t_s,angle_deg,counts\n0,0,0\n0.001,1\n",
                Some(3),
                Some("counts"),
                "missing",
            ),
            (
                "t_s,angle_deg,counts\n0,0,0\n0.001,1,2.5\n",
                Some(3),
                Some("counts"),
                "whole number",
            ),
            (
                "t_s,angle_deg,counts\n0,0,0\n0,1,2\n",
                Some(3),
                Some("t_s"),
                "does not increase",
            ),
            (
                "t_s,angle_deg,counts\n0,0,5\n",
                Some(2),
                Some("counts"),
                "first row",
            ),
            (
                "t_s,angle_deg,counts\n0,0,0\n1,2,3,4\n",
                Some(3),
                None,
                "more than 3",
            ),
            (
                "t_s,angle_deg,counts\n0,359.9,0\n1,0.1,3\n",
                Some(3),
                Some("angle_deg"),
                "unwrapped",
            ),
        ];
        for (text, line, key, words) in cases {
            let e = read(text).unwrap_err();
            assert_eq!(e.line, line, "{text:?}: {e}");
            assert_eq!(e.key.as_deref(), key, "{text:?}: {e}");
            assert!(e.to_string().contains(words), "{text:?}: {e}");
            assert!(e.to_string().starts_with("samples.csv"), "{e}");
        }
    }

    proptest! {
        /// `all_pass` is `check` over every row: rows near each rule's edge (a time that
        /// repeats, a 90° step, a non-finite value, a first row's count).
        #[test]
        fn all_pass_is_check_over_every_row(
            steps in proptest::collection::vec((0u8..12, -3i64..3), 1..40),
        ) {
            let mut rows = Vec::new();
            let (mut t, mut a) = (0.0f64, 10.0f64);
            for (i, (kind, c)) in steps.into_iter().enumerate() {
                match kind {
                    0 => {}                      // t repeats
                    1 => t -= 0.001,             // t goes back
                    2 => a += 90.0,              // the largest step allowed
                    3 => a -= 90.000_000_1,      // just beyond
                    4 => a = f64::NAN,
                    5 => t = f64::INFINITY,
                    _ => {
                        t += 0.001;
                        a += 0.01;
                    }
                }
                rows.push(Sample { t_s: t, angle_deg: a, counts: if i == 0 { c.signum() * (c % 2) } else { c } });
                if !a.is_finite() { a = 10.0; }
                if !t.is_finite() { t = 0.0; }
            }
            let mut rules = RowRules::default();
            let each = rows.iter().all(|s| rules.check(s).is_ok());
            prop_assert_eq!(RowRules::all_pass(&rows), each);
        }
    }

    #[test]
    fn partial_last_line_is_dropped_and_flagged() {
        let text = "t_s,angle_deg,counts\n0,0,0\n0.001,0.01,77\n0.002,0.0";
        let mut r =
            SamplesReader::new(Path::new("s.csv"), Cursor::new(text.as_bytes().to_vec())).unwrap();
        let v: Vec<_> = r.by_ref().collect::<Result<_, _>>().unwrap();
        assert_eq!(v.len(), 2);
        assert!(r.truncated_tail());
    }

    #[test]
    fn meta_round_trips_and_rejects_unknown_keys() {
        let dir = tempfile::tempdir().unwrap();
        let text = "[site]\nlatitude_deg = 28.2\n[rlg]\nscale_factor_arcsec_per_pulse = 0.466\nsensitive_axis_elevation_deg = 30.0\n[sampling]\nperiod_s = 0.001\n";
        std::fs::write(dir.path().join(SESSION_FILE), text).unwrap();
        let m = SessionMeta::read(dir.path()).unwrap();
        assert_eq!(m.site.latitude_deg, 28.2);
        assert!(m.is_complete());

        let bad = text.replace("period_s", "period_ms");
        std::fs::write(dir.path().join(SESSION_FILE), bad).unwrap();
        let e = SessionMeta::read(dir.path()).unwrap_err();
        assert_eq!(e.line, Some(7), "{e}");
        assert_eq!(e.key.as_deref(), Some("period_ms"), "{e}");

        let missing = text.replace("latitude_deg = 28.2\n", "");
        std::fs::write(dir.path().join(SESSION_FILE), missing).unwrap();
        let e = SessionMeta::read(dir.path()).unwrap_err();
        assert!(e.to_string().contains("latitude_deg"), "{e}");

        let range = text.replace("30.0", "95.0");
        std::fs::write(dir.path().join(SESSION_FILE), range).unwrap();
        let e = SessionMeta::read(dir.path()).unwrap_err();
        assert_eq!(e.key.as_deref(), Some("rlg.sensitive_axis_elevation_deg"));
    }

    #[test]
    fn writer_round_trips_exactly_and_never_overwrites() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("s");
        let meta: SessionMeta = toml::from_str("[site]\nlatitude_deg = 28.2\n[rlg]\nscale_factor_arcsec_per_pulse = 0.466\nsensitive_axis_elevation_deg = 30.0\n[sampling]\nperiod_s = 0.001\n").unwrap();
        let mut w = SessionWriter::create(&out, &meta).unwrap();
        let rows = [
            Sample {
                t_s: 0.0,
                angle_deg: 123.456_789_012_345_67,
                counts: 0,
            },
            Sample {
                t_s: 0.001,
                angle_deg: 123.456_789_012_345_67 - 1.0 / 3.0,
                counts: -77,
            },
        ];
        for r in &rows {
            w.push(r).unwrap();
        }
        w.finish(None).unwrap();
        let s = Session::open(&out).unwrap();
        assert_eq!(s.read_all().unwrap(), rows);
        assert!(SessionWriter::create(&out, &meta).is_err());
    }

    proptest! {
        /// One code path: whatever rows the writer accepts, the reader reads back, exactly
        /// and all of them; whatever it refuses (equal or falling times — a burst of frames
        /// stamped alike —, a jump over 90°, counts on the first row, non-finite values), it
        /// never wrote.
        #[test]
        fn writer_never_writes_what_the_reader_rejects(
            rows in proptest::collection::vec(
                (prop_oneof![Just(0.0), Just(-0.001), 0.0f64..0.002, Just(f64::NAN)],
                 prop_oneof![-0.5f64..0.5, Just(120.0), Just(f64::INFINITY)],
                 prop_oneof![Just(0i64), -50i64..50]),
                1..60)
        ) {
            let dir = tempfile::tempdir().unwrap();
            let out = dir.path().join("s");
            let meta: SessionMeta = toml::from_str("[site]\nlatitude_deg = 28.2\n[rlg]\nscale_factor_arcsec_per_pulse = 0.466\nsensitive_axis_elevation_deg = 30.0\n[sampling]\nperiod_s = 0.001\n").unwrap();
            let mut w = SessionWriter::create(&out, &meta).unwrap();
            let (mut t, mut a) = (0.0, 0.0);
            let mut accepted = Vec::new();
            for (dt, da, counts) in rows {
                let s = Sample { t_s: t + dt, angle_deg: a + da, counts };
                match w.push(&s) {
                    Ok(()) => {
                        accepted.push(s);
                        (t, a) = (s.t_s, s.angle_deg);
                    }
                    Err(e) => prop_assert_eq!(e.kind(), std::io::ErrorKind::InvalidData),
                }
            }
            w.finish(None).unwrap();
            let back: Result<Vec<Sample>, _> = SamplesReader::open(&out.join(SAMPLES_FILE)).unwrap().collect();
            if accepted.is_empty() {
                prop_assert!(back.is_err());
            } else {
                prop_assert_eq!(back.unwrap(), accepted);
            }
        }

        #[test]
        fn reader_never_panics(text in "[-0-9a-z.,\\n]{0,200}") {
            let _ = read(&format!("t_s,angle_deg,counts\n{text}"));
            let _ = read(&text);
        }

        #[test]
        fn rows_round_trip(t in 0.0f64..1e6, a in -1e7f64..1e7, c in -100000i64..100000) {
            let text = format!("t_s,angle_deg,counts\n{},{},0\n{},{},{}\n", t, a, t + 1.0, a, c);
            let v = read(&text).unwrap();
            prop_assert_eq!(v[0].t_s, t);
            prop_assert_eq!(v[1].angle_deg, a);
            prop_assert_eq!(v[1].counts, c);
        }
    }
}
