//! The demo box in each of its three states (bare, bracket fitted, bracket and clip fitted),
//! rendered by the simulated structured-light camera from the demo's capture view at seed 3: the
//! job's localize stage finds the pose on the base and judges the state from the evidence for
//! each component. With the small clip hidden behind a shade the answer is "ambiguous", naming
//! the clip, never a guess.

use cell::jobs::localize::{build_part, cloud_in_base, locate, Located};
use cell::pose::metrics::pose_error;
use cell::pose::state::{Presence, StateVerdict};
use cell_types::cell::{CellDescription, Obstacle, Shape};
use cell_types::Pose;
use nalgebra::Isometry3;
use sim::cell::GroundTruth;
use sim::sensors::SimSensorDevice;
use std::path::Path;
use std::sync::{Arc, Mutex};

#[path = "support/box_view.rs"]
mod box_view;

use box_view::{world_with_box_in, CROP};

fn demo_cell() -> CellDescription {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    CellDescription::load(&path).unwrap()
}

/// The box spawned in `state` at seed 3 (with the obstacles of `cell`), captured from the demo's
/// view: the capture, the box's true `T_base_part` and the camera's true `T_base_camera`.
fn render_box_in(
    cell: &CellDescription,
    state: &str,
) -> (sim::sensors::Capture, Isometry3<f64>, Isometry3<f64>) {
    let world = world_with_box_in(cell, state, 3);
    let truth = GroundTruth::of(&world);
    assert_eq!(truth.part_states["box"], state);
    let t_base_part = *truth.parts["box"].iso();
    let t_base_camera = *truth.sensors["zivid"].t_base_camera.iso();
    let world = Arc::new(Mutex::new(world));
    let mut zivid = SimSensorDevice::new(world, "zivid", None).unwrap();
    let (capture, _) = zivid.render_capture().unwrap();
    (capture, t_base_part, t_base_camera)
}

/// [`render_box_in`], then the job's localize stage on the capture: what it found and the true
/// `T_base_part`.
fn locate_box_in(cell: &CellDescription, state: &str) -> (Located, Isometry3<f64>) {
    let (capture, t_base_part, t_base_camera) = render_box_in(cell, state);
    let part = build_part(cell, "box").unwrap();
    let t = std::time::Instant::now();
    let found = locate(
        &part,
        &capture.cloud,
        Some(&capture.intrinsics),
        &t_base_camera,
        Some(CROP),
        None,
    )
    .unwrap_or_else(|e| panic!("box ({state}) not located: {e:?}"));
    eprintln!(
        "{state}: located in {:.1} s, {} hypotheses",
        t.elapsed().as_secs_f64(),
        found.hypotheses
    );
    (found, t_base_part)
}

#[test]
fn each_state_of_the_box_is_told_apart_at_its_pose() {
    let cell = demo_cell();
    for state in ["bare", "bracket", "complete"] {
        let (found, truth) = locate_box_in(&cell, state);
        let (dt, dr) = pose_error(found.t_base_part.iso(), &truth);
        let report = found.state.as_ref().expect("the box has states");
        eprintln!(
            "{state}: {:.3} mm / {:.4} deg; {}",
            dt * 1e3,
            dr.to_degrees(),
            serde_json::to_string(report).unwrap()
        );
        assert!(dt <= 0.0005 && dr.to_degrees() <= 0.1, "{state}: pose off");
        assert_eq!(report.state(), Some(state), "{:?}", report.verdict);
        let StateVerdict::Found { confidence, .. } = report.verdict else {
            unreachable!()
        };
        assert!(confidence >= 0.75, "{state}: confidence {confidence}");
        // every component decided, the right way, and only the found state consistent
        let fitted = cell
            .part("box")
            .unwrap()
            .state(state)
            .unwrap()
            .components
            .clone();
        for e in &report.components {
            let want = if fitted.contains(&e.component) {
                Presence::Present
            } else {
                Presence::Absent
            };
            assert_eq!(e.presence, want, "{state}: {}", e.component);
        }
        let consistent: Vec<&str> = report
            .states
            .iter()
            .filter(|s| s.consistent)
            .map(|s| s.state.as_str())
            .collect();
        assert_eq!(consistent, [state]);
    }
}

#[test]
fn a_hidden_clip_makes_the_state_ambiguous_not_wrong() {
    // A shade a third of the way from the clip to the camera hides where the clip would be.
    let mut cell = demo_cell();
    let (_, t_base_part, t_base_camera) = render_box_in(&cell, "bare");
    let clip = t_base_part * cell.part("box").unwrap().component("clip").unwrap().pose.0;
    let (c, eye) = (clip.translation.vector, t_base_camera.translation.vector);
    cell.obstacles.push(Obstacle {
        name: "shade".into(),
        shape: Shape::Box {
            size: [0.06, 0.06, 0.004],
        },
        pose: Pose(Isometry3::translation(
            c.x + (eye.x - c.x) / 3.0,
            c.y + (eye.y - c.y) / 3.0,
            c.z + (eye.z - c.z) / 3.0,
        )),
    });
    for state in ["bracket", "complete"] {
        let (found, _) = locate_box_in(&cell, state);
        let report = found.state.as_ref().unwrap();
        eprintln!(
            "{state} under the shade: {}",
            serde_json::to_string(report).unwrap()
        );
        let StateVerdict::Ambiguous { candidates, reason } = &report.verdict else {
            panic!("{state} under the shade: {:?}", report.verdict)
        };
        assert_eq!(candidates, &["bracket", "complete"]);
        assert!(
            reason.contains("`clip`") && reason.contains("hidden"),
            "{reason}"
        );
    }
}

#[test]
fn cell_pose_localize_reports_the_state_and_every_state_score() {
    // The bracket-state capture in base_link, with the camera pose, intrinsics and work volume
    // as files, localized by the CLI from the cell's part description.
    let cell = demo_cell();
    let (capture, t_base_part, t_base_camera) = render_box_in(&cell, "bracket");
    let dir = std::env::temp_dir().join(format!("cell-states-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scene = dir.join("scene.ply");
    cell::pose::io::write_cloud(&scene, &cloud_in_base(&capture.cloud, &t_base_camera)).unwrap();
    let camera = dir.join("camera.json");
    std::fs::write(
        &camera,
        serde_json::to_string(&Pose(t_base_camera)).unwrap(),
    )
    .unwrap();
    let intrinsics = dir.join("intrinsics.json");
    std::fs::write(
        &intrinsics,
        serde_json::to_string(&capture.intrinsics).unwrap(),
    )
    .unwrap();
    let (lo, hi) = CROP;
    let crop = format!(
        "--crop={},{},{},{},{},{}",
        lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
    );
    let cell_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(["pose", "localize", "--cell"])
        .arg(&cell_path)
        .args(["--part", "box", "--scene"])
        .arg(&scene)
        .arg("--camera-pose")
        .arg(&camera)
        .arg("--intrinsics")
        .arg(&intrinsics)
        .args([crop.as_str(), "--json"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let pose: Pose = serde_json::from_value(doc["pose"].clone()).unwrap();
    let (dt, dr) = pose_error(pose.iso(), &t_base_part);
    assert!(dt <= 0.0005 && dr.to_degrees() <= 0.1, "{dt} m / {dr} rad");
    let state = &doc["state"];
    assert_eq!(state["status"], "found", "{state}");
    assert_eq!(state["state"], "bracket", "{state}");
    let names: Vec<&str> = state["states"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["state"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["bare", "bracket", "complete"]);
    for s in state["states"].as_array().unwrap() {
        assert!(s["fitness"].as_f64().unwrap() > 0.5, "{s}");
        assert_eq!(s["consistent"], s["state"] == "bracket", "{s}");
    }
    assert_eq!(state["components"][0]["verdict"], "present");
    assert_eq!(state["components"][1]["verdict"], "absent");
    // --model and --part exclude each other; --part needs --cell
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cell"))
        .args(["pose", "localize", "--part", "box", "--scene"])
        .arg(&scene)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--cell"));
    let _ = std::fs::remove_dir_all(&dir);
}
