//! WGS84 latitude/longitude to the field's local ENU frame and back.
//!
//! The field frame is a local tangent plane at a configured origin. Over a
//! minefield (hundreds of metres) the plane approximation with the WGS84
//! meridian and prime-vertical radii of curvature at the origin is accurate to
//! millimetres, which is far below RTK GNSS noise.

use serde::{Deserialize, Serialize};

const WGS84_A_M: f64 = 6_378_137.0;
const WGS84_F: f64 = 1.0 / 298.257_223_563;

/// The lat/lon origin of a field's local ENU frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeoOrigin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    #[serde(default)]
    pub alt_m: f64,
}

impl Default for GeoOrigin {
    /// Coimbra, Portugal (ISR's test field area), a harmless default for demos.
    fn default() -> Self {
        Self {
            lat_deg: 40.186_1,
            lon_deg: -8.415_6,
            alt_m: 0.0,
        }
    }
}

impl GeoOrigin {
    fn radii_m(&self) -> (f64, f64) {
        let e2 = WGS84_F * (2.0 - WGS84_F);
        let s = self.lat_deg.to_radians().sin();
        let d = 1.0 - e2 * s * s;
        let meridian = WGS84_A_M * (1.0 - e2) / (d * d.sqrt());
        let prime_vertical = WGS84_A_M / d.sqrt();
        (meridian, prime_vertical)
    }

    /// WGS84 (lat, lon) in degrees to local (east, north) in metres.
    pub fn to_enu(&self, lat_deg: f64, lon_deg: f64) -> (f64, f64) {
        let (m, n) = self.radii_m();
        let east = (lon_deg - self.lon_deg).to_radians() * n * self.lat_deg.to_radians().cos();
        let north = (lat_deg - self.lat_deg).to_radians() * m;
        (east, north)
    }

    /// Local (east, north) in metres to WGS84 (lat, lon) in degrees.
    pub fn to_wgs84(&self, east_m: f64, north_m: f64) -> (f64, f64) {
        let (m, n) = self.radii_m();
        let lat = self.lat_deg + (north_m / m).to_degrees();
        let lon = self.lon_deg + (east_m / (n * self.lat_deg.to_radians().cos())).to_degrees();
        (lat, lon)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_exact_to_a_millimetre() {
        let o = GeoOrigin::default();
        for (e, n) in [(0.0, 0.0), (15.0, -10.0), (-250.0, 400.0)] {
            let (lat, lon) = o.to_wgs84(e, n);
            let (e2, n2) = o.to_enu(lat, lon);
            assert!((e - e2).abs() < 1e-3 && (n - n2).abs() < 1e-3);
        }
    }

    #[test]
    fn one_arc_second_of_latitude_is_about_31_metres() {
        let o = GeoOrigin {
            lat_deg: 45.0,
            lon_deg: 0.0,
            alt_m: 0.0,
        };
        let (_, n) = o.to_enu(45.0 + 1.0 / 3600.0, 0.0);
        assert!((n - 30.87).abs() < 0.05, "{n}");
    }
}
