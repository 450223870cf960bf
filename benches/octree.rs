//! Map benchmarks (issue 6): fusing one frame of ~20k points into the octree, the memory of
//! the octree when the same patch is seen 10 vs 100 times (printed: it must stay flat), and
//! surface-nets extraction on a 1 m² patch at 1 cm and 2 cm.
//!
//! The frame is a 1 m x 0.8 m patch of a wavy reef surface seen from 1.6 m above, with the
//! depth noise of a 10 cm / 500 px rig (sigma_z ~ 1.2 cm along the ray, 1 mm across), seeded.
//!
//! `cargo bench --bench octree`

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::{Matrix3, Vector3};
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use reefmap::map::{MapPoint, MeshParams, Octree, OctreeParams, extract_mesh};

fn height(x: f64, y: f64) -> f64 {
    0.05 * (4.0 * x).sin() * (3.0 * y).cos() + 0.02 * (11.0 * x + 7.0 * y).sin()
}

/// One frame: a grid of `nx x ny` points over `w x h` metres, noisy along the ray to `eye`.
fn frame(nx: usize, ny: usize, w: f64, h: f64, eye: Vector3<f64>, seed: u64) -> Vec<MapPoint> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (sigma_ray, sigma_across) = (0.012, 0.001);
    (0..nx * ny)
        .map(|i| {
            let x = w * (i % nx) as f64 / nx as f64;
            let y = h * (i / nx) as f64 / ny as f64;
            let truth = Vector3::new(x, y, height(x, y));
            let ray = (truth - eye).normalize();
            let cov = ray * ray.transpose() * (sigma_ray * sigma_ray - sigma_across * sigma_across)
                + Matrix3::identity() * sigma_across * sigma_across;
            let noise: f64 = rng.sample(StandardNormal);
            let across = Vector3::new(
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
                0.0,
            ) * sigma_across;
            MapPoint {
                p_in_world: truth + ray * noise * sigma_ray + across,
                cov_in_world: cov,
                color: [120, 140, 160],
            }
        })
        .collect()
}

fn insert(c: &mut Criterion) {
    let eye = Vector3::new(0.5, 0.4, 1.6);
    let pts = frame(160, 128, 1.0, 0.8, eye, 1);
    let mut group = c.benchmark_group("octree_insert");
    group.sample_size(20);
    group.bench_with_input(BenchmarkId::new("frame", pts.len()), &pts, |b, pts| {
        let mut tree = Octree::new(OctreeParams::default()).expect("params");
        tree.insert(pts, eye);
        b.iter(|| tree.insert(pts, eye));
    });
    group.finish();

    // Memory: the same patch seen again must not grow the octree.
    for frames in [10usize, 100] {
        let mut tree = Octree::new(OctreeParams::default()).expect("params");
        for f in 0..frames {
            tree.insert(&frame(160, 128, 1.0, 0.8, eye, 100 + (f % 10) as u64), eye);
        }
        println!(
            "octree memory after {frames} frames of the same patch: {} leaves, {} bytes \
             ({:.1} MiB), {} observations",
            tree.len(),
            tree.memory_bytes(),
            tree.memory_bytes() as f64 / (1024.0 * 1024.0),
            tree.observations()
        );
    }
}

fn mesh(c: &mut Criterion) {
    let eye = Vector3::new(0.5, 0.5, 1.6);
    let mut tree = Octree::new(OctreeParams::default()).expect("params");
    for f in 0..5 {
        tree.insert(&frame(200, 200, 1.0, 1.0, eye, 10 + f), eye);
    }
    let mut group = c.benchmark_group("mesh_1m2");
    group.sample_size(10);
    for (name, level) in [
        ("1cm", tree.finest_level()),
        ("2cm", tree.finest_level() - 1),
    ] {
        let m = extract_mesh(&tree, level, &MeshParams::default()).expect("mesh");
        println!(
            "mesh at {name}: {} vertices, {} triangles",
            m.vertices.len(),
            m.triangles.len()
        );
        group.bench_with_input(BenchmarkId::new("surface_nets", name), &level, |b, &l| {
            b.iter(|| extract_mesh(&tree, l, &MeshParams::default()).expect("mesh"));
        });
    }
    group.finish();
}

criterion_group!(benches, insert, mesh);
criterion_main!(benches);
