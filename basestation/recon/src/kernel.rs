//! Point-spread functions of the detector coil: the paper's dipole kernel 1 / r^6 and the
//! kernel of a circular coil loop (its squared field), the blur the deconvolution undoes.
//!
//! A coil of radius `a` at height `z` above a small metal element drives eddy currents and
//! magnetisation in proportion to its field B there, and by reciprocity reads the
//! element's answer through the same B: the response is close to |B|^2. Far from the coil
//! that falls off as the paper's 1 / r^6, but under a loop whose radius is comparable to
//! its height the response is much flatter and wider, which is what the 1 / r^6 kernel at
//! the coil height misses (the old pipeline compensated by fitting a deeper kernel).

use serde::Serialize;

/// Radius of each VMP3 coil loop (m), as the simulator's detector model has it (fitted
/// there to the widths of the real signature maps).
pub const VMP3_COIL_RADIUS_M: f64 = 0.085;

/// Which point-spread function to deconvolve with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum KernelModel {
    /// Dogru & Marques: h(x, y, z) = 1 / (x^2 + y^2 + z^2)^3.
    Dipole,
    /// |B|^2 of a horizontal circular loop of this radius (m), the element at the loop's
    /// axis distance r and depth z below its plane.
    CoilLoop { radius_m: f64 },
}

impl KernelModel {
    /// Unnormalised kernel at horizontal offset (dx, dy) and depth `z_m` below the coil.
    pub fn value(self, dx_m: f64, dy_m: f64, z_m: f64) -> f64 {
        match self {
            KernelModel::Dipole => dipole_kernel(dx_m, dy_m, z_m),
            KernelModel::CoilLoop { radius_m } => {
                let (b_rho, b_z) = loop_field(radius_m, dx_m.hypot(dy_m), z_m);
                b_rho * b_rho + b_z * b_z
            }
        }
    }

    /// Bits that identify the model in a cache key.
    pub(crate) fn key_bits(self) -> u64 {
        match self {
            KernelModel::Dipole => 0,
            KernelModel::CoilLoop { radius_m } => radius_m.to_bits() | 1,
        }
    }
}

/// The paper's coil kernel h(x, y, z) = 1 / (x^2 + y^2 + z^2)^3 (unnormalised).
pub fn dipole_kernel(dx_m: f64, dy_m: f64, z_m: f64) -> f64 {
    let r2 = dx_m * dx_m + dy_m * dy_m + z_m * z_m;
    1.0 / (r2 * r2 * r2)
}

/// Complete elliptic integrals of the first and second kind, (K(m), E(m)), for the
/// parameter m = k^2 in [0, 1), by Gauss's arithmetic-geometric mean.
pub fn elliptic_k_e(m: f64) -> (f64, f64) {
    let m = m.clamp(0.0, 1.0 - 1e-15);
    let (mut a, mut b) = (1.0f64, (1.0 - m).sqrt());
    // E / K = 1 - sum 2^(n-1) c_n^2 with c_0^2 = m and c_{n+1} = (a_n - b_n) / 2.
    let mut weight = 0.5;
    let mut deficit = weight * m;
    for _ in 0..32 {
        let c = 0.5 * (a - b);
        if c.abs() < 1e-16 * a {
            break;
        }
        weight *= 2.0;
        deficit += weight * c * c;
        (a, b) = (0.5 * (a + b), (a * b).sqrt());
    }
    let k = std::f64::consts::FRAC_PI_2 / a;
    (k, k * (1.0 - deficit))
}

/// Field (B_rho, B_z) of a unit-current loop of radius `a_m` at axis distance `rho_m` and
/// height `z_m` relative to its plane, up to the constant mu0 I / (2 pi).
pub fn loop_field(a_m: f64, rho_m: f64, z_m: f64) -> (f64, f64) {
    let (a, rho, z) = (a_m, rho_m.abs(), z_m);
    let far2 = (a + rho) * (a + rho) + z * z;
    let near2 = ((a - rho) * (a - rho) + z * z).max(1e-18);
    if rho < 1e-9 * a {
        // On the axis: B_z = pi a^2 / (a^2 + z^2)^(3/2), no radial field.
        return (
            0.0,
            std::f64::consts::PI * a * a / (a * a + z * z).powf(1.5),
        );
    }
    let (k, e) = elliptic_k_e(4.0 * a * rho / far2);
    let root = far2.sqrt();
    let b_z = (k + (a * a - rho * rho - z * z) / near2 * e) / root;
    let b_rho = z / (rho * root) * ((a * a + rho * rho + z * z) / near2 * e - k);
    (b_rho, b_z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elliptic_integrals_at_known_points() {
        let half_pi = std::f64::consts::FRAC_PI_2;
        for (m, k, e) in [
            (0.0, half_pi, half_pi),
            (0.5, 1.854_074_677_301_372, 1.350_643_881_047_675_5),
            (0.9, 2.578_092_113_348_173, 1.104_774_732_704_073),
        ] {
            let (k2, e2) = elliptic_k_e(m);
            assert!((k - k2).abs() < 1e-12, "K({m}) = {k2}, want {k}");
            assert!((e - e2).abs() < 1e-12, "E({m}) = {e2}, want {e}");
        }
    }

    /// The loop's field by summing Biot-Savart over short straight pieces.
    fn summed_field(a: f64, rho: f64, z: f64) -> (f64, f64) {
        let n = 4000;
        let dt = std::f64::consts::TAU / n as f64;
        let (mut bx, mut bz) = (0.0, 0.0);
        for i in 0..n {
            let t = (i as f64 + 0.5) * dt;
            let (sx, sy) = (a * t.cos(), a * t.sin());
            let (lx, ly) = (-a * t.sin() * dt, a * t.cos() * dt);
            let (rx, ry, rz) = (rho - sx, -sy, z);
            let r3 = (rx * rx + ry * ry + rz * rz).powf(1.5);
            // dl x r with dl = (lx, ly, 0); mu0 I / (4 pi) = 1/2 in these units.
            bx += 0.5 * (ly * rz) / r3;
            bz += 0.5 * (lx * ry - ly * rx) / r3;
        }
        (bx, bz)
    }

    #[test]
    fn loop_field_agrees_with_biot_savart() {
        for (rho, z) in [
            (0.0, 0.1),
            (0.04, 0.1),
            (0.085, 0.1),
            (0.2, 0.12),
            (0.5, 0.1),
        ] {
            let (br, bz) = loop_field(0.085, rho, z);
            let (br2, bz2) = summed_field(0.085, rho, z);
            let scale = br2.abs().max(bz2.abs());
            assert!(
                (br - br2).abs() < 1e-4 * scale && (bz - bz2).abs() < 1e-4 * scale,
                "rho {rho} z {z}: ({br}, {bz}) vs ({br2}, {bz2})"
            );
        }
    }

    #[test]
    fn loop_kernel_is_wider_than_dipole_and_meets_it_far_away() {
        let loop_k = KernelModel::CoilLoop { radius_m: 0.085 };
        let z = 0.1;
        let half = |k: KernelModel| {
            let peak = k.value(0.0, 0.0, z);
            (1..400)
                .map(|i| i as f64 * 0.001)
                .find(|r| k.value(*r, 0.0, z) < 0.5 * peak)
                .unwrap_or(1.0)
        };
        assert!(half(loop_k) > 1.3 * half(KernelModel::Dipole));
        // Far away both fall as 1 / r^6 (the loop's angular factor aside).
        let ratio = |r: f64| loop_k.value(r, 0.0, z) * r.powi(6);
        assert!((ratio(2.0) / ratio(4.0) - 1.0).abs() < 0.05);
    }
}
