//! Acceptance: a zenoh client that is not Rust (Python's eclipse-zenoh with
//! cbor2) connected to the demo's listen endpoint receives CBOR-decodable
//! telemetry, detector and alarm messages, while
//! `demine demo --headless --duration-s 30 --speedup 5` runs and exits 0.

mod common;

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A venv with eclipse-zenoh and cbor2, created once under the target dir.
fn python_env() -> PathBuf {
    common::python_venv("py-zenoh-venv", &["eclipse-zenoh==1.10.2", "cbor2"])
}

#[test]
fn a_python_zenoh_client_decodes_the_live_traffic() {
    let py = python_env();
    let zport = common::free_port();
    let http = common::free_addr();
    let data = common::temp_dir("pyclient");
    let mut demo = Command::new(env!("CARGO_BIN_EXE_demine"))
        .args(["demo", "--headless", "--duration-s", "30", "--speedup", "5"])
        .args([
            "--http",
            &http.to_string(),
            "--zenoh-listen",
            &format!("tcp/127.0.0.1:{zport}"),
        ])
        .arg("--data-dir")
        .arg(&data)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the demo binary");

    // Wait for the router's port before the client connects.
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", zport)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the demo's zenoh router did not open in 60 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tools")
        .join("watch_traffic.py");
    let out = Command::new(&py)
        .arg(&script)
        .args([
            "--connect",
            &format!("tcp/127.0.0.1:{zport}"),
            "--expect",
            "telemetry,detector_batch,alarm",
            "--timeout",
            "28",
            "--quiet",
        ])
        .output()
        .expect("run the python client");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "python client failed:\n{stdout}\n{stderr}"
    );
    for kind in [
        "telemetry on demine/robot/husky-1/telemetry",
        "detector_batch on demine/robot/husky-1/detector",
        "alarm on demine/robot/husky-1/alarm",
    ] {
        assert!(
            stdout.contains(kind),
            "python client did not see {kind}:\n{stdout}"
        );
    }
    assert!(stdout.contains("encoding=application/cbor"), "{stdout}");

    let status = demo.wait().expect("demo exits");
    assert!(status.success(), "demo exited with {status}");
    let _ = std::fs::remove_dir_all(&data);
}
