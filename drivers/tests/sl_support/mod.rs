//! The structured-light test scene the sensor and decode tests share: a plate at 0.7 m with an
//! 80 mm block on it (the block throws a projector shadow on the plate), seen by a Zivid-like
//! camera–projector pair with a 150 mm baseline converging at 0.7 m.
#![allow(dead_code)]

use cell_types::Intrinsics;
use drivers::sensor::structured_light::{PatternSequence, ProjectorModel};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use programs::mesh::TriMesh;
use sim::sensors::{Instance, Material, MeshBvh, Scene};
use sim::structured_light::{Lighting, PatternCamera};
use std::sync::Arc;

pub fn cuboid(lo: [f64; 3], hi: [f64; 3], label: u16, albedo: f32) -> Instance {
    Instance {
        mesh: Arc::new(MeshBvh::new(&TriMesh::cuboid(lo, hi))),
        pose: Isometry3::identity(),
        label,
        material: Material {
            albedo,
            specular: false,
        },
        checker: None,
    }
}

/// The scene, and the pair with a `width × height` camera (lens distortion included).
pub fn scene_and_camera(width: u32, height: u32) -> (Scene, PatternCamera) {
    let scene = Scene::new(
        vec![
            cuboid([-0.5, -0.4, 0.70], [0.5, 0.4, 0.72], 1, 0.6),
            cuboid([-0.05, -0.05, 0.62], [0.05, 0.05, 0.70], 2, 0.4),
        ],
        vec!["none".into(), "plate".into(), "block".into()],
    );
    let f = width as f64 * 0.9;
    let intrinsics = Intrinsics {
        width: Some(width),
        height: Some(height),
        distortion: [-0.05, 0.01, 0.0005, -0.0003, 0.0],
        ..Intrinsics::pinhole(
            f,
            f,
            (width as f64 - 1.0) / 2.0,
            (height as f64 - 1.0) / 2.0,
        )
    };
    let projector = ProjectorModel {
        projector: Intrinsics {
            width: Some(1280),
            height: Some(800),
            ..Intrinsics::pinhole(1100.0, 1100.0, 639.5, 399.5)
        },
        t_camera_projector: Isometry3::from_parts(
            Translation3::new(0.15, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, -(0.15f64 / 0.7).atan(), 0.0),
        ),
    };
    let cam = PatternCamera {
        intrinsics,
        width,
        height,
        pose: Isometry3::identity(),
        projector,
        sequence: PatternSequence::new(1280, 800, 16, 8).unwrap(),
        lighting: Lighting::default(),
        max_range: 2.0,
    };
    (scene, cam)
}
