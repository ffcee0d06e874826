//! Speed of the whole pipeline on a 1 m x 1 m window at 1 cm: CSV rows in memory to features.

use criterion::{Criterion, criterion_group, criterion_main};
use demine_recon::{Method, ReconConfig, Reconstructor, parse_samples_csv};

fn window_csv() -> String {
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

fn pipeline(c: &mut Criterion) {
    let csv = window_csv();
    let mut group = c.benchmark_group("csv_to_features_1m_1cm");
    group.sample_size(10);
    for method in [Method::PaperWiener, Method::Best] {
        let mut recon = Reconstructor::new(ReconConfig::with_method(method));
        group.bench_function(format!("{method:?}"), |b| {
            b.iter(|| {
                let samples = parse_samples_csv(&csv).expect("bench CSV parses");
                recon
                    .reconstruct(&samples)
                    .expect("bench window reconstructs")
                    .features
            })
        });
    }
    group.finish();
}

criterion_group!(benches, pipeline);
criterion_main!(benches);
