//! The project's own control program (`drivers/scripts/cell_control.script`) runs in the
//! emulator's interpreter: MOVE_J through the registers, acknowledgements, watchdog stop.

// Joint loops index several arrays in step; an index reads clearer than zips here.
#![allow(clippy::needless_range_loop)]

use drivers::ur::control::ControlConfig;
use sim::controller::{robot_mode, runtime_state, ChainKinematics, Controller, ControllerConfig};
use std::time::Duration;

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);

fn controller() -> Controller {
    let cfg = ControllerConfig {
        start_mode: robot_mode::RUNNING,
        ..Default::default()
    };
    Controller::new(
        cfg,
        Box::new(ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).unwrap()),
        None,
    )
}

#[test]
fn cell_control_script_moves_acknowledges_and_watchdog_stops() {
    let mut cfg = ControlConfig::new("127.0.0.1");
    cfg.watchdog_timeout = Duration::from_millis(50);
    let script = cfg.script().unwrap();
    let mut c = controller();
    c.submit_script(&script).unwrap_or_else(|e| panic!("{e}"));
    let mut wd = 0;
    let mut step = |c: &mut Controller, n: usize, feed_watchdog: bool| {
        for _ in 0..n {
            if feed_watchdog {
                wd += 1;
                c.st.input_int[26] = wd;
            }
            c.step();
            assert_eq!(
                c.st.runtime_state,
                runtime_state::PLAYING,
                "{:?}",
                c.messages
            );
        }
    };
    step(&mut c, 10, true);
    let hb = c.st.output_int[27];
    assert!(hb > 0, "heartbeat");
    // MOVE_J: target in dbl 24-29, a/v/t in 30-32, type in int 25, seq in int 24
    let goal = [0.4, -1.3, 1.4, -1.6, -1.4, 0.3];
    c.st.input_double[24..30].copy_from_slice(&goal);
    c.st.input_double[30] = 3.0;
    c.st.input_double[31] = 2.0;
    c.st.input_double[32] = 0.0;
    c.st.input_int[25] = 1;
    c.st.input_int[24] = 1;
    step(&mut c, 5, true);
    assert_eq!(c.st.output_int[24], 1, "acknowledged");
    assert_eq!(c.st.output_int[26], 1, "state moving");
    step(&mut c, 1500, true);
    assert_eq!(c.st.output_int[25], 1, "completed");
    assert_eq!(c.st.output_int[26], 0, "state idle");
    for k in 0..6 {
        assert!((c.st.actual_q[k] - goal[k]).abs() < 1e-4);
    }
    // SPEED_J then starve the watchdog: the script stops the robot by itself
    c.st.input_double[24..30].copy_from_slice(&[0.2, 0.0, 0.0, 0.0, 0.0, 0.0]);
    c.st.input_double[30] = 2.0;
    c.st.input_int[25] = 5;
    c.st.input_int[24] = 2;
    step(&mut c, 100, true);
    assert!(
        c.st.actual_qd[0] > 0.19,
        "speedj running: {:?}",
        c.st.actual_qd
    );
    step(&mut c, 200, false);
    assert_eq!(c.st.output_int[26], 4, "watchdog state");
    assert_eq!(c.st.output_int[29], 2, "watchdog error code");
    assert!(
        c.st.actual_qd.iter().all(|v| v.abs() < 1e-9),
        "{:?}",
        c.st.actual_qd
    );
}
