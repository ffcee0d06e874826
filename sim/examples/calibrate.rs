//! Prints the detector calibration figures: real VMP3 maps (middle coil) versus
//! the simulated map of the reference object (5 cm steel disc, coil at 10 cm).
//!
//! `cargo run --release -p demine-sim --example calibrate`

use std::path::Path;

use demine_sim::calibration::{map_stats, read_csv_grid, reference_target, simulated_maps};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/vmp3");
    let maps = simulated_maps(&reference_target(), 0.10, 0.01, 81)?;
    let sim: Vec<_> = maps.iter().map(map_stats).collect();
    println!("source      ch  peak_counts  half_max_width_cells  width_5pct_cells  skirt_ratio");
    for object in ["Mine01", "Metal01", "Metal02"] {
        for ch in 0..3 {
            let s = map_stats(&read_csv_grid(
                &data.join(format!("{object}/coilMch{ch}.csv")),
            )?);
            println!(
                "{object:<11} {ch}  {:>11.0}  {:>20.1}  {:>16.1}  {:>11.2}",
                s.peak,
                s.half_max_width,
                s.width_5pct,
                s.skirt_ratio()
            );
        }
    }
    for (ch, s) in sim.iter().enumerate() {
        println!(
            "{:<11} {ch}  {:>11.0}  {:>20.1}  {:>16.1}  {:>11.2}",
            "sim(1cm)",
            s.peak,
            s.half_max_width,
            s.width_5pct,
            s.skirt_ratio()
        );
    }
    let p = &sim[2].radial_profile;
    println!(
        "sim ch2 radial profile (1 cm rings): {:?}",
        p.iter()
            .take(25)
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    let r = map_stats(&read_csv_grid(&data.join("Mine01/coilMch2.csv"))?);
    println!(
        "Mine01 ch2 radial profile (cells):   {:?}",
        r.radial_profile
            .iter()
            .take(25)
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    // Off-centre ring of channels 0 and 1 (largest positive value / |peak|).
    for (ch, m) in maps.iter().enumerate().take(2) {
        let base = demine_sim::detector::BASELINES[1][ch] as f64;
        let max = m.values.iter().map(|v| v - base).fold(f64::MIN, f64::max);
        println!(
            "sim ch{ch} positive flank / |peak| = {:.2}",
            max / sim[ch].peak.abs()
        );
    }
    Ok(())
}
