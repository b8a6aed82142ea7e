//! A `kind = "structured_light"` sensor built from cell.toml, run end to end against the
//! projector controller emulated on a pty (`sim::peripherals::projector`) and a camera
//! acquisition tool that saves, for every trigger pulse, the image the simulated camera sees of
//! the pattern the projector showed (`sim::structured_light::render_patterns`) into the camera's
//! image folder. Then every way the line or the camera can fail: each gives a clear error within
//! its timeout, never a hang.

mod sl_support;

use cell_types::cell::CellDescription;
use cell_types::Intrinsics;
use drivers::sensor::structured_light::PatternSequence;
use drivers::sensor::{from_description, Health, Sensor, SensorError};
use nalgebra::Isometry3;
use sim::peripherals::projector::ProjectorDevice;
use sim::structured_light::render_patterns;
use sl_support::scene_and_camera;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sensor_sl_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("frames")).unwrap();
    d
}

fn png16(width: u32, height: u32, data: Vec<u16>) -> Vec<u8> {
    let img =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(width, height, data).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn png8(width: u32, height: u32, data: Vec<u8>) -> Vec<u8> {
    let img =
        image::ImageBuffer::<image::Luma<u8>, Vec<u8>>::from_raw(width, height, data).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// What the camera's acquisition tool saves for trigger number `n` (0-based, since power-up)
/// of pattern slot `slot`: `(file name, bytes)` pairs.
type Tool = Box<dyn FnMut(usize, u32) -> Vec<(String, Vec<u8>)> + Send>;

/// The camera tool: watches the emulated controller's trigger output and saves what `tool`
/// returns into `dir`, each file in two writes a few ms apart (as a tool streaming to disk does),
/// so the driver meets half-written files.
fn spawn_camera_tool(
    device: Arc<ProjectorDevice>,
    dir: PathBuf,
    mut tool: Tool,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut done = 0;
        loop {
            let fired: Vec<(u32, u32)> = device.state().fired[done..].to_vec();
            for (slot, _exposure) in fired {
                // all files of one trigger appear before any is complete
                let mut open = Vec::new();
                for (name, bytes) in tool(done, slot) {
                    let mut f = std::fs::File::create(dir.join(name)).unwrap();
                    let half = bytes.len() / 2;
                    f.write_all(&bytes[..half]).unwrap();
                    f.flush().unwrap();
                    open.push((f, bytes, half));
                }
                if !open.is_empty() {
                    tokio::time::sleep(Duration::from_millis(4)).await;
                }
                for (mut f, bytes, half) in open {
                    f.write_all(&bytes[half..]).unwrap();
                }
                done += 1;
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    })
}

fn toml_intrinsics(k: &Intrinsics) -> String {
    format!(
        "{{ fx = {:?}, fy = {:?}, cx = {:?}, cy = {:?}, distortion = {:?}, width = {}, height = {} }}",
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        k.distortion,
        k.width.unwrap(),
        k.height.unwrap()
    )
}

fn toml_pose(t: &Isometry3<f64>) -> String {
    let q = t.rotation.coords;
    format!(
        "{{ translation = {:?}, rotation = [{:?}, {:?}, {:?}, {:?}] }}",
        t.translation.vector.as_slice(),
        q.x,
        q.y,
        q.z,
        q.w
    )
}

/// Writes a cell.toml with one structured-light sensor `sl` and loads it.
fn cell_with_sensor(dir: &Path, sensor: &str) -> CellDescription {
    let urdf = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/ur5e/ur5e.urdf"
    );
    let text = format!(
        r#"
[robot]
urdf = "{urdf}"
base_link = "base_link"
flange_link = "tool0"

[robot.controller]
host = "127.0.0.1"

[[sensors]]
name = "sl"
kind = "structured_light"
mount = "flange"
{sensor}
"#
    );
    let path = dir.join("cell.toml");
    std::fs::write(&path, text).unwrap();
    CellDescription::load(&path).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cell_toml_sensor_captures_through_the_projector_line_and_the_camera_folder() {
    let (w, h) = (320, 256);
    let (scene, cam) = scene_and_camera(w, h);
    let capture = render_patterns(&scene, &cam, 5);
    let n = cam.sequence.len() as u32;
    // the sequence sits at slots 3.. of the projector's memory, behind three other patterns
    let first = 3;
    let device = Arc::new(ProjectorDevice::spawn(first + n).unwrap());
    let dir = tmp("e2e");
    let images = capture.images.clone();
    let tool = spawn_camera_tool(
        device.clone(),
        dir.join("frames"),
        Box::new(move |k, slot| {
            let data = match slot.checked_sub(first) {
                Some(i) if (i as usize) < images.len() => images[i as usize].clone(),
                _ => vec![0; (w * h) as usize], // a pattern that is not part of the sequence
            };
            vec![(format!("img_{k:05}.png"), png16(w, h, data))]
        }),
    );
    let cell = cell_with_sensor(
        &dir,
        &format!(
            r#"serial = "SN000042"
intrinsics = {intrinsics}
settings = {{ projector_port = "{port}", projector = {projector}, t_camera_projector = {pose}, period = 16, phase_steps = 8, first_pattern = {first}, image_dir = "frames", bits = 12, exposure = 0.002, image_timeout = 2.0 }}"#,
            intrinsics = toml_intrinsics(&cam.intrinsics),
            port = device.path(),
            projector = toml_intrinsics(&cam.projector.projector),
            pose = toml_pose(&cam.projector.t_camera_projector),
        ),
    );
    let mut sensor = from_description(cell.sensor("sl").unwrap(), &dir).unwrap();
    assert_eq!(sensor.intrinsics(), cam.intrinsics);
    assert_eq!(sensor.settings().exposure, 0.002);

    let before = std::time::SystemTime::now();
    let frame = sensor.capture(Duration::from_secs(30)).await.unwrap();
    frame.check().unwrap();
    assert_eq!(frame.camera_frame, "sl");
    assert!(frame.timestamp >= before);
    // every frame of the sequence was projected once, in order, with the configured exposure
    let want: Vec<(u32, u32)> = (first..first + n).map(|p| (p, 2000)).collect();
    assert_eq!(device.state().fired, want);

    let (mut valid, mut sq) = (0, 0.0);
    for (p, z) in frame.cloud.points.iter().zip(&capture.true_depth) {
        if p[2].is_finite() {
            sq += ((p[2] - z) as f64).powi(2);
            valid += 1;
        }
    }
    let rms = (sq / valid as f64).sqrt();
    println!("{valid} valid points, depth rms {:.4} mm", rms * 1e3);
    assert!(valid > (w * h) as usize / 2, "{valid} valid points");
    assert!(rms < 2e-4, "depth rms {rms} m");
    // the shadow the block throws is masked, not filled in
    let shadow_valid = (0..(w * h) as usize)
        .filter(|&i| !capture.lit[i] && capture.true_depth[i].is_finite())
        .filter(|&i| frame.cloud.points[i][2].is_finite())
        .count();
    assert_eq!(shadow_valid, 0, "shadowed pixels decoded valid");

    let info = sensor.info();
    assert_eq!(info.serial, "SN000042");
    assert_eq!(info.firmware.as_deref(), Some("1.3.0"));
    assert!(
        info.model.contains("CELL-SLP1") && info.model.contains("frames"),
        "{info:?}"
    );
    assert_eq!(sensor.health(), Health::Ok);

    // a second capture takes the next images only (the first sequence's stay in the folder)
    let again = sensor.capture(Duration::from_secs(30)).await.unwrap();
    assert_eq!(device.state().fired.len(), 2 * n as usize);
    assert_eq!(
        std::fs::read_dir(dir.join("frames")).unwrap().count(),
        2 * n as usize
    );
    let bits = |f: &drivers::sensor::Frame| -> Vec<[u32; 3]> {
        f.cloud.points.iter().map(|p| p.map(f32::to_bits)).collect()
    };
    assert_eq!(bits(&again), bits(&frame), "same images, same cloud");
    tool.abort();
}

/// A 16×12 camera and a 64×8 projector: 13 frames. The images are never decoded into anything
/// useful; these tests are about the line and the camera.
const SMALL_FRAMES: usize = 13;

fn small_settings(port: &str, extra: &str) -> String {
    format!(
        r#"intrinsics = {{ fx = 20.0, fy = 20.0, cx = 7.5, cy = 5.5, width = 16, height = 12 }}
settings = {{ projector_port = "{port}", projector = {{ fx = 60.0, fy = 60.0, cx = 31.5, cy = 3.5, width = 64, height = 8 }}, t_camera_projector = {{ translation = [0.1, 0.0, 0.0], rotation = [0, 0, 0, 1] }}, period = 8, phase_steps = 3, image_dir = "frames", exposure = 0.001, image_timeout = 0.3, reply_timeout = 0.3{extra} }}"#
    )
}

/// Builds the small sensor against a fresh emulator holding `patterns` patterns, with the camera
/// tool answering each trigger with `tool`.
async fn small_sensor(
    name: &str,
    patterns: u32,
    sensor_extra: &str,
    settings_extra: &str,
    tool: Tool,
) -> (
    Box<dyn Sensor>,
    Arc<ProjectorDevice>,
    tokio::task::JoinHandle<()>,
    PathBuf,
) {
    let device = Arc::new(ProjectorDevice::spawn(patterns).unwrap());
    let dir = tmp(name);
    let task = spawn_camera_tool(device.clone(), dir.join("frames"), tool);
    let cell = cell_with_sensor(
        &dir,
        &format!(
            "{sensor_extra}\n{}",
            small_settings(device.path(), settings_extra)
        ),
    );
    let sensor = from_description(cell.sensor("sl").unwrap(), &dir).unwrap();
    (sensor, device, task, dir)
}

fn grey(k: usize) -> Vec<(String, Vec<u8>)> {
    vec![(format!("f{k:04}.png"), png8(16, 12, vec![100; 16 * 12]))]
}

/// Captures and returns the error, checking it came within `within`.
async fn capture_error(sensor: &mut Box<dyn Sensor>, within: Duration) -> SensorError {
    let t = Instant::now();
    let e = sensor
        .capture(Duration::from_secs(10))
        .await
        .expect_err("capture must fail");
    assert!(t.elapsed() < within, "{e} took {:?}", t.elapsed());
    e
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_camera_that_saves_nothing_times_out_per_frame() {
    let (mut sensor, device, task, dir) =
        small_sensor("silent_cam", 13, "", "", Box::new(|_, _| vec![])).await;
    let e = capture_error(&mut sensor, Duration::from_secs(3)).await;
    let s = e.to_string();
    assert!(matches!(e, SensorError::Capture(_)), "{e}");
    assert!(
        s.contains("frame 0 of 13") && s.contains("no image from the camera"),
        "{s}"
    );
    assert!(s.contains(&dir.join("frames").display().to_string()), "{s}");
    assert!(matches!(sensor.health(), Health::Degraded(_)));
    // the projector did fire the first frame
    assert_eq!(device.state().fired.len(), 1);
    task.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupt_wrong_and_extra_images_are_clear_errors() {
    // a file that never becomes a PNG
    let (mut sensor, _d, task, _) = small_sensor(
        "corrupt",
        13,
        "",
        "",
        Box::new(|k, _| vec![(format!("f{k}.png"), b"\x89PNG garbage".to_vec())]),
    )
    .await;
    let s = capture_error(&mut sensor, Duration::from_secs(3))
        .await
        .to_string();
    assert!(
        s.contains("f0.png") && s.contains("not a readable PNG"),
        "{s}"
    );
    task.abort();

    // images of another size than the camera intrinsics
    let (mut sensor, _d, task, _) = small_sensor(
        "size",
        13,
        "",
        "",
        Box::new(|k, _| vec![(format!("f{k:04}.png"), png8(10, 10, vec![9; 100]))]),
    )
    .await;
    let s = capture_error(&mut sensor, Duration::from_secs(5))
        .await
        .to_string();
    assert!(s.contains("10×10") && s.contains("16×12"), "{s}");
    task.abort();

    // 16-bit values beyond the configured 12 bits (a left-aligned saving mode)
    let (mut sensor, _d, task, _) = small_sensor(
        "bits",
        13,
        "",
        ", bits = 12",
        Box::new(|k, _| vec![(format!("f{k:04}.png"), png16(16, 12, vec![65520; 192]))]),
    )
    .await;
    let s = capture_error(&mut sensor, Duration::from_secs(3))
        .await
        .to_string();
    assert!(s.contains("65520") && s.contains("12-bit"), "{s}");
    task.abort();

    // a free-running camera: two images for one trigger
    let (mut sensor, _d, task, _) = small_sensor(
        "extra",
        13,
        "",
        "",
        Box::new(|k, _| {
            let mut v = grey(2 * k);
            v.extend(grey(2 * k + 1));
            v
        }),
    )
    .await;
    let s = capture_error(&mut sensor, Duration::from_secs(3))
        .await
        .to_string();
    assert!(
        s.contains("2 new images") && s.contains("hardware-trigger"),
        "{s}"
    );
    task.abort();

    // a colour image
    let (mut sensor, _d, task, _) = small_sensor(
        "rgb",
        13,
        "",
        "",
        Box::new(|k, _| {
            let img = image::RgbImage::from_pixel(16, 12, image::Rgb([1, 2, 3]));
            let mut out = std::io::Cursor::new(Vec::new());
            img.write_to(&mut out, image::ImageFormat::Png).unwrap();
            vec![(format!("f{k:04}.png"), out.into_inner())]
        }),
    )
    .await;
    let s = capture_error(&mut sensor, Duration::from_secs(3))
        .await
        .to_string();
    assert!(s.contains("greyscale"), "{s}");
    task.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_well_behaved_small_sequence_and_its_folder_cleanup() {
    // sanity of the small set-up the failure tests use: it does capture, and remove_frames
    // keeps the camera folder empty
    let (mut sensor, device, task, dir) = small_sensor(
        "small_ok",
        13,
        "",
        ", remove_frames = true",
        Box::new(|k, _| grey(k)),
    )
    .await;
    let f = sensor.capture(Duration::from_secs(10)).await.unwrap();
    assert_eq!((f.cloud.width, f.cloud.height), (16, 12));
    // a flat grey image has no contrast: every pixel is masked
    assert!(f.cloud.points.iter().all(|p| p[2].is_nan()));
    assert_eq!(device.state().fired.len(), SMALL_FRAMES);
    assert_eq!(std::fs::read_dir(dir.join("frames")).unwrap().count(), 0);
    task.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn projector_faults_are_clear_errors_and_never_hang() {
    // the controller stops answering: the reply timeout names the command
    let (mut sensor, device, task, _) =
        small_sensor("silent_proj", 13, "", "", Box::new(|k, _| grey(k))).await;
    device.set_silent(true);
    let e = capture_error(&mut sensor, Duration::from_secs(2)).await;
    assert!(matches!(e, SensorError::Disconnected(_)), "{e}");
    assert!(e.to_string().contains("no reply to `ID?`"), "{e}");
    // the caller's capture timeout shorter than the line's: a timeout error
    let t = Instant::now();
    let e = sensor
        .capture(Duration::from_millis(100))
        .await
        .err()
        .unwrap();
    assert_eq!(e, SensorError::Timeout(Duration::from_millis(100)));
    assert!(t.elapsed() < Duration::from_secs(1));
    // answering again: the next capture works
    device.set_silent(false);
    sensor.capture(Duration::from_secs(10)).await.unwrap();
    task.abort();

    // too few patterns stored for the sequence
    let (mut sensor, _d, task, _) = small_sensor("npat", 5, "", "", Box::new(|k, _| grey(k))).await;
    let s = capture_error(&mut sensor, Duration::from_secs(2))
        .await
        .to_string();
    assert!(s.contains("holds 5 patterns") && s.contains("0..13"), "{s}");
    task.abort();

    // another projector than the cell description names
    let (mut sensor, _d, task, _) = small_sensor(
        "serial",
        13,
        "serial = \"SN777\"",
        "",
        Box::new(|k, _| grey(k)),
    )
    .await;
    let s = capture_error(&mut sensor, Duration::from_secs(2))
        .await
        .to_string();
    assert!(s.contains("SN000042") && s.contains("SN777"), "{s}");
    task.abort();

    // an exposure the controller refuses: its ERR reply is passed on
    let (mut sensor, _d, task, _) =
        small_sensor("exposure", 13, "", "", Box::new(|k, _| grey(k))).await;
    let mut settings = sensor.settings();
    settings.exposure = 5.0;
    sensor.set_settings(settings).unwrap();
    let s = capture_error(&mut sensor, Duration::from_secs(2))
        .await
        .to_string();
    assert!(s.contains("EXP 5000000") && s.contains("ERR 3"), "{s}");
    task.abort();

    // line noise instead of a reply
    let (mut sensor, device, task, _) =
        small_sensor("garble", 13, "", "", Box::new(|k, _| grey(k))).await;
    device.garble_next_replies(1);
    let s = capture_error(&mut sensor, Duration::from_secs(2))
        .await
        .to_string();
    assert!(s.contains("malformed reply") && s.contains("ID?"), "{s}");
    task.abort();
}

/// Every field of a structured-light entry is checked before anything is opened; each error
/// names the sensor and the field.
#[tokio::test]
async fn every_structured_light_field_is_validated() {
    let dir = tmp("fields");
    let port = "/dev/does-not-exist-tty";
    let ok = small_settings(port, "");
    let cases: Vec<(String, &str, &str)> = vec![
        (
            ok.replace("intrinsics = {", "# intrinsics = {"),
            "`intrinsics`",
            "needs the camera",
        ),
        (
            ok.replace(", width = 16, height = 12", ""),
            "`intrinsics`",
            "image size",
        ),
        (
            ok.replace("fx = 20.0", "fx = -20.0"),
            "`intrinsics`",
            "positive",
        ),
        (
            ok.replace(&format!("projector_port = \"{port}\", "), ""),
            "settings.projector_port",
            "missing",
        ),
        (
            ok.replace("exposure = 0.001", "exposure = 0.001, foo = 1"),
            "settings.foo",
            "unknown setting",
        ),
        (
            ok.replace("period = 8", "period = 7"),
            "settings.period",
            "even",
        ),
        (
            ok.replace("phase_steps = 3", "phase_steps = 2"),
            "settings.phase_steps",
            "3..=",
        ),
        (
            ok.replace(
                "cy = 3.5, width",
                "cy = 3.5, distortion = [0.1, 0, 0, 0, 0], width",
            ),
            "settings.projector",
            "not a plane",
        ),
        (
            ok.replace("cy = 3.5, width = 64, height = 8", "cy = 3.5"),
            "settings.projector",
            "image size",
        ),
        (
            ok.replace("rotation = [0, 0, 0, 1]", "rotation = [0, 0, 0, 0]"),
            "settings.t_camera_projector",
            "pose",
        ),
        (
            ok.replace("t_camera_projector = {", "t_camera_projectorx = {"),
            "settings.t_camera_projectorx",
            "unknown",
        ),
        (
            ok.replace("image_timeout = 0.3", "image_timeout = -1"),
            "settings.image_timeout",
            "positive",
        ),
        (
            ok.replace("image_timeout = 0.3", "image_timeout = 0.3, bits = 20"),
            "settings.bits",
            "8..=16",
        ),
        (
            ok.replace(
                "image_timeout = 0.3",
                "image_timeout = 0.3, remove_frames = 1",
            ),
            "settings.remove_frames",
            "true or false",
        ),
        (
            ok.replace("exposure = 0.001", "exposure = \"fast\""),
            "settings.exposure",
            "positive",
        ),
        (
            ok.replace("image_dir = \"frames\"", "image_dir = \"nowhere\""),
            "settings.image_dir",
            "not a readable folder",
        ),
        (
            ok.replace("image_dir = \"frames\", ", ""),
            "settings.image_dir",
            "missing",
        ),
        (format!("source = \"frames\"\n{ok}"), "`source`", "replay"),
        (ok.clone(), "settings.projector_port", "does-not-exist"),
    ];
    for (i, (sensor, field, problem)) in cases.into_iter().enumerate() {
        let cell = cell_with_sensor(&dir, &sensor);
        let e = from_description(cell.sensor("sl").unwrap(), &dir)
            .err()
            .unwrap_or_else(|| panic!("case {i} built"));
        let s = e.to_string();
        assert!(s.starts_with("sensor \"sl\""), "case {i}: {s}");
        assert!(
            s.contains(field) && s.contains(problem),
            "case {i}: want {field} / {problem}, got {s}"
        );
    }
}

/// The serial line is opened with tokio: outside a runtime that is an error, not a panic.
#[test]
fn outside_a_tokio_runtime_is_an_error_not_a_panic() {
    let dir = tmp("no_runtime");
    let cell = cell_with_sensor(&dir, &small_settings("/dev/null", ""));
    let e = from_description(cell.sensor("sl").unwrap(), &dir)
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("settings.projector_port")
            && e.to_string().contains("tokio runtime"),
        "{e}"
    );
}

/// What the integrator loads into the projector: one PNG per frame, the sequence's images.
#[test]
fn projector_images_are_written_for_loading() {
    let dir = tmp("patterns");
    let seq = PatternSequence::new(64, 8, 8, 3).unwrap();
    seq.write_projector_images(&dir.join("load")).unwrap();
    for i in 0..seq.len() {
        let img = image::open(dir.join(format!("load/pattern_{i:03}.png")))
            .unwrap()
            .into_luma8();
        assert_eq!((img.width(), img.height()), (64, 8));
        assert_eq!(img.into_raw(), seq.projector_image(i));
    }
    assert_eq!(
        std::fs::read_dir(dir.join("load")).unwrap().count(),
        seq.len()
    );
}
