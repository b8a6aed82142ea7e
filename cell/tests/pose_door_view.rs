//! The 1 m door of the demo cell, seen from the demo's capture view at seed 3 (0.65 m away, its
//! near edge and both rims outside the image): the job's localize stage finds it from global
//! registration within the pose bar. Its skin is a cylinder patch, which slides freely along
//! the cylinder's axis under point-to-plane ICP; only the far edge, with nothing measured past
//! it, says where it stops (`cell::pose::slide`, then `cell::pose::surface_end`).

use cell::jobs::localize::{build_part, locate, prepare_capture};
use cell::pose::localize::{localize, Part};
use cell::pose::metrics::pose_error;
use cell_types::cell::CellDescription;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use sim::cell::GroundTruth;
use sim::sensors::SimSensorDevice;
use sim::world::World;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// The joints `cell demo --seed 3` captures the door from (its capture-view planner's choice).
const CAPTURE_Q: [f64; 6] = [
    -1.768694347227064,
    -1.0019659586318088,
    0.5055933651543212,
    -1.4936822955849811,
    -1.4893319312104984,
    -0.18066727693924767,
];

/// The demo's work volume of the door at seed 3 (`base_link` min and max corners).
const CROP: ([f64; 3], [f64; 3]) = (
    [
        -0.5802316909328797,
        -1.4979462112225408,
        -0.04562079668045044,
    ],
    [0.5802316909328797, -0.6020537887774594, 0.10357309969514608],
);

/// The demo cell at `seed` with the arm at the capture joints `q`: the door's model, the
/// simulated Zivid, and the true `T_base_part` of the door and `T_base_camera`.
struct DoorView {
    part: Part,
    zivid: SimSensorDevice,
    t_base_part: Isometry3<f64>,
    t_base_camera: Isometry3<f64>,
}

fn door_view(seed: u64, q: &[f64; 6]) -> DoorView {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    let cell = CellDescription::load(&path).unwrap();
    let mut world = World::new(&cell, Some(seed)).unwrap();
    world.set_joint_targets(q).unwrap();
    world.step(0.0);
    let truth = GroundTruth::of(&world);
    let t_base_part = *truth.parts["door"].iso();
    let t_base_camera = *truth.sensors["zivid"].t_base_camera.iso();
    let world = Arc::new(Mutex::new(world));
    DoorView {
        part: build_part(&cell, "door").unwrap(),
        zivid: SimSensorDevice::new(world, "zivid", None).unwrap(),
        t_base_part,
        t_base_camera,
    }
}

#[test]
fn the_door_larger_than_the_view_is_found_within_the_bar() {
    let DoorView {
        part,
        mut zivid,
        t_base_part,
        t_base_camera,
    } = door_view(3, &CAPTURE_Q);
    // Three frames of the sensor's noise: the slide search alone left them 0.4, 2.0 and 0.2 mm
    // off along the axis; measured at the skin's end they are all within 0.05 mm.
    for frame in 0..3 {
        let (capture, _) = zivid.render_capture().unwrap();
        let found = locate(
            &part,
            &capture.cloud,
            Some(&capture.intrinsics),
            &t_base_camera,
            Some(CROP),
            None,
        )
        .unwrap_or_else(|e| panic!("frame {frame}: door not located: {e:?}"));
        let (dt, dr) = pose_error(found.t_base_part.iso(), &t_base_part);
        eprintln!(
            "frame {frame}: door {:.3} mm / {:.4} deg, fitness {:.3}, {} hypotheses",
            dt * 1e3,
            dr.to_degrees(),
            found.fitness,
            found.hypotheses
        );
        assert!(
            dt <= 0.0001 && dr.to_degrees() <= 0.01,
            "frame {frame}: door {:.3} mm / {:.4} deg from the truth (bar 0.5 mm / 0.1 deg; \
             0.1 mm / 0.01 deg since the end is measured)",
            dt * 1e3,
            dr.to_degrees()
        );
    }
}

/// The joints `cell demo --seed 11` captured the door from.
const CAPTURE_Q_11: [f64; 6] = [
    -1.7686556365712116,
    -1.0019867469657413,
    0.5056422657088246,
    -1.4937253934763381,
    -1.4893835895745502,
    -0.18059429538620408,
];

/// A global hypothesis of the seed-11 capture (one frame of its noise), as ICP left it: 152 mm
/// from the truth along the skin's arc (turned 4.9° about the skin's axis, 2 m below it),
/// where it scores fitness 0.90 against the truth's 0.995 with little in free space. The turn
/// is the door's second unobserved motion; searched as a first-order twist (a turn about the
/// visible centroid plus a translation), 170 mm along the arc left the skin 7 mm off its own
/// cylinder and the search could not bring it back. As the screw motion the twist generates,
/// it does: from there the refinement ends within the bar.
#[test]
fn a_pose_turned_along_the_skin_comes_back_to_the_truth() {
    let DoorView {
        part,
        mut zivid,
        t_base_part,
        t_base_camera,
    } = door_view(11, &CAPTURE_Q_11);
    let (capture, _) = zivid.render_capture().unwrap();
    let scene = prepare_capture(
        &part,
        &capture.cloud,
        Some(&capture.intrinsics),
        &t_base_camera,
        Some(CROP),
    )
    .unwrap();
    let turned = Isometry3::from_parts(
        Translation3::new(0.152686, -1.041759, 0.053727),
        UnitQuaternion::from_scaled_axis(Vector3::new(-0.0040934, 0.0852583, 0.0961217)),
    );
    let (dt0, _) = pose_error(&turned, &t_base_part);
    assert!(dt0 > 0.15, "the start is {:.1} mm off", dt0 * 1e3);
    let loc = localize(&part, &scene, Some(&turned)).unwrap();
    let (dt, dr) = pose_error(&loc.t_scene_model, &t_base_part);
    eprintln!(
        "from {:.1} mm off: {:.3} mm / {:.4} deg, {:?}, fitness {:.3}",
        dt0 * 1e3,
        dt * 1e3,
        dr.to_degrees(),
        loc.verdict,
        loc.score.fitness
    );
    assert!(loc.verdict.is_found(), "{:?}", loc.verdict);
    assert!(
        dt <= 0.0001 && dr.to_degrees() <= 0.01,
        "{:.3} mm / {:.4} deg from the truth",
        dt * 1e3,
        dr.to_degrees()
    );
}

/// The door of image 4 of the test seed 6000 (a dataset scene, `sim::dataset`), 1.83 m from
/// the camera: at one end of its slide its skin reaches 2.28 m deep, past the sensor's 2.0 m
/// range. Localized from the true pose, the surface-end step took where the capture stops for
/// the skin's own end and left the door 4.4 mm off; with the view's depth bounded by the
/// capture's (`prepare_scene`), that end says nothing and the door ends within the bar.
#[test]
fn a_far_door_past_the_sensor_range_is_not_set_by_where_the_capture_stops() {
    use sim::dataset::{work_volume, DatasetConfig, Generator};
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    let cell = CellDescription::load(&path).unwrap();
    let gen = Generator::new(
        &cell,
        &DatasetConfig {
            scenes: 5,
            seed: 6000,
            scale: 1.0,
            ..DatasetConfig::default()
        },
    )
    .unwrap();
    let part = build_part(&cell, "door").unwrap();
    // The estimator benchmark's work volume: the door's placement region grown by its radius.
    let crop = work_volume(&cell, "door", part.diameter()).unwrap();
    let im = gen.image(4);
    let door = im
        .placed
        .iter()
        .find(|p| p.part == "door")
        .expect("image 4 has the door");
    let distance = door.t_camera_part.translation.vector.norm();
    assert!(distance > 1.8, "the door is {distance:.2} m away");
    let t_base_part = im.t_base_camera * door.t_camera_part;
    let cap = &im.capture;
    let scene = prepare_capture(
        &part,
        &cap.cloud,
        Some(&cap.intrinsics),
        &im.t_base_camera,
        Some(crop),
    )
    .unwrap();
    let range = scene
        .view
        .max_depth
        .expect("the capture's depth bounds the view");
    assert!((1.95..2.0).contains(&range), "range {range:.3} m");
    let loc = localize(&part, &scene, Some(&t_base_part)).unwrap();
    let (dt, dr) = pose_error(&loc.t_scene_model, &t_base_part);
    eprintln!(
        "door {distance:.2} m away: {:.3} mm / {:.4} deg, {:?}, fitness {:.3}",
        dt * 1e3,
        dr.to_degrees(),
        loc.verdict,
        loc.score.fitness
    );
    assert!(loc.verdict.is_found(), "{:?}", loc.verdict);
    assert!(
        dt <= 0.5e-3 && dr.to_degrees() <= 0.1,
        "{:.3} mm / {:.4} deg from the truth (bar 0.5 mm / 0.1 deg)",
        dt * 1e3,
        dr.to_degrees()
    );
}
