//! Speed of the whole pipeline on a 1 m x 1 m window at 1 cm: CSV rows in memory to
//! features. `examples/speed.rs` times the same window against the scikit-image script.

use criterion::{Criterion, criterion_group, criterion_main};
use demine_recon::{Method, ReconConfig, Reconstructor, parse_samples_csv};

#[path = "support/window.rs"]
mod window;
use window::window_csv;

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
