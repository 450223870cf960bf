//! Enhancement and image-metric benchmarks at 640x480 on a rendered reef image
//! (`sim::pair::ideal_pair`'s left view).
//!
//! `cargo bench --bench enhance`

use criterion::{Criterion, criterion_group, criterion_main};
use reefmap::enhance::{
    AdaptiveMedianParams, ClaheParams, DcpParams, EnhanceParams, HazeLinesParams, IamfParams,
    MedianParams, Method, SedimentParams, SedimentStream, adaptive_median, clahe, clahe_gray,
    dehaze, enhance as run_method, haze_lines, iamf, improved_adaptive_median, mean_gradient,
    median, psnr, ssim, uciqe, uiqm,
};
use reefmap::sim::pair::ideal_pair;

fn enhance(c: &mut Criterion) {
    let pair = ideal_pair(640, 480, 580.0, 0.1, 1.6, 7);
    let mut group = c.benchmark_group("enhance");
    group.sample_size(30);
    group.bench_function("clahe/gray/640x480", |b| {
        b.iter(|| clahe_gray(&pair.left, &ClaheParams::default()))
    });
    let gray = image::DynamicImage::ImageLuma8(pair.left.clone());
    for ksize in [3, 5] {
        group.bench_function(format!("median{ksize}/gray/640x480"), |b| {
            b.iter(|| median(&gray, &MedianParams { ksize }))
        });
    }
    group.bench_function("adaptive_median/gray/640x480", |b| {
        b.iter(|| adaptive_median(&gray, &AdaptiveMedianParams::default()))
    });
    // A colour frame: the rendered gray view tinted blue-green.
    let rgb = image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(640, 480, |x, y| {
        let v = pair.left.get_pixel(x, y).0[0];
        image::Rgb([v / 3, v / 2 + 60, v / 2 + 90])
    }));
    group.bench_function("clahe/rgb/640x480", |b| {
        b.iter(|| clahe(&rgb, &ClaheParams::default()))
    });
    for m in [
        Method::GrayWorld,
        Method::WhitePatchP99,
        Method::HistEq,
        Method::HistEqHsv,
        Method::HistEqYcbcr,
        Method::HueGain,
    ] {
        group.bench_function(format!("{m}/rgb/640x480"), |b| {
            b.iter(|| run_method(&rgb, m, &EnhanceParams::default()))
        });
    }
    for (name, img) in [("gray", &gray), ("rgb", &rgb)] {
        for (method, underwater) in [("dcp", false), ("udcp", true)] {
            group.bench_function(format!("{method}/{name}/640x480"), |b| {
                b.iter(|| dehaze(img, &DcpParams::default(), underwater))
            });
        }
    }
    // Haze-lines: seconds per call, so few samples.
    group.sample_size(10);
    for (name, img) in [("gray", &gray), ("rgb", &rgb)] {
        for (method, underwater) in [("hazelines", false), ("hazelines_uw", true)] {
            if name == "gray" && underwater {
                continue; // the same as hazelines on gray
            }
            group.bench_function(format!("{method}/{name}/640x480"), |b| {
                b.iter(|| haze_lines(img, &HazeLinesParams::default(), underwater))
            });
        }
    }
    group.sample_size(30);
    // The sediment pipeline: iamf classifies first (the blue-green colour frame is clean and
    // passes through; a gray frame judged alone is filtered), improved_adaptive_median always
    // filters.
    for (name, img) in [("gray", &gray), ("rgb", &rgb)] {
        group.bench_function(format!("iamf/{name}/640x480"), |b| {
            b.iter(|| iamf(img, &IamfParams::default()))
        });
        group.bench_function(format!("improved_adaptive_median/{name}/640x480"), |b| {
            b.iter(|| improved_adaptive_median(img, &IamfParams::default()))
        });
    }
    // The gray stream classifier with a full 5 s baseline (150 frames at 30 fps) behind it:
    // the cost of judging one frame of a recording.
    group.bench_function("sediment_stream/gray/640x480", |b| {
        let mut stream = SedimentStream::new(SedimentParams::default());
        let frame_ns = 33_333_333;
        for k in 0..150 {
            stream.classify(&gray, k * frame_ns);
        }
        b.iter(|| stream.classify(&gray, 150 * frame_ns))
    });
    let (a, b2) = (
        image::DynamicImage::ImageLuma8(pair.left.clone()),
        image::DynamicImage::ImageLuma8(pair.right.clone()),
    );
    group.bench_function("psnr/gray/640x480", |b| b.iter(|| psnr(&a, &b2)));
    group.bench_function("mean_gradient/rgb/640x480", |b| {
        b.iter(|| mean_gradient(&rgb))
    });
    group.bench_function("uciqe/rgb/640x480", |b| b.iter(|| uciqe(&rgb)));
    group.sample_size(10);
    group.bench_function("ssim/gray/640x480", |b| b.iter(|| ssim(&a, &b2)));
    group.bench_function("uiqm/rgb/640x480", |b| b.iter(|| uiqm(&rgb)));
    group.finish();
}

criterion_group!(benches, enhance);
criterion_main!(benches);
