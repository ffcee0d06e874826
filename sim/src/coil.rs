//! Primary magnetic field of a circular, horizontal coil loop (off-axis, exact),
//! from the complete elliptic integrals K and E computed by the
//! arithmetic-geometric mean. This is the physical kernel the detector model
//! integrates over target elements; it is not the paper's 1/r^6 dipole kernel.
//!
//! Units: the field is given for current I with mu0 I / (2 pi) = 1, so it has
//! units of 1/m; gains elsewhere absorb the constant.

/// Complete elliptic integrals of the first and second kind, K(m) and E(m),
/// with parameter m = k^2 in [0, 1).
pub fn elliptic_ke(m: f64) -> (f64, f64) {
    let mut a = 1.0f64;
    let mut b = (1.0 - m).max(0.0).sqrt();
    let mut c2 = m;
    let mut pow = 0.5;
    let mut sum = pow * c2;
    for _ in 0..20 {
        if c2 < 1e-30 {
            break;
        }
        let an = 0.5 * (a + b);
        let bn = (a * b).sqrt();
        let c = 0.5 * (a - b);
        c2 = c * c;
        pow *= 2.0;
        sum += pow * c2;
        a = an;
        b = bn;
    }
    let k = std::f64::consts::FRAC_PI_2 / a;
    (k, k * (1.0 - sum))
}

/// Field (B_rho, B_z) of a loop of radius `a` at radial distance `rho` from its
/// axis and height `z` relative to its plane.
pub fn loop_field(a: f64, rho: f64, z: f64) -> (f64, f64) {
    let pi = std::f64::consts::PI;
    let r2 = a * a + z * z;
    if rho < 1e-6 * a {
        // Near the axis: B_z on axis, B_rho from div B = 0 to first order.
        let bz = pi * a * a / r2.powf(1.5);
        let brho = 1.5 * pi * a * a * z * rho / r2.powf(2.5);
        return (brho, bz);
    }
    let ap2 = (a + rho) * (a + rho) + z * z;
    let am2 = (a - rho) * (a - rho) + z * z;
    let m = 4.0 * a * rho / ap2;
    let (k, e) = elliptic_ke(m);
    let sq = ap2.sqrt();
    let bz = (k + (a * a - rho * rho - z * z) / am2 * e) / sq;
    let brho = z / (rho * sq) * (-k + (a * a + rho * rho + z * z) / am2 * e);
    (brho, bz)
}

/// Field vector at point `p` of a horizontal loop of radius `a` centred at `c`.
pub fn loop_field_at(a: f64, c: [f64; 3], p: [f64; 3]) -> [f64; 3] {
    let dx = p[0] - c[0];
    let dy = p[1] - c[1];
    let z = p[2] - c[2];
    let rho = dx.hypot(dy);
    let (brho, bz) = loop_field(a, rho, z);
    if rho < 1e-12 {
        return [0.0, 0.0, bz];
    }
    [brho * dx / rho, brho * dy / rho, bz]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Biot-Savart sum over a loop cut into many straight pieces.
    fn biot_savart(a: f64, rho: f64, z: f64) -> (f64, f64) {
        let n = 20_000;
        let p = [rho, 0.0, z];
        let mut b = [0.0f64; 3];
        for i in 0..n {
            let t = std::f64::consts::TAU * (i as f64 + 0.5) / n as f64;
            let dt = std::f64::consts::TAU / n as f64;
            let src = [a * t.cos(), a * t.sin(), 0.0];
            let dl = [-a * t.sin() * dt, a * t.cos() * dt, 0.0];
            let r = [p[0] - src[0], p[1] - src[1], p[2] - src[2]];
            let r3 = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).powf(1.5);
            // mu0 I / (4 pi) dl x r / r^3, with mu0 I / (2 pi) = 1.
            b[0] += 0.5 * (dl[1] * r[2] - dl[2] * r[1]) / r3;
            b[1] += 0.5 * (dl[2] * r[0] - dl[0] * r[2]) / r3;
            b[2] += 0.5 * (dl[0] * r[1] - dl[1] * r[0]) / r3;
        }
        (b[0], b[2])
    }

    #[test]
    fn elliptic_integrals_match_known_values() {
        let half_pi = std::f64::consts::FRAC_PI_2;
        let cases = [
            (0.0, half_pi, half_pi),
            (0.5, 1.854_074_677_301_372, 1.350_643_881_047_675_5),
        ];
        for (m, k, e) in cases {
            let (k2, e2) = elliptic_ke(m);
            assert!(
                (k - k2).abs() < 1e-12 && (e - e2).abs() < 1e-12,
                "m={m}: {k2} {e2}"
            );
        }
    }

    #[test]
    fn loop_field_matches_biot_savart() {
        let a = 0.085;
        for (rho, z) in [
            (0.0, 0.1),
            (0.05, 0.1),
            (0.085, 0.05),
            (0.2, 0.1),
            (0.3, -0.2),
            (0.5, 0.02),
        ] {
            let (br, bz) = loop_field(a, rho, z);
            let (br2, bz2) = biot_savart(a, rho, z);
            let scale = br2.abs().max(bz2.abs());
            assert!(
                (br - br2).abs() < 1e-4 * scale && (bz - bz2).abs() < 1e-4 * scale,
                "rho={rho} z={z}: ({br},{bz}) vs ({br2},{bz2})"
            );
        }
    }
}
