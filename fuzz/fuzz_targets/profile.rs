//! `Profile::read` on arbitrary bytes (it reads a path: the bytes go to a per-process file).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("northbench-fuzz-{}.toml", std::process::id()));
    if std::fs::write(&path, data).is_ok() {
        let _ = northbench::Profile::read(&path);
    }
});
