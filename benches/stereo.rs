//! Disparity benchmarks (fast and quality modes) and the rectifying remap on simulated rectified pairs (`sim::pair::ideal_pair`: the reef seen
//! from 1.6 m, 10 cm baseline), sizes swept; 64 disparities at 640x480 as the issue asks.
//!
//! `cargo bench --bench stereo`

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use reefmap::sim::pair::ideal_pair;
use reefmap::stereo::compute_disparity;
use reefmap::stereo::disparity::{DisparityMode, DisparityParams};

fn disparity(c: &mut Criterion) {
    let mut group = c.benchmark_group("disparity");
    group.sample_size(20);
    for (w, h, focal, disparities) in [
        (320u32, 240u32, 290.0, 32u32),
        (640, 480, 580.0, 64),
        (1024, 768, 928.0, 96),
    ] {
        let pair = ideal_pair(w, h, focal, 0.1, 1.6, 7);
        for mode in [DisparityMode::Fast, DisparityMode::Quality] {
            if mode == DisparityMode::Quality && w > 640 {
                continue;
            }
            let params = DisparityParams {
                mode,
                num_disparities: disparities,
                ..DisparityParams::default()
            };
            group.bench_with_input(
                BenchmarkId::new(
                    format!("{mode:?}").to_lowercase(),
                    format!("{w}x{h}x{disparities}"),
                ),
                &pair,
                |b, p| b.iter(|| compute_disparity(&p.left, &p.right, &params).expect("disparity")),
            );
        }
    }
    group.finish();
}

fn rectify(c: &mut Criterion) {
    use reefmap::rig::rigfile::Rig;
    use reefmap::stereo::rectify::{Rectification, RectifyParams};
    let rig = Rig::load("aquasensor-v1").expect("shipped rig");
    let mut group = c.benchmark_group("rectify");
    group.sample_size(20);
    group.bench_function("new/aquasensor-v1", |b| {
        b.iter(|| {
            Rectification::new(&rig.calib, &[0, 1, 2], &RectifyParams::default())
                .expect("rectification")
        })
    });
    let rect = Rectification::new(&rig.calib, &[0, 1, 2], &RectifyParams::default())
        .expect("rectification");
    let pair = ideal_pair(640, 480, 580.0, 0.1, 1.6, 7);
    group.bench_function("remap/640x480", |b| {
        b.iter(|| rect.remap(1, &pair.left).expect("remap"))
    });
    // The timings `stereo::rectify`'s tests printed before: the colour remap and the f64
    // reference the remaps are tested against.
    let rgb = image::DynamicImage::ImageLuma8(pair.left.clone()).to_rgb8();
    group.bench_function("remap_rgb/640x480", |b| {
        b.iter(|| rect.remap_rgb(1, &rgb).expect("remap"))
    });
    group.sample_size(10);
    group.bench_function("remap_reference/640x480", |b| {
        b.iter(|| rect.remap_reference(1, &pair.left).expect("remap"))
    });
    group.finish();
}

criterion_group!(benches, disparity, rectify);
criterion_main!(benches);
