//! End-to-end tests of the serial reader over pseudo-terminals: frames written to
//! the master come out as samples from the reader, which opened the slave by path.

use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::OwnedFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;

use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};

use super::*;
use crate::vmp3::Vmp3Frame;

const STEP: Duration = Duration::from_secs(10);

/// A pseudo-terminal pair in raw mode; dropping it makes the device vanish.
struct Pty {
    master: File,
    _slave: OwnedFd,
    slave_path: PathBuf,
}

fn pty() -> Pty {
    let pair = openpty(None, None).expect("openpty");
    let mut t = tcgetattr(&pair.slave).expect("tcgetattr");
    cfmakeraw(&mut t);
    tcsetattr(&pair.slave, SetArg::TCSANOW, &t).expect("tcsetattr");
    let slave_path = nix::unistd::ttyname(&pair.slave).expect("ttyname");
    Pty {
        master: File::from(pair.master),
        _slave: pair.slave,
        slave_path,
    }
}

/// A fresh directory for the device symlink, unique per test.
fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("demine-hw-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn point_link(link: &Path, target: &Path) {
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(target, link).expect("symlink");
}

/// A clock the test sets by hand, stored as f64 bits.
fn manual_clock() -> (Arc<AtomicU64>, Clock) {
    let now = Arc::new(AtomicU64::new(0f64.to_bits()));
    let read = now.clone();
    (
        now,
        Arc::new(move || f64::from_bits(read.load(Ordering::Relaxed))),
    )
}

fn set_clock(now: &AtomicU64, secs: f64) {
    now.store(secs.to_bits(), Ordering::Relaxed);
}

fn config(port: &Path) -> Vmp3Config {
    Vmp3Config {
        port: port.to_string_lossy().into_owned(),
        reconnect_initial_ms: 10,
        reconnect_max_ms: 50,
        silence_timeout_ms: 30_000,
        tare_command: b"TARE!\r\n".to_vec(),
        ..Vmp3Config::default()
    }
}

async fn wait_for(what: &str, mut cond: impl FnMut() -> bool) {
    let waited = tokio::time::timeout(STEP, async {
        while !cond() {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await;
    assert!(waited.is_ok(), "timed out waiting for {what}");
}

async fn next_sample(rx: &mut mpsc::Receiver<Vmp3Sample>) -> Vmp3Sample {
    tokio::time::timeout(STEP, rx.recv())
        .await
        .expect("sample in time")
        .expect("reader alive")
}

fn write_frames(master: &mut File, frames: &[Vmp3Frame]) {
    for f in frames {
        master
            .write_all(&f.encode().expect("valid frame"))
            .expect("write to master");
    }
    master.flush().expect("flush master");
}

/// Reads exactly `n` bytes from the master on a blocking thread.
async fn read_master(master: &File, n: usize) -> Vec<u8> {
    let mut master = master.try_clone().expect("clone master");
    let read = tokio::task::spawn_blocking(move || {
        let mut buf = vec![0u8; n];
        master.read_exact(&mut buf).map(|()| buf)
    });
    tokio::time::timeout(STEP, read)
        .await
        .expect("master read in time")
        .expect("join")
        .expect("read master")
}

#[tokio::test]
async fn reads_frames_from_a_pty_tares_and_reconnects() {
    let dir = scratch_dir("reader");
    let link = dir.join("vmp3");
    let (now, clock) = manual_clock();
    // The device does not exist yet: the reader must keep retrying.
    let (handle, mut rx) = spawn_reader(config(&link), clock);
    tokio::time::sleep(Duration::from_millis(60)).await;
    assert_eq!(handle.stats().connects, 0);
    assert!(matches!(
        handle.tare().await,
        Err(Vmp3Error::NotConnected { .. })
    ));

    let mut first = pty();
    point_link(&link, &first.slave_path);
    wait_for("first connect", || handle.stats().connects == 1).await;

    set_clock(&now, 10.0);
    let frames = [
        Vmp3Frame {
            coil: 1,
            channels: [1, -2, 3],
        },
        Vmp3Frame {
            coil: 2,
            channels: [0x10, 0, -0xFF_FFFF],
        },
        Vmp3Frame {
            coil: 3,
            channels: [-7, 8, 9],
        },
    ];
    write_frames(&mut first.master, &frames);
    for f in &frames {
        let s = next_sample(&mut rx).await;
        assert_eq!((s.coil, s.channels, s.stamp_s), (f.coil, f.channels, 10.0));
    }

    handle.tare().await.expect("tare while connected");
    assert_eq!(read_master(&first.master, 7).await, b"TARE!\r\n");

    // The device vanishes; a new one appears behind the same path.
    std::fs::remove_file(&link).expect("unlink");
    drop(first);
    wait_for("disconnect", || handle.stats().disconnects == 1).await;
    let mut second = pty();
    point_link(&link, &second.slave_path);
    wait_for("reconnect", || handle.stats().connects == 2).await;

    set_clock(&now, 20.0);
    let mut bad = Vmp3Frame {
        coil: 1,
        channels: [5, 5, 5],
    }
    .encode()
    .expect("valid")
    .to_vec();
    bad[14] = b'z';
    second
        .master
        .write_all(b"tail of an old frame\n")
        .expect("write noise");
    second.master.write_all(&bad).expect("write bad frame");
    write_frames(&mut second.master, &frames[2..]);
    let s = next_sample(&mut rx).await;
    assert_eq!((s.coil, s.channels, s.stamp_s), (3, [-7, 8, 9], 20.0));
    let stats = handle.stats();
    assert_eq!(
        (stats.frames, stats.malformed, stats.noise_bytes),
        (4, 1, 21)
    );

    handle.shutdown().await;
    assert!(
        rx.recv().await.is_none(),
        "sample channel closes on shutdown"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn silence_forces_a_reopen_and_dropping_the_receiver_stops_the_task() {
    let p = pty();
    let (_now, clock) = manual_clock();
    let cfg = Vmp3Config {
        silence_timeout_ms: 50,
        ..config(&p.slave_path)
    };
    let (handle, rx) = spawn_reader(cfg, clock);
    wait_for("a reopen after silence", || handle.stats().connects >= 2).await;
    assert!(handle.stats().disconnects >= 1);
    drop(rx);
    handle.shutdown().await;
}

#[tokio::test]
async fn tare_on_connect_sends_the_command_first() {
    let p = pty();
    let (_now, clock) = manual_clock();
    let cfg = Vmp3Config {
        tare_on_connect: true,
        tare_command: vec![2, b'Z', 3],
        ..config(&p.slave_path)
    };
    let (handle, mut rx) = spawn_reader(cfg, clock);
    assert_eq!(read_master(&p.master, 3).await, [2, b'Z', 3]);
    let mut master = p.master.try_clone().expect("clone master");
    write_frames(
        &mut master,
        &[Vmp3Frame {
            coil: 2,
            channels: [4, 5, 6],
        }],
    );
    let s = next_sample(&mut rx).await;
    assert_eq!((s.coil_index(), s.channels), (1, [4, 5, 6]));
    handle.shutdown().await;
}
