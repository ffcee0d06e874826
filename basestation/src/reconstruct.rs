//! Glue between stored detector samples and the pure reconstruction crate:
//! picks the scan window, turns channel 3 into reconstruction samples and the
//! result into the protocol's shape summary.

use demine_common::protocol::{DetectorSample, ShapeSummary};
use demine_recon::{ReconConfig, Reconstructor, Sample};
use serde_json::Value;

/// A finished reconstruction, ready to store and publish.
pub struct Output {
    pub json: Value,
    pub png: Vec<u8>,
    pub summary: ShapeSummary,
    /// The strip primitives were fitted and drawn in place of the sheet estimate.
    pub strips_drawn: bool,
}

/// Reconstructs the samples that fall in the square window around (cx, cy)
/// with the given method, leaving out those taken with the head raised.
pub fn reconstruct_samples(
    samples: &[DetectorSample],
    cx: f64,
    cy: f64,
    half_m: f64,
    cfg: ReconConfig,
) -> Result<Output, demine_recon::ReconError> {
    let area = demine_common::geometry::ScanArea {
        x_m: cx,
        y_m: cy,
        half_size_m: half_m,
    };
    let inside = |s: &&DetectorSample| area.contains(s.x_m, s.y_m);
    // The samples taken with the head raised for a move are left out, by the rule
    // `demine simulate` keeps too.
    let ceiling =
        demine_common::geometry::head_down_ceiling(samples.iter().filter(inside).map(|s| s.h_m))
            .unwrap_or(f64::INFINITY);
    // Each coil has its own baseline: keep them apart for the gridding.
    let mut coils: [Vec<Sample>; 3] = Default::default();
    // A height that is not a number is not "raised": the reconstruction refuses it
    // with its own error.
    let lowered =
        |s: &&DetectorSample| s.h_m.partial_cmp(&ceiling) != Some(std::cmp::Ordering::Greater);
    for s in samples.iter().filter(inside).filter(lowered) {
        coils[usize::from(s.coil.min(2))].push(Sample {
            x: s.x_m,
            y: s.y_m,
            h: s.h_m,
            value: f64::from(s.ch[2]),
            ground: s.ground_m,
        });
    }
    let groups: Vec<&[Sample]> = coils
        .iter()
        .filter(|c| !c.is_empty())
        .map(Vec::as_slice)
        .collect();
    let mut rec = Reconstructor::new(cfg);
    let r = rec.reconstruct_coils(&groups)?;
    let json = demine_recon::result_json(&r);
    let png = demine_recon::render_png(&r);
    let summary = summary_from_json(&json).unwrap_or_else(|| ShapeSummary {
        class: r.class.as_str().to_string(),
        confidence: r.confidence,
        reason: r.reason.clone(),
        area_m2: r.features.area_m2,
        length_m: r.features.length_m,
        width_m: r.features.width_m,
        orientation_deg: r.features.orientation_deg,
        holes: r.features.holes as u32,
        parts: r.features.parts as u32,
        depth_m: r.depth_m,
        outline: Vec::new(),
    });
    let strips_drawn = r.strip_fit.as_ref().is_some_and(|(_, kept)| *kept);
    Ok(Output {
        json,
        png,
        summary,
        strips_drawn,
    })
}

/// Reads a stored result JSON back into the protocol's summary.
pub fn summary_from_json(j: &Value) -> Option<ShapeSummary> {
    let f = j.get("features")?;
    let num = |v: &Value, k: &str| v.get(k).and_then(Value::as_f64).unwrap_or(0.0);
    Some(ShapeSummary {
        class: j.get("class")?.as_str()?.to_string(),
        confidence: num(j, "confidence"),
        reason: j
            .get("reason")
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string(),
        area_m2: num(f, "area_m2"),
        length_m: num(f, "length_m"),
        width_m: num(f, "width_m"),
        orientation_deg: num(f, "orientation_deg"),
        holes: num(f, "holes") as u32,
        parts: num(f, "parts") as u32,
        depth_m: j.get("depth_m").and_then(Value::as_f64),
        outline: outline_of(j.get("shape")?),
    })
}

/// GeoJSON Polygon / MultiPolygon coordinates as polygons of rings.
pub fn outline_of(shape: &Value) -> Vec<Vec<Vec<[f64; 2]>>> {
    let ring = |r: &Value| -> Vec<[f64; 2]> {
        r.as_array()
            .map(|pts| {
                pts.iter()
                    .filter_map(|p| Some([p.get(0)?.as_f64()?, p.get(1)?.as_f64()?]))
                    .collect()
            })
            .unwrap_or_default()
    };
    let polygon = |p: &Value| -> Vec<Vec<[f64; 2]>> {
        p.as_array()
            .map(|rs| rs.iter().map(ring).collect())
            .unwrap_or_default()
    };
    match shape.get("type").and_then(Value::as_str) {
        Some("Polygon") => shape
            .get("coordinates")
            .map(|c| vec![polygon(c)])
            .unwrap_or_default(),
        Some("MultiPolygon") => shape
            .get("coordinates")
            .and_then(Value::as_array)
            .map(|ps| ps.iter().map(polygon).collect())
            .unwrap_or_default(),
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// A 40 cm window of samples over a 6 cm disc of metal, every coil at `h`,
    /// plus, when `raised`, the same passes again with the head lifted 0.25 m
    /// and reading nonsense.
    fn scan(raised: bool) -> Vec<DetectorSample> {
        let mut out = Vec::new();
        let mut seq = 0;
        for j in 0..40 {
            for i in 0..40 {
                let (x, y) = (i as f64 * 0.01, j as f64 * 0.01);
                let r2 = (x - 0.2f64).powi(2) + (y - 0.2f64).powi(2) + 0.01;
                let v = -98000.0 + 2e-3 / (r2 * r2 * r2);
                let mut push = |h: f64, v: f64| {
                    out.push(DetectorSample {
                        t_s: seq as f64 * 0.03,
                        seq,
                        coil: 1,
                        x_m: x,
                        y_m: y,
                        h_m: h,
                        ch: [0, 0, v as i32],
                        ground_m: None,
                    });
                    seq += 1;
                };
                push(0.1, v);
                if raised && (i + j) % 3 == 0 {
                    push(0.35, -98000.0 + 40_000.0 * ((i * 7 + j * 13) % 5) as f64);
                }
            }
        }
        out
    }

    #[test]
    fn samples_taken_with_the_head_raised_are_left_out() {
        let cfg = || ReconConfig::with_method(demine_recon::Method::Best);
        let clean = reconstruct_samples(&scan(false), 0.2, 0.2, 0.3, cfg()).expect("clean");
        let mixed = reconstruct_samples(&scan(true), 0.2, 0.2, 0.3, cfg()).expect("mixed");
        assert_eq!(clean.json, mixed.json);
        assert_eq!(clean.summary.class, "compact");
    }

    #[test]
    fn outlines_read_both_geometry_types() {
        let p = json!({"type": "Polygon", "coordinates": [[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]]]});
        assert_eq!(outline_of(&p).len(), 1);
        assert_eq!(outline_of(&p)[0][0].len(), 4);
        let m = json!({"type": "MultiPolygon", "coordinates": [[[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]], [[[5.0, 5.0], [6.0, 5.0], [5.0, 6.0]]]]});
        assert_eq!(outline_of(&m).len(), 2);
        assert!(outline_of(&json!({"type": "Point"})).is_empty());
    }
}
