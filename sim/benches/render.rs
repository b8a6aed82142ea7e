//! One 1280×1024 structured-light frame of the demo cell (issue 3: ≤ 300 ms on the 2-core
//! machine): `cargo bench -p sim --bench render`.
//!
//! The camera looks down at the parts cart from 0.65 m, so most rays hit parts, the cart or the
//! table and every valid pixel also casts its shadow ray to the projector: the expensive case.
//! `frame` is what a `SimSensorDevice` capture costs (pixel rays are computed once per
//! device); `frame_with_rays` adds inverting the lens distortion for every pixel.

use cell_types::cell::CellDescription;
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Point3, Vector3};
use sim::sensors::{pixel_rays, render_with_rays, Model, StructuredLight};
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
        "render bench: {w}x{h}, {} rayon threads, {valid} valid pixels ({:.0} %)",
        rayon::current_num_threads(),
        100.0 * valid as f64 / (w * h) as f64
    );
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
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
