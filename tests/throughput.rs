//! End to end over a real pty: the SLCAN adapter keeps up with 10 kHz RLG frames (10× the
//! 1 kHz need) from the virtual dongle, with zero drops.
mod common;
use common::{bounded, load_edited, start_virtual};
use northbench::device::open_devices;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slcan_over_pty_sustains_10_khz_without_drops() {
    let f = load_edited("virtual-serial-slcan.toml", |t| {
        t.replace("sample_rate_hz = 1000.0", "sample_rate_hz = 10000.0")
    });
    let (hw, client) = start_virtual(&f).await;
    let mut d = open_devices(&client).unwrap();
    bounded(d.rlg.connect()).await.unwrap();
    let t0 = std::time::Instant::now();
    let mut n = 0u64;
    let mut first_seq = None;
    let mut last_seq = 0;
    while n < 20_000 {
        let s = bounded(d.rlg.next_sample()).await.unwrap().unwrap();
        first_seq.get_or_insert(s.seq);
        last_seq = s.seq;
        n += 1;
    }
    let el = t0.elapsed().as_secs_f64();
    let st = d.rlg.stats();
    println!(
        "{n} frames in {el:.3} s = {:.0} frames/s; {st:?}",
        n as f64 / el
    );
    assert_eq!(
        st.dropped + st.duplicates + st.out_of_order + st.decode_errors,
        0,
        "{st:?}"
    );
    assert_eq!(last_seq - first_seq.unwrap() + 1, n);
    assert!(n as f64 / el > 9_000.0, "{:.0} frames/s", n as f64 / el);
    hw.shutdown().await;
}
