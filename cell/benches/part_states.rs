//! The state of the demo box over many simulated scenes (issue 12's bar): the box spawned in a
//! random state at a random pose of its `[sim]` spread (seeds 5000…), captured by the simulated
//! structured-light camera from the demo's capture view; in a third of the scenes a shade
//! between the camera and one component (bracket or clip, at random) hides it. The pose is
//! refined by the box's ICP layers from a start 5 mm and 2° off the truth (the global
//! registration that gives the start in a job is benchmarked in the pose pipeline's section),
//! then the state is judged at that pose.
//!
//! Counted: where no component is hidden, the state found must be the true one (bar: ≥ 99%);
//! where one is hidden, the answer must be the true state or "ambiguous", never a wrong state.
//!
//! `cargo bench --workspace --locked --bench part_states` (`STATE_BENCH_SCENES`, default 200).
//! No peer: no other tool judges these states.

use cell::jobs::localize::{build_part, cloud_in_base};
use cell::pose::filter::CropBox;
use cell::pose::localize::{localize, prepare_scene, SceneConfig};
use cell::pose::metrics::pose_error;
use cell::pose::state::StateVerdict;
use cell::pose::visibility::with_image_size;
use cell_types::cell::{CellDescription, Obstacle, Shape};
use cell_types::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use sim::cell::GroundTruth;
use sim::sensors::SimSensorDevice;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[path = "../tests/support/box_view.rs"]
mod box_view;

use box_view::{world_with_box_in as world, CROP};

const STATES: [&str; 3] = ["bare", "bracket", "complete"];

fn main() {
    let scenes: u64 = std::env::var("STATE_BENCH_SCENES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    let cell = CellDescription::load(&path).unwrap();
    let part = build_part(&cell, "box").unwrap();
    let states = part.states.as_ref().expect("the demo box has states");
    let box_desc = cell.part("box").unwrap().clone();

    // (scenes, right, ambiguous, unrecognised, wrong) for visible and hidden scenes
    let mut visible = [0usize; 5];
    let mut hidden = [0usize; 5];
    let mut pose_err_max = (0.0f64, 0.0f64);
    let mut judge_s = Vec::new();
    let mut wrong = Vec::new();
    let t_all = Instant::now();
    for i in 0..scenes {
        let seed = 5000 + i;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let state = STATES[rng.random_range(0..STATES.len())];
        let shade = rng.random_bool(1.0 / 3.0).then(|| {
            if rng.random_bool(0.5) {
                "bracket"
            } else {
                "clip"
            }
        });
        let mut scene_cell = cell.clone();
        if let Some(c) = shade {
            // A shade a third of the way from the component to the camera.
            let w = world(&cell, state, seed);
            let gt = GroundTruth::of(&w);
            let t_comp = gt.parts["box"].iso() * box_desc.component(c).unwrap().pose.iso();
            let eye = gt.sensors["zivid"].t_base_camera.iso().translation.vector;
            let at = t_comp.translation.vector + (eye - t_comp.translation.vector) / 3.0;
            let size = if c == "bracket" { 0.09 } else { 0.06 };
            scene_cell.obstacles.push(Obstacle {
                name: "shade".into(),
                shape: Shape::Box {
                    size: [size, size * 1.4, 0.004],
                },
                pose: Pose(Isometry3::translation(at.x, at.y, at.z)),
            });
        }
        let w = world(&scene_cell, state, seed);
        let gt = GroundTruth::of(&w);
        let t_base_part = *gt.parts["box"].iso();
        let t_base_camera = *gt.sensors["zivid"].t_base_camera.iso();
        let w = Arc::new(Mutex::new(w));
        let mut zivid = SimSensorDevice::new(w, "zivid", None).unwrap();
        let (capture, _) = zivid.render_capture().unwrap();

        let mut cfg = SceneConfig {
            voxel: part.config.spacing,
            ..Default::default()
        };
        cfg.view.t_scene_camera = t_base_camera;
        cfg.view.image = Some(with_image_size(&capture.intrinsics, &capture.cloud));
        cfg.crop = Some(CropBox::aligned(CROP.0, CROP.1));
        let scene = prepare_scene(&cloud_in_base(&capture.cloud, &t_base_camera), &cfg).unwrap();
        let dir = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
        .normalize();
        let axis = nalgebra::Unit::new_normalize(Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ));
        let start = Isometry3::from_parts(
            Translation3::from(t_base_part.translation.vector + dir * 0.005),
            UnitQuaternion::from_axis_angle(&axis, 2f64.to_radians()) * t_base_part.rotation,
        );
        let loc = localize(&part, &scene, Some(&start)).unwrap();
        let (dt, dr) = pose_error(&loc.t_scene_model, &t_base_part);
        pose_err_max = (pose_err_max.0.max(dt), pose_err_max.1.max(dr));
        let t = Instant::now();
        let report = states.assess(&scene, &loc.t_scene_model, &part.config.thresholds);
        judge_s.push(t.elapsed().as_secs_f64());
        let tally = if shade.is_some() {
            &mut hidden
        } else {
            &mut visible
        };
        tally[0] += 1;
        let k = match &report.verdict {
            StateVerdict::Found { state: s, .. } if s == state => 1,
            StateVerdict::Found { .. } => 4,
            StateVerdict::Ambiguous { .. } => 2,
            StateVerdict::Unrecognised { .. } => 3,
        };
        tally[k] += 1;
        if k != 1 && (shade.is_none() || k == 4) {
            wrong.push(format!(
                "seed {seed}: {state}, shade {shade:?}: {}",
                serde_json::to_string(&report.verdict).unwrap()
            ));
        }
        eprintln!(
            "scene {i}: seed {seed}, {state}, shade {shade:?}: {} ({:.3} mm)",
            serde_json::to_string(&report.verdict).unwrap(),
            dt * 1e3
        );
    }
    judge_s.sort_by(f64::total_cmp);
    let pct = |a: usize, n: usize| 100.0 * a as f64 / n.max(1) as f64;
    println!(
        "part states, demo box: {scenes} scenes in {:.0} s",
        t_all.elapsed().as_secs_f64()
    );
    println!(
        "  no component hidden: {} scenes, state right {} ({:.1} %), ambiguous {}, unrecognised {}, wrong {}",
        visible[0],
        visible[1],
        pct(visible[1], visible[0]),
        visible[2],
        visible[3],
        visible[4]
    );
    println!(
        "  one component shaded: {} scenes, state right {}, ambiguous {}, unrecognised {}, wrong {}",
        hidden[0], hidden[1], hidden[2], hidden[3], hidden[4]
    );
    println!(
        "  pose after ICP: worst {:.3} mm / {:.4} deg; state judgement p50 {:.1} ms, max {:.1} ms",
        pose_err_max.0 * 1e3,
        pose_err_max.1.to_degrees(),
        judge_s.get(judge_s.len() / 2).copied().unwrap_or(0.0) * 1e3,
        judge_s.last().copied().unwrap_or(0.0) * 1e3
    );
    for w in &wrong {
        println!("  not right: {w}");
    }
}
