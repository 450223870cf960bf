//! ORB extraction and brute-force matching on rendered reef images (`sim::pair::ideal_pair`'s
//! left view), swept over image sizes; the default 1000 features at 640x480 is the figure
//! the feature-matching study depends on.
//!
//! `cargo bench --bench orb`

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use reefmap::sim::pair::ideal_pair;
use reefmap::track::orb::{MatchParams, OrbParams, match_features, orb_features};

fn orb(c: &mut Criterion) {
    let mut group = c.benchmark_group("orb");
    group.sample_size(20);
    let params = OrbParams::default();
    for (w, h) in [(320u32, 240u32), (640, 480), (1024, 768)] {
        let pair = ideal_pair(w, h, 0.9 * f64::from(w), 0.1, 1.6, 7);
        group.bench_with_input(
            BenchmarkId::new("extract_1000", format!("{w}x{h}")),
            &pair.left,
            |b, img| b.iter(|| orb_features(img, &params)),
        );
    }
    let pair = ideal_pair(640, 480, 576.0, 0.1, 1.6, 7);
    let (Ok(fa), Ok(fb)) = (
        orb_features(&pair.left, &params),
        orb_features(&pair.right, &params),
    ) else {
        panic!("ORB extraction failed");
    };
    group.bench_function("match_ratio/1000x1000", |b| {
        b.iter(|| match_features(&fa, &fb, &MatchParams::default()))
    });
    group.finish();
}

criterion_group!(benches, orb);
criterion_main!(benches);
