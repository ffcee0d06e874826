//! The committed robot config parses and keeps its documented defaults.

use demine_robot::config::RobotConfig;

#[test]
fn committed_example_parses() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/robot.toml");
    let cfg = RobotConfig::load(&path).expect("deploy/robot.toml parses");
    assert_eq!(cfg.robot_id, "husky-1");
    assert_eq!(cfg.zenoh.connect, vec!["tcp/127.0.0.1:7447".to_string()]);
    assert!(cfg.control_hz >= 100.0);
}

#[test]
fn bad_values_are_refused_with_a_reason() {
    let cfg: RobotConfig = toml::from_str("control_hz = 20.0").expect("parses");
    let err = cfg
        .validate()
        .expect_err("20 Hz is too slow for the lift PI");
    assert!(err.to_string().contains("control_hz"), "{err}");
    assert!(toml::from_str::<RobotConfig>("robot_idd = \"x\"").is_err());
}
