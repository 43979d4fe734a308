//! `TestRecord::read` (what `northbench replay` reads first) on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("northbench-fuzz-{}.json", std::process::id()));
    if std::fs::write(&path, data).is_ok() {
        let _ = northbench::TestRecord::read(&path);
    }
});
