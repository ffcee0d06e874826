//! Sorting a reconstructed shape into the operator's four classes, with a confidence and a
//! one-line reason a deminer can check against the picture.

use serde::{Deserialize, Serialize};

use crate::shape::Features;

/// What the shape suggests about the object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeClass {
    /// Long and straight: UXO-like (avoid).
    Elongated,
    /// Round or square and solid: mine-like (avoid).
    Compact,
    /// A thin wire, closed loop or bent strip.
    LoopOrWire,
    /// Several parts or an irregular outline.
    Clutter,
}

impl ShapeClass {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Elongated => "elongated",
            Self::Compact => "compact",
            Self::LoopOrWire => "loop_or_wire",
            Self::Clutter => "clutter",
        }
    }
}

impl std::fmt::Display for ShapeClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Elongation from which a straight body counts as elongated.
pub const ELONGATED_FROM: f64 = 2.5;
/// Elongation below which a solid body counts as compact.
pub const COMPACT_BELOW: f64 = 2.0;

/// Pieces that lie in one straight line read as one elongated body: at most this many...
pub const ALIGNED_PARTS_MAX: usize = 3;
/// ...whose outline together is at least this elongated...
pub const ALIGNED_FROM: f64 = 4.0;
/// ...and at most this wide (m).
pub const ALIGNED_WIDTH_MAX_M: f64 = 0.1;

/// Class, confidence (0..1) and reason for a shape's features.
pub fn classify(f: &Features) -> (ShapeClass, f64, String) {
    let cm = |m: f64| m * 100.0;
    let ramp = |x: f64, lo: f64, hi: f64| ((x - lo) / (hi - lo)).clamp(0.0, 1.0);
    if f.area_m2 <= 0.0 {
        return (
            ShapeClass::Clutter,
            0.2,
            "no metal response stands out of the noise".to_string(),
        );
    }
    // A few pieces in one narrow straight line: one long body that the reconstruction
    // broke (the ground or grass weakened its response in places). Read as elongated,
    // the side that avoids it.
    if (2..=ALIGNED_PARTS_MAX).contains(&f.parts)
        && f.elongation >= ALIGNED_FROM
        && f.width_m <= ALIGNED_WIDTH_MAX_M
    {
        let conf = 0.5 + 0.3 * ramp(f.elongation, ALIGNED_FROM, 2.0 * ALIGNED_FROM);
        return (
            ShapeClass::Elongated,
            conf,
            format!(
                "{} pieces in a straight line {:.0} x {:.0} cm at {:.0} deg: one long body",
                f.parts,
                cm(f.length_m),
                cm(f.width_m),
                f.orientation_deg
            ),
        );
    }
    if f.parts >= 2 {
        let conf = 0.55 + 0.1 * (f.parts as f64 - 2.0).min(3.0);
        return (
            ShapeClass::Clutter,
            conf,
            format!(
                "{} separate parts over {:.0} x {:.0} cm",
                f.parts,
                cm(f.length_m),
                cm(f.width_m)
            ),
        );
    }
    let hole_share = f.hole_area_m2 / (f.hole_area_m2 + f.area_m2);
    if f.holes >= 1 && hole_share >= 0.15 {
        let conf = 0.5 + 0.45 * ramp(hole_share, 0.15, 0.5);
        return (
            ShapeClass::LoopOrWire,
            conf,
            format!(
                "closed loop {:.0} x {:.0} cm around a {:.0} cm^2 hole",
                cm(f.length_m),
                cm(f.width_m),
                f.hole_area_m2 * 1e4
            ),
        );
    }
    let bent = f.skeleton_length_m / f.length_m.max(1e-9);
    if f.skeleton_branches >= 3 {
        let conf = 0.5 + 0.1 * (f.skeleton_branches as f64 - 3.0).min(4.0);
        return (
            ShapeClass::Clutter,
            conf,
            format!(
                "branched outline with {} arms over {:.0} x {:.0} cm",
                f.skeleton_ends.max(f.skeleton_branches),
                cm(f.length_m),
                cm(f.width_m)
            ),
        );
    }
    if f.elongation >= ELONGATED_FROM && bent < 1.3 {
        let conf = 0.55 + 0.4 * ramp(f.elongation, ELONGATED_FROM, 2.0 * ELONGATED_FROM);
        return (
            ShapeClass::Elongated,
            conf,
            format!(
                "straight body {:.0} x {:.0} cm at {:.0} deg",
                cm(f.length_m),
                cm(f.width_m),
                f.orientation_deg
            ),
        );
    }
    if f.elongation < COMPACT_BELOW && f.fill >= 0.45 {
        let conf =
            0.55 + 0.4 * ramp(COMPACT_BELOW - f.elongation, 0.0, 0.8) * ramp(f.fill, 0.45, 0.7);
        return (
            ShapeClass::Compact,
            conf.max(0.55),
            format!(
                "solid compact body {:.0} x {:.0} cm",
                cm(f.length_m),
                cm(f.width_m)
            ),
        );
    }
    if bent >= 1.3 && f.mean_width_m < 0.06 {
        let conf = 0.5 + 0.4 * ramp(bent, 1.3, 2.5);
        return (
            ShapeClass::LoopOrWire,
            conf,
            format!(
                "thin bent line {:.0} cm long, {:.0} cm wide",
                cm(f.skeleton_length_m),
                cm(f.mean_width_m)
            ),
        );
    }
    (
        ShapeClass::Clutter,
        0.5,
        format!(
            "irregular outline {:.0} x {:.0} cm, {:.0} % filled",
            cm(f.length_m),
            cm(f.width_m),
            100.0 * f.fill
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(f: Features, want: ShapeClass) {
        let (class, conf, reason) = classify(&f);
        assert_eq!(class, want, "{f:?}: {reason}");
        assert!((0.0..=1.0).contains(&conf), "{conf}");
        assert!(!reason.is_empty() && !reason.contains('\n'));
    }

    fn body(length_m: f64, width_m: f64, fill: f64) -> Features {
        let area_m2 = length_m * width_m * fill;
        Features {
            area_m2,
            length_m,
            width_m,
            elongation: length_m / width_m,
            parts: 1,
            skeleton_branches: 1,
            skeleton_ends: 2,
            skeleton_length_m: length_m * 0.9,
            mean_width_m: area_m2 / (length_m * 0.9),
            fill,
            ..Features::default()
        }
    }

    #[test]
    fn classes() {
        check(body(0.32, 0.04, 0.9), ShapeClass::Elongated);
        check(body(0.12, 0.10, 0.8), ShapeClass::Compact);
        check(
            Features {
                parts: 3,
                ..body(0.3, 0.3, 0.2)
            },
            ShapeClass::Clutter,
        );
        check(
            Features {
                holes: 1,
                hole_area_m2: 0.1,
                ..body(0.5, 0.3, 0.3)
            },
            ShapeClass::LoopOrWire,
        );
        check(
            Features {
                skeleton_branches: 3,
                skeleton_ends: 3,
                ..body(0.33, 0.32, 0.3)
            },
            ShapeClass::Clutter,
        );
        check(Features::default(), ShapeClass::Clutter);
    }

    #[test]
    fn pieces_in_one_straight_line_read_as_one_long_body() {
        // A 26 cm bar broken in two on rough ground (as reconstructed): elongated.
        let broken = Features {
            parts: 2,
            ..body(0.26, 0.05, 0.52)
        };
        check(broken, ShapeClass::Elongated);
        let (_, _, reason) = classify(&broken);
        assert!(reason.contains("2 pieces in a straight line"), "{reason}");
        // Pieces spread wider, or many of them, stay clutter.
        check(
            Features {
                parts: 2,
                ..body(0.6, 0.12, 0.3)
            },
            ShapeClass::Clutter,
        );
        check(
            Features {
                parts: 4,
                ..body(0.4, 0.05, 0.5)
            },
            ShapeClass::Clutter,
        );
    }

    #[test]
    fn serialises_snake_case() {
        let s = serde_json::to_string(&ShapeClass::LoopOrWire).expect("serialises");
        assert_eq!(s, "\"loop_or_wire\"");
    }
}
