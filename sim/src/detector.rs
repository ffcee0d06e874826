//! VMP3-like pulse-induction detector: three coils, three channels each,
//! 30 samples/s of integer counts on per-channel baselines, with a first-order
//! response lag, slow drift, white noise and saturation.
//!
//! Physics: each coil is a horizontal circular loop of radius `COIL_RADIUS_M`.
//! Its exact primary field B (see `coil`) is evaluated at every element of every
//! nearby target. By reciprocity the coil receives the element's response to
//! B through the same B, so an element contributes a quadratic form in B:
//! eddy currents `w_ax (B.u)^2 + w_tr |B x u|^2` and, for steel, magnetisation
//! in the same form with its own weights. Channels are time gates: each mixes
//! the eddy and the magnetic parts with material-dependent gate factors and its
//! own signs. Channel 2 (the paper's third channel) adds both with a positive
//! sign and so rises monotonically with metal near the coil; channels 0 and 1
//! subtract the eddy part and add the magnetic part, so over steel they swing
//! negative above the object and positive on its flanks (where the field at the
//! object turns horizontal), as the real recordings do.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::coil::{loop_field, loop_field_at};
use crate::noise::gauss;
use crate::scenario::{Material, SoilSpec};
use crate::targets::TargetBody;

/// Radius of each coil loop (m); calibrated against the real maps' widths.
pub const COIL_RADIUS_M: f64 = 0.085;
/// Sample rate of each coil (Hz).
pub const SAMPLE_RATE_HZ: f64 = 30.0;
/// First-order response time constant (s).
pub const RESPONSE_TIME_S: f64 = 0.08;
/// Baselines per coil (L, M, R) and channel, from the real recordings.
pub const BASELINES: [[i32; 3]; 3] = [
    [-156_900, -139_615, -103_957],
    [-155_981, -129_075, -98_482],
    [-213_120, -188_696, -98_583],
];
/// Counts per unit eddy response, per channel (sign = channel polarity).
pub const EDDY_GAIN: [f64; 3] = [-1.02e8, -2.98e8, 7.23e7];
/// Counts per unit magnetic response, per channel.
pub const MAG_GAIN: [f64; 3] = [1.41e8, 3.19e8, 8.68e7];
/// White noise per channel (counts, 1 sigma).
pub const NOISE_COUNTS: [f64; 3] = [40.0, 60.0, 25.0];
/// Drift random walk per channel (counts per sqrt(s)) and its mean-reversion time (s).
pub const DRIFT_COUNTS_PER_SQRT_S: [f64; 3] = [6.0, 8.0, 4.0];
pub const DRIFT_TIME_S: f64 = 300.0;
/// Largest deviation from the baseline the front end passes (counts).
pub const SATURATION_COUNTS: f64 = 400_000.0;
/// Largest value the 6-hex-digit frame can carry.
pub const FRAME_MAX_COUNTS: i32 = 0xFF_FFFF;
/// Targets further than this from a coil (beyond their bounding radius) are skipped (m).
pub const CULL_DISTANCE_M: f64 = 0.7;
/// Closest vertical approach of the coil plane to an element (housing) (m).
pub const MIN_VERTICAL_GAP_M: f64 = 0.01;
/// Apparent susceptibility of a steel element's magnetic weight, used to put
/// soil susceptibility on the same scale.
pub const STEEL_APPARENT_SUSCEPTIBILITY: f64 = 3.0;

/// Eddy gate factors (early, middle, late) of a material.
pub fn eddy_gates(m: Material) -> [f64; 3] {
    match m {
        Material::Steel => [0.6, 0.5, 0.3],
        Material::Copper => [1.0, 1.0, 1.0],
        Material::Aluminium => [0.8, 0.75, 0.6],
    }
}

/// Magnetic gate factors of a material (zero for non-ferrous metals).
pub fn magnetic_gates(m: Material) -> [f64; 3] {
    match m {
        Material::Steel => [1.0, 0.5, 0.25],
        Material::Copper | Material::Aluminium => [0.0; 3],
    }
}

/// Gate factors of magnetic (viscous) soil.
const SOIL_GATES: [f64; 3] = [1.0, 0.8, 0.6];

/// One sample of one coil: raw counts of channels 0, 1, 2.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DetectorReading {
    pub t_s: f64,
    /// 0 = left, 1 = middle, 2 = right.
    pub coil: u8,
    pub counts: [i32; 3],
}

#[derive(Debug, Clone, Copy)]
struct Prepared {
    p: [f64; 3],
    u: [f64; 3],
    ax: [f64; 3],
    tr: [f64; 3],
}

#[derive(Debug, Clone)]
struct PreparedTarget {
    centre: [f64; 3],
    radius: f64,
    elements: Vec<Prepared>,
}

/// The noiseless part of the detector: targets and soil as channel responses.
#[derive(Debug, Clone)]
pub struct DetectorPhysics {
    targets: Vec<PreparedTarget>,
    soil_scale: [f64; 3],
}

impl DetectorPhysics {
    /// Precomputes per-element channel coefficients.
    pub fn new(bodies: &[TargetBody], soil: &SoilSpec) -> Self {
        let targets = bodies
            .iter()
            .map(|b| {
                let eg = eddy_gates(b.material);
                let mg = magnetic_gates(b.material);
                let elements = b
                    .elements
                    .iter()
                    .map(|e| {
                        let mut ax = [0.0; 3];
                        let mut tr = [0.0; 3];
                        for c in 0..3 {
                            let ke = EDDY_GAIN[c] * eg[c];
                            let km = MAG_GAIN[c] * mg[c];
                            ax[c] = ke * e.w.eddy_ax + km * e.w.mag_ax;
                            tr[c] = ke * e.w.eddy_tr + km * e.w.mag_tr;
                        }
                        Prepared {
                            p: e.p,
                            u: e.u,
                            ax,
                            tr,
                        }
                    })
                    .collect();
                PreparedTarget {
                    centre: b.centre,
                    radius: b.radius,
                    elements,
                }
            })
            .collect();
        let chi = soil.susceptibility_si / STEEL_APPARENT_SUSCEPTIBILITY;
        let soil_scale = [0, 1, 2].map(|c| MAG_GAIN[c] * SOIL_GATES[c] * chi);
        Self {
            targets,
            soil_scale,
        }
    }

    /// Noiseless deviation from the baseline of a coil centred at `coil`
    /// (field frame), whose plane is `soil_gap_m` above the soil surface.
    pub fn response(&self, coil: [f64; 3], soil_gap_m: f64) -> [f64; 3] {
        let mut out = [0.0; 3];
        for t in &self.targets {
            let d = ((t.centre[0] - coil[0]).powi(2)
                + (t.centre[1] - coil[1]).powi(2)
                + (t.centre[2] - coil[2]).powi(2))
            .sqrt();
            if d - t.radius > CULL_DISTANCE_M {
                continue;
            }
            for e in &t.elements {
                let p = [e.p[0], e.p[1], e.p[2].min(coil[2] - MIN_VERTICAL_GAP_M)];
                let b = loop_field_at(COIL_RADIUS_M, coil, p);
                let bu = b[0] * e.u[0] + b[1] * e.u[1] + b[2] * e.u[2];
                let b2 = b[0] * b[0] + b[1] * b[1] + b[2] * b[2];
                let ax = bu * bu;
                let tr = (b2 - ax).max(0.0);
                for c in 0..3 {
                    out[c] += e.ax[c] * ax + e.tr[c] * tr;
                }
            }
        }
        if self.soil_scale.iter().any(|&s| s != 0.0) {
            let s = soil_integral(soil_gap_m);
            for c in 0..3 {
                out[c] += self.soil_scale[c] * s;
            }
        }
        out
    }
}

/// Heights (log-spaced) of the soil table.
const SOIL_TABLE_MIN_M: f64 = 0.005;
const SOIL_TABLE_MAX_M: f64 = 2.0;
const SOIL_TABLE_N: usize = 40;

fn soil_table() -> &'static [f64; SOIL_TABLE_N] {
    static TABLE: std::sync::OnceLock<[f64; SOIL_TABLE_N]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = [0.0; SOIL_TABLE_N];
        for (k, v) in t.iter_mut().enumerate() {
            *v = half_space_integral(soil_table_height(k));
        }
        t
    })
}

fn soil_table_height(k: usize) -> f64 {
    let f = k as f64 / (SOIL_TABLE_N - 1) as f64;
    SOIL_TABLE_MIN_M * (SOIL_TABLE_MAX_M / SOIL_TABLE_MIN_M).powf(f)
}

/// Integral of |B|^2 over the half-space more than `h` below the coil plane.
fn half_space_integral(h: f64) -> f64 {
    let n = 90;
    let extent = 3.0;
    let mut sum = 0.0;
    // Quadratic grids put more points near the coil.
    for i in 0..n {
        let (r0, r1) = (
            extent * (i as f64 / n as f64).powi(2),
            extent * ((i + 1) as f64 / n as f64).powi(2),
        );
        let rho = 0.5 * (r0 + r1);
        for j in 0..n {
            let (d0, d1) = (
                extent * (j as f64 / n as f64).powi(2),
                extent * ((j + 1) as f64 / n as f64).powi(2),
            );
            let z = -(h + 0.5 * (d0 + d1));
            let (br, bz) = loop_field(COIL_RADIUS_M, rho, z);
            sum += (br * br + bz * bz) * std::f64::consts::TAU * rho * (r1 - r0) * (d1 - d0);
        }
    }
    sum
}

/// Soil integral at gap `h`, interpolated in log-log from the table.
pub fn soil_integral(h: f64) -> f64 {
    let table = soil_table();
    let h = h.clamp(SOIL_TABLE_MIN_M, SOIL_TABLE_MAX_M);
    let f = (h / SOIL_TABLE_MIN_M).ln() / (SOIL_TABLE_MAX_M / SOIL_TABLE_MIN_M).ln()
        * (SOIL_TABLE_N - 1) as f64;
    let k = (f as usize).min(SOIL_TABLE_N - 2);
    let t = f - k as f64;
    (table[k].ln() * (1.0 - t) + table[k + 1].ln() * t).exp()
}

/// Lag, drift, noise and quantisation of the three coils' electronics.
#[derive(Debug, Clone)]
pub struct DetectorElectronics {
    lag: [[f64; 3]; 3],
    drift: [[f64; 3]; 3],
    last_t: Option<f64>,
    noise_scale: f64,
    drift_scale: f64,
}

impl DetectorElectronics {
    pub fn new(noise_scale: f64, drift_scale: f64) -> Self {
        Self {
            lag: [[0.0; 3]; 3],
            drift: [[0.0; 3]; 3],
            last_t: None,
            noise_scale,
            drift_scale,
        }
    }

    /// Turns the three coils' noiseless responses at time `t_s` into readings.
    pub fn sample(
        &mut self,
        t_s: f64,
        responses: [[f64; 3]; 3],
        rng: &mut ChaCha8Rng,
    ) -> [DetectorReading; 3] {
        let dt = self.last_t.map_or(0.0, |t0| (t_s - t0).max(0.0));
        let alpha = if self.last_t.is_none() {
            1.0
        } else {
            1.0 - (-dt / RESPONSE_TIME_S).exp()
        };
        self.last_t = Some(t_s);
        let mut out = [DetectorReading {
            t_s,
            coil: 0,
            counts: [0; 3],
        }; 3];
        for coil in 0..3 {
            let mut counts = [0; 3];
            for c in 0..3 {
                let lag = &mut self.lag[coil][c];
                *lag += alpha * (responses[coil][c] - *lag);
                let drift = &mut self.drift[coil][c];
                *drift += -*drift * dt / DRIFT_TIME_S
                    + self.drift_scale * DRIFT_COUNTS_PER_SQRT_S[c] * dt.sqrt() * gauss(rng);
                let dev = *lag + *drift + self.noise_scale * NOISE_COUNTS[c] * gauss(rng);
                let dev = dev.clamp(-SATURATION_COUNTS, SATURATION_COUNTS);
                let v = (f64::from(BASELINES[coil][c]) + dev).round();
                counts[c] =
                    v.clamp(-f64::from(FRAME_MAX_COUNTS), f64::from(FRAME_MAX_COUNTS)) as i32;
            }
            out[coil] = DetectorReading {
                t_s,
                coil: coil as u8,
                counts,
            };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn magnetic_soil_adds_a_height_dependent_positive_background() {
        let none = DetectorPhysics::new(&[], &SoilSpec::default());
        assert_eq!(none.response([0.0, 0.0, 0.1], 0.1), [0.0; 3]);
        let soil = DetectorPhysics::new(
            &[],
            &SoilSpec {
                susceptibility_si: 1e-4,
            },
        );
        let mut last = [0.0; 3];
        for h in [0.4, 0.2, 0.1, 0.05, 0.02] {
            let r = soil.response([0.0, 0.0, h], h);
            for c in 0..3 {
                assert!(
                    r[c] > last[c],
                    "channel {c} at {h} m: {} after {}",
                    r[c],
                    last[c]
                );
            }
            last = r;
        }
        assert!(
            last[2] > 10.0 && last[2] < 1.0e5,
            "soil signal at 2 cm: {}",
            last[2]
        );
    }

    #[test]
    fn electronics_lag_and_quantise() {
        let mut e = DetectorElectronics::new(0.0, 0.0);
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        let zero = e.sample(0.0, [[0.0; 3]; 3], &mut rng);
        assert_eq!(zero[1].counts, BASELINES[1]);
        let step = [[1000.0; 3]; 3];
        let first = e.sample(1.0 / 30.0, step, &mut rng);
        let expected = 1000.0 * (1.0 - (-1.0 / 30.0 / RESPONSE_TIME_S).exp());
        assert!((f64::from(first[1].counts[2] - BASELINES[1][2]) - expected).abs() <= 0.5);
        let big = e.sample(2.0, [[1e9; 3]; 3], &mut rng);
        assert_eq!(
            big[0].counts[0],
            (f64::from(BASELINES[0][0]) + SATURATION_COUNTS) as i32
        );
    }
}
