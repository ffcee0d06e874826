//! Helpers shared by the end-to-end tests: free loopback ports, temp folders,
//! bounded waits.

#![allow(dead_code)]

pub mod base;
pub mod faults;

use std::net::{SocketAddr, TcpListener};
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

/// A loopback port that was free a moment ago.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

pub fn free_addr() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], free_port()))
}

/// A fresh folder under the system temp dir, in `demine-tests/{pid}/`. A test run
/// keeps its folders (a failed test's store stays there to be looked at); the first
/// call in a run removes the folders of earlier runs whose process has ended, so the
/// temp dir does not fill up run after run.
pub fn temp_dir(tag: &str) -> PathBuf {
    static SWEPT: std::sync::Once = std::sync::Once::new();
    let root = std::env::temp_dir().join("demine-tests");
    SWEPT.call_once(|| remove_ended_runs(&root));
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let dir = root
        .join(std::process::id().to_string())
        .join(format!("{tag}-{nanos}"));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Removes `root/{pid}` for every pid no longer running (where `/proc` tells).
fn remove_ended_runs(root: &std::path::Path) {
    let proc_fs = std::path::Path::new("/proc/self");
    let Ok(entries) = std::fs::read_dir(root) else {
        return;
    };
    if !proc_fs.exists() {
        return;
    }
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(|n| n.parse::<u32>().ok()) else {
            continue;
        };
        if pid != std::process::id() && !std::path::Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// Polls `f` until it returns Some, or panics after `timeout`.
pub async fn wait_for<T, F, Fut>(what: &str, timeout: Duration, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// A zenoh client session connected to a loopback router port.
pub async fn client(port: u16) -> zenoh::Session {
    let settings = demine_link::ZenohSettings {
        mode: Some("client".into()),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..Default::default()
    };
    tokio::time::timeout(Duration::from_secs(20), demine_link::open(&settings))
        .await
        .expect("zenoh open in time")
        .expect("zenoh client session")
}

/// A plain HTTP GET on loopback, returning (status, body).
pub async fn http_get(addr: SocketAddr, path: &str) -> (u16, String) {
    http(addr, "GET", path, None, None).await
}

/// A tiny HTTP/1.1 client for loopback tests: method, path, optional JSON body
/// and cookie. Returns (status, body); the Set-Cookie value is appended to the
/// body after a NUL when present.
pub async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<&str>,
    cookie: Option<&str>,
) -> (u16, String) {
    let r = request(addr, method, path, Some("application/json"), body, cookie).await;
    match r.set_cookie {
        Some(c) => (r.status, format!("{}\0{c}", r.body)),
        None => (r.status, r.body),
    }
}

/// What [`request`] got back.
#[derive(Debug)]
pub struct Reply {
    pub status: u16,
    pub content_type: String,
    pub body: String,
    pub set_cookie: Option<String>,
}

/// One HTTP/1.1 request on loopback with an optional Content-Type.
pub async fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    content_type: Option<&str>,
    body: Option<&str>,
    cookie: Option<&str>,
) -> Reply {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let fut = async {
        let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
        let body = body.unwrap_or("");
        let cookie_line = cookie
            .map(|c| format!("Cookie: {c}\r\n"))
            .unwrap_or_default();
        let type_line = content_type
            .map(|c| format!("Content-Type: {c}\r\n"))
            .unwrap_or_default();
        let req = format!(
            "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{type_line}{cookie_line}Content-Length: {}\r\n\r\n{body}",
            body.len()
        );
        s.write_all(req.as_bytes()).await.expect("write");
        let mut buf = Vec::new();
        s.read_to_end(&mut buf).await.expect("read");
        let text = String::from_utf8_lossy(&buf).to_string();
        let status: u16 = text
            .split_whitespace()
            .nth(1)
            .and_then(|c| c.parse().ok())
            .unwrap_or(0);
        let (head, rest) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
        let header = |name: &str| {
            head.lines()
                .find(|l| l.to_ascii_lowercase().starts_with(name))
                .and_then(|l| l.split_once(':'))
                .map(|x| x.1.trim().to_string())
        };
        let set_cookie =
            header("set-cookie:").map(|v| v.split(';').next().unwrap_or("").to_string());
        let content_type = header("content-type:").unwrap_or_default();
        let body = if head
            .to_ascii_lowercase()
            .contains("transfer-encoding: chunked")
        {
            dechunk(rest)
        } else {
            rest.to_string()
        };
        Reply {
            status,
            content_type,
            body,
            set_cookie,
        }
    };
    tokio::time::timeout(Duration::from_secs(20), fut)
        .await
        .expect("HTTP request in time")
}

fn dechunk(s: &str) -> String {
    let mut out = String::new();
    let mut rest = s;
    while let Some((len, tail)) = rest.split_once("\r\n") {
        let Ok(n) = usize::from_str_radix(len.trim(), 16) else {
            break;
        };
        if n == 0 || tail.len() < n {
            break;
        }
        out.push_str(&tail[..n]);
        rest = tail[n..].trim_start_matches("\r\n");
    }
    out
}

/// A Python venv under the target dir named `name`, with `packages` installed
/// by pip once (a `.ready` file marks it done); returns its interpreter.
pub fn python_venv(name: &str, packages: &[&str]) -> PathBuf {
    let target = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("target")
        .join(name);
    let py = target.join("bin").join("python");
    let ready = target.join(".ready");
    if !ready.exists() {
        let ok = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&target)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        assert!(
            ok,
            "python3 -m venv failed: python3 with venv is needed for this test"
        );
        let ok = Command::new(&py)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
            ])
            .args(packages)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        assert!(
            ok,
            "pip install {} failed (PyPI must be reachable)",
            packages.join(" ")
        );
        std::fs::write(&ready, "ok").expect("mark venv ready");
    }
    py
}
