//! Reading a whole `samples.csv` into memory on two threads: the file is cut at the first
//! line that starts past its middle, each half is read in 1 MiB blocks and parsed on its own
//! thread, and the halves are joined with the row rules checked across the cut.
//!
//! The result is what [`SamplesReader`] gives, row for row and error for error: the same
//! row parser ([`parse_row`]), the same rules ([`RowRules`]), the same line numbers, the
//! first error in the file's order, and a partial last line dropped with the same warning.

use super::{parse_row, warn_dropped, RowRules, Sample, SamplesReader};
use crate::cores::{joined, two_threads};
use crate::input::InputError;
use crate::memory::vec_on_huge_pages;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// Files below this size, bytes, are read on one thread (a second one is not worth starting).
const PARALLEL_MIN_BYTES: u64 = 1 << 20;

/// Bytes read at a time; a longer line grows the buffer.
const BLOCK_BYTES: usize = 1 << 20;

/// Reserve room for a row per this many bytes of file (the recorder's rows are ~30 bytes; a
/// shorter row only grows the vector). Room reserved and never written costs no memory.
const BYTES_PER_ROW_RESERVED: u64 = 24;

/// Every sample of `samples.csv` at `path` (`size` bytes), checked as [`SamplesReader`]
/// checks them.
pub(super) fn read_samples(path: &Path, size: u64) -> Result<Vec<Sample>, InputError> {
    let reader = SamplesReader::open(path)?;
    if size < PARALLEL_MIN_BYTES || !two_threads() {
        return reader.collect();
    }
    let cannot_read = |e: std::io::Error| InputError::file(path, format!("cannot read: {e}"));
    let mut file = File::open(path).map_err(cannot_read)?;
    let (Some(data_start), Some(cut)) = (
        line_start_after(&mut file, 0, size).map_err(cannot_read)?,
        line_start_after(&mut file, size / 2, size).map_err(cannot_read)?,
    ) else {
        return reader.collect();
    };
    if cut <= data_start || cut >= size {
        return reader.collect();
    }
    let (head, tail) = std::thread::scope(|scope| {
        // The tail reads on to the end of the file as it is then (a recording may have grown
        // since `size` was taken), as the streaming reader would.
        let tail = scope.spawn(|| read_part(path, cut, None, size - cut, PartStart::AfterRows));
        let head = read_part(
            path,
            data_start,
            Some(cut),
            cut - data_start,
            PartStart::FirstRow,
        );
        let tail = joined(tail);
        (head, tail)
    });
    let mut head = head?;
    let tail = tail?;
    if let Some(e) = head.error {
        return Err(e);
    }
    if let Some(line) = head.dropped_partial_line {
        // The file was cut short below the cut while it was read: it ends here.
        warn_dropped(path, line);
        return Ok(head.samples);
    }
    let Some(last_of_head) = head.samples.last() else {
        // A head of no rows (one enormous line?): nothing to gain, read it plainly.
        return reader.collect();
    };
    // Tail lines are numbered from 1; the header and the head's rows come before them.
    let offset = 1 + head.samples.len();
    if let Some(first) = tail.samples.first() {
        RowRules::after(last_of_head)
            .check(first)
            .map_err(|(key, message)| InputError::at(path, offset + 1, Some(key), message))?;
    }
    if let Some(mut e) = tail.error {
        e.line = e.line.map(|l| l + offset);
        return Err(e);
    }
    if let Some(line) = tail.dropped_partial_line {
        warn_dropped(path, line + offset);
    }
    head.samples.extend_from_slice(&tail.samples);
    Ok(head.samples)
}

/// The offset of the first line that starts after byte `from` (past the next newline at or
/// after `from`), or `None` when no newline follows before `size`.
fn line_start_after(file: &mut File, from: u64, size: u64) -> std::io::Result<Option<u64>> {
    file.seek(SeekFrom::Start(from))?;
    let mut buf = vec![0u8; 64 << 10];
    let mut at = from;
    while at < size {
        let n = file.read(&mut buf)?;
        if n == 0 {
            return Ok(None);
        }
        if let Some(i) = memchr::memchr(b'\n', &buf[..n]) {
            return Ok(Some(at + i as u64 + 1));
        }
        at += n as u64;
    }
    Ok(None)
}

/// Where a part starts in the file.
#[derive(Clone, Copy, PartialEq)]
enum PartStart {
    /// At the first data row (line 2): the first row's own rule applies.
    FirstRow,
    /// Past rows of another part: lines are numbered from 1 here (the caller shifts them),
    /// and the first row is checked against the rows before by the caller.
    AfterRows,
}

/// What one part of the file held.
struct Part {
    samples: Vec<Sample>,
    /// The first bad row (its line numbered as [`PartStart`] says); reading stopped there.
    error: Option<InputError>,
    /// The line number of a partial last line that was dropped.
    dropped_partial_line: Option<usize>,
}

/// Read and check the rows of bytes `from..to` (to the end of the file when `to` is `None`;
/// whole lines, the last one may lack its newline only at the end of the file), with room
/// reserved for about `expected_bytes` of rows. `Err` only when the file cannot be opened.
fn read_part(
    path: &Path,
    from: u64,
    to: Option<u64>,
    expected_bytes: u64,
    start: PartStart,
) -> Result<Part, InputError> {
    let cannot_read = |e: std::io::Error| InputError::file(path, format!("cannot read: {e}"));
    let mut file = File::open(path).map_err(cannot_read)?;
    file.seek(SeekFrom::Start(from)).map_err(cannot_read)?;
    let mut rows = PartRows {
        path,
        part: Part {
            samples: vec_on_huge_pages((expected_bytes / BYTES_PER_ROW_RESERVED) as usize + 1),
            error: None,
            dropped_partial_line: None,
        },
        line_no: if start == PartStart::FirstRow { 1 } else { 0 },
        rules: (start == PartStart::FirstRow).then(RowRules::default),
        rows_before: start == PartStart::AfterRows,
    };
    let mut buf = vec![0u8; BLOCK_BYTES];
    let (mut filled, mut remaining) = (0usize, to.map_or(u64::MAX, |to| to - from));
    loop {
        if filled == buf.len() {
            buf.resize(2 * buf.len(), 0);
        }
        let want = (buf.len() - filled).min(usize::try_from(remaining).unwrap_or(usize::MAX));
        let got = match file.read(&mut buf[filled..filled + want]) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => {
                // At the line last taken, as the streaming reader words it.
                let line = rows.line_no;
                rows.part.error = Some(InputError::at(
                    path,
                    line,
                    None,
                    format!("cannot read: {e}"),
                ));
                return Ok(rows.part);
            }
        };
        remaining -= got as u64;
        filled += got;
        let at_end = remaining == 0 || got == 0;
        let mut line_from = 0;
        while let Some(i) = memchr::memchr(b'\n', &buf[line_from..filled]) {
            if !rows.line(&buf[line_from..line_from + i], true) {
                return Ok(rows.part);
            }
            line_from += i + 1;
        }
        if at_end {
            if line_from < filled {
                rows.line(&buf[line_from..filled], false);
            }
            return Ok(rows.part);
        }
        buf.copy_within(line_from..filled, 0);
        filled -= line_from;
    }
}

/// The rows of a part as they are read.
struct PartRows<'a> {
    path: &'a Path,
    part: Part,
    /// The line last taken.
    line_no: usize,
    /// `None` until the part's first row (a part after other rows).
    rules: Option<RowRules>,
    rows_before: bool,
}

impl PartRows<'_> {
    /// Take one line (newline removed; `complete` false for a last line without one); false
    /// when reading stops (a bad row, or a dropped partial line).
    #[inline]
    fn line(&mut self, mut bytes: &[u8], complete: bool) -> bool {
        self.line_no += 1;
        while let [rest @ .., b'\r'] = bytes {
            bytes = rest;
        }
        if !complete && (self.rows_before || !self.part.samples.is_empty()) {
            self.part.dropped_partial_line = Some(self.line_no);
            return false;
        }
        let sample = match parse_row(self.path, self.line_no, bytes) {
            Ok(s) => s,
            Err(e) => {
                self.part.error = Some(e);
                return false;
            }
        };
        match &mut self.rules {
            Some(rules) => {
                if let Err((key, message)) = rules.check(&sample) {
                    self.part.error =
                        Some(InputError::at(self.path, self.line_no, Some(key), message));
                    return false;
                }
            }
            None => self.rules = Some(RowRules::after(&sample)),
        }
        self.part.samples.push(sample);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows 0.001 s apart, ~2.4 MB: above [`PARALLEL_MIN_BYTES`].
    fn rows_text(rows: usize, newline: &str) -> Vec<String> {
        let mut lines = vec![format!("t_s,angle_deg,counts{newline}")];
        for i in 0..rows {
            let c = if i == 0 { 0 } else { 30 + (i % 17) as i64 };
            let t = i as f64 * 0.001;
            let a = 12.5 + t * 10.000000123;
            lines.push(format!("{t},{a},{c}{newline}"));
        }
        lines
    }

    /// Write `lines`, read them both ways, and compare the samples or the error words.
    fn both_ways(lines: &[String]) -> Result<Vec<Sample>, String> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("samples.csv");
        std::fs::write(&path, lines.concat()).unwrap();
        let size = std::fs::metadata(&path).unwrap().len();
        assert!(size >= PARALLEL_MIN_BYTES);
        let words = |e: InputError| {
            assert_eq!(e.file, path);
            format!("line {:?} key {:?}: {}", e.line, e.key, e.message)
        };
        let parallel = read_samples(&path, size).map_err(words);
        let serial: Result<Vec<Sample>, String> = SamplesReader::open(&path)
            .unwrap()
            .collect::<Result<_, _>>()
            .map_err(words);
        // (Compared here, not printed: a failure would print megabytes.)
        assert!(parallel == serial, "the two readers differ");
        parallel
    }

    /// The index in `lines` of the first line the tail part reads.
    fn cut_line(lines: &[String]) -> usize {
        let size: usize = lines.iter().map(String::len).sum();
        let mut at = 0;
        for (i, l) in lines.iter().enumerate() {
            if at > size / 2 {
                return i;
            }
            at += l.len();
        }
        unreachable!()
    }

    #[test]
    fn clean_files_read_as_the_serial_reader_reads_them() {
        for newline in ["\n", "\r\n"] {
            let lines = rows_text(80_000, newline);
            let v = both_ways(&lines).unwrap();
            assert_eq!(v.len(), 80_000);
        }
        // A last line without its newline is dropped (it may have been cut), as the serial
        // reader drops it.
        let mut lines = rows_text(80_000, "\n");
        let last = lines.pop().unwrap();
        lines.push(last[..last.len() - 3].to_string());
        assert_eq!(both_ways(&lines).unwrap().len(), 79_999);
    }

    #[test]
    fn a_file_grown_since_its_size_was_taken_is_read_to_its_end() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("samples.csv");
        std::fs::write(&path, rows_text(80_000, "\n").concat()).unwrap();
        let size = std::fs::metadata(&path).unwrap().len();
        // As if the recorder had flushed 10 more bytes (mid-row) after the size was taken.
        let v = read_samples(&path, size - 10).unwrap();
        assert_eq!(v.len(), 80_000);
    }

    #[test]
    fn errors_are_the_first_in_the_file_with_its_line() {
        let lines = rows_text(80_000, "\n");
        let cut = cut_line(&lines);
        for at in [2, cut - 2, cut - 1, cut, cut + 1, cut + 2, lines.len() - 1] {
            // A bad number, a time that goes back, an angle that jumps, too many fields.
            for bad in ["x,1,1\n", "-1,12.5,1\n", "1000,9000,1\n", "1,2,3,4\n"] {
                let mut l = lines.clone();
                l[at] = bad.to_string();
                let Err(e) = both_ways(&l) else {
                    panic!("line {} {bad:?}: read without an error", at + 1)
                };
                assert!(
                    e.starts_with(&format!("line Some({})", at + 1)),
                    "{at} {bad:?}: {e}"
                );
                // A later error too: still the first one reported.
                l[lines.len() - 3] = "y,1,1\n".into();
                if at < lines.len() - 3 {
                    assert_eq!(both_ways(&l).err(), Some(e.clone()));
                }
            }
        }
    }
}
