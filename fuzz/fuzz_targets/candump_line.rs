//! The `candump -L` log reader the replay RLG uses, on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ =
        northbench::device::replay::candump::read_candump(std::io::Cursor::new(data), "fuzz.log");
});
