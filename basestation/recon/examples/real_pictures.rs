//! Pictures and results of the three real VMP3 recordings for docs/reconstruction.md.
//!
//! Run: `cargo run --release -p demine-recon --example real_pictures -- OUT_DIR`.

use std::path::PathBuf;

use demine_recon::{ReconConfig, Reconstructor, parse_grid_csv, render_png, result_json};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "docs/img".into()));
    std::fs::create_dir_all(&out)?;
    let data =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/vmp3-signatures");
    let mut recon = Reconstructor::new(ReconConfig::for_map());
    for object in ["Mine01", "Metal01", "Metal02"] {
        let text = std::fs::read_to_string(data.join(object).join("coilMch2.csv"))?;
        let samples = parse_grid_csv(&text, 0.01, 0.10)?;
        let r = recon.reconstruct(&samples)?;
        std::fs::write(
            out.join(format!("recon-real-{}.png", object.to_lowercase())),
            render_png(&r),
        )?;
        let mut j = result_json(&r);
        j["shape"] = serde_json::Value::from("(omitted)");
        println!("{object}: {j}");
    }
    Ok(())
}
