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

#[test]
fn the_husky_deployment_splits_into_agent_and_hardware_settings() {
    use demine_robot::config::{BackendKind, Deployment};
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/husky-ros2.toml");
    let d = Deployment::load(&path).expect("deploy/husky-ros2.toml loads");
    let husky = d.husky.expect("a husky-ros2 file has hardware settings");
    assert_eq!(d.robot.backend, BackendKind::HuskyRos2);
    assert_eq!(d.robot.robot_id, "husky-1");
    assert_eq!(husky.ros.namespace, "a200_0000");
    assert_eq!(d.robot.geometry, husky.robot_geometry());
    assert_eq!(d.robot.origin, husky.field.origin);

    // The simulator's file is not a deployment with hardware.
    let sim = Deployment::load(&path.with_file_name("robot.toml")).expect("robot.toml loads");
    assert!(sim.husky.is_none());
    assert_eq!(sim.robot.backend, BackendKind::Sim);

    // Facts with one home: geometry, origin and sim are refused in a Husky file.
    fn check(text: &str, expected: &str) {
        let got = Deployment::from_toml_str(text, std::path::Path::new("test.toml"));
        let err = got.expect_err(text).to_string();
        assert!(err.contains(expected), "{text}: {err}");
    }
    check(
        "backend = \"husky-ros2\"\n[origin]\nlat_deg = 1.0",
        "[field.origin]",
    );
    check("backend = \"husky-ros2\"\n[sim]\nseed = 2", "sim");
    check(
        "backend = \"husky-ros2\"\n[ros]\nnamespace = \"/x\"",
        "ros.namespace",
    );
    check("backend = \"husky-ros2\"\nrobot_idd = \"x\"", "robot_idd");
    check("[ros]\nnamespace = \"x\"", "ros");
}
