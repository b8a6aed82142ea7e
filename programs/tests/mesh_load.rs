//! Mesh loaders: the shared robot meshes, small handmade files of every format, and bad files.

use programs::mesh::{load_mesh, TriMesh};
use std::path::{Path, PathBuf};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/robots");

fn files_with_ext(dir: &Path, exts: &[&str], out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            files_with_ext(&p, exts, out);
        } else if let Some(x) = p.extension().and_then(|x| x.to_str()) {
            if exts.contains(&x.to_ascii_lowercase().as_str()) {
                out.push(p);
            }
        }
    }
}

fn tmp(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cell-mesh-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// The unit cube [0,1]^3 as 12 outward CCW triangles (corner i = x + 2y + 4z).
fn cube() -> TriMesh {
    TriMesh::cuboid([0.0; 3], [1.0; 3])
}

fn binary_stl(m: &TriMesh) -> Vec<u8> {
    let mut b = vec![b' '; 80];
    b[..5].copy_from_slice(b"solid"); // binary files that start with `solid` exist in the wild
    b.extend_from_slice(&(m.triangles.len() as u32).to_le_bytes());
    for t in &m.triangles {
        b.extend_from_slice(&[0u8; 12]);
        for &i in t {
            for c in m.vertices[i as usize] {
                b.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        b.extend_from_slice(&[0, 0]);
    }
    b
}

fn ascii_stl(m: &TriMesh) -> String {
    let mut s = String::from("solid cube\n");
    for t in &m.triangles {
        s += "  facet normal 0 0 0\n    outer loop\n";
        for &i in t {
            let v = m.vertices[i as usize];
            s += &format!("      vertex {} {} {}\n", v[0], v[1], v[2]);
        }
        s += "    endloop\n  endfacet\n";
    }
    s + "endsolid cube\n"
}

fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
    (0..3).all(|k| (a[k] - b[k]).abs() <= tol)
}

#[test]
fn every_shared_robot_mesh_loads() {
    let mut files = Vec::new();
    files_with_ext(Path::new(SHARED), &["stl", "dae", "obj"], &mut files);
    assert!(
        files.len() >= 47,
        "expected the UR5e, UR10e and Panda meshes, found {}",
        files.len()
    );
    for f in &files {
        let m = load_mesh(f, [1.0; 3]).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            m.triangles.len() >= 12,
            "{}: only {} triangles",
            f.display(),
            m.triangles.len()
        );
        let (lo, hi) = m.aabb().unwrap();
        let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
        assert!(
            extent > 0.01 && extent < 1.5,
            "{}: implausible size {extent} m (units?)",
            f.display()
        );
        if f.extension().unwrap() == "stl" {
            assert!(
                m.volume() > 0.0,
                "{}: collision mesh volume {} not positive",
                f.display(),
                m.volume()
            );
        }
    }
}

#[test]
fn ur5e_visual_dae_matches_collision_stl_frame() {
    // The visual (COLLADA, node transforms, unit, up axis) and collision (STL) meshes of each
    // UR5e link describe the same body in the same frame: their boxes must agree closely.
    let dir = Path::new(SHARED).join("ur_description/meshes/ur5e");
    for link in [
        "base", "shoulder", "upperarm", "forearm", "wrist1", "wrist2", "wrist3",
    ] {
        let v = load_mesh(&dir.join(format!("visual/{link}.dae")), [1.0; 3]).unwrap();
        let c = load_mesh(&dir.join(format!("collision/{link}.stl")), [1.0; 3]).unwrap();
        let (vl, vh) = v.aabb().unwrap();
        let (cl, ch) = c.aabb().unwrap();
        assert!(
            close(vl, cl, 0.012) && close(vh, ch, 0.012),
            "{link}: visual {vl:?}..{vh:?} vs collision {cl:?}..{ch:?}"
        );
    }
}

#[test]
fn binary_and_ascii_stl_cube_with_scale() {
    let c = cube();
    for (name, bytes) in [
        ("cube_bin.stl", binary_stl(&c)),
        ("cube_ascii.STL", ascii_stl(&c).into_bytes()),
    ] {
        let p = tmp(name, &bytes);
        let m = load_mesh(&p, [1.0; 3]).unwrap();
        assert_eq!(m.vertices.len(), 8, "{name}: corners are welded");
        assert_eq!(m.triangles.len(), 12);
        assert!(
            (m.volume() - 1.0).abs() < 1e-9,
            "{name}: volume {}",
            m.volume()
        );
        assert!((m.surface_area() - 6.0).abs() < 1e-9);
        let s = load_mesh(&p, [0.001, 0.002, 0.003]).unwrap();
        assert!(
            (s.volume() - 6e-9).abs() < 1e-18,
            "{name}: scaled volume {}",
            s.volume()
        );
        assert_eq!(s.aabb().unwrap().1, [0.001, 0.002, 0.003]);
    }
}

#[test]
fn obj_with_quads_and_two_objects() {
    let obj = "# two unit cubes, quad faces\n\
        o a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 0 0 1\nv 1 0 1\nv 0 1 1\nv 1 1 1\n\
        f 1 3 4 2\nf 5 6 8 7\nf 1 2 6 5\nf 3 7 8 4\nf 1 5 7 3\nf 2 4 8 6\n\
        o b\nv 2 0 0\nv 3 0 0\nv 2 1 0\nv 3 1 0\nv 2 0 1\nv 3 0 1\nv 2 1 1\nv 3 1 1\n\
        f -8 -6 -5 -7\nf -4 -3 -1 -2\nf -8 -7 -3 -4\nf -6 -2 -1 -5\nf -8 -4 -2 -6\nf -7 -5 -1 -3\n";
    let m = load_mesh(&tmp("cubes.obj", obj.as_bytes()), [1.0; 3]).unwrap();
    assert_eq!(m.triangles.len(), 24);
    assert!((m.volume() - 2.0).abs() < 1e-9, "volume {}", m.volume());
    assert_eq!(m.aabb(), Some(([0.0; 3], [3.0, 1.0, 1.0])));
}

fn dae_doc(unit: f64, up: &str, node_xforms: &str, prim: &str) -> String {
    format!(
        r##"<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="mm" meter="{unit}"/><up_axis>{up}</up_axis></asset>
  <library_geometries>
    <geometry id="tri-mesh">
      <mesh>
        <source id="pos"><float_array id="pos-array" count="12">0 0 0 10 0 0 0 10 0 0 0 10</float_array>
          <technique_common><accessor source="#pos-array" count="4" stride="3">
            <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>
          </accessor></technique_common></source>
        <source id="nrm"><float_array id="nrm-array" count="3">0 0 1</float_array>
          <technique_common><accessor source="#nrm-array" count="1" stride="3"/></technique_common></source>
        <vertices id="verts"><input semantic="POSITION" source="#pos"/></vertices>
        {prim}
      </mesh>
    </geometry>
  </library_geometries>
  <library_nodes><node id="lib-node"><instance_geometry url="#tri-mesh"/></node></library_nodes>
  <library_visual_scenes>
    <visual_scene id="scene">
      <node id="outer">{node_xforms}
        <node id="inner"><instance_node url="#lib-node"/></node>
      </node>
    </visual_scene>
  </library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>"##
    )
}

/// Tetrahedron (0,0,0),(10,0,0),(0,10,0),(0,0,10) with outward faces, normals interleaved.
const TETRA_POLYLIST: &str = r##"<polylist count="4"><input semantic="VERTEX" source="#verts" offset="0"/>
          <input semantic="NORMAL" source="#nrm" offset="1"/><vcount>3 3 3 3</vcount>
          <p>0 0 2 0 1 0  0 0 1 0 3 0  0 0 3 0 2 0  1 0 2 0 3 0</p></polylist>"##;

#[test]
fn dae_units_up_axis_and_node_transforms() {
    // Z up, millimetres: the tetrahedron shrinks to 10 mm.
    let p = tmp(
        "tet_mm.dae",
        dae_doc(0.001, "Z_UP", "", TETRA_POLYLIST).as_bytes(),
    );
    let m = load_mesh(&p, [1.0; 3]).unwrap();
    assert_eq!(m.triangles.len(), 4);
    assert!(
        (m.volume() - 1e-6 / 6.0).abs() < 1e-15,
        "volume {}",
        m.volume()
    );

    // Y up: the file's +y becomes +z and its +z becomes -y.
    let p = tmp(
        "tet_yup.dae",
        dae_doc(0.001, "Y_UP", "", TETRA_POLYLIST).as_bytes(),
    );
    let m = load_mesh(&p, [1.0; 3]).unwrap();
    assert!(m
        .vertices
        .iter()
        .any(|v| close(*v, [0.0, 0.0, 0.01], 1e-12)));
    assert!(m
        .vertices
        .iter()
        .any(|v| close(*v, [0.0, -0.01, 0.0], 1e-12)));
    assert!(m.volume() > 0.0);

    // Node transforms in document order: translate, then rotate 90° about z, then scale x by 2;
    // plus a matrix (row-major) translating by z = 5.
    let xf = r#"<translate>1 2 3</translate><rotate>0 0 1 90</rotate><scale>2 1 1</scale>
        <matrix>1 0 0 0 0 1 0 0 0 0 1 5 0 0 0 1</matrix>"#;
    let p = tmp(
        "tet_xf.dae",
        dae_doc(1.0, "Z_UP", xf, TETRA_POLYLIST).as_bytes(),
    );
    let m = load_mesh(&p, [1.0; 3]).unwrap();
    // (10,0,0) -> z+5 -> scale x2 (20,0,5) -> rot90z (0,20,5) -> +(1,2,3) = (1,22,8)
    for want in [
        [1.0, 2.0, 8.0],
        [1.0, 22.0, 8.0],
        [-9.0, 2.0, 8.0],
        [1.0, 2.0, 18.0],
    ] {
        assert!(
            m.vertices.iter().any(|v| close(*v, want, 1e-9)),
            "missing {want:?} in {:?}",
            m.vertices
        );
    }
    assert!((m.volume() - 2.0 * 1000.0 / 6.0).abs() < 1e-9);

    // <triangles> and <polygons> give the same mesh; URDF scale applies last.
    let tris = r##"<triangles count="4"><input semantic="VERTEX" source="#verts" offset="0"/>
        <p>0 2 1 0 1 3 0 3 2 1 2 3</p></triangles>"##;
    let polys = r##"<polygons count="4"><input semantic="VERTEX" source="#verts" offset="0"/>
        <p>0 2 1</p><p>0 1 3</p><p>0 3 2</p><p>1 2 3</p></polygons>"##;
    for (name, prim) in [("t.dae", tris), ("p.dae", polys)] {
        let m = load_mesh(
            &tmp(name, dae_doc(1.0, "Z_UP", "", prim).as_bytes()),
            [0.1, 0.1, 0.1],
        )
        .unwrap();
        assert!(
            (m.volume() - 1.0 / 6.0).abs() < 1e-12,
            "{name}: {}",
            m.volume()
        );
    }
}

fn load_err(name: &str, bytes: &[u8]) -> String {
    let p = tmp(name, bytes);
    let e = load_mesh(&p, [1.0; 3]).expect_err(name).to_string();
    assert!(e.contains(name), "error does not name the file: {e}");
    e
}

#[test]
fn bad_mesh_files_give_clear_errors() {
    let mut bin = binary_stl(&cube());
    bin.truncate(bin.len() - 30);
    let e = load_err("trunc.stl", &bin);
    assert!(
        e.contains("truncated binary STL") && e.contains("12 triangles"),
        "{e}"
    );

    let e = load_err("short.stl", b"\x00\x01\x02");
    assert!(e.contains("too short"), "{e}");

    let bad = ascii_stl(&cube()).replacen("vertex 0 0 0", "vertex 0 zero 0", 1);
    let e = load_err("badnum.stl", bad.as_bytes());
    assert!(e.contains("line 4") && e.contains("zero"), "{e}");

    let nan = ascii_stl(&cube()).replacen("vertex 0 0 0", "vertex 0 NaN 0", 1);
    let e = load_err("nan.stl", nan.as_bytes());
    assert!(e.contains("not finite"), "{e}");

    let mut s = ascii_stl(&cube());
    s.truncate(s.len() / 2);
    let e = load_err("cut.stl", s.as_bytes());
    assert!(e.contains("truncated"), "{e}");

    let e = load_err("badidx.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n");
    assert!(e.contains("out of bounds") || e.contains("vertex"), "{e}");

    let e = load_err(
        "nan.dae",
        dae_doc(1.0, "Z_UP", "", TETRA_POLYLIST)
            .replace("10 0 0 0 10", "nan 0 0 0 10")
            .as_bytes(),
    );
    assert!(e.contains("not finite") && e.contains("line"), "{e}");

    let e = load_err(
        "idx.dae",
        dae_doc(1.0, "Z_UP", "", TETRA_POLYLIST)
            .replace("1 0 2 0 3 0</p>", "1 0 2 0 9 0</p>")
            .as_bytes(),
    );
    assert!(e.contains("index 9 out of range"), "{e}");

    let e = load_err(
        "vcount.dae",
        dae_doc(1.0, "Z_UP", "", TETRA_POLYLIST)
            .replace("3 3 3 3", "3 3 3 4")
            .as_bytes(),
    );
    assert!(e.contains("vcount"), "{e}");

    let e = load_err("xml.dae", b"<COLLADA><asset></COLLADA>");
    assert!(e.contains("invalid XML"), "{e}");

    let e = load_err(
        "ref.dae",
        dae_doc(1.0, "Z_UP", "", TETRA_POLYLIST)
            .replace("#lib-node", "#nothing")
            .as_bytes(),
    );
    assert!(e.contains("#nothing"), "{e}");

    let e = load_err("mesh.ply", b"ply\n");
    assert!(e.contains("unsupported mesh format"), "{e}");

    let missing = std::env::temp_dir().join("definitely-missing-mesh.stl");
    let e = load_mesh(&missing, [1.0; 3]).unwrap_err().to_string();
    assert!(
        e.contains("definitely-missing-mesh.stl") && e.contains("cannot read"),
        "{e}"
    );

    let p = tmp("scale.stl", &binary_stl(&cube()));
    let e = load_mesh(&p, [1.0, f64::NAN, 1.0]).unwrap_err().to_string();
    assert!(e.contains("scale"), "{e}");
}
