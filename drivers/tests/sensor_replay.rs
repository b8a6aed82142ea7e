//! Replay sensor and recorder: exact record → replay round trip, PNG16 depth + intrinsics
//! back-projection, BOP scene folders, PCD/PLY clouds, corrupt files, end of recording,
//! timeouts and `from_description`.

use cell_types::cell::{Mount, Sensor as SensorDesc, SensorKind};
use cell_types::{Intrinsics, PointCloud};
use drivers::sensor::record::Recorder;
use drivers::sensor::replay::{read_pcd, read_ply, ReplayError, ReplayOptions, ReplaySensor};
use drivers::sensor::{
    from_description, BoxFuture, DescriptionError, Frame, Health, Image, Sensor, SensorError,
    SensorInfo, SensorSettings,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, UNIX_EPOCH};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sensor_replay_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn distorted() -> Intrinsics {
    Intrinsics {
        distortion: [-0.12, 0.03, 0.001, -0.0007, 0.002],
        width: Some(8),
        height: Some(6),
        ..Intrinsics::pinhole(610.5, 611.25, 3.75, 2.5)
    }
}

/// A sensor with awkward content: NaN holes, negative zero, normals, colours, an RGB image.
struct Synthetic {
    n: u64,
}

impl Sensor for Synthetic {
    fn info(&self) -> SensorInfo {
        SensorInfo {
            name: "synthetic".into(),
            model: "test".into(),
            serial: "0".into(),
            firmware: None,
        }
    }
    fn intrinsics(&self) -> Intrinsics {
        distorted()
    }
    fn settings(&self) -> SensorSettings {
        SensorSettings::default()
    }
    fn set_settings(&mut self, _: SensorSettings) -> Result<(), SensorError> {
        Ok(())
    }
    fn health(&self) -> Health {
        Health::Ok
    }
    fn capture(&mut self, _timeout: Duration) -> BoxFuture<'_, Result<Frame, SensorError>> {
        self.n += 1;
        let k = self.n;
        Box::pin(async move {
            let (w, h) = (8usize, 6usize);
            let mut points = Vec::new();
            let mut normals = Vec::new();
            let mut colors = Vec::new();
            for i in 0..w * h {
                let f = i as f32;
                points.push(if i % 7 == 3 {
                    [f32::NAN; 3]
                } else {
                    [
                        0.001 * f - 0.02,
                        -0.0 + 1e-7 * f,
                        0.5 + 0.1 * k as f32 + 1e-3 * f,
                    ]
                });
                normals.push([0.0, (f / 48.0).sin(), -(f / 48.0).cos()]);
                colors.push([i as u8, 255 - i as u8, (k * 40) as u8]);
            }
            let image = Image::rgb(
                w as u32,
                h as u32,
                (0..w * h * 3).map(|i| (i * 5 + k as usize) as u8).collect(),
            );
            Ok(Frame {
                timestamp: UNIX_EPOCH + Duration::new(1_700_000_000 + k, 123_456_789),
                cloud: PointCloud {
                    points,
                    normals: Some(normals),
                    colors: Some(colors),
                    width: w,
                    height: h,
                    frame: "synthetic_optical".into(),
                },
                image,
                intrinsics: distorted(),
                camera_frame: "synthetic_optical".into(),
            })
        })
    }
}

fn bits(v: &[[f32; 3]]) -> Vec<[u32; 3]> {
    v.iter().map(|p| p.map(f32::to_bits)).collect()
}

fn assert_same(a: &Frame, b: &Frame) {
    assert_eq!(a.timestamp, b.timestamp);
    assert_eq!(bits(&a.cloud.points), bits(&b.cloud.points));
    assert_eq!(
        a.cloud.normals.as_deref().map(bits),
        b.cloud.normals.as_deref().map(bits)
    );
    assert_eq!(a.cloud.colors, b.cloud.colors);
    assert_eq!(
        (a.cloud.width, a.cloud.height, &a.cloud.frame),
        (b.cloud.width, b.cloud.height, &b.cloud.frame)
    );
    assert_eq!(a.image, b.image);
    assert_eq!(a.intrinsics, b.intrinsics);
    assert_eq!(a.camera_frame, b.camera_frame);
}

fn with_normals(s: &mut ReplaySensor) {
    let mut st = s.settings();
    st.normals = true;
    s.set_settings(st).unwrap();
}

#[tokio::test]
async fn record_then_replay_is_exact_and_ends_clearly() {
    let dir = tmp("roundtrip");
    let mut rec = Recorder::create(dir.join("rec")).unwrap();
    rec.record(&mut Synthetic { n: 0 }, 3, Duration::from_secs(1))
        .await
        .unwrap();
    assert_eq!(rec.len(), 3);
    assert!(
        Recorder::create(dir.join("rec")).is_err(),
        "never overwrites a recording"
    );

    let mut again = Synthetic { n: 0 };
    let mut replay = ReplaySensor::open("cam", dir.join("rec"), ReplayOptions::default()).unwrap();
    with_normals(&mut replay);
    assert_eq!(replay.len(), 3);
    assert_eq!(replay.intrinsics(), distorted());
    for _ in 0..3 {
        let want = again.capture(Duration::ZERO).await.unwrap();
        let got = replay.capture(Duration::from_secs(5)).await.unwrap();
        assert_same(&want, &got);
    }
    let e = replay.capture(Duration::from_secs(5)).await.unwrap_err();
    assert!(e.to_string().contains("end of recording"), "{e}");

    // looping starts again at the first frame
    let opts = ReplayOptions {
        looping: true,
        ..Default::default()
    };
    let mut looped = ReplaySensor::open("cam", dir.join("rec"), opts).unwrap();
    with_normals(&mut looped);
    let first = looped.capture(Duration::from_secs(5)).await.unwrap();
    for _ in 0..2 {
        looped.capture(Duration::from_secs(5)).await.unwrap();
    }
    assert_same(
        &first,
        &looped.capture(Duration::from_secs(5)).await.unwrap(),
    );

    // normals are dropped unless asked for; range limits drop points
    let mut plain = ReplaySensor::open("cam", dir.join("rec"), ReplayOptions::default()).unwrap();
    let mut st = plain.settings();
    st.max_range = 0.62;
    plain.set_settings(st).unwrap();
    let f = plain.capture(Duration::from_secs(5)).await.unwrap();
    assert!(f.cloud.normals.is_none());
    assert!(f.cloud.points.iter().all(|p| p[2].is_nan() || p[2] <= 0.62));
    assert!(f.cloud.valid_count() > 0 && f.cloud.valid_count() < first.cloud.valid_count());
}

#[tokio::test]
async fn realtime_replay_honours_the_capture_timeout() {
    let dir = tmp("realtime");
    let mut rec = Recorder::create(&dir).unwrap();
    let mut s = Synthetic { n: 0 };
    let a = s.capture(Duration::ZERO).await.unwrap();
    let mut b = s.capture(Duration::ZERO).await.unwrap();
    b.timestamp = a.timestamp + Duration::from_secs(30);
    rec.write(&a).unwrap();
    rec.write(&b).unwrap();
    let opts = ReplayOptions {
        realtime: true,
        ..Default::default()
    };
    let mut r = ReplaySensor::open("cam", &dir, opts).unwrap();
    r.capture(Duration::from_secs(5)).await.unwrap();
    let t0 = std::time::Instant::now();
    let e = r.capture(Duration::from_millis(100)).await.unwrap_err();
    assert_eq!(e, SensorError::Timeout(Duration::from_millis(100)));
    assert!(t0.elapsed() < Duration::from_secs(5));
    assert_eq!(r.position(), 1, "the frame is still to come");
}

fn write_png16(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> u16) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |u, v| {
        image::Luma([f(u, v)])
    });
    img.save(path).unwrap();
}

#[tokio::test]
async fn png16_depth_is_back_projected_through_distorted_intrinsics() {
    let dir = tmp("png16");
    let k = Intrinsics {
        distortion: [-0.2, 0.05, 0.002, -0.001, 0.0],
        ..Intrinsics::pinhole(300.0, 302.0, 31.5, 23.5)
    };
    std::fs::write(
        dir.join("intrinsics.json"),
        serde_json::to_string(&k).unwrap(),
    )
    .unwrap();
    let depth = |u: u32, v: u32| {
        if (u + v).is_multiple_of(11) {
            0
        } else {
            600 + (u * 3 + v) as u16
        }
    };
    write_png16(&dir.join("depth/a.png"), 64, 48, depth);
    write_png16(&dir.join("depth/b.png"), 64, 48, |_, _| 1000);
    let gray = image::GrayImage::from_fn(64, 48, |u, _| image::Luma([u as u8]));
    std::fs::create_dir_all(dir.join("gray")).unwrap();
    gray.save(dir.join("gray/a.png")).unwrap();

    let opts = ReplayOptions {
        depth_scale: 0.0005,
        ..Default::default()
    };
    let mut r = ReplaySensor::open("cam", &dir, opts).unwrap();
    assert_eq!(r.len(), 2);
    assert_eq!(
        (r.intrinsics().width, r.intrinsics().height),
        (Some(64), Some(48))
    );
    let f = r.capture(Duration::from_secs(5)).await.unwrap();
    assert_eq!(f.image.data, gray.into_raw());
    for v in 0..48 {
        for u in 0..64 {
            let p = f.cloud.points[(v * 64 + u) as usize];
            let raw = depth(u, v);
            if raw == 0 {
                assert!(p.iter().all(|c| c.is_nan()));
                continue;
            }
            // exact: z is the scaled depth, and the point projects back onto its pixel
            assert_eq!(p[2], (raw as f64 * 0.0005) as f32);
            let uv = k.project(p.map(|c| c as f64)).unwrap();
            assert!(
                (uv[0] - u as f64).abs() < 1e-3 && (uv[1] - v as f64).abs() < 1e-3,
                "pixel ({u},{v}) → {uv:?}"
            );
        }
    }
    let f = r.capture(Duration::from_secs(5)).await.unwrap();
    assert_eq!(f.image.channels, 1);
    assert_eq!(f.cloud.valid_count(), 64 * 48);
}

#[tokio::test]
async fn bop_scene_folder() {
    let dir = tmp("bop");
    std::fs::write(
        dir.join("scene_camera.json"),
        r#"{"0": {"cam_K": [572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0], "depth_scale": 0.1},
            "3": {"cam_K": [572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0], "depth_scale": 1.0,
                  "cam_R_w2c": [1,0,0,0,1,0,0,0,1], "cam_t_w2c": [0,0,0]}}"#,
    )
    .unwrap();
    write_png16(&dir.join("depth/000000.png"), 32, 24, |u, _| {
        7000 + u as u16
    });
    write_png16(&dir.join("depth/000003.png"), 32, 24, |_, _| 700);
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    image::RgbImage::from_pixel(32, 24, image::Rgb([10, 20, 30]))
        .save(dir.join("rgb/000000.png"))
        .unwrap();
    let mut r = ReplaySensor::open("bop", &dir, ReplayOptions::default()).unwrap();
    assert_eq!(r.len(), 2);
    let k = r.intrinsics();
    assert_eq!((k.fx, k.fy, k.cx, k.cy), (572.4, 573.6, 325.3, 242.0));
    let f = r.capture(Duration::from_secs(5)).await.unwrap();
    assert_eq!(f.image.channels, 3);
    assert_eq!(&f.image.data[..3], &[10, 20, 30]);
    // 7005 × 0.1 mm = 0.7005 m
    assert_eq!(f.cloud.points[5][2], (7005.0 * 0.1e-3) as f32);
    let f = r.capture(Duration::from_secs(5)).await.unwrap();
    assert_eq!(f.cloud.points[0][2], 0.7f32);
}

#[tokio::test]
async fn pcd_and_ply_clouds() {
    let dir = tmp("clouds");
    let k = Intrinsics {
        width: Some(2),
        height: Some(2),
        ..Intrinsics::pinhole(500.0, 500.0, 0.5, 0.5)
    };
    std::fs::write(
        dir.join("intrinsics.json"),
        serde_json::to_string(&k).unwrap(),
    )
    .unwrap();
    std::fs::write(
        dir.join("a.pcd"),
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n\
         WIDTH 2\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n\
         0.1 0.2 0.9 16711680\nnan nan nan 0\n-0.1 0.2 1.0 65280\n0 0 1.5 255\n",
    )
    .unwrap();
    let mut ply = b"ply\nformat binary_little_endian 1.0\ncomment test\nelement vertex 4\n\
         property float x\nproperty float y\nproperty float z\nproperty double nx\n\
         property double ny\nproperty double nz\nproperty uchar red\nproperty uchar green\n\
         property uchar blue\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
        .to_vec();
    for i in 0..4 {
        for v in [i as f32, 2.0, 3.0] {
            ply.extend_from_slice(&v.to_le_bytes());
        }
        for v in [0.0f64, 0.0, -1.0] {
            ply.extend_from_slice(&v.to_le_bytes());
        }
        ply.extend_from_slice(&[i * 10, 1, 2]);
    }
    std::fs::write(dir.join("b.ply"), &ply).unwrap();

    let pcd = read_pcd(&dir.join("a.pcd")).unwrap();
    assert_eq!((pcd.width, pcd.height), (2, 2));
    assert_eq!(pcd.points[0], [0.1, 0.2, 0.9]);
    assert!(pcd.points[1][0].is_nan());
    assert_eq!(pcd.colors.as_ref().unwrap()[0], [255, 0, 0]);
    let cloud = read_ply(&dir.join("b.ply"), Some((2, 2))).unwrap();
    assert_eq!((cloud.width, cloud.height), (2, 2));
    assert_eq!(cloud.points[3], [3.0, 2.0, 3.0]);
    assert_eq!(cloud.normals.as_ref().unwrap()[1], [0.0, 0.0, -1.0]);
    assert_eq!(cloud.colors.as_ref().unwrap()[2], [20, 1, 2]);
    assert_eq!(read_ply(&dir.join("b.ply"), None).unwrap().height, 1);

    let mut r = ReplaySensor::open("clouds", &dir, ReplayOptions::default()).unwrap();
    assert_eq!(r.len(), 2);
    let f = r.capture(Duration::from_secs(5)).await.unwrap();
    assert_eq!(f.image.channels, 3, "the PCD's colours become the image");
    assert_eq!(f.cloud.frame, "camera");
    let f = r.capture(Duration::from_secs(5)).await.unwrap();
    assert_eq!(f.cloud.points[2], [2.0, 2.0, 3.0]);
    // a single file as the source
    let one = ReplaySensor::open("one", dir.join("a.pcd"), ReplayOptions::default()).unwrap();
    assert_eq!(one.len(), 1);
}

fn problem(e: &ReplayError) -> String {
    e.to_string()
}

#[tokio::test]
async fn corrupt_files_are_clear_errors_naming_file_and_problem() {
    let dir = tmp("corrupt");
    // a recording whose second cloud is truncated
    let mut rec = Recorder::create(dir.join("rec")).unwrap();
    rec.record(&mut Synthetic { n: 0 }, 3, Duration::from_secs(1))
        .await
        .unwrap();
    let cloud = dir.join("rec/000001.pcd");
    let bytes = std::fs::read(&cloud).unwrap();
    std::fs::write(&cloud, &bytes[..bytes.len() - 10]).unwrap();
    let mut r = ReplaySensor::open("cam", dir.join("rec"), ReplayOptions::default()).unwrap();
    r.capture(Duration::from_secs(5)).await.unwrap();
    let e = r
        .capture(Duration::from_secs(5))
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains("000001.pcd") && e.contains("truncated"), "{e}");
    assert!(matches!(r.health(), Health::Degraded(_)));
    r.capture(Duration::from_secs(5)).await.unwrap();
    assert_eq!(r.health(), Health::Ok);

    // a broken manifest
    std::fs::write(dir.join("rec/recording.json"), "{\"format\": ").unwrap();
    let e = problem(
        &ReplaySensor::open("cam", dir.join("rec"), ReplayOptions::default())
            .err()
            .unwrap(),
    );
    assert!(
        e.contains("recording.json") && e.contains("invalid JSON"),
        "{e}"
    );

    // depth that is not a PNG
    let d = dir.join("depth_junk");
    std::fs::create_dir_all(d.join("depth")).unwrap();
    std::fs::write(d.join("depth/0.png"), b"not a png").unwrap();
    std::fs::write(
        d.join("intrinsics.json"),
        serde_json::to_string(&Intrinsics::pinhole(1.0, 1.0, 0.0, 0.0)).unwrap(),
    )
    .unwrap();
    let e = problem(
        &ReplaySensor::open("cam", &d, ReplayOptions::default())
            .err()
            .unwrap(),
    );
    assert!(
        e.contains("0.png") && e.contains("not a readable PNG"),
        "{e}"
    );
    // 8-bit depth
    image::GrayImage::new(4, 4)
        .save(d.join("depth/0.png"))
        .unwrap();
    let mut r = ReplaySensor::open("cam", &d, ReplayOptions::default()).unwrap();
    let e = r
        .capture(Duration::from_secs(5))
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains("0.png") && e.contains("16-bit"), "{e}");
    // intrinsics without a folder file or description
    std::fs::remove_file(d.join("intrinsics.json")).unwrap();
    let e = problem(
        &ReplaySensor::open("cam", &d, ReplayOptions::default())
            .err()
            .unwrap(),
    );
    assert!(e.contains("needs intrinsics"), "{e}");

    // PCD and PLY headers
    let p = dir.join("bad.pcd");
    std::fs::write(&p, "VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n").unwrap();
    assert!(problem(&read_pcd(&p).unwrap_err()).contains("FIELDS must include x, y and z"));
    std::fs::write(&p, "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary_compressed\n").unwrap();
    let e = problem(&read_pcd(&p).unwrap_err());
    assert!(
        e.contains("binary_compressed data has no size header"),
        "{e}"
    );
    std::fs::write(&p, "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 zz\n").unwrap();
    let e = problem(&read_pcd(&p).unwrap_err());
    assert!(
        e.contains("bad.pcd") && e.contains("line 9") && e.contains("`zz`"),
        "{e}"
    );
    let q = dir.join("bad.ply");
    std::fs::write(&q, "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n").unwrap();
    let e = problem(&read_ply(&q, None).unwrap_err());
    assert!(e.contains("file ends before vertex 1 of 2"), "{e}");
    std::fs::write(&q, "solid x\n").unwrap();
    let e = problem(&read_ply(&q, None).unwrap_err());
    assert!(e.contains("not a PLY file"), "{e}");
    // nothing there
    let e = problem(
        &ReplaySensor::open("cam", dir.join("nope"), ReplayOptions::default())
            .err()
            .unwrap(),
    );
    assert!(e.contains("nope") && e.contains("no such file"), "{e}");
    let empty = tmp("empty");
    let e = problem(
        &ReplaySensor::open("cam", &empty, ReplayOptions::default())
            .err()
            .unwrap(),
    );
    assert!(e.contains("holds no frames"), "{e}");
}

fn desc(kind: SensorKind, source: Option<&str>, settings: &str) -> SensorDesc {
    SensorDesc {
        name: "replayed".into(),
        kind,
        mount: Mount::World,
        pose: None,
        calibration: None,
        intrinsics: None,
        intrinsics_file: None,
        serial: None,
        source: source.map(PathBuf::from),
        settings: Some(settings.parse::<toml::Table>().unwrap()),
        collision_box: None,
    }
}

#[tokio::test]
async fn from_description_builds_replay_sensors() {
    let dir = tmp("describe");
    let mut rec = Recorder::create(dir.join("captures")).unwrap();
    rec.record(&mut Synthetic { n: 0 }, 1, Duration::from_secs(1))
        .await
        .unwrap();
    let mut s = from_description(
        &desc(SensorKind::Replay, Some("captures"), "loop = true"),
        &dir,
    )
    .unwrap();
    assert_eq!(s.info().model, "replay");
    let a = s.capture(Duration::from_secs(5)).await.unwrap();
    let b = s.capture(Duration::from_secs(5)).await.unwrap();
    assert_eq!(a.timestamp, b.timestamp, "looped");

    // the simulated cell builds `sim` sensors (structured light and RealSense: sensor_describe.rs)
    let e = from_description(&desc(SensorKind::Sim, None, ""), &dir)
        .err()
        .unwrap();
    assert!(matches!(e, DescriptionError::Unsupported { .. }), "{e}");
    assert!(e.to_string().contains("sim"), "{e}");
    let e = from_description(&desc(SensorKind::Replay, None, ""), &dir)
        .err()
        .unwrap();
    assert!(e.to_string().contains("`source`"), "{e}");
    let e = from_description(
        &desc(SensorKind::Replay, Some("captures"), "speed = 2"),
        &dir,
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("settings.speed"), "{e}");
    let e = from_description(
        &desc(SensorKind::Replay, Some("captures"), "depth_scale = -1.0"),
        &dir,
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("settings.depth_scale"), "{e}");
    let e = from_description(&desc(SensorKind::Replay, Some("missing"), ""), &dir)
        .err()
        .unwrap();
    assert!(e.to_string().contains("missing"), "{e}");
}

/// Mangled headers and data (deterministic pseudo-random edits of valid files) give errors,
/// never a panic or an absurd allocation.
#[test]
fn mangled_clouds_never_panic() {
    let dir = tmp("mangled");
    let pcd = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n\
        \x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f";
    let ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n\
        \x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f";
    let replacements: [&[u8]; 8] = [
        b"0",
        b"9",
        b"99999999999999999999",
        b" ",
        b"\n",
        b"nan",
        b"-1",
        b"18446744073709551615",
    ];
    let mut seed = 0x2545F4914F6CDD1Du64;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    let p = dir.join("m.pcd");
    let q = dir.join("m.ply");
    assert!(read_pcd_bytes(&p, pcd).is_ok());
    assert!(read_ply_bytes(&q, ply).is_ok());
    for _ in 0..400 {
        for (path, orig, is_pcd) in [(&p, &pcd[..], true), (&q, &ply[..], false)] {
            let mut b = orig.to_vec();
            for _ in 0..1 + next() % 3 {
                let at = (next() as usize) % b.len();
                let len = (next() as usize % 4).min(b.len() - at);
                let r = replacements[next() as usize % replacements.len()];
                b.splice(at..at + len, r.iter().copied());
            }
            if next() % 4 == 0 {
                b.truncate(next() as usize % b.len());
            }
            let _ = if is_pcd {
                read_pcd_bytes(path, &b).map(|_| ())
            } else {
                read_ply_bytes(path, &b).map(|_| ())
            };
        }
    }
}

fn read_pcd_bytes(p: &Path, b: &[u8]) -> Result<PointCloud, ReplayError> {
    std::fs::write(p, b).unwrap();
    read_pcd(p)
}

fn read_ply_bytes(p: &Path, b: &[u8]) -> Result<PointCloud, ReplayError> {
    std::fs::write(p, b).unwrap();
    read_ply(p, Some((2, 1)))
}
