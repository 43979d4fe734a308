//! The streaming `samples.csv` reader on arbitrary bytes, read to the end or the first error.
#![no_main]
use libfuzzer_sys::fuzz_target;
use northbench::session::SamplesReader;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("samples.csv");
    if let Ok(reader) = SamplesReader::new(path, std::io::Cursor::new(data)) {
        for row in reader {
            if row.is_err() {
                break;
            }
        }
    }
});
