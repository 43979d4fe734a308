//! `session.toml`: deserialize a `SessionMeta` from arbitrary text and validate it (what
//! `SessionMeta::read` does after reading the file).
#![no_main]
use libfuzzer_sys::fuzz_target;
use northbench::SessionMeta;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(meta) = toml::from_str::<SessionMeta>(text) {
            let _ = meta.validate(std::path::Path::new("session.toml"));
        }
    }
});
