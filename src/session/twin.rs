//! The binary twin of `samples.csv`: `samples.bin`, the same rows as little-endian binary,
//! written beside the CSV by [`SessionWriter`](super::SessionWriter) so that a solve need not
//! parse text. The CSV stays the contract: the twin is read only while it names the CSV's exact
//! bytes (their length and a 128-bit XXH3 of them, checked on every read) and its rows pass the
//! reader's rules; otherwise it is ignored and the CSV is read. A copied session keeps its twin
//! (the check is on content, not on times); an edited one loses it, with a warning.
//!
//! Format, version 1, every number little-endian:
//!
//! | offset | bytes | field |
//! |---|---|---|
//! | 0 | 8 | magic `NBSAMPLE` |
//! | 8 | 4 | version, u32: 1 |
//! | 12 | 4 | bytes per row, u32: 24 |
//! | 16 | 8 | rows, u64 |
//! | 24 | 8 | length of `samples.csv`, bytes, u64 |
//! | 32 | 16 | XXH3-128 of `samples.csv`'s bytes, u128 |
//! | 48 | 16 | zero (reserved) |
//! | 64 | 24 × rows | each row: `t_s` f64, `angle_deg` f64, `counts` i64 |
//!
//! A twin is written only while the CSV is within the in-memory bound
//! ([`IN_MEMORY_MAX_FILE_BYTES`](super::IN_MEMORY_MAX_FILE_BYTES)): longer sessions stream from
//! the CSV, and their twin would never be read.

use super::mapped::MappedRows;
use super::{HeldSamples, RowRules, Sample, IN_MEMORY_MAX_FILE_BYTES};
use crate::cores::two_threads;
use crate::memory::vec_on_huge_pages;
use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use xxhash_rust::xxh3::Xxh3Default;

/// Name of the binary twin in a session directory.
pub const TWIN_FILE: &str = "samples.bin";
/// What the twin is called while it is written (never read).
const PARTIAL_FILE: &str = "samples.bin.partial";
const MAGIC: &[u8; 8] = b"NBSAMPLE";
/// The format version this build writes and reads.
pub const TWIN_VERSION: u32 = 1;
const HEADER_BYTES: usize = 64;
const ROW_BYTES: usize = 24;
/// Rows decoded at a time (128 KiB of twin: a buffer that stays in the cache, and whose first
/// touch is 32 page faults, not the 256 of a MiB).
const BLOCK_ROWS: usize = (1 << 17) / ROW_BYTES;
/// Bytes of the CSV hashed at a time.
const HASH_BLOCK_BYTES: usize = 1 << 17;

/// The header of a twin.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Header {
    rows: u64,
    csv_bytes: u64,
    csv_xxh3: u128,
}

impl Header {
    fn encode(&self) -> [u8; HEADER_BYTES] {
        let mut b = [0u8; HEADER_BYTES];
        b[0..8].copy_from_slice(MAGIC);
        b[8..12].copy_from_slice(&TWIN_VERSION.to_le_bytes());
        b[12..16].copy_from_slice(&(ROW_BYTES as u32).to_le_bytes());
        b[16..24].copy_from_slice(&self.rows.to_le_bytes());
        b[24..32].copy_from_slice(&self.csv_bytes.to_le_bytes());
        b[32..48].copy_from_slice(&self.csv_xxh3.to_le_bytes());
        b
    }

    /// The header in `b`, or why it is not one this build reads.
    fn decode(b: &[u8; HEADER_BYTES]) -> Result<Self, String> {
        let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().unwrap());
        let u64_at = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap());
        if &b[0..8] != MAGIC {
            return Err("not a northbench samples twin (bad magic)".into());
        }
        let version = u32_at(8);
        if version != TWIN_VERSION {
            return Err(format!(
                "format version {version}; this build reads version {TWIN_VERSION}"
            ));
        }
        if u32_at(12) as usize != ROW_BYTES {
            return Err(format!("{} bytes a row, not {ROW_BYTES}", u32_at(12)));
        }
        Ok(Header {
            rows: u64_at(16),
            csv_bytes: u64_at(24),
            csv_xxh3: u128::from_le_bytes(b[32..48].try_into().unwrap()),
        })
    }
}

fn encode_row(s: &Sample) -> [u8; ROW_BYTES] {
    let mut b = [0u8; ROW_BYTES];
    b[0..8].copy_from_slice(&s.t_s.to_le_bytes());
    b[8..16].copy_from_slice(&s.angle_deg.to_le_bytes());
    b[16..24].copy_from_slice(&s.counts.to_le_bytes());
    b
}

fn decode_row(b: &[u8]) -> Sample {
    let f = |i: usize| f64::from_le_bytes(b[i..i + 8].try_into().unwrap());
    Sample {
        t_s: f(0),
        angle_deg: f(8),
        counts: i64::from_le_bytes(b[16..24].try_into().unwrap()),
    }
}

/// Writes a twin beside the CSV that [`SessionWriter`](super::SessionWriter) writes: it is
/// told every byte of the CSV (to hash) and every row. Until [`finish`](Self::finish) it is
/// `samples.bin.partial`, which no reader looks at.
pub(super) struct TwinWriter {
    dir: PathBuf,
    file: BufWriter<File>,
    csv: Xxh3Default,
    csv_bytes: u64,
    rows: u64,
}

impl TwinWriter {
    pub(super) fn create(dir: &Path) -> std::io::Result<Self> {
        let file = File::create(dir.join(PARTIAL_FILE))?;
        let mut file = BufWriter::with_capacity(1 << 16, file);
        // The header is written at the end, when the rows and the hash are known.
        file.write_all(&[0u8; HEADER_BYTES])?;
        Ok(TwinWriter {
            dir: dir.to_owned(),
            file,
            csv: Xxh3Default::new(),
            csv_bytes: 0,
            rows: 0,
        })
    }

    /// Bytes just appended to the CSV.
    pub(super) fn csv_written(&mut self, bytes: &[u8]) {
        self.csv.update(bytes);
        self.csv_bytes += bytes.len() as u64;
    }

    /// True once the CSV is past the in-memory bound: the twin would never be read.
    pub(super) fn beyond_bound(&self) -> bool {
        self.csv_bytes > IN_MEMORY_MAX_FILE_BYTES
    }

    /// A row just appended to the CSV.
    pub(super) fn push(&mut self, s: &Sample) -> std::io::Result<()> {
        self.rows += 1;
        self.file.write_all(&encode_row(s))
    }

    /// Write the header, sync, and rename the twin into place: `samples.bin` now names the
    /// CSV as it was written.
    pub(super) fn finish(mut self) -> std::io::Result<()> {
        let header = Header {
            rows: self.rows,
            csv_bytes: self.csv_bytes,
            csv_xxh3: self.csv.digest128(),
        };
        self.file.flush()?;
        let mut file = self.file.into_inner().map_err(|e| e.into_error())?;
        file.seek(SeekFrom::Start(0))?;
        file.write_all(&header.encode())?;
        file.sync_all()?;
        std::fs::rename(self.dir.join(PARTIAL_FILE), self.dir.join(TWIN_FILE))
    }

    /// Give the twin up (a write failed, or the CSV outgrew the bound): remove what was
    /// written of it. The CSV is not affected.
    pub(super) fn abandon(dir: &Path) {
        let _ = std::fs::remove_file(dir.join(PARTIAL_FILE));
    }
}

/// Why a twin was not used.
#[derive(Debug, PartialEq)]
pub(super) enum NotUsed {
    /// There is none (an older recording, another writer, a session beyond the bound).
    Absent,
    /// The CSV is not the one the twin was written with: edited, appended to, cut.
    Stale(String),
    /// The twin cannot be read or is not one this build reads.
    Unreadable(String),
    /// A row breaks the reader's rules: the CSV's reader says where and why.
    RuleBroken,
}

/// The rows of the twin beside `csv` (`csv_size` bytes long), when it names the CSV's exact
/// bytes and every row passes the row rules: the same rows, bit for bit, that reading the CSV
/// gives. The CSV is hashed on one thread while the twin is decoded on the other.
pub(super) fn read_current(csv: &Path, csv_size: u64) -> Result<HeldSamples, NotUsed> {
    let twin_path = csv.with_file_name(TWIN_FILE);
    let unreadable = |e: std::io::Error| NotUsed::Unreadable(e.to_string());
    let mut twin = match File::open(&twin_path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(NotUsed::Absent),
        Err(e) => return Err(unreadable(e)),
    };
    let mut head = [0u8; HEADER_BYTES];
    twin.read_exact(&mut head).map_err(unreadable)?;
    let header = Header::decode(&head).map_err(NotUsed::Unreadable)?;
    if header.csv_bytes != csv_size {
        return Err(NotUsed::Stale(format!(
            "it was written with a samples.csv of {} bytes; the file now has {csv_size}",
            header.csv_bytes
        )));
    }
    let twin_len = twin.metadata().map_err(unreadable)?.len();
    let expected_len = header
        .rows
        .checked_mul(ROW_BYTES as u64)
        .and_then(|b| b.checked_add(HEADER_BYTES as u64));
    if header.rows == 0 || expected_len != Some(twin_len) {
        return Err(NotUsed::Unreadable(format!(
            "{twin_len} bytes, not the {HEADER_BYTES} + {ROW_BYTES} × {} its header gives",
            header.rows
        )));
    }
    let hash_csv = || -> std::io::Result<(u128, u64)> {
        let mut file = File::open(csv)?;
        let mut hasher = Xxh3Default::new();
        let mut buf = vec![0u8; HASH_BLOCK_BYTES];
        let mut total = 0u64;
        loop {
            let n = file.read(&mut buf)?;
            if n == 0 {
                return Ok((hasher.digest128(), total));
            }
            hasher.update(&buf[..n]);
            total += n as u64;
        }
    };
    // Mapped (or else decoded) and checked against the row rules on this thread while the CSV
    // is hashed on the other (the check after the join had been serial).
    let mut decode = move || -> std::io::Result<(HeldSamples, bool)> {
        let rows = header.rows as usize;
        if let Some(mapped) = MappedRows::map(&twin, HEADER_BYTES, rows) {
            let rules_hold = RowRules::all_pass(mapped.as_slice());
            return Ok((HeldSamples::Mapped(mapped), rules_hold));
        }
        let mut samples = vec_on_huge_pages(rows);
        let mut buf = vec![0u8; BLOCK_ROWS * ROW_BYTES];
        while samples.len() < rows {
            let take = (rows - samples.len()).min(BLOCK_ROWS) * ROW_BYTES;
            twin.read_exact(&mut buf[..take])?;
            samples.extend(buf[..take].chunks_exact(ROW_BYTES).map(decode_row));
        }
        let rules_hold = RowRules::all_pass(&samples);
        Ok((HeldSamples::Decoded(samples), rules_hold))
    };
    let (hashed, samples) = if two_threads() {
        std::thread::scope(|scope| {
            let hashing = scope.spawn(hash_csv);
            let samples = decode();
            let hashed = hashing.join().unwrap_or_else(|_| {
                Err(std::io::Error::other(
                    "the thread hashing samples.csv failed",
                ))
            });
            (hashed, samples)
        })
    } else {
        (hash_csv(), decode())
    };
    let (csv_xxh3, csv_bytes) = hashed.map_err(|e| NotUsed::Stale(format!("samples.csv: {e}")))?;
    if csv_bytes != header.csv_bytes || csv_xxh3 != header.csv_xxh3 {
        return Err(NotUsed::Stale(
            "samples.csv's bytes are not the ones it was written with (edited after recording?)"
                .into(),
        ));
    }
    let (samples, rules_hold) = samples.map_err(unreadable)?;
    if !rules_hold {
        return Err(NotUsed::RuleBroken);
    }
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::super::{Session, SessionMeta, SessionSamples, SessionWriter, SAMPLES_FILE};
    use super::*;

    const META: &str = "[site]\nlatitude_deg = 28.2\n[rlg]\nscale_factor_arcsec_per_pulse = 0.466\nsensitive_axis_elevation_deg = 30.0\n[sampling]\nperiod_s = 0.001\n";

    /// Rows with angles and times of every length of decimal (shortest round-trip form).
    fn rows(n: usize) -> Vec<Sample> {
        (0..n)
            .map(|i| Sample {
                t_s: i as f64 * 0.001,
                angle_deg: 360.000_177_277_777_8 + i as f64 * (10.0 / 1e3) + (i as f64).sin() / 7e4,
                counts: if i == 0 { 0 } else { 38 + (i % 5) as i64 - 2 },
            })
            .collect()
    }

    fn record(dir: &Path, rows: &[Sample]) {
        let meta: SessionMeta = toml::from_str(META).unwrap();
        let mut w = SessionWriter::create(dir, &meta).unwrap();
        for s in rows {
            w.push(s).unwrap();
        }
        w.finish(None).unwrap();
    }

    fn csv_rows(dir: &Path) -> Vec<Sample> {
        Session::open(dir).unwrap().read_all().unwrap()
    }

    fn loaded(dir: &Path) -> Vec<Sample> {
        match SessionSamples::load(Session::open(dir).unwrap()).unwrap() {
            SessionSamples::InMemory(v) => v.to_vec(),
            SessionSamples::OnDisk(p) => panic!("{} not read into memory", p.display()),
        }
    }

    fn csv_size(dir: &Path) -> u64 {
        std::fs::metadata(dir.join(SAMPLES_FILE)).unwrap().len()
    }

    fn bits(v: &[Sample]) -> Vec<(u64, u64, i64)> {
        v.iter()
            .map(|s| (s.t_s.to_bits(), s.angle_deg.to_bits(), s.counts))
            .collect()
    }

    #[test]
    fn a_recorded_twin_gives_the_csvs_rows_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let written = rows(5000);
        record(dir.path(), &written);
        assert!(dir.path().join(TWIN_FILE).exists());
        assert!(!dir.path().join(PARTIAL_FILE).exists());
        let twin = read_current(&dir.path().join(SAMPLES_FILE), csv_size(dir.path())).unwrap();
        // On Linux the twin is used where it lies, not copied.
        if cfg!(all(target_os = "linux", target_endian = "little")) {
            assert!(matches!(twin, HeldSamples::Mapped(_)), "{twin:?}");
        }
        let csv = csv_rows(dir.path());
        assert_eq!(csv.len(), 5000);
        assert!(bits(&twin) == bits(&csv), "twin rows differ from the CSV's");
        // Decoded, the same rows.
        let bytes = std::fs::read(dir.path().join(TWIN_FILE)).unwrap();
        let decoded: Vec<Sample> = bytes[HEADER_BYTES..]
            .chunks_exact(ROW_BYTES)
            .map(decode_row)
            .collect();
        assert!(
            bits(&decoded) == bits(&csv),
            "decoded twin rows differ from the CSV's"
        );
        assert!(bits(&loaded(dir.path())) == bits(&csv));
    }

    #[test]
    fn a_copied_session_keeps_its_twin() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        record(&a, &rows(300));
        std::fs::create_dir(&b).unwrap();
        // The twin first: copied before the CSV, it is the older file, and still current.
        for f in [TWIN_FILE, SAMPLES_FILE, "session.toml"] {
            std::fs::copy(a.join(f), b.join(f)).unwrap();
        }
        assert!(read_current(&b.join(SAMPLES_FILE), csv_size(&b)).is_ok());
    }

    #[test]
    fn an_edited_csv_is_read_and_its_twin_ignored() {
        let dir = tempfile::tempdir().unwrap();
        record(dir.path(), &rows(300));
        let path = dir.path().join(SAMPLES_FILE);
        let text = std::fs::read_to_string(&path).unwrap();
        // One pulse count changed, the length kept: only the hash can tell.
        let edited = text.replacen(",38\n", ",39\n", 1);
        assert_ne!(edited, text);
        std::fs::write(&path, &edited).unwrap();
        assert!(matches!(
            read_current(&path, csv_size(dir.path())),
            Err(NotUsed::Stale(why)) if why.contains("edited")
        ));
        let got = loaded(dir.path());
        assert!(bits(&got) == bits(&csv_rows(dir.path())));
        assert!(got.iter().any(|s| s.counts == 39));

        // A row appended: the length differs.
        std::fs::write(&path, format!("{edited}0.3,363.01,38\n")).unwrap();
        assert!(matches!(
            read_current(&path, csv_size(dir.path())),
            Err(NotUsed::Stale(why)) if why.contains("bytes")
        ));
        assert_eq!(loaded(dir.path()).len(), 301);
    }

    #[test]
    fn a_damaged_twin_is_ignored_and_the_csv_read() {
        let dir = tempfile::tempdir().unwrap();
        record(dir.path(), &rows(300));
        let twin = dir.path().join(TWIN_FILE);
        let good = std::fs::read(&twin).unwrap();
        let csv = csv_rows(dir.path());
        let damaged: [(&str, Vec<u8>); 4] = [
            ("cut", good[..good.len() - 5].to_vec()),
            ("header only", good[..HEADER_BYTES - 1].to_vec()),
            ("version", {
                let mut b = good.clone();
                b[8] = 9;
                b
            }),
            ("empty", Vec::new()),
        ];
        for (what, bytes) in damaged {
            std::fs::write(&twin, bytes).unwrap();
            let r = read_current(&dir.path().join(SAMPLES_FILE), csv_size(dir.path()));
            assert!(matches!(r, Err(NotUsed::Unreadable(_))), "{what}: {r:?}");
            assert!(bits(&loaded(dir.path())) == bits(&csv), "{what}");
        }
        // A row changed in the twin (the CSV's hash still matches): the rules catch a time
        // that goes back; the CSV is read.
        let mut b = good.clone();
        b[HEADER_BYTES + 2 * ROW_BYTES..HEADER_BYTES + 2 * ROW_BYTES + 8]
            .copy_from_slice(&(-1.0f64).to_le_bytes());
        std::fs::write(&twin, b).unwrap();
        let r = read_current(&dir.path().join(SAMPLES_FILE), csv_size(dir.path()));
        assert_eq!(r.unwrap_err(), NotUsed::RuleBroken);
        assert!(bits(&loaded(dir.path())) == bits(&csv));
    }

    #[test]
    fn an_unfinished_or_refused_recording_keeps_the_csv_and_the_twin_honest() {
        let dir = tempfile::tempdir().unwrap();
        let meta: SessionMeta = toml::from_str(META).unwrap();
        // Dropped before `finish` (a run that ended in an error): no twin at all.
        let mut w = SessionWriter::create(dir.path(), &meta).unwrap();
        for s in rows(200) {
            w.push(&s).unwrap();
        }
        drop(w);
        assert!(!dir.path().join(TWIN_FILE).exists());
        assert!(!dir.path().join(PARTIAL_FILE).exists());
        assert_eq!(csv_rows(dir.path()).len(), 200);

        // A refused row is in neither file.
        let other = tempfile::tempdir().unwrap();
        let mut w = SessionWriter::create(other.path(), &meta).unwrap();
        let r = rows(100);
        for s in &r[..50] {
            w.push(s).unwrap();
        }
        let back_in_time = Sample { t_s: 0.0, ..r[50] };
        assert!(w.push(&back_in_time).is_err());
        for s in &r[50..] {
            w.push(s).unwrap();
        }
        w.finish(None).unwrap();
        let twin = read_current(&other.path().join(SAMPLES_FILE), csv_size(other.path()));
        assert!(bits(&twin.unwrap()) == bits(&r));
    }

    #[test]
    fn header_round_trips_and_refuses_others() {
        let h = Header {
            rows: 600_001,
            csv_bytes: 18_318_735,
            csv_xxh3: 0x0123_4567_89ab_cdef_fedc_ba98_7654_3210,
        };
        let b = h.encode();
        assert_eq!(Header::decode(&b), Ok(h));
        let mut other = b;
        other[8] = 2;
        assert!(Header::decode(&other).unwrap_err().contains("version 2"));
        let mut other = b;
        other[0] = b'X';
        assert!(Header::decode(&other).unwrap_err().contains("magic"));
        let mut other = b;
        other[12] = 16;
        assert!(Header::decode(&other)
            .unwrap_err()
            .contains("16 bytes a row"));
    }

    #[test]
    fn rows_round_trip_bit_for_bit() {
        for s in [
            Sample {
                t_s: 0.001,
                angle_deg: -360.0001772777778,
                counts: -38,
            },
            Sample {
                t_s: f64::MIN_POSITIVE,
                angle_deg: 1e300,
                counts: i64::MIN,
            },
        ] {
            let back = decode_row(&encode_row(&s));
            assert_eq!(back.t_s.to_bits(), s.t_s.to_bits());
            assert_eq!(back.angle_deg.to_bits(), s.angle_deg.to_bits());
            assert_eq!(back.counts, s.counts);
        }
    }
}
