use demine_recon::{ReconConfig, Reconstructor, parse_coil_samples_csv};
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let coils = parse_coil_samples_csv(&text).unwrap();
    let refs: Vec<&[demine_recon::Sample]> = coils.iter().map(|c| c.as_slice()).collect();
    let mut r = Reconstructor::new(ReconConfig::default());
    let out = r.reconstruct_coils(&refs).unwrap();
    let e = &out.estimate;
    println!(
        "estimate {}x{} at ({:.3},{:.3}) cell {} threshold {:.1}",
        e.nx, e.ny, e.x0_m, e.y0_m, e.cell_m, out.threshold
    );
    let max = e.values.iter().cloned().fold(0.0, f64::max);
    for j in (0..e.ny).rev().step_by(1) {
        let row: String = (0..e.nx)
            .map(|i| {
                let v = e.values[e.index(i, j)];
                let m = out.mask[e.index(i, j)];
                let d = ((v / max) * 9.99).floor().clamp(0.0, 9.0) as u8;
                if m {
                    (b'A' + d) as char
                } else if d == 0 {
                    '.'
                } else {
                    (b'0' + d) as char
                }
            })
            .collect();
        println!("{:7.3} {}", e.y_m(j), row);
    }
}
