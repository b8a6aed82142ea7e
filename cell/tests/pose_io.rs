//! Point-cloud and mesh file round trips and corrupt files.

use cell::pose::io::{self, pcd, ply};
use cell::pose::synth;
use cell_types::PointCloud;
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cell_pose_io_{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// An ordered 4×3 cloud with a hole (NaN), normals and colours.
fn ordered() -> PointCloud {
    let mut points = Vec::new();
    let mut normals = Vec::new();
    let mut colors = Vec::new();
    for j in 0..3 {
        for i in 0..4 {
            points.push([
                i as f32 * 0.01 - 0.3,
                j as f32 * 0.0125,
                0.5 + 1e-3 * (i * j) as f32,
            ]);
            normals.push([0.0, 0.6, -0.8]);
            colors.push([i as u8 * 60, j as u8 * 100, 7]);
        }
    }
    points[5] = [f32::NAN; 3];
    PointCloud {
        points,
        normals: Some(normals),
        colors: Some(colors),
        width: 4,
        height: 3,
        frame: "camera".into(),
    }
}

fn same(a: &PointCloud, b: &PointCloud) {
    assert_eq!((a.width, a.height, &a.frame), (b.width, b.height, &b.frame));
    assert_eq!(a.colors, b.colors);
    assert_eq!(a.normals, b.normals);
    for (p, q) in a.points.iter().zip(&b.points) {
        for k in 0..3 {
            assert!(
                p[k] == q[k] || (p[k].is_nan() && q[k].is_nan()),
                "{p:?} vs {q:?}"
            );
        }
    }
}

#[test]
fn ply_round_trips_in_every_format() {
    let c = ordered();
    for f in [
        ply::Format::Ascii,
        ply::Format::BinaryLittleEndian,
        ply::Format::BinaryBigEndian,
    ] {
        let path = tmp(&format!("o_{f:?}.ply"));
        ply::write(&path, &c, None, f).unwrap();
        let d = ply::read(&path).unwrap();
        same(&c, &d.cloud);
        assert!(d.faces.is_empty());
    }
    // Unordered, points only, through the generic entry points.
    let u = PointCloud::unordered(vec![[1.0, 2.0, 3.0], [4.5, -5.0, 6.25]], "base");
    let path = tmp("u.ply");
    io::write_cloud(&path, &u).unwrap();
    same(&u, &io::read_cloud(&path).unwrap());
}

#[test]
fn ply_meshes_round_trip_and_polygons_are_triangulated() {
    let m = synth::featured_block();
    let cloud = PointCloud::unordered(
        m.vertices.iter().map(|v| v.map(|c| c as f32)).collect(),
        "part",
    );
    for f in [ply::Format::Ascii, ply::Format::BinaryBigEndian] {
        let path = tmp(&format!("mesh_{f:?}.ply"));
        ply::write(&path, &cloud, Some(&m.triangles), f).unwrap();
        let back = io::read_mesh(&path, 1.0).unwrap();
        assert_eq!(back.triangles, m.triangles);
        assert!((back.area() - m.area()).abs() < 1e-9);
    }
    // A quad face and a uint8 colour-less ASCII file written by hand, in millimetres.
    let text = "ply\nformat ascii 1.0\ncomment hand made\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\nelement face 1\nproperty list uchar uint vertex_index\nend_header\n0 0 0\n1000 0 0\n1000 1000 0\n0 1000 0\n4 0 1 2 3\n";
    let path = tmp("quad.ply");
    std::fs::write(&path, text).unwrap();
    let q = io::read_mesh(&path, 0.001).unwrap();
    assert_eq!(q.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    assert!((q.area() - 1.0).abs() < 1e-12);
    // A cloud is not a mesh.
    let p2 = tmp("cloud_only.ply");
    io::write_cloud(&p2, &ordered()).unwrap();
    assert!(io::read_mesh(&p2, 1.0)
        .unwrap_err()
        .to_string()
        .contains("no faces"));
}

#[test]
fn pcd_round_trips_in_every_format() {
    let c = ordered();
    for k in [
        pcd::DataKind::Ascii,
        pcd::DataKind::Binary,
        pcd::DataKind::BinaryCompressed,
    ] {
        let path = tmp(&format!("o_{k:?}.pcd"));
        pcd::write(&path, &c, k).unwrap();
        same(&c, &pcd::read(&path).unwrap());
    }
    // A large compressible cloud through binary_compressed.
    let big = synth::render(
        &synth::featured_block().transformed(&nalgebra::Isometry3::translation(0.0, 0.0, 0.4)),
        &cell_types::Intrinsics::pinhole(500.0, 500.0, 159.5, 119.5),
        320,
        240,
    );
    let path = tmp("big.pcd");
    pcd::write(&path, &big, pcd::DataKind::BinaryCompressed).unwrap();
    assert!(std::fs::metadata(&path).unwrap().len() < (big.len() * 12) as u64);
    same(&big, &pcd::read(&path).unwrap());
}

#[test]
fn pcd_written_by_pcl_style_header_reads() {
    // rgb as a packed float, an extra field with COUNT 2 that is skipped, ASCII.
    let rgb = f32::from_bits(0x00ff8001);
    let text = format!(
        "# .PCD v.7 - Point Cloud Data file format\nVERSION .7\nFIELDS x y z rgb extra\nSIZE 4 4 4 4 2\nTYPE F F F F U\nCOUNT 1 1 1 1 2\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n0.1 0.2 0.3 {rgb:e} 5 6\n-1 nan 2 {rgb:e} 7 8\n"
    );
    let c = pcd::parse(text.as_bytes()).unwrap();
    assert_eq!(c.points[0], [0.1, 0.2, 0.3]);
    assert!(c.points[1][1].is_nan());
    assert_eq!(c.colors.unwrap()[0], [255, 128, 1]);
}

fn err_of(name: &str, bytes: &[u8]) -> String {
    let path = tmp(name);
    std::fs::write(&path, bytes).unwrap();
    let e = io::read_cloud(&path).unwrap_err().to_string();
    assert!(e.contains(name), "error does not name the file: {e}");
    e
}

#[test]
fn corrupt_files_are_clear_errors() {
    let good = ply::encode(&ordered(), None, ply::Format::BinaryLittleEndian).unwrap();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty.ply", vec![], "empty file"),
        ("notply.ply", b"plx\n".to_vec(), "not a PLY"),
        ("trunc.ply", good[..good.len() - 7].to_vec(), "too short"),
        ("extra.ply", [&good[..], b"xx"].concat(), "after the last element"),
        ("noend.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n".to_vec(), "end_header"),
        ("noxyz.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n".to_vec(), "x, y and z"),
        ("badnum.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 zz\n".to_vec(), "line 8"),
        ("badtype.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quux x\nend_header\n".to_vec(), "unknown type"),
        (
            "badface.ply",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 0 9\n".to_vec(),
            "out of range",
        ),
        (
            "badorder.ply",
            b"ply\nformat ascii 1.0\nobj_info width 3\nobj_info height 2\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n".to_vec(),
            "width × height",
        ),
        ("nodata.pcd", b"VERSION .7\nFIELDS x y z\n".to_vec(), "DATA"),
        ("counts.pcd", b"FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n".to_vec(), "SIZE"),
        ("points.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 2\nPOINTS 3\nDATA ascii\n".to_vec(), "POINTS 3"),
        ("short.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nPOINTS 2\nDATA binary\n\x00\x00".to_vec(), "binary data has 2 bytes"),
        ("lzf.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA binary_compressed\n\x02\x00\x00\x00\x0c\x00\x00\x00\x20\x05".to_vec(), "back-reference"),
        ("asciival.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2\n".to_vec(), "line 7"),
        ("unknown.xyz", b"1 2 3\n".to_vec(), "extension"),
    ];
    for (name, bytes, want) in cases {
        let e = err_of(name, &bytes);
        assert!(e.contains(want), "{name}: `{e}` lacks `{want}`");
    }
    let e = io::read_cloud(tmp("missing.ply")).unwrap_err().to_string();
    assert!(
        e.contains("missing.ply") && e.contains("cannot read"),
        "{e}"
    );
}
