//! The benchmark window shared by `benches/recon.rs` and `examples/speed.rs`: 1 m x 1 m
//! at 1 cm (10,000 CSV rows), a 32 cm strip under the paper's kernel at 10 cm.

/// CSV text `x,y,h,value` of the window.
pub fn window_csv() -> String {
    let mut csv = String::from("x,y,h,value\n");
    for j in 0..100 {
        for i in 0..100 {
            let (x, y) = (i as f64 * 0.01, j as f64 * 0.01);
            let mut v = -98482.0;
            for k in 0..32 {
                let (mx, my) = (0.34 + k as f64 * 0.01, 0.5);
                let r2 = (x - mx).powi(2) + (y - my).powi(2) + 0.01;
                v += 4e-5 / (r2 * r2 * r2);
            }
            csv.push_str(&format!("{x:.3},{y:.3},0.100,{v:.1}\n"));
        }
    }
    csv
}
