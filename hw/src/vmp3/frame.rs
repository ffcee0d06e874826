//! One Vallon VMP3 serial frame: its parser and an encoder for test harnesses and
//! the simulator-fed pseudo-terminal.
//!
//! A frame runs from `$` to `\n` and is [`FRAME_LEN`] (61) bytes including both.
//! Byte 7 is the coil number as an ASCII digit `1`..`3`. Each of the three channels
//! is a sign (`+` or `-`) at byte 13, 22 or 31 followed by six uppercase hex digits:
//! a signed magnitude, so `-00000A` is -10. The other bytes are not documented:
//! the parser ignores them, and the encoder fills them with a readable but
//! invented layout (`$VMP3,C1,CH1=+00ABCD, -000123, +000456, ...\r\n`).

use thiserror::Error;

/// Length of a frame, `$` and `\n` included.
pub const FRAME_LEN: usize = 61;
/// Index of the coil digit.
pub const COIL_INDEX: usize = 7;
/// Index of each channel's sign; its six hex digits follow.
pub const SIGN_INDEX: [usize; 3] = [13, 22, 31];
/// Hex digits per channel.
pub const HEX_DIGITS: usize = 6;
/// Largest channel magnitude six hex digits hold.
pub const MAX_MAGNITUDE: u32 = 0xFF_FFFF;

/// One decoded frame: a coil and its three channel counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Vmp3Frame {
    /// Coil number as on the wire, 1..=3.
    pub coil: u8,
    /// Channels 1, 2, 3 as signed counts (|value| <= [`MAX_MAGNITUDE`]).
    pub channels: [i32; 3],
}

/// Why a byte string is not a valid frame.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    #[error("frame is {len} bytes, expected {FRAME_LEN}")]
    Length { len: usize },
    #[error("frame starts with {byte:#04x}, expected '$'")]
    Start { byte: u8 },
    #[error("frame ends with {byte:#04x}, expected '\\n'")]
    End { byte: u8 },
    #[error("coil byte {byte:#04x} at index {COIL_INDEX} is not '1'..'3'")]
    Coil { byte: u8 },
    #[error("channel {channel} sign byte {byte:#04x} is not '+' or '-'")]
    Sign { channel: usize, byte: u8 },
    #[error("channel {channel} byte {byte:#04x} at index {index} is not an uppercase hex digit")]
    Hex {
        channel: usize,
        index: usize,
        byte: u8,
    },
}

/// Why a frame cannot be encoded.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error("coil {coil} is not 1..=3")]
    Coil { coil: u8 },
    #[error("channel {channel} value {value} does not fit six hex digits")]
    Range { channel: usize, value: i32 },
}

fn hex_value(byte: u8) -> Option<u32> {
    match byte {
        b'0'..=b'9' => Some(u32::from(byte - b'0')),
        b'A'..=b'F' => Some(u32::from(byte - b'A') + 10),
        _ => None,
    }
}

impl Vmp3Frame {
    /// Parses one complete frame, `$` through `\n`.
    pub fn parse(frame: &[u8]) -> Result<Self, FrameError> {
        if frame.len() != FRAME_LEN {
            return Err(FrameError::Length { len: frame.len() });
        }
        if frame[0] != b'$' {
            return Err(FrameError::Start { byte: frame[0] });
        }
        if frame[FRAME_LEN - 1] != b'\n' {
            return Err(FrameError::End {
                byte: frame[FRAME_LEN - 1],
            });
        }
        let coil = match frame[COIL_INDEX] {
            byte @ b'1'..=b'3' => byte - b'0',
            byte => return Err(FrameError::Coil { byte }),
        };
        let mut channels = [0i32; 3];
        for (channel, (&sign_at, value)) in SIGN_INDEX.iter().zip(&mut channels).enumerate() {
            let negative = match frame[sign_at] {
                b'+' => false,
                b'-' => true,
                byte => {
                    return Err(FrameError::Sign {
                        channel: channel + 1,
                        byte,
                    });
                }
            };
            let mut magnitude: u32 = 0;
            let digits = &frame[sign_at + 1..=sign_at + HEX_DIGITS];
            for (index, &byte) in (sign_at + 1..).zip(digits) {
                let digit = hex_value(byte).ok_or(FrameError::Hex {
                    channel: channel + 1,
                    index,
                    byte,
                })?;
                magnitude = magnitude << 4 | digit;
            }
            // Six hex digits are at most 0xFFFFFF, well inside i32.
            let magnitude = i32::try_from(magnitude).unwrap_or(i32::MAX);
            *value = if negative { -magnitude } else { magnitude };
        }
        Ok(Self { coil, channels })
    }

    /// Zero-based coil index in the order of `demine_common::geometry::COIL_IDS`
    /// (left, middle, right), assuming the VMP3 numbers its coils left to right.
    pub fn coil_index(&self) -> u8 {
        self.coil.saturating_sub(1)
    }

    /// The frame's bytes, with the undocumented positions filled plausibly.
    pub fn encode(&self) -> Result<[u8; FRAME_LEN], EncodeError> {
        if !(1..=3).contains(&self.coil) {
            return Err(EncodeError::Coil { coil: self.coil });
        }
        let mut out = [b' '; FRAME_LEN];
        out[..COIL_INDEX].copy_from_slice(b"$VMP3,C");
        out[COIL_INDEX] = b'0' + self.coil;
        out[COIL_INDEX + 1..SIGN_INDEX[0]].copy_from_slice(b",CH1=");
        for (channel, (&sign_at, &value)) in SIGN_INDEX.iter().zip(&self.channels).enumerate() {
            let magnitude = value.unsigned_abs();
            if magnitude > MAX_MAGNITUDE {
                return Err(EncodeError::Range {
                    channel: channel + 1,
                    value,
                });
            }
            out[sign_at] = if value < 0 { b'-' } else { b'+' };
            for (k, slot) in out[sign_at + 1..=sign_at + HEX_DIGITS]
                .iter_mut()
                .enumerate()
            {
                let nibble = (magnitude >> (4 * (HEX_DIGITS - 1 - k))) & 0xF;
                *slot = b"0123456789ABCDEF"[nibble as usize];
            }
            out[sign_at + HEX_DIGITS + 1] = b',';
        }
        out[FRAME_LEN - 2] = b'\r';
        out[FRAME_LEN - 1] = b'\n';
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_with(edits: &[(usize, u8)]) -> Vec<u8> {
        let mut f = Vmp3Frame {
            coil: 2,
            channels: [0x00ABCD, -0x123, 0x456],
        }
        .encode()
        .expect("valid frame")
        .to_vec();
        for &(i, b) in edits {
            f[i] = b;
        }
        f
    }

    #[test]
    fn parses_valid_and_rejects_malformed_frames() {
        fn check(bytes: &[u8], expected: Result<Vmp3Frame, FrameError>) {
            assert_eq!(
                Vmp3Frame::parse(bytes),
                expected,
                "{:?}",
                String::from_utf8_lossy(bytes)
            );
        }
        let ok = Vmp3Frame {
            coil: 2,
            channels: [0x00ABCD, -0x123, 0x456],
        };
        check(&frame_with(&[]), Ok(ok));
        // Undocumented bytes are ignored.
        check(&frame_with(&[(1, b'#'), (40, b'x'), (59, b'Q')]), Ok(ok));
        check(
            &frame_with(&[
                (14, b'F'),
                (15, b'F'),
                (16, b'F'),
                (17, b'F'),
                (18, b'F'),
                (19, b'F'),
            ]),
            Ok(Vmp3Frame {
                channels: [0xFF_FFFF, -0x123, 0x456],
                ..ok
            }),
        );
        check(
            &frame_with(&[(22, b'-'), (28, b'0'), (27, b'0'), (26, b'0')]),
            Ok(Vmp3Frame {
                channels: [0x00ABCD, 0, 0x456],
                ..ok
            }),
        );
        check(&frame_with(&[])[..60], Err(FrameError::Length { len: 60 }));
        check(&[b'$'; 62], Err(FrameError::Length { len: 62 }));
        check(
            &frame_with(&[(0, b'#')]),
            Err(FrameError::Start { byte: b'#' }),
        );
        check(
            &frame_with(&[(60, b'\r')]),
            Err(FrameError::End { byte: b'\r' }),
        );
        check(
            &frame_with(&[(7, b'4')]),
            Err(FrameError::Coil { byte: b'4' }),
        );
        check(
            &frame_with(&[(7, b'0')]),
            Err(FrameError::Coil { byte: b'0' }),
        );
        check(
            &frame_with(&[(13, b' ')]),
            Err(FrameError::Sign {
                channel: 1,
                byte: b' ',
            }),
        );
        check(
            &frame_with(&[(31, b'0')]),
            Err(FrameError::Sign {
                channel: 3,
                byte: b'0',
            }),
        );
        check(
            &frame_with(&[(19, b'a')]),
            Err(FrameError::Hex {
                channel: 1,
                index: 19,
                byte: b'a',
            }),
        );
        check(
            &frame_with(&[(23, b'G')]),
            Err(FrameError::Hex {
                channel: 2,
                index: 23,
                byte: b'G',
            }),
        );
        check(
            &frame_with(&[(37, b' ')]),
            Err(FrameError::Hex {
                channel: 3,
                index: 37,
                byte: b' ',
            }),
        );
    }

    #[test]
    fn encoder_lays_out_the_documented_positions() {
        fn check(frame: Vmp3Frame, expected: Result<&str, EncodeError>) {
            let got = frame.encode();
            match expected {
                Ok(text) => {
                    let bytes = got.expect("encodes");
                    assert_eq!(std::str::from_utf8(&bytes).expect("ascii"), text);
                    assert_eq!(Vmp3Frame::parse(&bytes), Ok(frame));
                }
                Err(e) => assert_eq!(got, Err(e)),
            }
        }
        check(
            Vmp3Frame {
                coil: 1,
                channels: [0x00ABCD, -0x123, 0x456],
            },
            Ok("$VMP3,C1,CH1=+00ABCD, -000123, +000456,                    \r\n"),
        );
        check(
            Vmp3Frame {
                coil: 3,
                channels: [0, -1, 0xFF_FFFF],
            },
            Ok("$VMP3,C3,CH1=+000000, -000001, +FFFFFF,                    \r\n"),
        );
        check(
            Vmp3Frame {
                coil: 0,
                channels: [0; 3],
            },
            Err(EncodeError::Coil { coil: 0 }),
        );
        check(
            Vmp3Frame {
                coil: 2,
                channels: [0, 0x100_0000, 0],
            },
            Err(EncodeError::Range {
                channel: 2,
                value: 0x100_0000,
            }),
        );
        check(
            Vmp3Frame {
                coil: 2,
                channels: [i32::MIN, 0, 0],
            },
            Err(EncodeError::Range {
                channel: 1,
                value: i32::MIN,
            }),
        );
    }

    proptest::proptest! {
        #[test]
        fn encode_parse_round_trips(coil in 1u8..=3, channels in proptest::array::uniform3(-0xFF_FFFFi32..=0xFF_FFFF)) {
            let frame = Vmp3Frame { coil, channels };
            let bytes = frame.encode().expect("in range");
            proptest::prop_assert_eq!(Vmp3Frame::parse(&bytes), Ok(frame));
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..80)) {
            let _ = Vmp3Frame::parse(&bytes);
        }
    }
}
