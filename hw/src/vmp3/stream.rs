//! Turns the VMP3's byte stream, cut into arbitrary chunks by the serial driver,
//! into frames: it resynchronises on `$` and counts what it had to drop.
//!
//! Bytes before a `$` are noise (the tail of a frame we joined mid-way, line
//! noise) and are only counted. A started frame that meets another `$`, or that
//! grows past [`FRAME_LEN`] without a `\n`, or that ends with a `\n` but fails
//! [`Vmp3Frame::parse`], is one malformed frame.

use super::frame::{FRAME_LEN, FrameError, Vmp3Frame};

/// Counters kept by a [`FrameDecoder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecoderStats {
    /// Frames that parsed.
    pub frames: u64,
    /// Started frames that were cut short, overlong or failed to parse.
    pub malformed: u64,
    /// Bytes seen outside any frame.
    pub noise_bytes: u64,
}

/// Streaming frame decoder; feed it chunks as they arrive.
#[derive(Debug, Clone, Default)]
pub struct FrameDecoder {
    /// The frame being assembled, `$` first; empty while hunting for `$`.
    buf: Vec<u8>,
    stats: DecoderStats,
    last_error: Option<FrameError>,
}

impl FrameDecoder {
    pub fn new() -> Self {
        Self {
            buf: Vec::with_capacity(FRAME_LEN),
            ..Self::default()
        }
    }

    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Why the most recent malformed frame was rejected.
    pub fn last_error(&self) -> Option<&FrameError> {
        self.last_error.as_ref()
    }

    /// Drops a partial frame (after a reconnect the stream restarts).
    pub fn reset(&mut self) {
        self.buf.clear();
    }

    fn malformed(&mut self, error: FrameError) {
        self.stats.malformed += 1;
        self.last_error = Some(error);
    }

    /// Feeds one chunk, calling `on_frame` for each complete valid frame in order.
    pub fn feed_with(&mut self, chunk: &[u8], mut on_frame: impl FnMut(Vmp3Frame)) {
        for &byte in chunk {
            if byte == b'$' {
                if !self.buf.is_empty() {
                    let len = self.buf.len();
                    self.malformed(FrameError::Length { len });
                    self.buf.clear();
                }
                self.buf.push(byte);
                continue;
            }
            if self.buf.is_empty() {
                self.stats.noise_bytes += 1;
                continue;
            }
            self.buf.push(byte);
            if byte == b'\n' {
                match Vmp3Frame::parse(&self.buf) {
                    Ok(frame) => {
                        self.stats.frames += 1;
                        on_frame(frame);
                    }
                    Err(error) => self.malformed(error),
                }
                self.buf.clear();
            } else if self.buf.len() >= FRAME_LEN {
                // The 61st byte is not '\n': too long; hunt for the next '$'.
                let len = self.buf.len() + 1;
                self.malformed(FrameError::Length { len });
                self.buf.clear();
            }
        }
    }

    /// Feeds one chunk and returns the complete valid frames it finished.
    pub fn feed(&mut self, chunk: &[u8]) -> Vec<Vmp3Frame> {
        let mut out = Vec::new();
        self.feed_with(chunk, |f| out.push(f));
        out
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn frame(coil: u8, ch1: i32) -> Vmp3Frame {
        Vmp3Frame {
            coil,
            channels: [ch1, -ch1, 7],
        }
    }

    fn bytes(f: Vmp3Frame) -> Vec<u8> {
        f.encode().expect("valid frame").to_vec()
    }

    fn cat(parts: &[&[u8]]) -> Vec<u8> {
        parts.concat()
    }

    /// Feeds `stream` in chunks of `chunk` bytes and compares frames and stats.
    fn check(stream: &[u8], chunk: usize, expected: &[Vmp3Frame], stats: DecoderStats) {
        let mut d = FrameDecoder::new();
        let mut got = Vec::new();
        for c in stream.chunks(chunk.max(1)) {
            got.extend(d.feed(c));
        }
        assert_eq!(got, expected, "chunk {chunk}");
        assert_eq!(d.stats(), stats, "chunk {chunk}");
    }

    #[test]
    fn resynchronises_on_dollar_and_counts_malformed_frames() {
        let a = bytes(frame(1, 10));
        let b = bytes(frame(2, -20));
        let c = bytes(frame(3, 30));
        let mut bad_hex = bytes(frame(1, 1));
        bad_hex[15] = b'g';
        let mut too_long = bytes(frame(2, 2));
        too_long.insert(40, b' ');
        let stats = |frames, malformed, noise_bytes| DecoderStats {
            frames,
            malformed,
            noise_bytes,
        };
        for chunk in [1, 2, 7, 60, 61, 1000] {
            let all = [frame(1, 10), frame(2, -20), frame(3, 30)];
            check(&cat(&[&a, &b, &c]), chunk, &all, stats(3, 0, 0));
            // Joined mid-frame: the tail is noise, not a malformed frame.
            check(&cat(&[&a[20..], &b]), chunk, &all[1..2], stats(1, 0, 41));
            // A frame cut short by the next '$'.
            check(&cat(&[&a[..30], &b, &c]), chunk, &all[1..], stats(2, 1, 0));
            check(
                &cat(&[&a, &bad_hex, &c]),
                chunk,
                &[all[0], all[2]],
                stats(2, 1, 0),
            );
            // An overlong frame, then noise until the next '$'.
            check(&cat(&[&too_long, &b]), chunk, &all[1..2], stats(1, 1, 1));
            check(
                &cat(&[b"garbage\n\r", &c]),
                chunk,
                &all[2..],
                stats(1, 0, 9),
            );
            // A short frame ended by '\n'.
            check(&cat(&[b"$1\n", &a]), chunk, &all[..1], stats(1, 1, 0));
        }
    }

    #[test]
    fn reset_drops_a_partial_frame() {
        let a = bytes(frame(1, 10));
        let mut d = FrameDecoder::new();
        assert!(d.feed(&a[..30]).is_empty());
        d.reset();
        assert!(d.feed(&a[30..]).is_empty());
        assert_eq!(d.feed(&a), vec![frame(1, 10)]);
        assert_eq!(d.stats().malformed, 0);
        d.feed(b"$12\n");
        assert_eq!(d.last_error(), Some(&FrameError::Length { len: 4 }));
    }

    proptest! {
        #[test]
        fn any_chunking_gives_the_same_frames(
            values in proptest::collection::vec((1u8..=3, -0xFFFFi32..0xFFFF), 1..20),
            noise in proptest::collection::vec(any::<u8>(), 0..30),
            cuts in proptest::collection::vec(1usize..90, 1..40),
        ) {
            let frames: Vec<Vmp3Frame> = values.iter().map(|&(c, v)| frame(c, v)).collect();
            // Noise without '$' in front of the first frame only.
            let mut stream: Vec<u8> = noise.into_iter().filter(|&b| b != b'$').collect();
            for f in &frames {
                stream.extend(bytes(*f));
            }
            let mut d = FrameDecoder::new();
            let mut got = Vec::new();
            let mut rest = &stream[..];
            for cut in cuts.iter().cycle() {
                if rest.is_empty() {
                    break;
                }
                let (head, tail) = rest.split_at((*cut).min(rest.len()));
                got.extend(d.feed(head));
                rest = tail;
            }
            prop_assert_eq!(got, frames);
        }

        #[test]
        fn random_bytes_never_panic(chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..100), 0..10)) {
            let mut d = FrameDecoder::new();
            for c in &chunks {
                let _ = d.feed(c);
            }
        }
    }
}
