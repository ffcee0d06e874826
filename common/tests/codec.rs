//! Wire-protocol tests: golden byte vectors, round trips and hostile input.

use demine_common::geometry::Pose2;
use demine_common::protocol::*;
use proptest::prelude::*;

fn sample_alarm() -> Message {
    Message::Alarm(Alarm {
        robot_id: "r1".into(),
        alarm_id: 7,
        x_m: 1.5,
        y_m: -2.25,
        strength: 850.0,
        t_s: 12.5,
        part_of: None,
    })
}

fn sample_command() -> Message {
    Message::Command(Command {
        cmd_id: 3,
        base_id: "tent".into(),
        issued_by: "operator".into(),
        action: CommandAction::Decision {
            alarm_id: 7,
            decision: Decision::Avoid,
        },
    })
}

fn sample_batch() -> Message {
    Message::DetectorBatch(DetectorBatch {
        robot_id: "r1".into(),
        samples: vec![DetectorSample {
            t_s: 0.5,
            seq: 0,
            coil: 1,
            x_m: 1.0,
            y_m: 2.0,
            h_m: 0.1,
            ch: [-155981, -129075, -98482],
            ground_m: None,
        }],
    })
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Golden vectors: these bytes are the protocol. If this test fails you changed
/// the wire format: bump PROTOCOL_VERSION and regenerate deliberately.
#[test]
fn golden_vectors_are_stable() {
    let cases = [
        (
            sample_alarm(),
            "a3617601647479706565616c61726d64626f6479a66872",
        ),
        (
            sample_command(),
            "a3617601647479706567636f6d6d616e6464626f6479",
        ),
        (
            sample_batch(),
            "a361760164747970656e6465746563746f725f626174636864626f6479",
        ),
    ];
    for (msg, prefix) in cases {
        let bytes = encode(&msg);
        let h = hex(&bytes);
        assert!(h.starts_with(prefix), "{} encodes as {h}", msg.kind());
    }
    // The full alarm vector, byte for byte.
    assert_eq!(
        hex(&encode(&sample_alarm())),
        concat!(
            "a3617601647479706565616c61726d64626f6479a6",
            "68726f626f745f6964627231", // "robot_id": "r1"
            "68616c61726d5f696407",     // "alarm_id": 7
            "63785f6df93e00",           // "x_m": 1.5 (half float)
            "63795f6df9c080",           // "y_m": -2.25 (half float)
            "68737472656e677468f962a4", // "strength": 850.0 (half float)
            "63745f73f94a40"            // "t_s": 12.5 (half float)
        )
    );
}

#[test]
fn golden_bytes_decode() {
    let bytes: Vec<u8> = (0..GOLDEN_ALARM.len() / 2)
        .map(|i| u8::from_str_radix(&GOLDEN_ALARM[2 * i..2 * i + 2], 16).expect("hex"))
        .collect();
    assert_eq!(decode(&bytes), Ok(sample_alarm()));
}

const GOLDEN_ALARM: &str = "a3617601647479706565616c61726d64626f6479a668726f626f745f6964627231\
68616c61726d5f69640763785f6df93e0063795f6df9c08068737472656e677468f962a463745f73f94a40";

#[test]
fn wrong_version_is_a_typed_error() {
    let mut bytes = encode(&sample_alarm());
    // "v": 1 is the 4th byte (0x01); make it 9.
    assert_eq!(bytes[3], 0x01);
    bytes[3] = 0x09;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::WrongVersion {
            found: 9,
            expected: PROTOCOL_VERSION
        })
    );
}

#[test]
fn empty_truncated_and_garbage_inputs_are_errors() {
    assert_eq!(decode(&[]), Err(DecodeError::Empty));
    let bytes = encode(&sample_batch());
    for cut in 1..bytes.len() {
        assert!(decode(&bytes[..cut]).is_err(), "truncated at {cut} decoded");
    }
    for garbage in [
        &b"hello"[..],
        &[0xff; 16],
        &[0xa1, 0x61, 0x76, 0x01],
        b"{\"v\":1}",
    ] {
        assert!(decode(garbage).is_err());
    }
    assert!(matches!(
        decode(&vec![0u8; MAX_PAYLOAD_BYTES + 1]),
        Err(DecodeError::TooLarge(_))
    ));
}

#[test]
fn a_mission_carries_its_hazards_and_one_without_them_still_decodes() {
    let mission = |hazards: Vec<[f64; 2]>| {
        Message::Command(Command {
            cmd_id: 4,
            base_id: "tent".into(),
            issued_by: "demo".into(),
            action: CommandAction::StartMission {
                mission_id: 2,
                field: vec![[0.0, 0.0], [5.0, 0.0], [5.0, 5.0]],
                hazards,
            },
        })
    };
    let with = mission(vec![[1.0, 2.0], [3.5, -0.5]]);
    assert_eq!(decode(&encode(&with)).expect("decodes"), with);
    // An older sender leaves the key out: no hazards, the same encoding as before.
    let without = mission(vec![]);
    let generic: ciborium::Value =
        ciborium::from_reader(encode(&without).as_slice()).expect("cbor");
    assert!(!format!("{generic:?}").contains("hazards"), "{generic:?}");
    assert_eq!(decode(&encode(&without)).expect("decodes"), without);
    assert!(matches!(
        decode(&encode(&mission(vec![[f64::INFINITY, 0.0]]))),
        Err(DecodeError::Invalid { .. })
    ));
}

#[test]
fn non_finite_and_bad_ids_are_rejected() {
    let nan = Message::Alarm(Alarm {
        robot_id: "r1".into(),
        alarm_id: 1,
        x_m: f64::NAN,
        y_m: 0.0,
        strength: 1.0,
        t_s: 0.0,
        part_of: None,
    });
    assert!(matches!(
        decode(&encode(&nan)),
        Err(DecodeError::Invalid { .. })
    ));
    let bad_id = Message::Alarm(Alarm {
        robot_id: "a/b".into(),
        alarm_id: 1,
        x_m: 0.0,
        y_m: 0.0,
        strength: 1.0,
        t_s: 0.0,
        part_of: None,
    });
    assert!(matches!(
        decode(&encode(&bad_id)),
        Err(DecodeError::Invalid { .. })
    ));
    let bad_coil = Message::DetectorBatch(DetectorBatch {
        robot_id: "r1".into(),
        samples: vec![DetectorSample {
            t_s: 0.0,
            seq: 0,
            coil: 5,
            x_m: 0.0,
            y_m: 0.0,
            h_m: 0.1,
            ch: [0; 3],
            ground_m: None,
        }],
    });
    assert!(matches!(
        decode(&encode(&bad_coil)),
        Err(DecodeError::Invalid { .. })
    ));
}

#[test]
fn absurd_coordinates_and_scan_sizes_are_rejected() {
    let far = Message::Alarm(Alarm {
        robot_id: "r1".into(),
        alarm_id: 1,
        x_m: 1.0e300,
        y_m: 0.0,
        strength: 1.0,
        t_s: 0.0,
        part_of: None,
    });
    assert!(matches!(
        decode(&encode(&far)),
        Err(DecodeError::Invalid { .. })
    ));
    let far_sample = Message::DetectorBatch(DetectorBatch {
        robot_id: "r1".into(),
        samples: vec![DetectorSample {
            t_s: 0.0,
            seq: 0,
            coil: 1,
            x_m: 0.0,
            y_m: -2.0e6,
            h_m: 0.1,
            ch: [0; 3],
            ground_m: None,
        }],
    });
    assert!(matches!(
        decode(&encode(&far_sample)),
        Err(DecodeError::Invalid { .. })
    ));
    let huge_scan = Message::ShapeScanStatus(ShapeScanStatus {
        robot_id: "r1".into(),
        alarm_id: 1,
        state: ScanState::Done,
        fraction: 1.0,
        first_seq: 0,
        last_seq: 10,
        x_m: 0.0,
        y_m: 0.0,
        half_size_m: 1.0e5,
        t_s: 0.0,
    });
    assert!(matches!(
        decode(&encode(&huge_scan)),
        Err(DecodeError::Invalid { .. })
    ));
}

#[test]
fn payloads_are_readable_as_generic_cbor() {
    // Another language sees a plain map with v, type and body.
    let value: ciborium::Value =
        ciborium::from_reader(&encode(&sample_command())[..]).expect("cbor");
    let map = value.as_map().expect("map");
    let keys: Vec<_> = map.iter().filter_map(|(k, _)| k.as_text()).collect();
    assert_eq!(keys, ["v", "type", "body"]);
}

fn finite() -> impl Strategy<Value = f64> {
    -1.0e6..1.0e6f64
}

fn robot_id() -> impl Strategy<Value = String> {
    "[a-z0-9_-]{1,16}"
}

fn arb_sample() -> impl Strategy<Value = DetectorSample> {
    (
        finite(),
        any::<u64>(),
        0u8..3,
        finite(),
        finite(),
        finite(),
        any::<[i32; 3]>(),
        proptest::option::of(finite()),
    )
        .prop_map(
            |(t_s, seq, coil, x_m, y_m, h_m, ch, ground_m)| DetectorSample {
                t_s,
                seq,
                coil,
                x_m,
                y_m,
                h_m,
                ch,
                ground_m,
            },
        )
}

fn arb_mode() -> impl Strategy<Value = RobotMode> {
    prop_oneof![
        Just(RobotMode::Idle),
        Just(RobotMode::Search),
        Just(RobotMode::ShapeScan),
        Just(RobotMode::AwaitDecision),
        Just(RobotMode::Paused),
        Just(RobotMode::SafeStop),
    ]
}

fn arb_message() -> impl Strategy<Value = Message> {
    prop_oneof![
        (robot_id(), proptest::collection::vec(arb_sample(), 0..40)).prop_map(
            |(robot_id, samples)| Message::DetectorBatch(DetectorBatch { robot_id, samples })
        ),
        (
            robot_id(),
            any::<u64>(),
            finite(),
            finite(),
            finite(),
            finite(),
            proptest::option::of(any::<u64>())
        )
            .prop_map(|(robot_id, alarm_id, x_m, y_m, strength, t_s, part_of)| {
                Message::Alarm(Alarm {
                    robot_id,
                    alarm_id,
                    x_m,
                    y_m,
                    strength,
                    t_s,
                    part_of,
                })
            }),
        (
            robot_id(),
            finite(),
            any::<u64>(),
            finite(),
            finite(),
            arb_mode(),
            proptest::option::of("[ -~]{0,20}")
        )
            .prop_map(
                |(robot_id, t_s, seq, x, y, mode, stop_reason)| Message::Telemetry(Telemetry {
                    robot_id,
                    t_s,
                    seq,
                    pose: Pose2 {
                        x_m: x,
                        y_m: y,
                        yaw_rad: 0.5
                    },
                    lat_deg: 40.0,
                    lon_deg: -8.0,
                    speed_mps: 0.1,
                    mode,
                    mission: MissionProgress {
                        mission_id: Some(seq),
                        progress: 0.5,
                        coverage_fraction: 0.25,
                        area_covered_m2: x.abs()
                    },
                    sweep_rad: 0.1,
                    lift_rad: 0.12,
                    head_height_m: 0.1,
                    head_contacts: 0,
                    alarms_raised: 3,
                    stop_reason,
                })
            ),
        (
            any::<u64>(),
            proptest::collection::vec((finite(), finite()), 3..12)
        )
            .prop_map(|(id, pts)| Message::Command(Command {
                cmd_id: id,
                base_id: "tent".into(),
                issued_by: "op".into(),
                action: CommandAction::StartMission {
                    mission_id: id,
                    field: pts.into_iter().map(|(x, y)| [x, y]).collect(),
                    hazards: vec![],
                },
            })),
    ]
}

proptest! {
    #[test]
    fn every_message_round_trips(msg in arb_message()) {
        prop_assert_eq!(decode(&encode(&msg)), Ok(msg));
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode(&bytes);
    }

    #[test]
    fn flipped_bytes_never_panic(msg in arb_message(), pos in any::<usize>(), byte in any::<u8>()) {
        let mut bytes = encode(&msg);
        let i = pos % bytes.len();
        bytes[i] = byte;
        let _ = decode(&bytes);
    }
}

/// The spool acknowledgement: its envelope is stable and it round-trips;
/// an impossible robot id is refused.
#[test]
fn samples_stored_round_trips() {
    let msg = Message::SamplesStored(demine_common::protocol::SamplesStored {
        robot_id: "r1".into(),
        next_seq: 1234,
    });
    let bytes = encode(&msg);
    assert!(
        hex(&bytes).starts_with("a361760164747970656e73616d706c65735f73746f726564"),
        "{}",
        hex(&bytes)
    );
    assert_eq!(decode(&bytes), Ok(msg));
    let bad = encode(&Message::SamplesStored(
        demine_common::protocol::SamplesStored {
            robot_id: "no/slash".into(),
            next_seq: 0,
        },
    ));
    assert!(decode(&bad).is_err());
}
