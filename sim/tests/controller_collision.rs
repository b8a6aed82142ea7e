//! The collision monitor over `programs::collision` on the demo cell (UR5e on its table):
//! self-collision and cell obstacles raise PROTECTIVE_STOP with the pair logged, and the
//! swept bound skips checks only where no contact can be missed.

use cell_types::cell::CellDescription;
use sim::controller::{
    robot_mode, runtime_state, safety_mode, ChainKinematics, CollisionMonitor, ContactMonitor,
    Controller, ControllerConfig,
};
use std::f64::consts::FRAC_PI_2;

const CELL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/cell/cell.toml");
const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../assets/robots/ur5e/ur5e.urdf"
);
const HOME: [f64; 6] = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];

fn monitor() -> CollisionMonitor {
    let cell = CellDescription::load(std::path::Path::new(CELL)).expect("demo cell");
    CollisionMonitor::from_cell(&cell, 2000).expect("collision monitor")
}

fn controller() -> Controller {
    let cfg = ControllerConfig {
        start_mode: robot_mode::RUNNING,
        initial_q: HOME,
        ..Default::default()
    };
    let kin = ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).expect("UR5e URDF");
    Controller::new(cfg, Box::new(kin), Some(Box::new(monitor())))
}

fn run(c: &mut Controller, script: &str) {
    c.submit_script(script).unwrap();
    for _ in 0..5000 {
        c.step();
        if c.st.runtime_state != runtime_state::PLAYING {
            break;
        }
    }
}

#[test]
fn home_is_free_and_folded_elbow_is_self_collision() {
    let m = monitor();
    assert!(m.contacts(&HOME).is_empty(), "{:?}", m.contacts(&HOME));
    let folded = [0.0, -FRAC_PI_2, 3.0, -FRAC_PI_2, -FRAC_PI_2, 0.0];
    let fresh = monitor();
    let pairs = fresh.contacts(&folded);
    assert!(
        pairs
            .iter()
            .any(|(a, b)| a == "upper_arm_link" && b.starts_with("wrist_")),
        "{pairs:?}"
    );
}

#[test]
fn wrist_driven_into_upper_arm_protective_stops_with_the_pair() {
    let mut c = controller();
    run(
        &mut c,
        "def fold():\n  movej([0, -1.5708, 3.0, -1.5708, -1.5708, 0], a=1.4, v=1.0)\n  textmsg(\"not reached\")\nend\n",
    );
    assert_eq!(
        c.st.safety_mode,
        safety_mode::PROTECTIVE_STOP,
        "{:?}",
        c.messages
    );
    assert_eq!(c.st.runtime_state, runtime_state::PAUSED);
    assert!(
        c.st.actual_q[2] < 3.0 - 0.05,
        "stopped at {:?}",
        c.st.actual_q
    );
    let ev = c.contact_log.last().expect("contact logged");
    assert!(
        ev.pairs
            .iter()
            .all(|(a, b)| a.ends_with("_link") && b.ends_with("_link")),
        "self pairs only: {:?}",
        ev.pairs
    );
    let (a, b) = &ev.pairs[0];
    assert!(
        c.messages
            .iter()
            .any(|m| m.message.contains("PROTECTIVE STOP")
                && m.message.contains(&format!("{a}-{b}"))),
        "{:?}",
        c.messages
    );
    assert!(!c.messages.iter().any(|m| m.message == "not reached"));
}

#[test]
fn arm_driven_into_the_cart_protective_stops() {
    let mut c = controller();
    // shoulder down: the arm reaches forward and down into the cart in front of the table
    run(
        &mut c,
        "def dive():\n  movej([0, 0.6, 0.2, -1.5708, -1.5708, 0], a=1.4, v=1.0)\nend\n",
    );
    assert_eq!(
        c.st.safety_mode,
        safety_mode::PROTECTIVE_STOP,
        "{:?}",
        c.messages
    );
    let ev = c.contact_log.last().expect("contact logged");
    assert!(
        ev.pairs
            .iter()
            .any(|(a, b)| a.starts_with("wrist_") && b == "cart"),
        "{:?}",
        ev.pairs
    );
}

#[test]
fn swept_bound_skips_checks_but_never_misses_a_contact() {
    // a path from home into the folded self-collision, 2 ms steps at about 1 rad/s
    let skipping = monitor();
    let mut first_skipping = None;
    let mut first_exact = None;
    let n = 1000;
    for i in 0..=n {
        let s = i as f64 / n as f64;
        let mut q = HOME;
        q[2] = HOME[2] + s * (3.05 - HOME[2]);
        q[0] = s * 0.5;
        let a = !skipping.contacts(&q).is_empty();
        // a full check at every step, no bound
        let b = !skipping.contacts_exact(&q).is_empty();
        if a && first_skipping.is_none() {
            first_skipping = Some(i);
        }
        if b && first_exact.is_none() {
            first_exact = Some(i);
        }
    }
    assert!(first_exact.is_some());
    assert_eq!(first_skipping, first_exact);
    let (full, calls) = skipping.check_counts();
    assert!(full < calls / 2, "full checks {full} of {calls}");
}
