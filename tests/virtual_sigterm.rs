//! `northbench virtual` stops cleanly on SIGTERM. Alone in its own test binary: the signal
//! goes to the whole test process.
mod common;
use common::bounded;
use northbench::cli::{virtual_main, ExitStatus, VirtualArgs};
use std::time::Duration;

#[derive(Clone, Default)]
struct Shared(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl std::io::Write for Shared {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn virtual_stops_on_sigterm() {
    let out = Shared::default();
    let out2 = out.clone();
    let vargs = VirtualArgs {
        devices: common::devices_dir().join("virtual-serial-slcan.toml"),
        duration_s: None,
        no_links: true,
    };
    let server = tokio::spawn(async move {
        let mut o = out2;
        let mut e = Vec::new();
        virtual_main(&vargs, &mut o, &mut e).await
    });
    for _ in 0..200 {
        if String::from_utf8_lossy(&out.0.lock().unwrap()).contains("serving") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let text = String::from_utf8_lossy(&out.0.lock().unwrap()).into_owned();
    assert!(
        text.contains("turntable: pty /dev/pts/") && text.contains("rlg: SLCAN on pty /dev/pts/"),
        "{text}"
    );
    let status = std::process::Command::new("kill")
        .args(["-TERM", &std::process::id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let code = bounded(server).await.unwrap();
    assert_eq!(code, ExitStatus::Ok);
    assert!(String::from_utf8_lossy(&out.0.lock().unwrap()).ends_with("stopped\n"));
}
