//! `northbench check` and `northbench virtual` through their library entry points.
mod common;
use common::bounded;
use northbench::cli::{check_main, virtual_main, CheckArgs, ExitStatus, VirtualArgs};
use std::time::Duration;

async fn check(path: &std::path::Path) -> (ExitStatus, String, String) {
    let mut out = Vec::new();
    let mut err = Vec::new();
    let args = CheckArgs {
        devices: path.to_path_buf(),
        window_s: 1.0,
    };
    let code = bounded(check_main(&args, &mut out, &mut err)).await;
    (
        code,
        String::from_utf8(out).unwrap(),
        String::from_utf8(err).unwrap(),
    )
}

#[tokio::test]
async fn check_passes_on_the_embedded_simulator() {
    let (code, out, _) = check(&common::devices_dir().join("sim.toml")).await;
    assert_eq!(code, ExitStatus::Ok, "{out}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 2, "{out}");
    assert!(
        lines[0].starts_with("PASS turntable: sim embedded"),
        "{out}"
    );
    assert!(
        lines[1].starts_with("PASS rlg: sim embedded") && lines[1].contains("1000 samples"),
        "{out}"
    );
}

#[tokio::test]
async fn check_exit_codes_for_bad_file_and_unreachable_device() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[turntable]\nkind = \"warp-drive\"\n").unwrap();
    let (code, _, err) = check(&bad).await;
    assert_eq!(code, ExitStatus::BadInput);
    assert!(err.contains("bad.toml:2:") && err.contains("kind"), "{err}");

    // Nothing listens on this port (bound then released).
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let text = std::fs::read_to_string(common::devices_dir().join("virtual-modbus-tcp.toml"))
        .unwrap()
        .replace("127.0.0.1:15020", &format!("127.0.0.1:{port}"))
        .replace("/tmp/northbench-modbus-tcp-rlg", "/nonexistent/rlg");
    let unreachable = dir.path().join("unreachable.toml");
    std::fs::write(&unreachable, text).unwrap();
    let (code, out, _) = check(&unreachable).await;
    assert_eq!(code, ExitStatus::Device, "{out}");
    assert!(
        out.contains("FAIL turntable: modbus-tcp:") && out.contains("[disconnected]"),
        "{out}"
    );
    assert!(out.contains("FAIL rlg: slcan:"), "{out}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn virtual_serves_what_check_then_passes_with_the_same_file() {
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let rlg_link = dir.path().join("rlg");
    let text = std::fs::read_to_string(common::devices_dir().join("virtual-modbus-tcp.toml"))
        .unwrap()
        .replace("127.0.0.1:15020", &format!("127.0.0.1:{port}"))
        .replace("/tmp/northbench-modbus-tcp-rlg", rlg_link.to_str().unwrap());
    let file = dir.path().join("virtual.toml");
    std::fs::write(&file, &text).unwrap();
    let vargs = VirtualArgs {
        devices: file.clone(),
        duration_s: Some(6.0),
        no_links: false,
    };
    let server = tokio::spawn(async move {
        let mut out = Vec::new();
        let mut err = Vec::new();
        let code = virtual_main(&vargs, &mut out, &mut err).await;
        (
            code,
            String::from_utf8(out).unwrap(),
            String::from_utf8(err).unwrap(),
        )
    });
    // Wait (bounded) for the link to appear.
    for _ in 0..100 {
        if rlg_link.exists() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (code, out, _) = check(&file).await;
    assert_eq!(code, ExitStatus::Ok, "{out}");
    assert!(
        out.contains("PASS turntable: modbus-tcp") && out.contains("PASS rlg: slcan"),
        "{out}"
    );
    let (vcode, vout, verr) = bounded(server).await.unwrap();
    assert_eq!(vcode, ExitStatus::Ok, "{verr}");
    assert!(
        vout.contains(&format!("turntable: Modbus TCP on 127.0.0.1:{port}")),
        "{vout}"
    );
    assert!(vout.contains("rlg: SLCAN on pty /dev/pts/"), "{vout}");
    assert!(
        vout.contains("until SIGTERM or Ctrl-C") && vout.ends_with("stopped\n"),
        "{vout}"
    );
    assert!(!rlg_link.exists(), "link removed on exit");
}

#[tokio::test]
async fn virtual_refuses_non_loopback_and_socketcan() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(common::devices_dir().join("virtual-modbus-tcp.toml"))
        .unwrap()
        .replace("127.0.0.1:15020", "0.0.0.0:15020");
    let file = dir.path().join("v.toml");
    std::fs::write(&file, text).unwrap();
    let vargs = VirtualArgs {
        devices: file,
        duration_s: Some(0.1),
        no_links: true,
    };
    let mut out = Vec::new();
    let mut err = Vec::new();
    let code = bounded(virtual_main(&vargs, &mut out, &mut err)).await;
    assert_eq!(code, ExitStatus::BadInput);
    assert!(String::from_utf8(err).unwrap().contains("loopback only"));

    let text = std::fs::read_to_string(common::devices_dir().join("socketcan-rlg.toml"))
        .unwrap()
        .replace("kind = \"modbus-tcp\"", "kind = \"sim\"");
    let file = dir.path().join("can.toml");
    std::fs::write(&file, text).unwrap();
    let vargs = VirtualArgs {
        devices: file,
        duration_s: Some(0.1),
        no_links: true,
    };
    let mut out = Vec::new();
    let mut err = Vec::new();
    let code = bounded(virtual_main(&vargs, &mut out, &mut err)).await;
    let err = String::from_utf8(err).unwrap();
    assert_eq!(code, ExitStatus::BadInput, "{err}");
    assert!(
        err.contains("socketcan") && err.contains("use \"slcan\""),
        "{err}"
    );
}
