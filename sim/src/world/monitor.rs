//! The rapier cell as the controller emulator's contact monitor.

use super::World;
use crate::controller::kinematics::ContactMonitor;
use std::sync::{Arc, Mutex};

/// A world shared between the controller emulator, the sensors and the tests.
pub type SharedWorld = Arc<Mutex<World>>;

/// [`ContactMonitor`] backed by the rapier world: moves the robot to `q`, steps the world and
/// reports `(robot link, other)` pairs in contact.
pub struct WorldContacts(pub SharedWorld);

impl ContactMonitor for WorldContacts {
    fn contacts(&self, q: &[f64; 6]) -> Vec<(String, String)> {
        let mut w = match self.0.lock() {
            Ok(w) => w,
            Err(poisoned) => poisoned.into_inner(),
        };
        if w.set_joint_targets(q).is_err() {
            return vec![(
                "robot".into(),
                format!("joint vector of {} values does not fit the robot", q.len()),
            )];
        }
        w.step(0.0);
        w.robot_contacts()
    }
}
