//! The frame chain from a camera-frame detection to the robot base.
//!
//! Eye-in-hand (camera on the flange): `T_base_part = T_base_flange · T_flange_camera ·
//! T_camera_part`, with `T_base_flange` of the capture instant. Eye-to-hand (camera fixed in the
//! cell): `T_base_part = T_base_camera · T_camera_part`.

use cell_types::Pose;

/// Where the camera is mounted, with its calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mount {
    /// On the flange: `T_flange_camera` from hand-eye calibration.
    EyeInHand { t_flange_camera: Pose },
    /// Fixed in the cell: `T_base_camera` from hand-eye calibration.
    EyeToHand { t_base_camera: Pose },
}

/// `T_base_part` for a part seen at `t_camera_part`; `t_base_flange` is the flange pose at the
/// capture instant (used only for eye-in-hand).
pub fn base_from_camera(mount: &Mount, t_base_flange: &Pose, t_camera_part: &Pose) -> Pose {
    match mount {
        Mount::EyeInHand { t_flange_camera } => *t_base_flange * *t_flange_camera * *t_camera_part,
        Mount::EyeToHand { t_base_camera } => *t_base_camera * *t_camera_part,
    }
}

/// `T_base_part = T_base_flange · T_flange_camera · T_camera_part`.
pub fn eye_in_hand(t_base_flange: &Pose, t_flange_camera: &Pose, t_camera_part: &Pose) -> Pose {
    *t_base_flange * *t_flange_camera * *t_camera_part
}

/// `T_base_part = T_base_camera · T_camera_part`.
pub fn eye_to_hand(t_base_camera: &Pose, t_camera_part: &Pose) -> Pose {
    *t_base_camera * *t_camera_part
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chain_maps_a_part_point_to_base() {
        let t_base_flange = Pose::from_ur([0.4, -0.1, 0.5, 3.1, 0.1, 0.0]).unwrap();
        let t_flange_camera = Pose::from_ur([0.0, 0.05, 0.08, 0.0, 0.0, 0.3]).unwrap();
        let t_camera_part = Pose::from_ur([0.02, -0.01, 0.45, 0.2, -0.1, 1.0]).unwrap();
        let p_part = nalgebra::Point3::new(0.01, 0.02, 0.03);
        // By hand: part → camera → flange → base.
        let p_base = t_base_flange.0 * (t_flange_camera.0 * (t_camera_part.0 * p_part));
        let t = eye_in_hand(&t_base_flange, &t_flange_camera, &t_camera_part);
        assert!((t.0 * p_part - p_base).norm() < 1e-12);
        let m = Mount::EyeInHand { t_flange_camera };
        assert_eq!(base_from_camera(&m, &t_base_flange, &t_camera_part), t);
        // Eye-to-hand equals eye-in-hand with T_base_camera = T_base_flange · T_flange_camera.
        let t_base_camera = t_base_flange * t_flange_camera;
        let e = eye_to_hand(&t_base_camera, &t_camera_part);
        let (dt, dr) = e.error_to(&t);
        assert!(dt < 1e-12 && dr < 1e-9);
        let m2 = Mount::EyeToHand { t_base_camera };
        assert_eq!(base_from_camera(&m2, &Pose::identity(), &t_camera_part), e);
    }
}
