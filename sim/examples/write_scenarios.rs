//! Writes every built-in scenario to `deploy/scenarios/NAME.toml` (run from the
//! workspace root after changing a built-in; a test checks the files match).

use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = Path::new("deploy/scenarios");
    std::fs::create_dir_all(dir)?;
    for name in demine_sim::builtin_scenario_names() {
        let scenario = demine_sim::load_scenario(name)?;
        let header = format!(
            "# Built-in demine scenario {name:?}; generated from sim/src/builtin.rs by\n\
             # `cargo run -p demine-sim --example write_scenarios`. Format: sim/README.md.\n\n"
        );
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, header + &scenario.to_toml()?)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
