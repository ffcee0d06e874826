//! The default method on the simulator's scripted scans: the strip primitives are fitted
//! on a branched shape and resolve the E's middle bar, and are skipped on a bar, where
//! they would cost a tenth of a second for nothing; a buried shape gets a deeper kernel,
//! also over rough ground, where only the full fit tells its depth or the strips drawn
//! twice side by side tell the kernel too shallow.

use demine_recon::{ReconConfig, Reconstructor, Sample, ShapeClass, metrics};

fn reconstruct(name: &str, cfg: ReconConfig) -> demine_recon::Reconstruction {
    reconstruct_at(name, 0.0, cfg).0
}

/// The scripted scan of a seed scenario with its target `depth_m` down: the
/// reconstruction and its IoU against the true footprint.
fn reconstruct_at(
    name: &str,
    depth_m: f64,
    cfg: ReconConfig,
) -> (demine_recon::Reconstruction, f64) {
    let mut scenario = demine_sim::load_scenario(name).expect("built-in scenario");
    for t in &mut scenario.targets {
        t.depth_m = depth_m;
    }
    reconstruct_scenario(&scenario, cfg)
}

/// The scripted scan of `scenario`'s target: the reconstruction and its IoU.
fn reconstruct_scenario(
    scenario: &demine_sim::Scenario,
    cfg: ReconConfig,
) -> (demine_recon::Reconstruction, f64) {
    let scenario = scenario.clone();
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
    let r = Reconstructor::new(cfg)
        .reconstruct_coils(&refs)
        .expect("scan reconstructs");
    let (iou, _) = metrics::footprint_scores(&r.shape, &demine_sim::truth_geojson(&scenario));
    (r, iou)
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

#[test]
fn a_buried_shape_gets_a_deeper_kernel_and_one_at_the_surface_keeps_the_surface() {
    let no_search = || ReconConfig {
        z_offsets_m: vec![0.0],
        ..ReconConfig::default()
    };
    for name in ["seed-L-0", "seed-E-90"] {
        let (surface, _) = reconstruct_at(name, 0.0, ReconConfig::default());
        assert_eq!(surface.depth_m, Some(0.0), "{name} at the surface");
        let (buried, searched) = reconstruct_at(name, 0.05, ReconConfig::default());
        let (_, fixed) = reconstruct_at(name, 0.05, no_search());
        // Measured: the L 5 cm down 0.074 without the search, 0.176 with it.
        read_deeper_and_better(&format!("{name} 5 cm down"), &buried, searched, fixed, 0.02);
    }
}

#[test]
fn over_rough_ground_a_buried_l_is_drawn_with_the_kernel_its_full_fit_prefers() {
    // The L 2 cm down on the demo field's rough ground: short-wave roughness, slope and
    // stones. The coarse search cannot tell 2 cm down from the surface there (misfits
    // within 0-1.5 % of each other on the agent's scans); at the surface kernel the
    // strips fit draws each arm twice, at half the amplitude.
    let scenario = l_2cm_down(|terrain| {
        terrain.roughness_m = 0.008;
        terrain.slope = [0.01, -0.005];
        terrain.stones = 250;
    });
    let coarse_only = ReconConfig {
        z_full_factor: 0.0,
        ..ReconConfig::default()
    };
    let (full, full_iou) = reconstruct_scenario(&scenario, ReconConfig::default());
    let (_, coarse_iou) = reconstruct_scenario(&scenario, coarse_only);
    // Measured: depth 2 cm and IoU 0.701 with the full fit, the surface and 0.218 without.
    read_deeper_and_better(
        "the L 2 cm down over rough ground",
        &full,
        full_iou,
        coarse_iou,
        0.1,
    );
}

#[test]
fn an_l_drawn_twice_side_by_side_at_the_surface_is_drawn_once_with_a_deeper_kernel() {
    // The L 2 cm down over sloping, undulating ground: the sheet fits at the surface and
    // 2 cm down are within a few per cent of each other, and at the surface the strips
    // fit draws each arm twice, 4-6 cm apart, at half the amplitude.
    let scenario = l_2cm_down(|terrain| {
        terrain.seed = 2;
        terrain.undulation_m = 0.06;
        terrain.slope = [0.01, -0.005];
    });
    let mut unchecked = ReconConfig::default();
    if let Some(strips) = unchecked.strips.as_mut() {
        strips.doubled_gap_m = 0.0;
    }
    let (checked, checked_iou) = reconstruct_scenario(&scenario, ReconConfig::default());
    let (doubled, doubled_iou) = reconstruct_scenario(&scenario, unchecked);
    let strips_of = |r: &demine_recon::Reconstruction| {
        r.strip_fit
            .as_ref()
            .filter(|(_, kept)| *kept)
            .map(|(fit, _)| fit.clone())
            .expect("strips drawn")
    };
    assert!(
        strips_of(&doubled).doubled(0.07, 15.0),
        "without the check the arms are not drawn twice: {:?}",
        strips_of(&doubled).strips
    );
    assert!(
        !strips_of(&checked).doubled(0.07, 15.0),
        "drawn twice with the check: {:?}",
        strips_of(&checked).strips
    );
    // Measured: 2 cm down and IoU 0.697 with the check, the surface and 0.251 without.
    read_deeper_and_better(
        "the L 2 cm down over undulating ground",
        &checked,
        checked_iou,
        doubled_iou,
        0.2,
    );
}

/// The seed L 2 cm down, over the ground `terrain` makes of the seed scenario's.
fn l_2cm_down(terrain: impl FnOnce(&mut demine_sim::TerrainSpec)) -> demine_sim::Scenario {
    let mut scenario = demine_sim::load_scenario("seed-L-0").expect("built-in scenario");
    for t in &mut scenario.targets {
        t.depth_m = 0.02;
    }
    terrain(&mut scenario.terrain);
    scenario
}

/// `buried` read at least 1.5 cm down, and its IoU `with` the rule under test above the
/// IoU `without` it by more than `margin`.
fn read_deeper_and_better(
    what: &str,
    buried: &demine_recon::Reconstruction,
    with: f64,
    without: f64,
    margin: f64,
) {
    assert!(
        buried.depth_m.is_some_and(|d| d >= 0.015),
        "{what} read at {:?}",
        buried.depth_m
    );
    assert!(
        with > without + margin,
        "{what}: IoU {with:.3} with the rule, {without:.3} without"
    );
}
