//! The routine's robot over the UR controller: `movej` through the control interface
//! (`drivers::ur::control::UrControl`), then wait until the command is done and the joints are
//! at rest. The routine is synchronous (it is a sequence of blocking steps); this adapter blocks
//! on the control interface's futures through a handle to the runtime that drives its RTDE
//! connection, so it must be used from a thread outside that runtime's workers (the main
//! thread of a command, or `spawn_blocking`).

use super::routine::Motion;
use drivers::ur::control::UrControl;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Joint moves on the controller.
pub struct UrMotion {
    pub control: Arc<UrControl>,
    pub handle: tokio::runtime::Handle,
    /// Joint speed (rad/s) and acceleration (rad/s²) of the moves between views.
    pub speed: f64,
    pub acceleration: f64,
    /// Joint speed (rad/s) below which the arm counts as at rest.
    pub rest_speed: f64,
    pending: Option<(drivers::ur::control::Motion, Duration)>,
}

impl UrMotion {
    pub fn new(control: Arc<UrControl>, handle: tokio::runtime::Handle) -> UrMotion {
        UrMotion {
            control,
            handle,
            speed: 1.0,
            acceleration: 1.4,
            rest_speed: 1e-3,
            pending: None,
        }
    }
}

impl Motion for UrMotion {
    fn move_j(&mut self, q: &[f64]) -> anyhow::Result<()> {
        let q: [f64; 6] = q
            .try_into()
            .map_err(|_| anyhow::anyhow!("the UR controller drives 6 joints, got {}", q.len()))?;
        let now = self.control.status().actual_q;
        let travel = now
            .iter()
            .zip(&q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let m = self
            .handle
            .block_on(self.control.move_j(q, self.acceleration, self.speed))?;
        // trapezoid time, doubled, plus slack for a loaded controller
        let expected = travel / self.speed + self.speed / self.acceleration;
        self.pending = Some((m, Duration::from_secs_f64(2.0 * expected + 5.0)));
        Ok(())
    }

    fn wait_settled(&mut self) -> anyhow::Result<Vec<f64>> {
        if let Some((m, timeout)) = self.pending.take() {
            self.handle.block_on(self.control.wait(&m, timeout))?;
        }
        // at rest: two consecutive state packages with every joint slower than rest_speed
        let mut rx = self.control.subscribe();
        let deadline = Instant::now() + Duration::from_secs(2);
        let mut still = 0;
        loop {
            let s = rx.borrow_and_update().data;
            if s.actual_qd.iter().all(|v| v.abs() < self.rest_speed) {
                still += 1;
                if still >= 2 {
                    return Ok(s.actual_q.to_vec());
                }
            } else {
                still = 0;
            }
            if Instant::now() > deadline {
                anyhow::bail!(
                    "the arm did not come to rest within 2 s after the move (joint speeds {:?} rad/s)",
                    s.actual_qd
                );
            }
            self.handle.block_on(async {
                let _ = tokio::time::timeout(Duration::from_millis(50), rx.changed()).await;
            });
        }
    }
}
