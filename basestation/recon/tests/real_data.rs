//! The three real VMP3 recordings (middle coil, channel 3) must reconstruct to compact
//! shapes. Their cell pitch is undocumented: we take 1 cm (the 2017 framework's grid) and a
//! coil height of 0.10 m.

use std::path::PathBuf;

use demine_recon::{ReconConfig, Reconstructor, ShapeClass, parse_grid_csv};

const PITCH_M: f64 = 0.01;
const HEIGHT_M: f64 = 0.10;

fn recording(object: &str) -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/vmp3-signatures")
        .join(object)
        .join("coilMch2.csv");
    std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "real VMP3 recording {} is missing ({e}); the repository expects ../shared beside it",
            path.display()
        )
    })
}

fn check(object: &str, want: ShapeClass) {
    let samples = parse_grid_csv(&recording(object), PITCH_M, HEIGHT_M).expect("recording parses");
    let r = Reconstructor::new(ReconConfig::for_map())
        .reconstruct(&samples)
        .expect("recording reconstructs");
    let f = r.features;
    assert_eq!(r.class, want, "{object}: {} ({f:?})", r.reason);
    assert_eq!(f.parts, 1, "{object}: {f:?}");
    assert!(f.area_m2 > 0.0 && f.length_m < 0.4, "{object}: {f:?}");
}

#[test]
fn real_recordings_are_compact() {
    for object in ["Mine01", "Metal01", "Metal02"] {
        check(object, ShapeClass::Compact);
    }
}
