//! The BOP files: `camera.json`, `models/` (`obj_XXXXXX.ply` in mm, `models_info.json`),
//! and per scene folder `rgb/`, `depth/`, `mask/`, `mask_visib/`, `scene_gt.json`,
//! `scene_camera.json`, `scene_gt_info.json`; plus `dataset_info.json` naming the parts.

use super::{DatasetConfig, DatasetError, Image, Setup, DEPTH_SCALE_MM};
use cell_types::Intrinsics;
use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use nalgebra::{Isometry3, Vector3};
use serde::Serialize;
use serde_json::{json, Map, Value};
use std::collections::HashSet;
use std::path::Path;

fn io(path: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn write_json(path: &Path, v: &impl Serialize) -> Result<(), DatasetError> {
    let text = serde_json::to_string_pretty(v).map_err(|e| io(path, e))?;
    std::fs::write(path, text).map_err(|e| io(path, e))
}

/// `out` must be new or empty: a dataset is never written over another one.
pub(super) fn prepare_out(out: &Path) -> Result<(), DatasetError> {
    if out.exists() {
        let mut entries = std::fs::read_dir(out).map_err(|e| io(out, e))?;
        if entries.next().is_some() {
            return Err(io(
                out,
                "the output folder is not empty; choose a new one (nothing was written)",
            ));
        }
    }
    std::fs::create_dir_all(out.join("models")).map_err(|e| io(out, e))
}

pub(super) fn make_folders(dir: &Path) -> Result<(), DatasetError> {
    for sub in ["rgb", "depth", "mask", "mask_visib"] {
        std::fs::create_dir_all(dir.join(sub)).map_err(|e| io(dir, e))?;
    }
    Ok(())
}

/// A BOP object: its id, the part it is and its `models_info.json` entry (mm).
#[derive(Clone, Debug, Serialize)]
pub struct ObjectInfo {
    pub obj_id: u32,
    pub name: String,
    pub diameter: f64,
    pub min: [f64; 3],
    pub size: [f64; 3],
}

/// Largest distance between two vertices (the BOP diameter), over the distinct vertices.
pub(super) fn diameter(vertices: &[[f64; 3]]) -> f64 {
    let mut seen = HashSet::new();
    let v: Vec<Vector3<f64>> = vertices
        .iter()
        .filter(|p| seen.insert(p.map(f64::to_bits)))
        .map(|p| Vector3::from(*p))
        .collect();
    let mut d2: f64 = 0.0;
    for (i, a) in v.iter().enumerate() {
        for b in &v[i + 1..] {
            d2 = d2.max((a - b).norm_squared());
        }
    }
    d2.sqrt()
}

/// ASCII PLY of the mesh in mm with area-weighted vertex normals.
fn ply_mm(mesh: &programs::mesh::TriMesh) -> String {
    let mut normals = vec![Vector3::zeros(); mesh.vertices.len()];
    for t in &mesh.triangles {
        let p = t.map(|i| Vector3::from(mesh.vertices[i as usize]));
        let n = (p[1] - p[0]).cross(&(p[2] - p[0]));
        for &i in t {
            normals[i as usize] += n;
        }
    }
    let mut s = format!(
        "ply\nformat ascii 1.0\ncomment cell sim dataset: units mm\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n\
         property float nx\nproperty float ny\nproperty float nz\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    for (v, n) in mesh.vertices.iter().zip(&normals) {
        let n = n.try_normalize(1e-300).unwrap_or_else(Vector3::z);
        s += &format!(
            "{} {} {} {} {} {}\n",
            v[0] * 1000.0,
            v[1] * 1000.0,
            v[2] * 1000.0,
            n.x,
            n.y,
            n.z
        );
    }
    for t in &mesh.triangles {
        s += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    s
}

/// `models/obj_XXXXXX.ply` and `models/models_info.json`.
pub(super) fn write_models(
    out: &Path,
    parts: &[super::PartModel],
) -> Result<Vec<ObjectInfo>, DatasetError> {
    let mut infos = Vec::new();
    let mut table = Map::new();
    for p in parts {
        let (lo, hi) = p
            .trimesh
            .aabb()
            .ok_or_else(|| DatasetError::Cell(format!("part `{}`: empty mesh", p.name)))?;
        let path = out.join("models").join(format!("obj_{:06}.ply", p.obj_id));
        std::fs::write(&path, ply_mm(&p.trimesh)).map_err(|e| io(&path, e))?;
        let info = ObjectInfo {
            obj_id: p.obj_id,
            name: p.name.clone(),
            diameter: p.diameter * 1000.0,
            min: lo.map(|x| x * 1000.0),
            size: [0, 1, 2].map(|k| (hi[k] - lo[k]) * 1000.0),
        };
        table.insert(
            p.obj_id.to_string(),
            json!({
                "diameter": info.diameter,
                "min_x": info.min[0], "min_y": info.min[1], "min_z": info.min[2],
                "size_x": info.size[0], "size_y": info.size[1], "size_z": info.size[2],
            }),
        );
        infos.push(info);
    }
    write_json(&out.join("models").join("models_info.json"), &table)?;
    Ok(infos)
}

fn cam_k(k: &Intrinsics) -> [f64; 9] {
    [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]
}

/// The dataset's `camera.json` (one camera for all images).
pub(super) fn write_camera(out: &Path, k: &Intrinsics) -> Result<(), DatasetError> {
    write_json(
        &out.join("camera.json"),
        &json!({
            "cx": k.cx, "cy": k.cy, "fx": k.fx, "fy": k.fy,
            "width": k.width, "height": k.height,
            "depth_scale": DEPTH_SCALE_MM,
        }),
    )
}

/// Rotation (row-major) and translation (mm) of a pose, as BOP writes them.
fn r_t_mm(t: &Isometry3<f64>) -> ([f64; 9], [f64; 3]) {
    let r = t.rotation.to_rotation_matrix();
    let m = r.matrix();
    let mut rr = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            rr[3 * i + j] = m[(i, j)];
        }
    }
    let v = t.translation.vector * 1000.0;
    (rr, [v.x, v.y, v.z])
}

#[derive(Serialize)]
pub(super) struct Gt {
    #[serde(rename = "cam_R_m2c")]
    cam_r_m2c: [f64; 9],
    cam_t_m2c: [f64; 3],
    obj_id: u32,
}

#[derive(Serialize)]
pub(super) struct GtInfo {
    bbox_obj: [i64; 4],
    bbox_visib: [i64; 4],
    px_count_all: usize,
    px_count_valid: usize,
    pub px_count_visib: usize,
    visib_fract: f64,
}

#[derive(Serialize)]
pub(super) struct CameraRec {
    #[serde(rename = "cam_K")]
    cam_k: [f64; 9],
    depth_scale: f64,
    #[serde(rename = "cam_R_w2c")]
    cam_r_w2c: [f64; 9],
    cam_t_w2c: [f64; 3],
}

/// One image's entries of the three scene JSON files.
pub(super) struct Record {
    im_id: usize,
    pub gt: Vec<Gt>,
    pub gt_info: Vec<GtInfo>,
    camera: CameraRec,
}

/// `[x, y, w, h]` of the set pixels, `[-1, -1, -1, -1]` when none (BOP's convention).
fn bbox(mask: &[bool], w: usize) -> [i64; 4] {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
        let (x, y) = (i % w, i / w);
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    if x0 == usize::MAX {
        return [-1; 4];
    }
    [
        x0 as i64,
        y0 as i64,
        (x1 - x0 + 1) as i64,
        (y1 - y0 + 1) as i64,
    ]
}

fn save_mask(path: &Path, mask: &[bool], w: u32, h: u32) -> Result<(), DatasetError> {
    let img = GrayImage::from_raw(
        w,
        h,
        mask.iter().map(|&m| if m { 255 } else { 0 }).collect(),
    )
    .ok_or_else(|| io(path, "mask size"))?;
    img.save(path).map_err(|e| io(path, e))
}

pub(super) fn write_image(
    dir: &Path,
    im_id: usize,
    im: &Image,
    s: &Setup,
) -> Result<Record, DatasetError> {
    let (w, h) = (s.width, s.height);
    let name = format!("{im_id:06}");
    let p = dir.join("rgb").join(format!("{name}.png"));
    RgbImage::from_raw(w, h, im.rgb.clone())
        .ok_or_else(|| io(&p, "image size"))?
        .save(&p)
        .map_err(|e| io(&p, e))?;
    let p = dir.join("depth").join(format!("{name}.png"));
    ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(w, h, im.depth.clone())
        .ok_or_else(|| io(&p, "depth size"))?
        .save(&p)
        .map_err(|e| io(&p, e))?;
    let mut gt = Vec::new();
    let mut gt_info = Vec::new();
    for (g, pl) in im.placed.iter().enumerate() {
        save_mask(
            &dir.join("mask").join(format!("{name}_{g:06}.png")),
            &pl.mask,
            w,
            h,
        )?;
        save_mask(
            &dir.join("mask_visib").join(format!("{name}_{g:06}.png")),
            &pl.mask_visib,
            w,
            h,
        )?;
        let (r, t) = r_t_mm(&pl.t_camera_part);
        gt.push(Gt {
            cam_r_m2c: r,
            cam_t_m2c: t,
            obj_id: pl.obj_id,
        });
        let all = pl.mask.iter().filter(|&&m| m).count();
        let visib = pl.mask_visib.iter().filter(|&&m| m).count();
        let valid = pl
            .mask
            .iter()
            .zip(&im.depth)
            .filter(|(&m, &d)| m && d > 0)
            .count();
        gt_info.push(GtInfo {
            bbox_obj: bbox(&pl.mask, w as usize),
            bbox_visib: bbox(&pl.mask_visib, w as usize),
            px_count_all: all,
            px_count_valid: valid,
            px_count_visib: visib,
            visib_fract: if all > 0 {
                visib as f64 / all as f64
            } else {
                0.0
            },
        });
    }
    let (r, t) = r_t_mm(&im.t_base_camera.inverse());
    Ok(Record {
        im_id,
        gt,
        gt_info,
        camera: CameraRec {
            cam_k: cam_k(&s.k),
            depth_scale: DEPTH_SCALE_MM,
            cam_r_w2c: r,
            cam_t_w2c: t,
        },
    })
}

pub(super) fn write_scene_json(dir: &Path, records: &[Record]) -> Result<(), DatasetError> {
    let (mut gt, mut cam, mut info) = (Map::new(), Map::new(), Map::new());
    for r in records {
        let key = r.im_id.to_string();
        gt.insert(
            key.clone(),
            serde_json::to_value(&r.gt).unwrap_or(Value::Null),
        );
        cam.insert(
            key.clone(),
            serde_json::to_value(&r.camera).unwrap_or(Value::Null),
        );
        info.insert(key, serde_json::to_value(&r.gt_info).unwrap_or(Value::Null));
    }
    write_json(&dir.join("scene_gt.json"), &gt)?;
    write_json(&dir.join("scene_camera.json"), &cam)?;
    write_json(&dir.join("scene_gt_info.json"), &info)
}

pub(super) fn write_info(
    out: &Path,
    cfg: &DatasetConfig,
    objects: &[ObjectInfo],
    width: u32,
    height: u32,
) -> Result<(), DatasetError> {
    write_json(
        &out.join("dataset_info.json"),
        &json!({
            "generator": "cell sim dataset",
            "format": "BOP (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md)",
            "seed": cfg.seed,
            "images": cfg.scenes,
            "split": cfg.split,
            "scale": cfg.scale,
            "sensor": cfg.sensor,
            "width": width,
            "height": height,
            "depth_scale_mm": DEPTH_SCALE_MM,
            "world_frame": "robot base (cam_R_w2c, cam_t_w2c)",
            "objects": objects,
        }),
    )
}
