//! The pipeline against a simulated cell (UR emulator on its own loopback address, ephemeral
//! ports, driven over TCP), calibrated with the true mounting so the tests are about the
//! pipeline, not the calibration: a valid program streams and the robot follows it; a program
//! that collides, a bad calibration, an empty work volume and an unknown program are refused
//! with nothing sent; each is journaled. A cell that names a learned estimator starts the
//! localize stage from it; one whose model file is not a model fails that stage naming it.

use cell::jobs::pipeline::Progress;
use cell::jobs::startup::{connect_controller_with, ControllerAddrs, SIM_WATCHDOG};
use cell::jobs::*;
use cell_types::cell::{CellDescription, Mount};
use nalgebra::{Isometry3, Translation3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

struct Fixture {
    sim: sim::cell::SimCell,
    rt: CellRuntime,
    journal: Mutex<Journal>,
    dir: PathBuf,
}

fn demo_cell_text() -> String {
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
    std::fs::read_to_string(assets.join("cell/cell.toml"))
        .unwrap()
        .replace("\"../", &format!("\"{}/", assets.display()))
}

/// `cell_toml` and program files in a scratch folder named for the test, loaded.
fn write_cell(name: &str, cell_toml: &str, files: &[(&str, String)]) -> (CellDescription, PathBuf) {
    let dir = std::env::temp_dir().join(format!("cell-jobs-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (f, text) in files {
        std::fs::write(dir.join(f), text).unwrap();
    }
    let path = dir.join("cell.toml");
    std::fs::write(&path, cell_toml).unwrap();
    (CellDescription::load(&path).unwrap(), dir)
}

/// The demo cell plus `extra` TOML and program files, in a scratch folder.
fn cell_with(name: &str, extra: &str, files: &[(&str, String)]) -> (CellDescription, PathBuf) {
    write_cell(name, &format!("{}\n{extra}", demo_cell_text()), files)
}

async fn fixture(
    name: &str,
    octet: u8,
    cell: CellDescription,
    dir: PathBuf,
    rms_px: f64,
) -> Fixture {
    let cfg = sim::controller::EmulatorConfig::ephemeral(std::net::IpAddr::V4(
        std::net::Ipv4Addr::new(127, 0, 0, octet),
    ));
    let sim = sim::cell::SimCell::start(&cell, Some(2), cfg)
        .await
        .unwrap();
    let e = sim.emulator();
    let addrs = ControllerAddrs {
        dashboard: e.dashboard_addr.to_string(),
        rtde: e.rtde_addr.to_string(),
        script: e.script_addrs[1].to_string(),
    };
    let (control, _d) = connect_controller_with(&addrs, SIM_WATCHDOG).await.unwrap();
    let truth = sim.ground_truth().sensors["zivid"].t_flange_camera.unwrap();
    let calibration = SensorCalibration {
        sensor: "zivid".into(),
        mount: Mount::Flange,
        pose: truth,
        rms_px,
        verification_max_mm: Some(0.01),
        verification_max_deg: Some(0.001),
        source: "ground truth (test)".into(),
    };
    let sensor: SharedSensor = Arc::new(tokio::sync::Mutex::new(Box::new(
        sim.sensor("zivid").unwrap(),
    )));
    let limits = JobLimits {
        acm_samples: 300,
        // below the 0.27 rad/s the line program's moves reach uncapped, so the cap binds
        max_stream_joint_speed: 0.15,
        ..Default::default()
    };
    let rt = CellRuntime::new(
        cell,
        Arc::new(control),
        BTreeMap::from([("zivid".to_string(), sensor)]),
        BTreeMap::from([("zivid".to_string(), calibration)]),
        limits,
    );
    let (journal, _) = Journal::open(&dir.join(format!("{name}.jsonl"))).unwrap();
    Fixture {
        sim,
        rt,
        journal: Mutex::new(journal),
        dir,
    }
}

fn request(program: &str) -> JobRequest {
    JobRequest {
        id: None,
        program: program.into(),
        sensor: None,
        capture_joints: None,
        crop: None,
        dry_run: false,
        previous_state: None,
    }
}

fn pose_toml(p: &Isometry3<f64>) -> String {
    let t = p.translation.vector;
    let q = p.rotation.coords; // x, y, z, w
    format!(
        "{{ translation = [{:.6}, {:.6}, {:.6}], rotation = [{:.9}, {:.9}, {:.9}, {:.9}] }}",
        t.x, t.y, t.z, q.x, q.y, q.z, q.w
    )
}

const HOME: [f64; 6] = [
    0.0,
    -std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];

/// A base-frame program: from home, 6 cm along x and 4 cm down in straight lines, and back.
fn base_program() -> String {
    let desc = CellDescription::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml"),
    )
    .unwrap();
    let robot =
        programs::robot::Robot::from_urdf_file(&desc.robot.urdf, &Default::default()).unwrap();
    let arm =
        programs::plan::ArmKinematics::new(&robot, "base_link", "tool0", Some("ur5e")).unwrap();
    let tcp = *desc.tool("spray_gun").unwrap().tcp.iso();
    let home = arm.fk(&HOME) * tcp;
    let a = Translation3::new(0.06, 0.0, 0.0) * home;
    let b = Translation3::new(0.06, 0.0, -0.04) * home;
    format!(
        "name = \"line\"\nframe = \"base\"\ntool = \"spray_gun\"\n\n\
         [[steps]]\ntype = \"movej\"\njoints = {HOME:?}\nspeed = 1.0\n\n\
         [[steps]]\ntype = \"movel\"\npose = {}\nspeed = 0.1\n\n\
         [[steps]]\ntype = \"movel\"\npose = {}\nspeed = 0.1\n\n\
         [[steps]]\ntype = \"movel\"\npose = {}\nspeed = 0.1\n",
        pose_toml(&a),
        pose_toml(&b),
        pose_toml(&home)
    )
}

const COLLIDING: &str = "name = \"into_table\"\nframe = \"base\"\ntool = \"spray_gun\"\n\n\
    [[steps]]\ntype = \"movej\"\njoints = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]\nspeed = 1.0\n\n\
    [[steps]]\ntype = \"movej\"\njoints = [0.0, 0.6, 0.0, -1.5708, -1.5708, 0.0]\nspeed = 1.0\n";

const PROGRAMS: &str =
    "[[programs]]\nname = \"line\"\nfile = \"line.toml\"\ntool = \"spray_gun\"\n\n\
    [[programs]]\nname = \"into_table\"\nfile = \"into_table.toml\"\ntool = \"spray_gun\"\n";

fn max_diff(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_valid_program_streams_and_a_colliding_one_is_never_sent() {
    let (cell, dir) = cell_with(
        "stream",
        PROGRAMS,
        &[
            ("line.toml", base_program()),
            ("into_table.toml", COLLIDING.to_string()),
        ],
    );
    let f = fixture("stream", 81, cell, dir, 0.1).await;
    let (_tx, abort) = tokio::sync::watch::channel(false);
    let mut seen = Vec::new();
    let o = run_job(&f.rt, &request("line"), &f.journal, &abort, |p| {
        if let Progress::Finished { stage, .. } = p {
            seen.push(*stage)
        }
    })
    .await
    .expect("the line program runs");
    assert_eq!(
        seen,
        [
            Stage::Transform,
            Stage::Validate,
            Stage::Time,
            Stage::Execute,
            Stage::Monitor,
            Stage::Record
        ]
    );
    assert!(o.executed);
    let ex = o.execution.as_ref().unwrap();
    assert!(ex.state_samples > 500, "{}", ex.state_samples);
    assert!(
        ex.tracking_error_rad < 2e-3 && ex.coverage_error_rad < 2e-3,
        "{ex:?}"
    );
    // streamed at the job limits' joint speed, not faster
    let cap = f.rt.limits.max_stream_joint_speed;
    let fastest = o
        .prepared
        .trajectory
        .windows(2)
        .map(|w| max_diff(&w[0], &w[1]) / o.prepared.dt)
        .fold(0.0, f64::max);
    assert!(
        fastest <= cap * 1.01 && fastest > 0.9 * cap,
        "{fastest} rad/s, cap {cap}"
    );
    // the robot ended where the program ends, at rest
    let end = f.sim.emulator().state().actual_q;
    assert!(
        max_diff(&end, o.prepared.trajectory.last().unwrap()) < 1e-3,
        "{end:?}"
    );
    assert!(
        ex.stream.missed_cycles + ex.stream.cycles >= o.prepared.trajectory.len() as u64,
        "{} cycles + {} missed for {} samples",
        ex.stream.cycles,
        ex.stream.missed_cycles,
        o.prepared.trajectory.len()
    );

    // the colliding program: validation fails, the robot does not move
    let before = f.sim.emulator().state().actual_q;
    let e = run_job(&f.rt, &request("into_table"), &f.journal, &abort, |_| {})
        .await
        .unwrap_err();
    assert!(matches!(e, JobError::ValidationFailed { .. }), "{e}");
    assert!(e.to_string().contains("nothing was sent"), "{e}");
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    let after = f.sim.emulator().state().actual_q;
    assert!(max_diff(&before, &after) < 1e-9);
    let j = f.journal.lock().unwrap();
    let states: Vec<Event> = j.jobs().map(|s| s.state.clone()).collect();
    assert_eq!(states, [Event::Succeeded, Event::Failed]);
    drop(j);
    let _ = std::fs::remove_dir_all(&f.dir);
    f.sim.shutdown();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refusals_bad_calibration_empty_volume_and_unknown_program() {
    let (cell, dir) = cell_with("refuse", "", &[]);
    let f = fixture("refuse", 82, cell, dir, 3.0).await;
    let (_tx, abort) = tokio::sync::watch::channel(false);
    let before = f.sim.emulator().state().actual_q;
    let e = run_job(&f.rt, &request("box_spray"), &f.journal, &abort, |_| {})
        .await
        .unwrap_err();
    assert!(
        matches!(e, JobError::Refused(_)) && e.to_string().contains("recalibrate"),
        "{e}"
    );
    let after = f.sim.emulator().state().actual_q;
    assert!(max_diff(&before, &after) < 1e-9);

    // a good calibration, but the work volume is empty air: part not found
    let mut rt = f.rt;
    rt.calibration.get_mut("zivid").unwrap().rms_px = 0.1;
    let mut req = request("box_spray");
    req.crop = Some([2.0, 2.0, 2.0, 2.1, 2.1, 2.1]);
    let e = run_job(&rt, &req, &f.journal, &abort, |_| {})
        .await
        .unwrap_err();
    assert!(
        matches!(&e, JobError::PartNotFound { part, .. } if part == "box"),
        "{e}"
    );

    // an unknown program is a clear error
    let e = run_job(&rt, &request("nope"), &f.journal, &abort, |_| {})
        .await
        .unwrap_err();
    assert!(e.to_string().contains("no program `nope`"), "{e}");
    let j = f.journal.lock().unwrap();
    let failed = j.jobs().filter(|s| s.state == Event::Failed).count();
    assert_eq!(
        failed, 3,
        "refused, not found and unknown program are journaled"
    );
    drop(j);
    let _ = std::fs::remove_dir_all(&f.dir);
    f.sim.shutdown();
}

#[path = "support/box_view.rs"]
mod box_view;

/// The demo cell with the box spawned in `state`.
fn cell_with_box_in(name: &str, state: &str) -> (CellDescription, PathBuf) {
    let text = demo_cell_text();
    assert!(text.contains("state = \"complete\" }"));
    let text = text.replace("state = \"complete\" }", &format!("state = \"{state}\" }}"));
    write_cell(name, &text, &[])
}

fn box_request(previous_state: Option<&str>) -> JobRequest {
    JobRequest {
        capture_joints: Some(box_view::CAPTURE_Q.to_vec()),
        crop: Some(box_view::crop6()),
        previous_state: previous_state.map(String::from),
        ..request("box_spray")
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_part_in_the_wrong_state_is_refused_with_the_component_named() {
    // box_spray is valid for the complete box only: with the clip not fitted it is refused
    // after localization, the missing clip named, and the program never sent.
    let (cell, dir) = cell_with_box_in("state-bracket", "bracket");
    let f = fixture("state-bracket", 83, cell, dir, 0.1).await;
    let (_tx, abort) = tokio::sync::watch::channel(false);

    // a previous state the box does not have is a bad request: refused before anything moves
    let before = f.sim.emulator().state().actual_q;
    let e = run_job(
        &f.rt,
        &box_request(Some("painted")),
        &f.journal,
        &abort,
        |_| {},
    )
    .await
    .unwrap_err();
    assert!(
        matches!(e, JobError::Request(_)) && e.to_string().contains("no such state"),
        "{e}"
    );
    assert!(max_diff(&before, &f.sim.emulator().state().actual_q) < 1e-9);

    let mut stages = Vec::new();
    let e = run_job(&f.rt, &box_request(None), &f.journal, &abort, |p| {
        if let Progress::Finished { stage, .. } = p {
            stages.push(*stage)
        }
    })
    .await
    .unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(&e, JobError::WrongState { part, .. } if part == "box"),
        "{text}"
    );
    assert!(
        text.contains("state `bracket`") && text.contains("missing clip"),
        "{text}"
    );
    assert_eq!(
        stages,
        [Stage::Capture, Stage::Localize, Stage::Record],
        "no transform, validation or motion after the state was refused"
    );
    // the robot is where the capture left it
    let q = f.sim.emulator().state().actual_q;
    assert!(max_diff(&q, &box_view::CAPTURE_Q) < 1e-3, "{q:?}");
    // journaled with the evidence: the localize stage holds the state report
    {
        let j = f.journal.lock().unwrap();
        let job = j
            .jobs()
            .find(|s| s.stages.iter().any(|(n, _)| n == "localize"))
            .unwrap();
        assert_eq!(job.state, Event::Failed);
        let (_, loc) = job.stages.iter().find(|(n, _)| n == "localize").unwrap();
        assert_eq!(loc["state"]["state"], "bracket", "{loc}");
        assert_eq!(loc["state"]["components"][1]["component"], "clip");
        assert_eq!(loc["state"]["components"][1]["verdict"], "absent");
    }
    let _ = std::fs::remove_dir_all(&f.dir);
    f.sim.shutdown();

    // the complete box is valid for the program, but cannot follow `bare` in one station
    let (cell, dir) = cell_with_box_in("state-graph", "complete");
    let f = fixture("state-graph", 84, cell, dir, 0.1).await;
    let e = run_job(
        &f.rt,
        &box_request(Some("bare")),
        &f.journal,
        &abort,
        |_| {},
    )
    .await
    .unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(&e, JobError::WrongState { .. })
            && text.contains("cannot follow its previous state `bare`"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&f.dir);
    f.sim.shutdown();
}

/// The demo cell with the box spawned complete and `[[parts]] estimator` naming `model` for it.
fn cell_with_box_estimator(name: &str, model: &Path) -> (CellDescription, PathBuf) {
    let text = demo_cell_text();
    let anchor = "name = \"box\"\n";
    assert!(text.contains(anchor));
    let text = text.replacen(
        anchor,
        &format!("{anchor}estimator = \"{}\"\n", model.display()),
        1,
    );
    write_cell(name, &text, &[])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_on_a_cell_that_names_an_estimator_starts_from_it() {
    // The whole job (capture, localize, transform, validation; a dry run sends nothing) on a
    // cell whose box names the committed model: the localize stage starts from the learned
    // estimate, says so in the journal, and the located box is at the truth.
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/estimator.onnx");
    let (cell, dir) = cell_with_box_estimator("estimator", &model);
    let f = fixture("estimator", 85, cell, dir, 0.1).await;
    let (_tx, abort) = tokio::sync::watch::channel(false);
    let req = JobRequest {
        dry_run: true,
        ..box_request(None)
    };
    let out = run_job(&f.rt, &req, &f.journal, &abort, |_| {})
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!out.executed, "a dry run streams nothing");
    let located = out.located.expect("the job located the box");
    assert_eq!(
        located.initial.source, "learned estimate",
        "{:?}",
        located.initial
    );
    assert!(located.initial.fallback.is_none());
    assert!(located.initial.confidence.is_some_and(|c| c > 0.5));
    let truth = *f.sim.ground_truth().parts["box"].iso();
    let found = *located.t_base_part.iso();
    let (m, r) = calib::se3::pose_error(&found, &truth);
    assert!(
        m < 0.5e-3 && r.to_degrees() < 0.1,
        "box {:.3} mm {:.3}°",
        m * 1e3,
        r.to_degrees()
    );
    // the estimate it started from is within the estimate bar, and the journal keeps it
    let start = *located.initial.t_base_part.as_ref().unwrap().iso();
    let (m0, r0) = calib::se3::pose_error(&start, &truth);
    assert!(m0 < 0.03 && r0.to_degrees() < 15.0, "{m0} m {r0} rad");
    {
        let j = f.journal.lock().unwrap();
        let job = j
            .jobs()
            .find(|s| s.stages.iter().any(|(n, _)| n == "localize"))
            .unwrap();
        let (_, loc) = job.stages.iter().find(|(n, _)| n == "localize").unwrap();
        assert_eq!(loc["initial"]["source"], "learned estimate", "{loc}");
        assert!(loc["initial"]["estimate_ms"].as_f64().is_some(), "{loc}");
    }
    let _ = std::fs::remove_dir_all(&f.dir);
    f.sim.shutdown();

    // a model file that is not a model fails the localize stage and names the file
    let bad = std::env::temp_dir().join(format!("cell-jobs-{}-bad.onnx", std::process::id()));
    std::fs::write(&bad, b"not an onnx model").unwrap();
    std::fs::write(
        bad.with_extension("json"),
        std::fs::read_to_string(model.with_extension("json")).unwrap(),
    )
    .unwrap();
    let (cell, dir) = cell_with_box_estimator("estimator-bad", &bad);
    let f = fixture("estimator-bad", 86, cell, dir, 0.1).await;
    let before = f.sim.emulator().state().actual_q;
    let e = run_job(&f.rt, &box_request(None), &f.journal, &abort, |_| {})
        .await
        .unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(e, JobError::Program(_))
            && text.contains("bad.onnx")
            && text.contains("cannot load"),
        "{text}"
    );
    // nothing was streamed: the robot is at the capture pose it moved to
    let q = f.sim.emulator().state().actual_q;
    assert!(
        max_diff(&q, &box_view::CAPTURE_Q) < 1e-3 || max_diff(&q, &before) < 1e-9,
        "{q:?}"
    );
    let _ = std::fs::remove_file(&bad);
    let _ = std::fs::remove_file(bad.with_extension("json"));
    let _ = std::fs::remove_dir_all(&f.dir);
    f.sim.shutdown();
}
