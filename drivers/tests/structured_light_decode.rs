//! The structured-light chain in the simulated cell: the pattern sequence rendered by
//! `sim::structured_light` (the scene of `sl_support`), decoded and triangulated by
//! `drivers::sensor::structured_light`, against the ray-cast ground truth. Issue bar: at 0.7 m, depth RMS ≤ 0.1 mm on valid pixels,
//! shadows masked, ≥ 98 % of lit pixels valid.

mod sl_support;

use drivers::sensor::structured_light::{decode, DecodeOptions, PixelStatus, Triangulator};
use nalgebra::Isometry3;
use sim::structured_light::render_patterns;
use sl_support::scene_and_camera;
use std::sync::Arc;

#[test]
fn decoded_depth_matches_ground_truth_at_0_7_m() {
    let (w, h) = (800, 640);
    let (scene, cam) = scene_and_camera(w, h);
    let cap = render_patterns(&scene, &cam, 7);
    let views: Vec<&[u16]> = cap.images.iter().map(|v| v.as_slice()).collect();
    let decoded = decode(
        &cam.sequence,
        w,
        h,
        &views,
        &DecodeOptions::for_bit_depth(12),
    )
    .unwrap();
    let tri = Triangulator::new(&cam.intrinsics, w, h, cam.projector.clone()).unwrap();
    let cloud = tri.cloud(&decoded, "camera").unwrap();

    let (mut lit, mut lit_valid, mut shadow, mut sq, mut n, mut worst) = (0, 0, 0, 0.0, 0, 0f64);
    for i in 0..(w * h) as usize {
        let valid = decoded.status[i] == PixelStatus::Valid as u8 && cloud.points[i][2].is_finite();
        if cap.true_depth[i].is_nan() {
            assert!(!valid, "pixel {i} sees nothing but decoded valid");
            continue;
        }
        if cap.lit[i] {
            lit += 1;
            lit_valid += valid as usize;
        } else {
            shadow += 1;
            assert!(
                !valid,
                "pixel {i} is in the projector's shadow but decoded valid"
            );
        }
        if valid {
            let e = (cloud.points[i][2] - cap.true_depth[i]) as f64;
            sq += e * e;
            n += 1;
            worst = worst.max(e.abs());
        }
    }
    let rms = (sq / n as f64).sqrt();
    let frac = lit_valid as f64 / lit as f64;
    println!(
        "lit {lit}, valid {lit_valid} ({:.2} %), shadow {shadow}, depth rms {:.4} mm, max {:.3} mm",
        100.0 * frac,
        rms * 1e3,
        worst * 1e3
    );
    assert!(shadow > 1000, "the block must throw a shadow ({shadow} px)");
    assert!(
        frac >= 0.98,
        "only {:.2} % of lit pixels valid",
        100.0 * frac
    );
    assert!(rms <= 1e-4, "depth rms {:.4} mm > 0.1 mm", rms * 1e3);
}

#[test]
fn same_seed_same_images_other_seed_other_noise() {
    let (scene, cam) = scene_and_camera(96, 80);
    let a = render_patterns(&scene, &cam, 3);
    let b = render_patterns(&scene, &cam, 3);
    let c = render_patterns(&scene, &cam, 4);
    assert_eq!(a.images, b.images);
    assert_ne!(a.images, c.images);
    assert_eq!(a.images.len(), cam.sequence.len());
}

/// The whole chain through the `Sensor` trait: simulated projector + camera → decode →
/// triangulate → frame, and a source that never answers → timeout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn structured_light_sensor_over_the_simulated_source() {
    use drivers::sensor::structured_light::{Acquisition, PatternSource, StructuredLightSensor};
    use drivers::sensor::{BoxFuture, Sensor, SensorError, SensorInfo, SensorSettings};
    use sim::structured_light::SimPatternSource;
    use std::time::Duration;

    let (w, h) = (320, 256);
    let (scene, cam) = scene_and_camera(w, h);
    let scene = Arc::new(scene);
    let info = SensorInfo {
        name: "sl".into(),
        model: "sim structured light".into(),
        serial: "SIM-0001".into(),
        firmware: None,
    };
    let truth = render_patterns(&scene, &cam, 1).true_depth;
    let provider = {
        let scene = scene.clone();
        Box::new(move || (scene.clone(), Isometry3::identity()))
    };
    let source = SimPatternSource::new(cam.clone(), info.clone(), provider, 11);
    let mut sensor = StructuredLightSensor::new(
        source,
        cam.sequence.clone(),
        cam.intrinsics.clone(),
        cam.projector.clone(),
        "camera",
    )
    .unwrap();
    let frame = sensor.capture(Duration::from_secs(60)).await.unwrap();
    frame.check().unwrap();
    assert_eq!(sensor.info().serial, "SIM-0001");
    let (mut n, mut sq) = (0, 0.0);
    for (p, z) in frame.cloud.points.iter().zip(&truth) {
        if p[2].is_finite() {
            sq += ((p[2] - z) as f64).powi(2);
            n += 1;
        }
    }
    assert!(n > (w * h) as usize / 2, "{n} valid points");
    let rms = (sq / n as f64).sqrt();
    assert!(rms < 2e-4, "rms {rms}");
    // the intensity image is the lit frame: the plate is brighter than nothing
    assert!(frame.image.data.iter().map(|&v| v as u64).sum::<u64>() > 50 * (w * h) as u64);

    struct Silent(SensorInfo);
    impl PatternSource for Silent {
        fn info(&self) -> SensorInfo {
            self.0.clone()
        }
        fn acquire<'a>(
            &'a mut self,
            _s: &'a drivers::sensor::structured_light::PatternSequence,
            _t: &'a SensorSettings,
        ) -> BoxFuture<'a, Result<Acquisition, SensorError>> {
            Box::pin(std::future::pending())
        }
    }
    let mut silent = StructuredLightSensor::new(
        Silent(info),
        cam.sequence.clone(),
        cam.intrinsics.clone(),
        cam.projector.clone(),
        "camera",
    )
    .unwrap();
    let t0 = std::time::Instant::now();
    let e = silent
        .capture(Duration::from_millis(200))
        .await
        .unwrap_err();
    assert_eq!(e, SensorError::Timeout(Duration::from_millis(200)));
    assert!(t0.elapsed() < Duration::from_secs(5));
    assert!(matches!(
        silent.health(),
        drivers::sensor::Health::Degraded(_)
    ));
}
