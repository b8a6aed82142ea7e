//! Parry shapes from URDF / cell geometry: primitives as parry primitives, meshes as a convex
//! hull when the mesh is convex (hull volume within 1% of the mesh volume), a triangle mesh
//! otherwise.

use super::CollisionError;
use crate::mesh::{load_mesh, TriMesh};
use crate::robot::GeometrySpec;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use parry3d::math::Vector as PVec;
use parry3d::shape::SharedShape;
use std::collections::HashMap;
use std::path::PathBuf;

/// How a mesh was represented.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum MeshRepr {
    ConvexHull,
    TriangleMesh,
}

/// A shape ready for queries: the parry shape and `T_geometry_shape`, the fixed offset from the
/// geometry frame to parry's shape frame (a rotation for cylinders, whose parry axis is y while
/// URDF's is z; identity otherwise).
#[derive(Clone)]
pub struct BuiltShape {
    pub shape: SharedShape,
    pub t_geometry_shape: Isometry3<f64>,
    pub mesh_repr: Option<MeshRepr>,
    /// Vertices (in the geometry frame) for meshes, so that peers can be given the same mesh.
    pub mesh: Option<std::sync::Arc<TriMesh>>,
}

/// Shapes built from files are cached by (path, scale).
#[derive(Default)]
pub struct ShapeCache {
    meshes: HashMap<(PathBuf, [u64; 3]), BuiltShape>,
}

fn positive(what: &str, v: f64) -> Result<f32, CollisionError> {
    if v.is_finite() && v > 0.0 {
        Ok(v as f32)
    } else {
        Err(CollisionError::Geometry(format!(
            "{what} must be finite and > 0, got {v}"
        )))
    }
}

/// Volume of the convex hull of `points`.
pub fn hull_of(points: &[PVec]) -> TriMesh {
    let (v, t) = parry3d::transformation::convex_hull(points);
    TriMesh {
        vertices: v
            .iter()
            .map(|p| [p.x as f64, p.y as f64, p.z as f64])
            .collect(),
        triangles: t,
    }
}

impl ShapeCache {
    pub fn build(&mut self, spec: &GeometrySpec) -> Result<BuiltShape, CollisionError> {
        let prim = |shape: SharedShape| BuiltShape {
            shape,
            t_geometry_shape: Isometry3::identity(),
            mesh_repr: None,
            mesh: None,
        };
        Ok(match spec {
            GeometrySpec::Box { size } => prim(SharedShape::cuboid(
                positive("box size x", size[0])? / 2.0,
                positive("box size y", size[1])? / 2.0,
                positive("box size z", size[2])? / 2.0,
            )),
            GeometrySpec::Sphere { radius } => {
                prim(SharedShape::ball(positive("sphere radius", *radius)?))
            }
            GeometrySpec::Cylinder { radius, length } => BuiltShape {
                shape: SharedShape::cylinder(
                    positive("cylinder length", *length)? / 2.0,
                    positive("cylinder radius", *radius)?,
                ),
                // parry's cylinder axis is y; URDF's is z: R_x(+90°) takes y to z.
                t_geometry_shape: Isometry3::from_parts(
                    Default::default(),
                    UnitQuaternion::from_axis_angle(
                        &Vector3::x_axis(),
                        std::f64::consts::FRAC_PI_2,
                    ),
                ),
                mesh_repr: None,
                mesh: None,
            },
            GeometrySpec::Mesh { path, scale } => {
                let key = (path.clone(), scale.map(f64::to_bits));
                if let Some(b) = self.meshes.get(&key) {
                    return Ok(b.clone());
                }
                let mesh = load_mesh(path, *scale)?;
                let b = mesh_shape(mesh)
                    .map_err(|m| CollisionError::Geometry(format!("{}: {m}", path.display())))?;
                self.meshes.insert(key, b.clone());
                b
            }
        })
    }
}

/// A mesh as a convex polyhedron if it is convex (closed, hull volume within 1% of its own), a
/// parry triangle mesh otherwise.
pub fn mesh_shape(mut mesh: TriMesh) -> Result<BuiltShape, String> {
    mesh.weld();
    let pts: Vec<PVec> = mesh
        .vertices
        .iter()
        .map(|v| PVec::new(v[0] as f32, v[1] as f32, v[2] as f32))
        .collect();
    let vol = mesh.volume();
    let hull = hull_of(&pts);
    let hull_vol = hull.volume();
    let convex = vol > 0.0 && hull_vol > 0.0 && (hull_vol - vol).abs() <= 0.01 * hull_vol;
    let mesh = std::sync::Arc::new(mesh);
    if convex {
        if let Some(c) = parry3d::shape::ConvexPolyhedron::from_convex_hull(&pts) {
            return Ok(BuiltShape {
                shape: SharedShape::new(c),
                t_geometry_shape: Isometry3::identity(),
                mesh_repr: Some(MeshRepr::ConvexHull),
                mesh: Some(mesh),
            });
        }
    }
    let idx = mesh.triangles.clone();
    let tm = parry3d::shape::TriMesh::with_flags(
        pts,
        idx,
        parry3d::shape::TriMeshFlags::MERGE_DUPLICATE_VERTICES
            | parry3d::shape::TriMeshFlags::DELETE_DEGENERATE_TRIANGLES,
    )
    .map_err(|e| format!("cannot build a triangle mesh: {e}"))?;
    Ok(BuiltShape {
        shape: SharedShape::new(tm),
        t_geometry_shape: Isometry3::identity(),
        mesh_repr: Some(MeshRepr::TriangleMesh),
        mesh: Some(mesh),
    })
}

impl From<&cell_types::cell::Shape> for GeometrySpec {
    fn from(s: &cell_types::cell::Shape) -> GeometrySpec {
        use cell_types::cell::Shape;
        match s {
            Shape::Box { size } => GeometrySpec::Box { size: *size },
            Shape::Sphere { radius } => GeometrySpec::Sphere { radius: *radius },
            Shape::Cylinder { radius, length } => GeometrySpec::Cylinder {
                radius: *radius,
                length: *length,
            },
            Shape::Mesh { path, scale } => GeometrySpec::Mesh {
                path: path.clone(),
                scale: *scale,
            },
        }
    }
}
