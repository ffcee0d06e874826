//! The arm's joint feedback and commands in the Husky's ROS vocabulary: which
//! `joint_states` entries are the sweep, lift and tilt joints, and commands
//! clamped to the configured limits before they become CDR payloads.

use thiserror::Error;

use crate::cdr::msgs::JointState;
use crate::config::{JointNames, Limits};
use crate::topics::encode_joint_command;

/// The three driven joints as last reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmFeedback {
    pub sweep_rad: f64,
    /// Sweep velocity, when the message carries velocities (rad/s).
    pub sweep_rate_rad_s: Option<f64>,
    pub lift_rad: f64,
    pub tilt_rad: f64,
}

/// Why a `JointState` does not describe the arm.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ArmError {
    #[error("joint_states has no position for joint {joint:?}")]
    MissingJoint { joint: String },
    #[error("joint {joint:?} position is not finite")]
    NotFinite { joint: String },
}

impl ArmFeedback {
    /// Picks the arm joints out of `js` by the configured names.
    pub fn from_joint_state(js: &JointState, names: &JointNames) -> Result<Self, ArmError> {
        let position = |joint: &str| -> Result<f64, ArmError> {
            let p = js
                .position_of(joint)
                .ok_or_else(|| ArmError::MissingJoint {
                    joint: joint.to_owned(),
                })?;
            if p.is_finite() {
                Ok(p)
            } else {
                Err(ArmError::NotFinite {
                    joint: joint.to_owned(),
                })
            }
        };
        Ok(Self {
            sweep_rad: position(&names.sweep)?,
            sweep_rate_rad_s: js.velocity_of(&names.sweep).filter(|v| v.is_finite()),
            lift_rad: position(&names.lift)?,
            tilt_rad: position(&names.tilt)?,
        })
    }
}

/// Sweep velocity command payload, clamped to the speed limit; NaN becomes 0.
pub fn sweep_velocity_command(limits: &Limits, rate_rad_s: f64) -> Vec<u8> {
    let max = limits.sweep_max_speed_rad_s;
    let rate = if rate_rad_s.is_nan() {
        0.0
    } else {
        rate_rad_s.clamp(-max, max)
    };
    encode_joint_command(rate)
}

/// Lift position command payload, clamped to the joint range; NaN is refused.
pub fn lift_position_command(limits: &Limits, lift_rad: f64) -> Option<Vec<u8>> {
    (!lift_rad.is_nan())
        .then(|| encode_joint_command(lift_rad.clamp(limits.lift_min_rad, limits.lift_max_rad)))
}

/// Tilt position command payload, clamped to the joint range; NaN is refused.
pub fn tilt_position_command(limits: &Limits, tilt_rad: f64) -> Option<Vec<u8>> {
    (!tilt_rad.is_nan())
        .then(|| encode_joint_command(tilt_rad.clamp(limits.tilt_min_rad, limits.tilt_max_rad)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cdr::CdrMessage;
    use crate::cdr::msgs::Float64MultiArray;

    fn js(names: &[&str], position: &[f64], velocity: &[f64]) -> JointState {
        JointState {
            name: names.iter().map(|n| (*n).to_owned()).collect(),
            position: position.to_vec(),
            velocity: velocity.to_vec(),
            ..JointState::default()
        }
    }

    #[test]
    fn feedback_is_found_by_name_in_any_order() {
        fn check(state: JointState, expected: Result<ArmFeedback, ArmError>) {
            assert_eq!(
                ArmFeedback::from_joint_state(&state, &JointNames::default()),
                expected,
                "{state:?}"
            );
        }
        let fb = |sweep_rate_rad_s| ArmFeedback {
            sweep_rad: 0.5,
            sweep_rate_rad_s,
            lift_rad: -0.1,
            tilt_rad: -0.6,
        };
        check(
            js(
                &["sweep_joint", "lift_joint", "tilt_joint"],
                &[0.5, -0.1, -0.6],
                &[0.2, 0.0, 0.0],
            ),
            Ok(fb(Some(0.2))),
        );
        check(
            js(
                &["tilt_joint", "sweep_joint", "lift_joint"],
                &[-0.6, 0.5, -0.1],
                &[],
            ),
            Ok(fb(None)),
        );
        check(
            js(&["sweep_joint", "lift_joint"], &[0.5, -0.1], &[]),
            Err(ArmError::MissingJoint {
                joint: "tilt_joint".into(),
            }),
        );
        check(
            js(
                &["sweep_joint", "lift_joint", "tilt_joint"],
                &[0.5, f64::NAN, -0.6],
                &[],
            ),
            Err(ArmError::NotFinite {
                joint: "lift_joint".into(),
            }),
        );
        // A name without a position (short position array) is missing.
        check(
            js(
                &["sweep_joint", "lift_joint", "tilt_joint"],
                &[0.5, -0.1],
                &[],
            ),
            Err(ArmError::MissingJoint {
                joint: "tilt_joint".into(),
            }),
        );
    }

    #[test]
    fn commands_are_clamped_to_the_limits() {
        fn value(payload: &[u8]) -> f64 {
            let msg = Float64MultiArray::from_cdr(payload).expect("decodes");
            assert_eq!(msg.data.len(), 1);
            msg.data[0]
        }
        let limits = Limits::default();
        for (rate, expected) in [(0.2, 0.2), (2.0, 0.5), (-2.0, -0.5), (f64::NAN, 0.0)] {
            assert_eq!(
                value(&sweep_velocity_command(&limits, rate)),
                expected,
                "sweep {rate}"
            );
        }
        for (lift, expected) in [
            (0.1, Some(0.1)),
            (1.0, Some(0.25)),
            (-1.0, Some(-0.5)),
            (f64::NAN, None),
        ] {
            assert_eq!(
                lift_position_command(&limits, lift).map(|p| value(&p)),
                expected,
                "lift {lift}"
            );
        }
        for (tilt, expected) in [(-0.6, Some(-0.6)), (-3.0, Some(-1.2)), (f64::NAN, None)] {
            assert_eq!(
                tilt_position_command(&limits, tilt).map(|p| value(&p)),
                expected,
                "tilt {tilt}"
            );
        }
    }
}
