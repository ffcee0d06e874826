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
}

/// Reconstructs the samples that fall in the square window around (cx, cy)
/// with the given method.
pub fn reconstruct_samples(
    samples: &[DetectorSample],
    cx: f64,
    cy: f64,
    half_m: f64,
    method: demine_recon::Method,
) -> Result<Output, demine_recon::ReconError> {
    // Each coil has its own baseline: keep them apart for the gridding.
    let mut coils: [Vec<Sample>; 3] = Default::default();
    for s in samples
        .iter()
        .filter(|s| (s.x_m - cx).abs() <= half_m && (s.y_m - cy).abs() <= half_m)
    {
        coils[usize::from(s.coil.min(2))].push(Sample {
            x: s.x_m,
            y: s.y_m,
            h: s.h_m,
            value: f64::from(s.ch[2]),
        });
    }
    let groups: Vec<&[Sample]> = coils
        .iter()
        .filter(|c| !c.is_empty())
        .map(Vec::as_slice)
        .collect();
    let mut rec = Reconstructor::new(ReconConfig::with_method(method));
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
    Ok(Output { json, png, summary })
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
