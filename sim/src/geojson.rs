//! Ground-truth export: target footprints as GeoJSON geometry values in the
//! local field frame (x, y in metres, not lon/lat), rings closed, outer rings
//! counter-clockwise and holes clockwise as RFC 7946 asks.

use serde_json::{Value, json};

use crate::scenario::{Scenario, TargetSpec};
use crate::targets::{Polygon, footprint};

fn ring_value(ring: &[[f64; 2]]) -> Value {
    let mut coords: Vec<Value> = ring.iter().map(|p| json!([p[0], p[1]])).collect();
    if let Some(first) = ring.first() {
        coords.push(json!([first[0], first[1]]));
    }
    Value::Array(coords)
}

fn polygon_coords(poly: &Polygon) -> Value {
    Value::Array(poly.iter().map(|r| ring_value(r)).collect())
}

/// A Polygon for one polygon, else a MultiPolygon.
fn geometry(polys: &[Polygon]) -> Value {
    match polys {
        [one] => json!({ "type": "Polygon", "coordinates": polygon_coords(one) }),
        many => {
            json!({ "type": "MultiPolygon", "coordinates": many.iter().map(polygon_coords).collect::<Vec<_>>() })
        }
    }
}

/// Footprint of one target: a Polygon or a MultiPolygon.
pub fn target_geojson(target: &TargetSpec) -> Value {
    geometry(&footprint(target))
}

/// Footprints of all targets of a scenario as one geometry (a Polygon when
/// there is exactly one polygon, else a MultiPolygon).
pub fn truth_geojson(scenario: &Scenario) -> Value {
    let polys: Vec<Polygon> = scenario.targets.iter().flat_map(footprint).collect();
    geometry(&polys)
}

/// All targets as a FeatureCollection with id, kind, material and depth properties.
pub fn truth_feature_collection(scenario: &Scenario) -> Value {
    let features: Vec<Value> = scenario
        .targets
        .iter()
        .map(|t| {
            json!({
                "type": "Feature",
                "id": t.id,
                "geometry": target_geojson(t),
                "properties": {
                    "id": t.id,
                    "kind": t.kind,
                    "material": t.material,
                    "depth_m": t.depth_m,
                    "x_m": t.x_m,
                    "y_m": t.y_m,
                },
            })
        })
        .collect();
    json!({ "type": "FeatureCollection", "features": features })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::load_scenario;

    #[test]
    fn geometry_types_follow_the_shapes() -> Result<(), crate::SimError> {
        // (scenario, expected type of its truth geometry)
        let cases = [
            ("seed-I-0", "Polygon"),
            ("seed-E-90", "MultiPolygon"),
            ("seed-copper-loop", "Polygon"),
            ("demo-minefield", "MultiPolygon"),
        ];
        for (name, kind) in cases {
            let s = load_scenario(name)?;
            let g = truth_geojson(&s);
            assert_eq!(g["type"], kind, "{name}");
        }
        let s = load_scenario("seed-I-90")?;
        let g = truth_geojson(&s);
        let ring = g["coordinates"][0].as_array().map(Vec::len);
        assert_eq!(ring, Some(5), "closed rectangle");
        // The 90-degree I lies along y.
        let ys: Vec<f64> = g["coordinates"][0]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|p| p[1].as_f64())
            .collect();
        let span = ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - ys.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!((span - 0.32).abs() < 1e-6, "span {span}");
        let fc = truth_feature_collection(&load_scenario("demo-minefield")?);
        assert!(fc["features"].as_array().map_or(0, Vec::len) >= 10);
        Ok(())
    }
}
