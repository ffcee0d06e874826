//! Gaussian draws from the simulator's seeded generator (Box-Muller), so noise
//! needs no extra distribution crate and stays reproducible.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A standard normal draw.
pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.r#gen::<f64>().max(1e-300);
    let u2: f64 = rng.r#gen::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
