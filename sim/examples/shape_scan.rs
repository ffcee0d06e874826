//! Runs the scripted shape scan of a scenario and prints a summary, or with
//! `--csv` the samples as `t_s,coil,x,y,h,value` lines.
//!
//! `cargo run --release -p demine-sim --example shape_scan -- seed-L-45 [seed] [--csv]`

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().map_or("seed-I-0", String::as_str);
    let seed = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let csv = args.iter().any(|a| a == "--csv");
    let scenario = demine_sim::load_scenario(name)?;
    let scan = demine_sim::scripted_shape_scan(&scenario, seed)?;
    if csv {
        println!("t_s,coil,x,y,h,value");
        for s in &scan.samples {
            println!(
                "{:.4},{},{:.4},{:.4},{:.4},{}",
                s.t_s, s.coil, s.x, s.y, s.h, s.value
            );
        }
        return Ok(());
    }
    let base = f64::from(demine_sim::detector::BASELINES[1][2]);
    let peak = scan
        .samples
        .iter()
        .filter(|s| s.coil == 1)
        .map(|s| s.value - base)
        .fold(f64::MIN, f64::max);
    println!(
        "scenario={name} target={} samples={} duration_s={:.1} window={:?} middle_coil_peak_counts={peak:.0}",
        scan.target_id,
        scan.samples.len(),
        scan.duration_s,
        scan.window
    );
    Ok(())
}
