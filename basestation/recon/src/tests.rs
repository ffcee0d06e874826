//! End-to-end checks of the pipeline on synthetic scans from a forward model that differs
//! from the reconstruction's kernel (finite coil ring, heavier skirt, noise, drift), read
//! through the detector's lag.

use super::*;

/// Synthetic scene: metal cells (x, y) of 5 mm and a ring-shaped coil of radius 5 cm.
pub(crate) fn synth_scan(
    metal: &[(f64, f64)],
    window: (f64, f64, f64, f64),
    h: f64,
    seed: u64,
) -> Vec<Sample> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut noise = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    let (x0, y0, x1, y1) = window;
    let mut out = Vec::new();
    // The detector's first-order lag (time constant 2.4 samples), restarted each sweep.
    let lag = (-1.0f64 / 2.4).exp();
    // Stop every 2 cm along y, sweep along x with samples every 4 mm.
    let mut y = y0;
    while y <= y1 + 1e-9 {
        let mut x = x0;
        let mut lagged: Option<f64> = None;
        while x <= x1 + 1e-9 {
            let mut v = 0.0;
            for (mx, my) in metal {
                for k in 0..8 {
                    let a = k as f64 * std::f64::consts::FRAC_PI_4;
                    let (cx, cy) = (x + 0.05 * a.cos(), y + 0.05 * a.sin());
                    let r2 = (cx - mx).powi(2) + (cy - my).powi(2) + h * h;
                    v += 1.0 / r2.powf(2.7);
                }
            }
            let v = match lagged {
                Some(prev) => lag * prev + (1.0 - lag) * v,
                None => v,
            };
            lagged = Some(v);
            let k = out.len() as f64;
            out.push(Sample {
                x: x + 0.002 * noise(),
                y: y + 0.002 * noise(),
                h: h + 0.004 * noise(),
                value: -98000.0 + v * 2e-7 + 0.05 * k + 8.0 * noise(),
                ground: None,
            });
            x += 0.004;
        }
        y += 0.02;
    }
    out
}

/// Metal cells of a strip from (ax, ay) to (bx, by), `w` wide.
pub(crate) fn strip(a: (f64, f64), b: (f64, f64), w: f64) -> Vec<(f64, f64)> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = (dx * dx + dy * dy).sqrt();
    let (ux, uy) = (dx / len, dy / len);
    let mut out = Vec::new();
    let n = (len / 0.005).round() as usize;
    let m = (w / 0.005).round() as usize;
    for i in 0..=n {
        for j in 0..m {
            let t = i as f64 * 0.005;
            let s = (j as f64 + 0.5) * 0.005 - w / 2.0;
            out.push((a.0 + t * ux - s * uy, a.1 + t * uy + s * ux));
        }
    }
    out
}

fn run(metal: &[(f64, f64)], method: Method) -> Reconstruction {
    let samples = synth_scan(metal, (0.0, 0.0, 0.6, 0.6), 0.1, 7);
    Reconstructor::new(ReconConfig::with_method(method))
        .reconstruct(&samples)
        .expect("synthetic scan reconstructs")
}

#[test]
fn strip_comes_out_elongated_along_its_axis() {
    let metal = strip((0.14, 0.16), (0.40, 0.35), 0.03);
    let want = (0.19f64).atan2(0.26).to_degrees();
    for method in [Method::Best, Method::PaperWiener] {
        let r = run(&metal, method);
        let f = r.features;
        assert!(f.area_m2 > 0.0, "{method:?} found nothing");
        if method == Method::Best {
            assert!(
                metrics::orientation_error_deg(f.orientation_deg, want) < 10.0,
                "{f:?}"
            );
            assert_eq!(r.class, ShapeClass::Elongated, "{}", r.reason);
            assert!(f.width_m < 0.09, "{f:?}");
        }
    }
}

#[test]
fn disc_comes_out_compact() {
    let mut metal = Vec::new();
    for j in 0..24 {
        for i in 0..24 {
            let (x, y) = (0.24 + i as f64 * 0.005, 0.24 + j as f64 * 0.005);
            if (x - 0.3).powi(2) + (y - 0.3).powi(2) < 0.05f64.powi(2) {
                metal.push((x, y));
            }
        }
    }
    let r = run(&metal, Method::Best);
    assert_eq!(r.class, ShapeClass::Compact, "{}", r.reason);
}

#[test]
fn the_sheet_prior_is_not_trusted_where_the_kernel_does_not_explain_the_scan() {
    // The synthetic detector's ring and skirt differ from the reconstruction's kernel:
    // the bounded fit leaves too much unexplained, so the unbounded estimate stands.
    let samples = synth_scan(
        &strip((0.2, 0.3), (0.4, 0.3), 0.03),
        (0.0, 0.0, 0.6, 0.6),
        0.1,
        7,
    );
    let with = Reconstructor::new(ReconConfig::default())
        .reconstruct(&samples)
        .expect("reconstructs");
    let without = Reconstructor::new(ReconConfig {
        sheet: None,
        ..ReconConfig::default()
    })
    .reconstruct(&samples)
    .expect("reconstructs");
    assert_eq!(with.mask, without.mask);
    assert_eq!(with.threshold, without.threshold);
}

#[test]
fn a_reconstructor_reused_across_scans_gives_what_a_fresh_one_gives() {
    // Its buffers are kept between scans: nothing of one scan may leak into the next.
    let a = synth_scan(
        &strip((0.2, 0.3), (0.4, 0.3), 0.03),
        (0.0, 0.0, 0.6, 0.6),
        0.1,
        7,
    );
    let b = synth_scan(
        &strip((0.1, 0.1), (0.3, 0.4), 0.03),
        (0.0, 0.0, 0.5, 0.7),
        0.12,
        3,
    );
    let fresh = |s: &[Sample]| {
        Reconstructor::new(ReconConfig::default())
            .reconstruct(s)
            .expect("reconstructs")
    };
    let mut reused = Reconstructor::new(ReconConfig::default());
    for s in [&a, &b, &a] {
        let r = reused.reconstruct(s).expect("reconstructs");
        let f = fresh(s);
        assert_eq!(r.mask, f.mask);
        assert_eq!(r.raw_grid, f.raw_grid);
        assert_eq!(r.features, f.features);
    }
}

#[test]
fn result_json_has_the_promised_keys() {
    let r = run(&strip((0.2, 0.3), (0.4, 0.3), 0.03), Method::Best);
    let j = result_json(&r);
    for key in [
        "shape",
        "class",
        "confidence",
        "reason",
        "features",
        "depth_m",
        "method",
    ] {
        assert!(j.get(key).is_some(), "missing {key}");
    }
    for key in [
        "area_m2",
        "length_m",
        "width_m",
        "orientation_deg",
        "holes",
        "parts",
        "elongation",
        "skeleton_branches",
    ] {
        assert!(j["features"].get(key).is_some(), "missing features.{key}");
    }
    assert_eq!(j["method"], "sparse_non_neg");
    let png = render_png(&r);
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn bad_samples_are_refused() {
    let mut s = synth_scan(&[], (0.0, 0.0, 0.2, 0.2), 0.1, 1);
    s[3].value = f64::NAN;
    let err = Reconstructor::new(ReconConfig::default()).reconstruct(&s);
    assert!(
        matches!(err, Err(ReconError::SampleNotFinite { index: 3, .. })),
        "{err:?}"
    );
}

/// East-most and west-most x of the estimate's metal cells.
fn mask_x_extent(r: &Reconstruction) -> (f64, f64) {
    let e = &r.estimate;
    (0..e.nx * e.ny)
        .filter(|&k| r.mask[k])
        .map(|k| e.x_m(k % e.nx))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        })
}

#[test]
fn a_bar_ending_near_the_window_border_keeps_its_length() {
    // The bar ends 8 cm inside the window's east border, where its response's skirt is
    // still strong: the border must not be faded (a taper once cut 4 cm off that end).
    let metal = strip((0.16, 0.3), (0.52, 0.3), 0.03);
    let r = run(&metal, Method::Best);
    let (west, east) = mask_x_extent(&r);
    assert!(east > 0.50, "east end at {east:.3} m, truth 0.52 m");
    assert!(west < 0.19, "west end at {west:.3} m, truth 0.16 m");
}

#[test]
fn the_kernel_height_is_taken_above_the_object_where_the_ground_is_known() {
    // The coil rode 10 cm above the ground under it everywhere, but beside the object
    // the ground (stones) stands 3 cm above the ground the object lies on: there the
    // coil is 13 cm above the object.
    let mut raw = Grid::zeros(20, 10, 0.0, 0.0, 0.01);
    let heights = raw.with_values(vec![0.1; 200]);
    let mut ground = raw.with_values(vec![0.03; 200]);
    for j in 3..7 {
        for i in 5..15 {
            let k = raw.index(i, j);
            raw.values[k] = 100.0;
            ground.values[k] = 0.0;
        }
    }
    let k_beside = raw.index(1, 1);
    let k_over = raw.index(8, 4);
    raw.values[k_beside] = 5.0;
    let above = above_object(&raw, &heights, &ground);
    assert!((above.values[k_over] - 0.1).abs() < 1e-12);
    assert!((above.values[k_beside] - 0.13).abs() < 1e-12);
    // Flat ground: the heights as they were.
    let flat = above_object(&raw, &heights, &raw.with_values(vec![0.2; 200]));
    assert_eq!(flat.values, heights.values);
}
