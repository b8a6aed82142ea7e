//! The BOP dataset writer, read back as a BOP reader would: every visible pixel's depth,
//! back-projected with `cam_K` and moved into the model frame with `cam_R_m2c`/`cam_t_m2c`,
//! must lie on the written model (mm), so intrinsics, pose convention, units and depth scale
//! all have to be right at once.

use cell_types::cell::CellDescription;
use nalgebra::{Matrix3, Point3, Vector3};
use programs::mesh::TriMesh;
use serde_json::Value;
use sim::dataset::{generate, DatasetConfig, Generator};
use sim::sensors::MeshBvh;
use std::path::{Path, PathBuf};

fn demo_cell() -> CellDescription {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cell/cell.toml");
    CellDescription::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn fresh_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dataset-bop-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn json(path: &Path) -> Value {
    serde_json::from_str(
        &std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// An ASCII PLY mesh as the writer writes it (vertex x y z nx ny nz, faces of 3).
fn read_ply(path: &Path) -> TriMesh {
    let text = std::fs::read_to_string(path).unwrap();
    let (header, body) = text.split_once("end_header\n").expect("PLY header");
    let count = |el: &str| -> usize {
        header
            .lines()
            .find_map(|l| l.strip_prefix(&format!("element {el} ")))
            .and_then(|n| n.trim().parse().ok())
            .expect("element count")
    };
    let (nv, nf) = (count("vertex"), count("face"));
    let mut lines = body.lines();
    let vertices = (0..nv)
        .map(|_| {
            let v: Vec<f64> = lines
                .next()
                .unwrap()
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    let triangles = (0..nf)
        .map(|_| {
            let f: Vec<u32> = lines
                .next()
                .unwrap()
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            assert_eq!(f[0], 3);
            [f[1], f[2], f[3]]
        })
        .collect();
    TriMesh {
        vertices,
        triangles,
    }
}

fn gray(path: &Path) -> (Vec<u8>, u32) {
    let im = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_luma8();
    (im.as_raw().clone(), im.width())
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p) as usize]
}

#[test]
fn annotations_put_every_visible_depth_pixel_on_its_model() {
    let out = fresh_dir("geometry");
    let cfg = DatasetConfig {
        scenes: 10,
        seed: 7,
        sensor: None,
        scale: 0.25,
        split: "train".into(),
    };
    let summary = generate(&demo_cell(), &cfg, &out, &|| {}).unwrap();
    assert_eq!(summary.images, 10);
    assert_eq!((summary.width, summary.height), (320, 256));
    assert!(summary.visible_instances >= 5, "{summary:?}");

    let camera = json(&out.join("camera.json"));
    assert_eq!(camera["width"], 320);
    let info = json(&out.join("models/models_info.json"));
    let names: Vec<&str> = summary.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["box", "plate", "door"]);
    let mut models = Vec::new();
    for o in &summary.objects {
        let mesh = read_ply(&out.join(format!("models/obj_{:06}.ply", o.obj_id)));
        let lo = mesh.aabb().unwrap().0;
        // models_info agrees with the PLY (mm).
        let entry = &info[o.obj_id.to_string()];
        assert!((entry["min_x"].as_f64().unwrap() - lo[0]).abs() < 1e-6);
        assert!(entry["diameter"].as_f64().unwrap() > 100.0, "{entry}");
        models.push(MeshBvh::new(&mesh));
    }

    let dir = out.join("train/000000");
    let gt = json(&dir.join("scene_gt.json"));
    let cams = json(&dir.join("scene_camera.json"));
    let gt_info = json(&dir.join("scene_gt_info.json"));
    let mut checked_instances = 0;
    for im in 0..10 {
        let key = im.to_string();
        let k: Vec<f64> = serde_json::from_value(cams[&key]["cam_K"].clone()).unwrap();
        let scale = cams[&key]["depth_scale"].as_f64().unwrap();
        let depth_img = image::open(dir.join(format!("depth/{im:06}.png")))
            .unwrap()
            .to_luma16();
        let w = depth_img.width() as usize;
        let depth = depth_img.as_raw();
        let (fx, fy, cx, cy) = (k[0], k[4], k[2], k[5]);
        for (g, (ann, inf)) in gt[&key]
            .as_array()
            .unwrap()
            .iter()
            .zip(gt_info[&key].as_array().unwrap())
            .enumerate()
        {
            let r: Vec<f64> = serde_json::from_value(ann["cam_R_m2c"].clone()).unwrap();
            let t: Vec<f64> = serde_json::from_value(ann["cam_t_m2c"].clone()).unwrap();
            let r = Matrix3::from_row_slice(&r);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-9);
            let t = Vector3::new(t[0], t[1], t[2]);
            let model = &models[ann["obj_id"].as_u64().unwrap() as usize - 1];
            let (visib, _) = gray(&dir.join(format!("mask_visib/{im:06}_{g:06}.png")));
            let (full, _) = gray(&dir.join(format!("mask/{im:06}_{g:06}.png")));
            let n_visib = visib.iter().filter(|&&m| m > 0).count();
            assert_eq!(n_visib as u64, inf["px_count_visib"].as_u64().unwrap());
            if n_visib < 50 {
                continue;
            }
            let inside = visib
                .iter()
                .zip(&full)
                .filter(|(&v, &f)| v > 0 && f > 0)
                .count();
            assert!(
                inside as f64 >= 0.99 * n_visib as f64,
                "visible pixels outside the full mask"
            );
            // The camera ray of every visible measured pixel, in the model frame (mm).
            let origin = r.transpose() * -t;
            let mut errors = Vec::new();
            for (i, _) in visib.iter().enumerate().filter(|(_, &m)| m > 0) {
                if depth[i] == 0 {
                    continue;
                }
                let z = depth[i] as f64 * scale;
                let (u, v) = ((i % w) as f64, (i / w) as f64);
                let p_c = Vector3::new((u - cx) / fx * z, (v - cy) / fy * z, z);
                let p_m = r.transpose() * (p_c - t);
                let d = (p_m - origin).normalize();
                let hit = model
                    .cast(&origin.cast(), &d.cast(), 1e5)
                    .expect("a visible pixel's ray must hit its model");
                let on_model = Point3::from(origin + d * hit.t as f64);
                errors.push((on_model.coords - p_m).norm());
            }
            assert!(errors.len() > 20);
            let median = percentile(&mut errors, 0.5);
            let p90 = percentile(&mut errors, 0.9);
            // Structured-light noise at ≤ 1.8 m, ×2 at most: σ ≤ 1.5 mm.
            assert!(
                median < 1.0 && p90 < 4.0,
                "image {im} gt {g}: median {median} mm, p90 {p90} mm"
            );
            checked_instances += 1;
        }
    }
    assert!(
        checked_instances >= 5,
        "only {checked_instances} instances checked"
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn an_image_depends_only_on_the_seed_and_its_index() {
    let (a, b) = (fresh_dir("det-a"), fresh_dir("det-b"));
    let cfg = |n| DatasetConfig {
        scenes: n,
        seed: 3,
        scale: 0.2,
        ..DatasetConfig::default()
    };
    generate(&demo_cell(), &cfg(2), &a, &|| {}).unwrap();
    generate(&demo_cell(), &cfg(4), &b, &|| {}).unwrap();
    for f in ["rgb/000001.png", "depth/000001.png"] {
        let (x, y) = (
            std::fs::read(a.join("train/000000").join(f)).unwrap(),
            std::fs::read(b.join("train/000000").join(f)).unwrap(),
        );
        assert_eq!(x, y, "{f} differs");
    }
    let ga = json(&a.join("train/000000/scene_gt.json"));
    let gb = json(&b.join("train/000000/scene_gt.json"));
    assert_eq!(ga["1"], gb["1"]);
    assert_ne!(gb["1"], gb["2"]);
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn each_view_aims_at_a_placed_part_from_at_most_1_8_m() {
    let gen = Generator::new(
        &demo_cell(),
        &DatasetConfig {
            scenes: 12,
            seed: 3,
            scale: 0.1,
            ..DatasetConfig::default()
        },
    )
    .unwrap();
    let mut aimed = 0;
    for i in 0..12 {
        let im = gen.image(i);
        let Some(k) = im.aimed_at else {
            assert!(
                im.placed.is_empty(),
                "image {i}: parts placed but none aimed at"
            );
            continue;
        };
        aimed += 1;
        let t = im.placed[k].t_camera_part.translation.vector;
        // The view looks at the part's origin moved by up to 8 cm sideways and 10 cm up, from
        // 0.45-1.8 m: the origin is that close to the optical axis, in front of the camera.
        let offset = (0.08f64.powi(2) * 2.0 + 0.1f64.powi(2)).sqrt();
        assert!(
            t.norm() <= 1.8 + offset
                && t.norm() >= 0.45 - offset
                && t.z > 0.0
                && t.xy().norm() <= offset + 1e-9,
            "image {i}: the aimed-at {} is at {t:?}",
            im.placed[k].part
        );
    }
    assert!(aimed >= 8, "only {aimed} of 12 images placed a part");
}

#[test]
fn bad_requests_are_refused_before_anything_is_written() {
    let cell = demo_cell();
    let out = fresh_dir("bad");
    for (cfg, needle) in [
        (
            DatasetConfig {
                scenes: 0,
                ..DatasetConfig::default()
            },
            "--scenes",
        ),
        (
            DatasetConfig {
                scale: 0.0,
                ..DatasetConfig::default()
            },
            "--scale",
        ),
        (
            DatasetConfig {
                scale: f64::NAN,
                ..DatasetConfig::default()
            },
            "--scale",
        ),
        (
            DatasetConfig {
                split: "../x".into(),
                ..DatasetConfig::default()
            },
            "--split",
        ),
        (
            DatasetConfig {
                sensor: Some("nope".into()),
                ..DatasetConfig::default()
            },
            "nope",
        ),
    ] {
        let e = generate(&cell, &cfg, &out, &|| {}).unwrap_err().to_string();
        assert!(e.contains(needle), "{e}");
        assert!(!out.exists(), "{e}: wrote {}", out.display());
    }
    // An existing dataset is never written over.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "mine").unwrap();
    let e = generate(
        &cell,
        &DatasetConfig {
            scenes: 1,
            ..DatasetConfig::default()
        },
        &out,
        &|| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("not empty"), "{e}");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 1);
    assert_eq!(
        std::fs::read_to_string(out.join("keep.txt")).unwrap(),
        "mine"
    );
    let _ = std::fs::remove_dir_all(&out);
}
