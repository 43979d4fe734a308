//! SLCAN: the byte-stream line splitter, then every line it yields through the parser of
//! what a dongle sends.
#![no_main]
use libfuzzer_sys::fuzz_target;
use northbench::device::rlg::slcan::{parse_incoming, LineSplitter, Token};

fuzz_target!(|data: &[u8]| {
    let _ = parse_incoming(data);
    let mut splitter = LineSplitter::default();
    let mut tokens = Vec::new();
    splitter.push(data, &mut tokens);
    for t in &tokens {
        if let Token::Line(line) = t {
            let _ = parse_incoming(line);
        }
    }
});
