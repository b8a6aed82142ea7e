//! Synthetic calibration data with known ground truth, for tests, benchmarks and the simulator.

use crate::handeye::{PosePair, Setup};
use cell_types::{Intrinsics, Pose};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A calibration board: `cols × rows` inner corners, `square` metres apart.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Board {
    pub cols: usize,
    pub rows: usize,
    pub square: f64,
}

impl Board {
    /// Corner k in the `target` frame (DESIGN §5 order).
    pub fn corner(&self, k: usize) -> Vector3<f64> {
        Vector3::new(
            (k % self.cols) as f64 * self.square,
            (k / self.cols) as f64 * self.square,
            0.0,
        )
    }
    pub fn corners(&self) -> Vec<Vector3<f64>> {
        (0..self.cols * self.rows).map(|k| self.corner(k)).collect()
    }
    pub fn len(&self) -> usize {
        self.cols * self.rows
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn center(&self) -> Vector3<f64> {
        Vector3::new(
            (self.cols - 1) as f64 * self.square / 2.0,
            (self.rows - 1) as f64 * self.square / 2.0,
            0.0,
        )
    }
    pub fn validate(&self) -> Result<(), crate::CalibError> {
        if self.cols < 2 || self.rows < 2 || !(self.square.is_finite() && self.square > 0.0) {
            return Err(crate::CalibError::Input(format!(
                "board: need cols ≥ 2, rows ≥ 2 and a positive square size, got {}x{} with square {}",
                self.cols, self.rows, self.square
            )));
        }
        Ok(())
    }
}

/// A generated data set with its ground truth.
#[derive(Clone, Debug)]
pub struct Scene {
    pub setup: Setup,
    /// `T_flange_camera` (eye-in-hand) or `T_base_camera` (eye-to-hand).
    pub camera: Isometry3<f64>,
    /// `T_base_target` (eye-in-hand) or `T_flange_target` (eye-to-hand).
    pub target: Isometry3<f64>,
    /// Exact `T_base_flange` per view.
    pub t_base_flange: Vec<Isometry3<f64>>,
    /// Exact `T_camera_target` per view.
    pub t_camera_target: Vec<Isometry3<f64>>,
}

pub fn default_intrinsics() -> Intrinsics {
    Intrinsics {
        distortion: [-0.12, 0.05, 0.0005, -0.0003, 0.0],
        width: Some(1280),
        height: Some(1024),
        ..Intrinsics::pinhole(1100.0, 1100.0, 640.0, 512.0)
    }
}

fn random_pose(rng: &mut ChaCha8Rng, t_scale: f64, r_scale: f64) -> Isometry3<f64> {
    let t = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    ) * t_scale;
    let r = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    ) * r_scale;
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(r))
}

/// `n` views of `board` from 0.4-0.6 m, tilted by up to `tilt` (rad) about two axes.
pub fn scene(setup: Setup, board: &Board, n: usize, tilt: f64, seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let camera = match setup {
        Setup::EyeInHand => {
            Isometry3::from_parts(
                Translation3::new(0.03, -0.05, 0.08),
                UnitQuaternion::from_euler_angles(0.05, -0.03, 1.2),
            ) * random_pose(&mut rng, 0.01, 0.05)
        }
        Setup::EyeToHand => {
            Isometry3::from_parts(
                Translation3::new(0.5, 0.6, 0.9),
                UnitQuaternion::from_euler_angles(2.6, 0.1, -0.4),
            ) * random_pose(&mut rng, 0.02, 0.05)
        }
    };
    let target = match setup {
        Setup::EyeInHand => Isometry3::from_parts(
            Translation3::new(0.6, 0.1, 0.02),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
        ),
        Setup::EyeToHand => Isometry3::from_parts(
            Translation3::new(-0.06, -0.08, 0.05),
            UnitQuaternion::from_euler_angles(3.1, 0.02, 0.4),
        ),
    };
    let c = board.center();
    let mut t_camera_target = Vec::new();
    let mut t_base_flange = Vec::new();
    for _ in 0..n {
        let ax = rng.random_range(-tilt..tilt);
        let ay = rng.random_range(-tilt..tilt);
        let az = rng.random_range(-0.5..0.5);
        let r = UnitQuaternion::from_euler_angles(ax, ay, az);
        let d = rng.random_range(0.4..0.6);
        let off = Vector3::new(
            rng.random_range(-0.04..0.04),
            rng.random_range(-0.04..0.04),
            d,
        );
        let ct = Isometry3::from_parts(Translation3::from(off), r)
            * Isometry3::translation(-c.x, -c.y, 0.0);
        let f = match setup {
            Setup::EyeInHand => target * ct.inverse() * camera.inverse(),
            Setup::EyeToHand => camera * ct * target.inverse(),
        };
        t_camera_target.push(ct);
        t_base_flange.push(f);
    }
    Scene {
        setup,
        camera,
        target,
        t_base_flange,
        t_camera_target,
    }
}

impl Scene {
    /// Pose pairs with Gaussian noise on `T_camera_target` (σ in m and rad per axis).
    pub fn pairs(&self, sigma_t: f64, sigma_r: f64, seed: u64) -> Vec<PosePair> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nt = Normal::new(0.0, sigma_t.max(0.0)).expect("normal");
        let nr = Normal::new(0.0, sigma_r.max(0.0)).expect("normal");
        self.t_base_flange
            .iter()
            .zip(&self.t_camera_target)
            .map(|(f, c)| {
                let mut c = *c;
                if sigma_t > 0.0 || sigma_r > 0.0 {
                    let dt = Vector3::new(
                        nt.sample(&mut rng),
                        nt.sample(&mut rng),
                        nt.sample(&mut rng),
                    );
                    let dr = Vector3::new(
                        nr.sample(&mut rng),
                        nr.sample(&mut rng),
                        nr.sample(&mut rng),
                    );
                    c = Isometry3::from_parts(
                        Translation3::from(dt),
                        UnitQuaternion::from_scaled_axis(dr),
                    ) * c;
                }
                PosePair {
                    t_base_flange: Pose(*f),
                    t_camera_target: Pose(c),
                }
            })
            .collect()
    }

    /// Projected corners per view with Gaussian pixel noise σ (px).
    pub fn corners(
        &self,
        board: &Board,
        k: &Intrinsics,
        sigma_px: f64,
        seed: u64,
    ) -> Vec<Vec<[f64; 2]>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = Normal::new(0.0, sigma_px.max(0.0)).expect("normal");
        self.t_camera_target
            .iter()
            .map(|c| {
                board
                    .corners()
                    .iter()
                    .map(|p| {
                        let q = c * nalgebra::Point3::from(*p);
                        let uv = k.project([q.x, q.y, q.z]).unwrap_or([f64::NAN, f64::NAN]);
                        if sigma_px > 0.0 {
                            [uv[0] + n.sample(&mut rng), uv[1] + n.sample(&mut rng)]
                        } else {
                            uv
                        }
                    })
                    .collect()
            })
            .collect()
    }
}

/// Uniform random number helper for callers without their own RNG.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}
