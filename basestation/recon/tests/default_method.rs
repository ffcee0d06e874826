//! The default method on the simulator's scripted scans: the strip primitives are fitted
//! on a branched shape and resolve the E's middle bar, and are skipped on a bar, where
//! they would cost a tenth of a second for nothing.

use demine_recon::{ReconConfig, Reconstructor, Sample, ShapeClass};

fn reconstruct(name: &str, cfg: ReconConfig) -> demine_recon::Reconstruction {
    let scenario = demine_sim::load_scenario(name).expect("built-in scenario");
    let scan = demine_sim::scripted_shape_scan(&scenario, 1).expect("scripted scan");
    let mut coils: Vec<Vec<Sample>> = vec![Vec::new(); 3];
    for s in &scan.samples {
        coils[usize::from(s.coil.min(2))].push(Sample {
            x: s.x,
            y: s.y,
            h: s.h,
            value: s.value,
            ground: None,
        });
    }
    let refs: Vec<&[Sample]> = coils.iter().map(Vec::as_slice).collect();
    Reconstructor::new(cfg)
        .reconstruct_coils(&refs)
        .expect("scan reconstructs")
}

#[test]
fn the_default_method_draws_the_es_three_arms_and_skips_the_strips_on_a_bar() {
    let e = reconstruct("seed-E-90", ReconConfig::default());
    assert!(
        e.strip_fit.as_ref().is_some_and(|(_, kept)| *kept),
        "the strips were not drawn: {}",
        e.reason
    );
    assert_eq!(e.features.skeleton_ends, 3, "{:?}", e.features);
    // Without the strips the sheet estimate alone has more ends than the E's three
    // (four on this scan: docs/reconstruction.md).
    let sheet = reconstruct(
        "seed-E-90",
        ReconConfig {
            strips: None,
            ..ReconConfig::default()
        },
    );
    assert_ne!(sheet.features.skeleton_ends, 3, "{:?}", sheet.features);
    let bar = reconstruct("seed-I-0", ReconConfig::default());
    assert_eq!(bar.class, ShapeClass::Elongated, "{}", bar.reason);
    assert!(bar.strip_fit.is_none(), "strips fitted on a bar");
}
