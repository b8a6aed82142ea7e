//! Checkerboard detection time on a 1280×1024 render (criterion): `cargo bench -p calib --bench
//! detect`. The OpenCV peer (findChessboardCorners + cornerSubPix on the same kind of image) is
//! `bench/opencv_handeye.py`'s corner section; the aim is ≤ 2× OpenCV's time.

use calib::detect::detect_checkerboard;
use calib::render::{render, RenderOptions};
use calib::synth::{default_intrinsics, Board};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

fn bench(c: &mut Criterion) {
    let board = Board {
        cols: 9,
        rows: 6,
        square: 0.025,
    };
    let k = default_intrinsics();
    let pose = Isometry3::from_parts(
        Translation3::new(-0.1, -0.06, 0.5),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.4),
    );
    let (img, _) = render(
        &board,
        &k,
        &pose,
        &RenderOptions {
            width: 1280,
            height: 1024,
            blur: 0.8,
            noise: 0.01,
            gradient: 0.3,
            ..RenderOptions::default()
        },
    );
    assert_eq!(detect_checkerboard(&img, 9, 6).unwrap().len(), 54);
    c.bench_function("detect_checkerboard 1280x1024 9x6", |b| {
        b.iter(|| detect_checkerboard(&img, 9, 6).unwrap())
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
