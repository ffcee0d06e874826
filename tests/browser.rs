//! Browser end-to-end test of the operators' dashboard (issue 7).
//!
//! Starts the real `demine demo` on loopback ports chosen at run time, then
//! runs `tests/browser/e2e.mjs`, which drives Debian's headless Chromium with
//! playwright-core: log in as operator, see a robot move and a target appear,
//! open it and its reconstruction image, decide Avoid, find the decision in
//! the audit list, restart the base station and see the page reconnect by
//! itself, and check that a viewer can change nothing (403 from the API).
//! Screenshots land in `target/browser-screenshots/`; with
//! `DEMINE_UPDATE_SCREENSHOTS=1` they refresh `docs/img/dashboard-*.png`.
//!
//! Skips (with a message) only when Chromium is not installed; needs Node.js
//! and installs `tests/browser/node_modules` with `npm ci` when it is missing.
//! Every wait is bounded.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The whole walk-through, including waiting for the first reconstruction.
const WALK_TIMEOUT: Duration = Duration::from_secs(15 * 60);
/// How long the page may wait for a reconstructed target (s), passed on to the script.
const TARGET_TIMEOUT_S: u64 = 420;

fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("CHROMIUM")
        .map(PathBuf::from)
        .filter(|p| p.exists())
    {
        return Some(p);
    }
    [
        "/usr/bin/chromium",
        "/usr/bin/chromium-browser",
        "/snap/bin/chromium",
    ]
    .iter()
    .map(PathBuf::from)
    .find(|p| p.exists())
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("no free loopback port")
}

/// Runs a command to completion within `limit`, or kills it.
fn run_bounded(cmd: &mut Command, limit: Duration, what: &str) -> bool {
    let mut child = match cmd.spawn() {
        Ok(c) => c,
        Err(e) => panic!("cannot start {what}: {e}"),
    };
    let deadline = Instant::now() + limit;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return status.success(),
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(200)),
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("{what} did not finish within {limit:?}");
            }
        }
    }
}

/// A running `demine demo`, killed when dropped.
struct Demo {
    child: Child,
}

impl Demo {
    fn start(http_port: u16, zenoh_port: u16, data_dir: &Path, log: &Path) -> Self {
        let log_file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .expect("opening the demo log");
        let child = Command::new(env!("CARGO_BIN_EXE_demine"))
            .args(["demo", "--speedup", "20", "--http"])
            .arg(format!("127.0.0.1:{http_port}"))
            .arg("--zenoh-listen")
            .arg(format!("tcp/127.0.0.1:{zenoh_port}"))
            .arg("--data-dir")
            .arg(data_dir)
            .args(["--operator-password", "pw"])
            .stdin(Stdio::null())
            .stdout(log_file.try_clone().expect("cloning the log handle"))
            .stderr(log_file)
            .spawn()
            .expect("starting demine demo");
        let demo = Self { child };
        wait_healthy(http_port, Duration::from_secs(90), log);
        demo
    }

    fn stop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Demo {
    fn drop(&mut self) {
        self.stop();
    }
}

fn healthz(port: u16) -> bool {
    let Ok(mut s) =
        TcpStream::connect_timeout(&([127, 0, 0, 1], port).into(), Duration::from_secs(1))
    else {
        return false;
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(2)));
    let _ = s.set_write_timeout(Some(Duration::from_secs(2)));
    if s.write_all(
        format!("GET /healthz HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n")
            .as_bytes(),
    )
    .is_err()
    {
        return false;
    }
    let mut buf = String::new();
    let _ = s.read_to_string(&mut buf);
    buf.starts_with("HTTP/1.1 200") && buf.contains("\"ok\"")
}

fn wait_healthy(port: u16, limit: Duration, log: &Path) {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if healthz(port) {
            return;
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    let tail = std::fs::read_to_string(log).unwrap_or_default();
    panic!("the demo's /healthz did not answer within {limit:?}; its log:\n{tail}");
}

fn ensure_node_modules(dir: &Path) {
    if dir
        .join("node_modules/playwright-core/package.json")
        .exists()
    {
        return;
    }
    println!(
        "browser test: installing playwright-core with npm ci in {}",
        dir.display()
    );
    let ok = run_bounded(
        Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund"])
            .current_dir(dir)
            .stdin(Stdio::null()),
        Duration::from_secs(300),
        "npm ci",
    );
    assert!(ok, "npm ci failed in {}", dir.display());
}

fn answer(stdin: &mut ChildStdin, line: &str) {
    stdin
        .write_all(format!("{line}\n").as_bytes())
        .and_then(|()| stdin.flush())
        .expect("writing to the browser script");
}

#[test]
fn dashboard_in_a_real_browser() {
    let Some(chromium) = chromium() else {
        println!(
            "SKIPPED browser test: Chromium is not installed (apt-get install chromium chromium-driver); nothing was checked"
        );
        return;
    };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let script_dir = root.join("tests/browser");
    assert!(
        Command::new("node")
            .arg("--version")
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success()),
        "the browser test needs Node.js (node) on PATH"
    );
    ensure_node_modules(&script_dir);

    let stamp = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let tmp = std::env::temp_dir().join(format!("demine-browser-{}-{stamp}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("creating the test's temp folder");
    let data_dir = tmp.join("data");
    let log = tmp.join("demo.log");
    let (http_port, zenoh_port) = (free_port(), free_port());
    let mut demo = Demo::start(http_port, zenoh_port, &data_dir, &log);
    println!(
        "browser test: demo on http://127.0.0.1:{http_port}/ (log {})",
        log.display()
    );

    // Screenshots go under target/ on every run; DEMINE_UPDATE_SCREENSHOTS=1
    // refreshes the committed ones in docs/img that the README shows.
    let shots = if std::env::var_os("DEMINE_UPDATE_SCREENSHOTS").is_some() {
        root.join("docs/img")
    } else {
        root.join("target/browser-screenshots")
    };
    let mut node = Command::new("node")
        .arg(script_dir.join("e2e.mjs"))
        .current_dir(&root)
        .env("DEMINE_URL", format!("http://127.0.0.1:{http_port}"))
        .env("DEMINE_OPERATOR_PASSWORD", "pw")
        .env("DEMINE_SHOT_DIR", &shots)
        .env("DEMINE_TARGET_TIMEOUT_S", TARGET_TIMEOUT_S.to_string())
        .env("DEMINE_RESTART", "1")
        .env("CHROMIUM", &chromium)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting node tests/browser/e2e.mjs");
    let mut stdin = node.stdin.take().expect("script stdin");
    let stdout = node.stdout.take().expect("script stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });

    let deadline = Instant::now() + WALK_TIMEOUT;
    let mut verdict: Option<String> = None;
    while verdict.is_none() {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left.min(Duration::from_secs(5))) {
            Ok(line) => {
                println!("browser: {line}");
                if line == "RESTART" {
                    demo.stop();
                    // Give the page time to notice and show its banner.
                    std::thread::sleep(Duration::from_secs(3));
                    demo = Demo::start(http_port, zenoh_port, &data_dir, &log);
                    answer(&mut stdin, "RESTARTED");
                } else if line == "PASS" || line.starts_with("FAIL") {
                    verdict = Some(line);
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) if Instant::now() < deadline => {}
            Err(mpsc::RecvTimeoutError::Timeout) => {
                let _ = node.kill();
                let _ = node.wait();
                panic!("the browser walk-through did not finish within {WALK_TIMEOUT:?}");
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    // The script exits right after its verdict; bound the wait anyway.
    let exit_deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        match node.try_wait() {
            Ok(Some(s)) => break Some(s),
            Ok(None) if Instant::now() < exit_deadline => {
                std::thread::sleep(Duration::from_millis(100))
            }
            _ => {
                let _ = node.kill();
                break node.wait().ok();
            }
        }
    };
    drop(demo);
    let verdict = verdict.unwrap_or_else(|| "FAIL the script ended without a verdict".into());
    if verdict == "PASS" && status.is_some_and(|s| s.success()) {
        let _ = std::fs::remove_dir_all(&tmp);
        println!("browser test passed; screenshots in {}", shots.display());
    } else {
        let tail: String = std::fs::read_to_string(&log)
            .unwrap_or_default()
            .lines()
            .rev()
            .take(40)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect::<Vec<_>>()
            .join("\n");
        panic!(
            "browser walk-through failed: {verdict}\n--- last lines of the demo log ({}) ---\n{tail}",
            log.display()
        );
    }
}
