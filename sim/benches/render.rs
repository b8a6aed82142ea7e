//! One 1280×1024 structured-light frame of the demo cell (issue 3: ≤ 300 ms on the 2-core
//! machine): `cargo bench -p sim --bench render`.
//!
//! The camera looks down at the parts cart from 0.65 m, so most rays hit parts, the cart or the
//! table and every valid pixel also casts its shadow ray to the projector: the expensive case.
//! `frame` is what a `SimSensorDevice` capture costs (pixel rays are computed once per
//! device); `frame_with_rays` adds inverting the lens distortion for every pixel;
//! `scene_and_frame` adds snapshotting the world into a ray-casting scene, as every capture does.
//!
//! Every run prints a digest of the whole capture (every output buffer, bit for bit), so a
//! change to the renderer can be shown to leave the output identical.
//!
//! `RENDER_BENCH_ONCE=1` renders one frame, prints the digest and exits without criterion: the
//! mode for counting instructions (`valgrind --tool=callgrind`), which unlike wall time is
//! meaningful on a loaded machine.

use cell_types::cell::CellDescription;
use criterion::{criterion_group, Criterion};
use nalgebra::{Isometry3, Point3, Vector3};
use sim::sensors::{pixel_rays, render_with_rays, Capture, Model, StructuredLight};
use sim::world::World;
use std::path::Path;
use std::time::Duration;

fn setup() -> (World, Isometry3<f64>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    let desc = CellDescription::load(&path).expect("demo cell loads");
    let world = World::new(&desc, Some(1)).expect("demo world builds");
    // Camera frame: z forward (down), y along −x of the base so the image is upright.
    let eye = Point3::new(0.72, 0.0, 0.60);
    let target = Point3::new(0.72, 0.0, -0.05);
    let t_base_camera = Isometry3::face_towards(&eye, &target, &Vector3::new(-1.0, 0.0, 0.0));
    (world, t_base_camera)
}

/// FNV-1a over every output buffer of a capture, bit for bit.
fn digest(c: &Capture) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    for p in &c.cloud.points {
        p.iter().for_each(|v| eat(&v.to_bits().to_le_bytes()));
    }
    for n in c.cloud.normals.iter().flatten() {
        n.iter().for_each(|v| eat(&v.to_bits().to_le_bytes()));
    }
    for v in c.depth.iter().chain(&c.true_depth) {
        eat(&v.to_bits().to_le_bytes());
    }
    eat(&c.intensity);
    for l in &c.labels {
        eat(&l.to_le_bytes());
    }
    h
}

fn bench(c: &mut Criterion) {
    let (world, t_base_camera) = setup();
    let k = world
        .sensor("zivid")
        .expect("demo cell has `zivid`")
        .intrinsics
        .clone();
    let (w, h) = (k.width.unwrap_or(1280), k.height.unwrap_or(1024));
    assert_eq!((w, h), (1280, 1024));
    let scene = world.scene();
    let model = Model::StructuredLight(StructuredLight::default());
    let rays = pixel_rays(&k, w, h);
    let probe = render_with_rays(&scene, &t_base_camera, &k, w, h, &rays, &model, 1);
    let valid = probe.depth.iter().filter(|z| z.is_finite()).count();
    eprintln!(
        "render bench: {w}x{h}, {} rayon threads, {valid} valid pixels ({:.0} %), capture digest {:016x}",
        rayon::current_num_threads(),
        100.0 * valid as f64 / (w * h) as f64,
        digest(&probe)
    );
    if std::env::var_os("RENDER_BENCH_ONCE").is_some() {
        return;
    }
    let mut g = c.benchmark_group("render");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(8));
    g.bench_function("structured_light_1280x1024_frame", |b| {
        b.iter(|| render_with_rays(&scene, &t_base_camera, &k, w, h, &rays, &model, 1))
    });
    g.bench_function("structured_light_1280x1024_frame_with_rays", |b| {
        b.iter(|| {
            let rays = pixel_rays(&k, w, h);
            render_with_rays(&scene, &t_base_camera, &k, w, h, &rays, &model, 1)
        })
    });
    g.bench_function("structured_light_1280x1024_scene_and_frame", |b| {
        b.iter(|| {
            let scene = world.scene();
            render_with_rays(&scene, &t_base_camera, &k, w, h, &rays, &model, 1)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);

fn main() {
    benches();
    if std::env::var_os("RENDER_BENCH_ONCE").is_none() {
        Criterion::default().configure_from_args().final_summary();
    }
}
