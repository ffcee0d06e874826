//! The async VMP3 serial reader: opens any device path (USB adapter or
//! pseudo-terminal) at the configured baud rate, turns bytes into per-coil
//! samples stamped on arrival with an injected clock, and reopens the device
//! with exponential backoff whenever it vanishes or goes silent.
//!
//! The task owns the port; callers talk to it through a [`Vmp3Handle`] (tare,
//! statistics, shutdown) and receive samples on an mpsc channel. The task ends
//! when asked to, when the handle is dropped, or when the sample receiver is.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use tokio_serial::{SerialPortBuilderExt, SerialStream};
use tracing::{Instrument, debug, info, warn};

use super::Vmp3Config;
use super::stream::FrameDecoder;

/// Longest time a tare write may take before the link counts as lost.
const TARE_WRITE_TIMEOUT: Duration = Duration::from_secs(1);

/// Time source for sample stamps, in seconds on whatever timeline the caller
/// uses (wall clock on the robot, simulated time in tests and replay).
pub type Clock = Arc<dyn Fn() -> f64 + Send + Sync>;

/// One coil's three channels, stamped when its bytes arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vmp3Sample {
    /// Clock reading when the read that completed the frame returned (s).
    pub stamp_s: f64,
    /// Coil number as on the wire, 1..=3 (`coil - 1` indexes L, M, R).
    pub coil: u8,
    /// Channels 1, 2, 3; only channel 3 responds monotonically to distance.
    pub channels: [i32; 3],
}

impl Vmp3Sample {
    /// Zero-based coil index in the order of `demine_common::geometry::COIL_IDS`
    /// (left, middle, right), assuming the VMP3 numbers its coils left to right.
    pub fn coil_index(&self) -> u8 {
        self.coil.saturating_sub(1)
    }
}

/// Why the link to the detector failed; the reader logs these and reconnects.
#[derive(Debug, Error)]
pub enum Vmp3Error {
    #[error("opening VMP3 port {port} at {baud} baud")]
    Open {
        port: String,
        baud: u32,
        #[source]
        source: tokio_serial::Error,
    },
    #[error("reading VMP3 port {port}")]
    Read {
        port: String,
        #[source]
        source: std::io::Error,
    },
    #[error("writing the tare command to VMP3 port {port}")]
    Write {
        port: String,
        #[source]
        source: std::io::Error,
    },
    #[error("VMP3 port {port} closed (end of file)")]
    Closed { port: String },
    #[error("VMP3 port {port} silent for {silence_ms} ms")]
    Silent { port: String, silence_ms: u64 },
    #[error("VMP3 port {port} is not connected")]
    NotConnected { port: String },
    #[error("the VMP3 reader task has stopped")]
    Stopped,
}

/// Counters shared between the reader task and its handle.
#[derive(Debug, Default)]
pub struct Vmp3Stats {
    frames: AtomicU64,
    malformed: AtomicU64,
    noise_bytes: AtomicU64,
    connects: AtomicU64,
    disconnects: AtomicU64,
    dropped_samples: AtomicU64,
}

/// A copy of the reader's counters at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Vmp3StatsSnapshot {
    pub frames: u64,
    pub malformed: u64,
    pub noise_bytes: u64,
    pub connects: u64,
    pub disconnects: u64,
    /// Samples lost because the receiver did not keep up.
    pub dropped_samples: u64,
}

impl Vmp3Stats {
    pub fn snapshot(&self) -> Vmp3StatsSnapshot {
        Vmp3StatsSnapshot {
            frames: self.frames.load(Ordering::Relaxed),
            malformed: self.malformed.load(Ordering::Relaxed),
            noise_bytes: self.noise_bytes.load(Ordering::Relaxed),
            connects: self.connects.load(Ordering::Relaxed),
            disconnects: self.disconnects.load(Ordering::Relaxed),
            dropped_samples: self.dropped_samples.load(Ordering::Relaxed),
        }
    }

    fn record_decoder(&self, d: &FrameDecoder) {
        let s = d.stats();
        self.frames.store(s.frames, Ordering::Relaxed);
        self.malformed.store(s.malformed, Ordering::Relaxed);
        self.noise_bytes.store(s.noise_bytes, Ordering::Relaxed);
    }
}

enum Command {
    Tare(oneshot::Sender<Result<(), Vmp3Error>>),
    Shutdown,
}

/// Controls a running reader task.
#[derive(Debug)]
pub struct Vmp3Handle {
    commands: mpsc::Sender<Command>,
    stats: Arc<Vmp3Stats>,
    task: JoinHandle<()>,
}

impl std::fmt::Debug for Command {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Command::Tare(_) => "Tare",
            Command::Shutdown => "Shutdown",
        })
    }
}

impl Vmp3Handle {
    /// Sends the configured tare command now; fails if the port is not open.
    pub async fn tare(&self) -> Result<(), Vmp3Error> {
        let (reply, answer) = oneshot::channel();
        self.commands
            .send(Command::Tare(reply))
            .await
            .map_err(|_| Vmp3Error::Stopped)?;
        answer.await.map_err(|_| Vmp3Error::Stopped)?
    }

    pub fn stats(&self) -> Vmp3StatsSnapshot {
        self.stats.snapshot()
    }

    /// Asks the task to close the port and waits for it to end.
    pub async fn shutdown(self) {
        // A send error means the task has already ended.
        let _ = self.commands.send(Command::Shutdown).await;
        if let Err(e) = self.task.await {
            warn!(error = %e, "VMP3 reader task ended abnormally");
        }
    }
}

/// Starts the reader on the current tokio runtime.
pub fn spawn_reader(config: Vmp3Config, clock: Clock) -> (Vmp3Handle, mpsc::Receiver<Vmp3Sample>) {
    let (samples_tx, samples_rx) = mpsc::channel(config.channel_capacity.max(1));
    let (commands_tx, commands_rx) = mpsc::channel(8);
    let stats = Arc::new(Vmp3Stats::default());
    let span = tracing::info_span!("vmp3", port = %config.port);
    let reader = Reader {
        config,
        clock,
        samples: samples_tx,
        commands: commands_rx,
        stats: stats.clone(),
    };
    let task = tokio::spawn(reader.run().instrument(span));
    (
        Vmp3Handle {
            commands: commands_tx,
            stats,
            task,
        },
        samples_rx,
    )
}

struct Reader {
    config: Vmp3Config,
    clock: Clock,
    samples: mpsc::Sender<Vmp3Sample>,
    commands: mpsc::Receiver<Command>,
    stats: Arc<Vmp3Stats>,
}

/// How a connected session ended.
enum SessionEnd {
    Stop,
    Lost(Vmp3Error),
}

impl Reader {
    fn open(&self) -> Result<SerialStream, Vmp3Error> {
        tokio_serial::new(&self.config.port, self.config.baud)
            .open_native_async()
            .map_err(|source| Vmp3Error::Open {
                port: self.config.port.clone(),
                baud: self.config.baud,
                source,
            })
    }

    async fn run(mut self) {
        let mut decoder = FrameDecoder::new();
        let mut backoff = self.config.reconnect_initial();
        loop {
            match self.open() {
                Ok(port) => {
                    self.stats.connects.fetch_add(1, Ordering::Relaxed);
                    info!(baud = self.config.baud, "VMP3 connected");
                    backoff = self.config.reconnect_initial();
                    decoder.reset();
                    match self.session(port, &mut decoder).await {
                        SessionEnd::Stop => return,
                        SessionEnd::Lost(e) => {
                            self.stats.disconnects.fetch_add(1, Ordering::Relaxed);
                            warn!(error = %e, source = ?std::error::Error::source(&e), "VMP3 link lost; reconnecting");
                        }
                    }
                }
                Err(e) => {
                    debug!(error = %e, source = ?std::error::Error::source(&e), retry_ms = backoff.as_millis() as u64, "VMP3 not available")
                }
            }
            if self.wait(backoff).await {
                return;
            }
            backoff = (backoff * 2).min(self.config.reconnect_max());
        }
    }

    /// Waits out the backoff while answering commands; true means stop.
    async fn wait(&mut self, backoff: Duration) -> bool {
        let sleep = tokio::time::sleep(backoff);
        tokio::pin!(sleep);
        loop {
            tokio::select! {
                () = &mut sleep => return self.samples.is_closed(),
                cmd = self.commands.recv() => match cmd {
                    None | Some(Command::Shutdown) => return true,
                    Some(Command::Tare(reply)) => {
                        // The caller may have given up waiting; nothing to do then.
                        let _ = reply.send(Err(Vmp3Error::NotConnected { port: self.config.port.clone() }));
                    }
                },
            }
        }
    }

    async fn write_tare(&self, port: &mut SerialStream) -> Result<(), Vmp3Error> {
        let write = async {
            port.write_all(&self.config.tare_command).await?;
            port.flush().await
        };
        // A wedged adapter must not stall the reader forever.
        let bounded = tokio::time::timeout(TARE_WRITE_TIMEOUT, write).await;
        bounded
            .unwrap_or_else(|_| Err(std::io::Error::from(std::io::ErrorKind::TimedOut)))
            .map_err(|source| Vmp3Error::Write {
                port: self.config.port.clone(),
                source,
            })
    }

    async fn session(&mut self, mut port: SerialStream, decoder: &mut FrameDecoder) -> SessionEnd {
        if self.config.tare_on_connect {
            if let Err(e) = self.write_tare(&mut port).await {
                return SessionEnd::Lost(e);
            }
        }
        let silence = self.config.silence_timeout();
        let mut buf = [0u8; 512];
        loop {
            tokio::select! {
                read = tokio::time::timeout(silence, port.read(&mut buf)) => {
                    let n = match read {
                        Err(_) => {
                            let silence_ms = u64::try_from(silence.as_millis()).unwrap_or(u64::MAX);
                            return SessionEnd::Lost(Vmp3Error::Silent { port: self.config.port.clone(), silence_ms });
                        }
                        Ok(Ok(0)) => return SessionEnd::Lost(Vmp3Error::Closed { port: self.config.port.clone() }),
                        Ok(Ok(n)) => n,
                        Ok(Err(source)) => return SessionEnd::Lost(Vmp3Error::Read { port: self.config.port.clone(), source }),
                    };
                    let stamp_s = (self.clock)();
                    let mut closed = false;
                    decoder.feed_with(&buf[..n], |f| {
                        let sample = Vmp3Sample { stamp_s, coil: f.coil, channels: f.channels };
                        match self.samples.try_send(sample) {
                            Ok(()) => {}
                            Err(mpsc::error::TrySendError::Full(_)) => {
                                self.stats.dropped_samples.fetch_add(1, Ordering::Relaxed);
                            }
                            Err(mpsc::error::TrySendError::Closed(_)) => closed = true,
                        }
                    });
                    self.stats.record_decoder(decoder);
                    if closed {
                        return SessionEnd::Stop;
                    }
                }
                cmd = self.commands.recv() => match cmd {
                    None | Some(Command::Shutdown) => return SessionEnd::Stop,
                    Some(Command::Tare(reply)) => {
                        let result = self.write_tare(&mut port).await;
                        // A failed write means the device is gone: reconnect too.
                        let lost = match &result {
                            Err(Vmp3Error::Write { source, .. }) => Some(Vmp3Error::Write {
                                port: self.config.port.clone(),
                                source: std::io::Error::new(source.kind(), source.to_string()),
                            }),
                            _ => None,
                        };
                        // The caller may have given up waiting; nothing to do then.
                        let _ = reply.send(result);
                        if let Some(e) = lost {
                            return SessionEnd::Lost(e);
                        }
                    }
                },
            }
        }
    }
}

#[cfg(test)]
mod tests;
