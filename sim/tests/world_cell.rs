//! The rapier cell built from the demo cell description.

// The UR "home" pose is written as the teach-pendant value, not as π/2.
#![allow(clippy::approx_constant)]

use cell_types::cell::CellDescription;
use nalgebra::{Isometry3, Point3};
use sim::world::World;
use std::path::Path;

fn demo() -> CellDescription {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    CellDescription::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

#[test]
fn same_seed_same_world_bit_for_bit() {
    let d = demo();
    let a = World::new(&d, Some(7)).unwrap();
    let b = World::new(&d, Some(7)).unwrap();
    let c = World::new(&d, Some(8)).unwrap();
    assert_eq!(a.parts().len(), 3);
    for (pa, pb) in a.parts().iter().zip(b.parts()) {
        assert_eq!(
            pa.t_base_part.to_homogeneous().as_slice(),
            pb.t_base_part.to_homogeneous().as_slice()
        );
    }
    assert!(a
        .parts()
        .iter()
        .zip(c.parts())
        .any(|(x, y)| x.t_base_part != y.t_base_part));
    // Placements stay within the configured spread around the nominal pose.
    for (pl, p) in d.sim.as_ref().unwrap().part_placement.iter().zip(a.parts()) {
        let dt = p.t_base_part.translation.vector - pl.around.0.translation.vector;
        for k in 0..3 {
            assert!(
                dt[k].abs() <= pl.spread.translation[k] + 1e-12,
                "{} {dt:?}",
                p.name
            );
        }
        let dr = (p.t_base_part.rotation * pl.around.0.rotation.inverse()).angle();
        assert!(dr <= pl.spread.yaw + 1e-12);
    }
    // Renders are identical too.
    let ra = a.capture("zivid", 1).unwrap();
    let rb = b.capture("zivid", 1).unwrap();
    let bits = |c: &sim::sensors::Capture| c.depth.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&ra), bits(&rb));
    assert_eq!(ra.intensity, rb.intensity);
}

#[test]
fn rapier_multibody_follows_the_commanded_joints() {
    let d = demo();
    let mut w = World::new(&d, None).unwrap();
    let qs = [
        HOME,
        [0.3, -1.2, 1.1, -0.4, 0.7, -2.0],
        [-1.0, -2.0, 0.5, 1.0, -0.3, 0.9],
    ];
    for q in qs {
        w.set_joint_targets(&q).unwrap();
        w.step(0.002);
        assert_eq!(w.joints(), &q);
        for (name, truth) in w.link_poses() {
            let Some(r) = w.rapier_link_pose(&name) else {
                continue;
            };
            let (dt, da) = (
                (r.translation.vector - truth.translation.vector).norm(),
                r.rotation.angle_to(&truth.rotation),
            );
            assert!(dt < 1e-4 && da < 1e-4, "{name} at {q:?}: {dt} m, {da} rad");
        }
    }
    // Ground truth frames chain: T_base_camera = T_base_flange · T_flange_camera.
    let t = w.t_base_flange() * w.t_flange_camera("zivid").unwrap();
    assert!(
        (t.translation.vector - w.t_base_camera("zivid").unwrap().translation.vector).norm()
            < 1e-12
    );
    assert!(w.t_flange_camera("realsense").is_none());
    assert_eq!(
        w.t_base_camera("realsense").unwrap(),
        d.sensor("realsense").unwrap().pose.unwrap().0
    );
    assert_eq!(
        w.t_base_target().unwrap(),
        d.calibration_target.as_ref().unwrap().pose.unwrap().0
    );
}

#[test]
fn contacts_are_reported_by_name() {
    let d = demo();
    let mut w = World::new(&d, None).unwrap();
    w.set_joint_targets(&HOME).unwrap();
    w.step(0.002);
    assert_eq!(
        w.robot_contacts(),
        Vec::<(String, String)>::new(),
        "home pose is free"
    );
    // Shoulder lift forward and down: the forearm goes through the table top.
    w.set_joint_targets(&[0.0, 0.6, 0.0, 0.0, 0.0, 0.0])
        .unwrap();
    w.step(0.002);
    let c = w.robot_contacts();
    assert!(c.iter().any(|(_, other)| other == "table"), "{c:?}");
    assert!(c.iter().all(|(link, _)| w.robot().link_id(link).is_some()));
}

#[test]
fn contact_monitor_for_the_controller() {
    use sim::controller::kinematics::ContactMonitor;
    let w = World::new(&demo(), None).unwrap();
    let m = sim::world::monitor::WorldContacts(std::sync::Arc::new(std::sync::Mutex::new(w)));
    assert!(m.contacts(&HOME).is_empty());
    assert!(!m.contacts(&[0.0, 0.6, 0.0, 0.0, 0.0, 0.0]).is_empty());
}

#[test]
fn parts_lie_on_the_cart() {
    let w = World::new(&demo(), Some(3)).unwrap();
    let p = w.parts().iter().find(|p| p.name == "box").unwrap();
    // The box's bottom face (part z = 0) sits on the deck top at z = -0.05.
    let lo = p
        .mesh
        .vertices
        .iter()
        .map(|v| (p.t_base_part * Point3::from(*v)).z)
        .fold(f64::INFINITY, f64::min);
    assert!((lo + 0.05).abs() < 1e-9, "{lo}");
    let _: Isometry3<f64> = p.t_base_part;
}

#[test]
fn bad_descriptions_give_errors_not_panics() {
    let mut d = demo();
    d.robot.flange_link = "nope".into();
    let e = World::new(&d, None).err().unwrap().to_string();
    assert!(e.contains("robot.flange_link") && e.contains("nope"), "{e}");
    let mut d = demo();
    d.parts[0].mesh = "/nonexistent/box.stl".into();
    let e = World::new(&d, None).err().unwrap().to_string();
    assert!(e.contains("/nonexistent/box.stl"), "{e}");
    let mut w = World::new(&demo(), None).unwrap();
    assert!(w.set_joint_targets(&[0.0; 5]).is_err());
    assert!(w.set_joint_targets(&[f64::NAN; 6]).is_err());
}
