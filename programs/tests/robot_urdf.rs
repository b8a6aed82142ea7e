//! URDF loading: the project's UR5e, the shared UR5e/UR10e/Panda descriptions with every mesh,
//! `package://` resolution, and one clear error per kind of bad input.

use programs::robot::{GeometrySpec, JointKind, Robot, RobotError, UrdfOptions};
use std::path::{Path, PathBuf};

fn shared(rel: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared")).join(rel)
}

fn own_ur5e() -> PathBuf {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/robots/ur5e/ur5e.urdf"
    ))
    .to_path_buf()
}

fn meshes(robot: &Robot) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for l in &robot.links {
        for g in l.collisions.iter().chain(&l.visuals) {
            if let GeometrySpec::Mesh { path, .. } = &g.spec {
                v.push(path.clone());
            }
        }
    }
    v
}

#[test]
fn own_ur5e_loads_with_ros_names_and_limits() {
    let r = Robot::from_urdf_file(&own_ur5e(), &UrdfOptions::default()).unwrap();
    for name in [
        "base_link",
        "base",
        "shoulder_link",
        "upper_arm_link",
        "forearm_link",
        "wrist_1_link",
        "wrist_2_link",
        "wrist_3_link",
        "flange",
        "tool0",
    ] {
        assert!(r.link_id(name).is_some(), "{name}");
    }
    assert_eq!(r.links[r.root].name, "base_link");
    assert_eq!(
        r.active_joint_names(),
        [
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint"
        ]
    );
    let lim = r.position_limits();
    let tau = std::f64::consts::TAU;
    assert_eq!(lim[2], (-std::f64::consts::PI, std::f64::consts::PI));
    for i in [0, 1, 3, 4, 5] {
        assert_eq!(lim[i], (-tau, tau));
    }
    for &j in &r.active_joints {
        assert_eq!(r.joints[j].limits.unwrap().velocity, std::f64::consts::PI);
    }
    // Own primitive shapes on every moving link, no meshes.
    assert!(meshes(&r).is_empty());
    for name in [
        "shoulder_link",
        "upper_arm_link",
        "forearm_link",
        "wrist_1_link",
        "wrist_2_link",
        "wrist_3_link",
    ] {
        assert!(
            !r.links[r.link_id(name).unwrap()].collisions.is_empty(),
            "{name}"
        );
    }
    assert_eq!(r.links[r.default_tip().unwrap()].name, "tool0");
}

#[test]
fn shared_urdfs_load_with_every_mesh() {
    for (file, n_meshes, dof) in [
        ("robots/ur_description/ur5e.urdf", 14, 6),
        ("robots/ur_description/ur10e.urdf", 14, 6),
        ("robots/franka_panda/panda.urdf", 0, 8),
        ("robots/franka_panda/panda_arm.urdf", 0, 7),
    ] {
        let r = Robot::from_urdf_file(&shared(file), &UrdfOptions::default())
            .unwrap_or_else(|e| panic!("{file}: {e}"));
        let m = meshes(&r);
        assert!(!m.is_empty(), "{file}: no meshes");
        if n_meshes > 0 {
            assert_eq!(m.len(), n_meshes, "{file}");
        }
        for p in &m {
            assert!(p.is_file(), "{file}: {}", p.display());
        }
        assert_eq!(r.dof(), dof, "{file}");
    }
}

#[test]
fn panda_mimic_finger_follows_its_master() {
    let r = Robot::from_urdf_file(
        &shared("robots/franka_panda/panda.urdf"),
        &UrdfOptions::default(),
    )
    .unwrap();
    let j2 = r.joint_id("panda_finger_joint2").unwrap();
    let m = r.joints[j2]
        .mimic
        .as_ref()
        .expect("finger 2 mimics finger 1");
    assert_eq!(r.joints[m.joint].name, "panda_finger_joint1");
    assert_eq!(r.joints[j2].kind, JointKind::Prismatic);
    assert!(r.q_index[j2].is_none());
    // Opening finger 1 by 0.03 moves both fingers 0.03 along their axes, apart.
    let mut q = vec![0.0; r.dof()];
    let p0 = r.link_poses(&q).unwrap();
    q[7] = 0.03;
    let p1 = r.link_poses(&q).unwrap();
    let l = r.link_id("panda_leftfinger").unwrap();
    let rr = r.link_id("panda_rightfinger").unwrap();
    let d0 = (p0[l].translation.vector - p0[rr].translation.vector).norm();
    let d1 = (p1[l].translation.vector - p1[rr].translation.vector).norm();
    assert!((d1 - d0 - 0.06).abs() < 1e-12, "{d0} {d1}");
}

#[test]
fn package_paths_resolve_against_the_package_root() {
    let root = shared("robots");
    let text = r#"<robot name="p">
      <link name="a"><collision><geometry><mesh filename="package://ur_description/meshes/ur5e/collision/base.stl" scale="0.001 0.001 0.001"/></geometry></collision></link>
      <link name="b"><visual><geometry><mesh filename="package://ur_description/meshes/ur5e/visual/base.dae"/></geometry></visual></link>
      <joint name="j" type="continuous"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint>
    </robot>"#;
    let src = Path::new("/nowhere/p.urdf");
    // `<root>/NAME/rest`
    let opts = UrdfOptions {
        package_root: Some(root.clone()),
        ..Default::default()
    };
    let r = Robot::from_urdf_str(text, src, &opts).unwrap();
    match &r.links[0].collisions[0].spec {
        GeometrySpec::Mesh { path, scale } => {
            assert_eq!(
                path,
                &root.join("ur_description/meshes/ur5e/collision/base.stl")
            );
            assert_eq!(scale, &[0.001; 3]);
        }
        other => panic!("{other:?}"),
    }
    // `<root>/rest` when `<root>/NAME/rest` does not exist.
    let pkg = root.join("ur_description");
    let opts = UrdfOptions {
        package_root: Some(pkg.clone()),
        ..Default::default()
    };
    let r = Robot::from_urdf_str(text, src, &opts).unwrap();
    match &r.links[1].visuals[0].spec {
        GeometrySpec::Mesh { path, .. } => {
            assert_eq!(path, &pkg.join("meshes/ur5e/visual/base.dae"))
        }
        other => panic!("{other:?}"),
    }
    let e = Robot::from_urdf_str(text, src, &UrdfOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("no package root"), "{e}");
    let opts = UrdfOptions {
        package_root: Some(root.join("nothing_here")),
        ..Default::default()
    };
    let e = Robot::from_urdf_str(text, src, &opts)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("not found (tried") && e.contains("link 'a' collision 1"),
        "{e}"
    );
}

fn bad(body: &str) -> String {
    let text = format!("<robot name=\"bad\">\n{body}\n</robot>");
    match Robot::from_urdf_str(&text, Path::new("/tmp/bad.urdf"), &UrdfOptions::default()) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => {
            let s = e.to_string();
            assert!(
                s.starts_with("/tmp/bad.urdf"),
                "error must name the file: {s}"
            );
            s
        }
    }
}

const TWO_LINKS: &str = r#"<link name="a"/><link name="b"/>"#;

#[test]
fn missing_parent_link() {
    let e = bad(&format!(
        r#"{TWO_LINKS}
<joint name="j1" type="fixed"><parent link="nope"/><child link="b"/></joint>"#
    ));
    assert!(
        e.contains("/tmp/bad.urdf:3")
            && e.contains("joint 'j1'")
            && e.contains("parent link 'nope' is not defined"),
        "{e}"
    );
}

#[test]
fn missing_child_link() {
    let e = bad(&format!(
        r#"{TWO_LINKS}<joint name="j1" type="fixed"><parent link="a"/><child link="zz"/></joint>"#
    ));
    assert!(e.contains("child link 'zz' is not defined"), "{e}");
}

#[test]
fn joint_cycle() {
    let e = bad(r#"<link name="a"/><link name="b"/><link name="c"/>
<joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint>
<joint name="j2" type="fixed"><parent link="b"/><child link="c"/></joint>
<joint name="j3" type="fixed"><parent link="c"/><child link="a"/></joint>"#);
    assert!(e.contains("cycle"), "{e}");
    // A cycle hanging off a proper root.
    let e = bad(r#"<link name="r"/><link name="b"/><link name="c"/>
<joint name="j2" type="fixed"><parent link="b"/><child link="c"/></joint>
<joint name="j3" type="fixed"><parent link="c"/><child link="b"/></joint>"#);
    assert!(e.contains("cycle") && e.contains("link 'b'"), "{e}");
}

#[test]
fn link_with_two_parents() {
    let e = bad(r#"<link name="a"/><link name="b"/><link name="c"/>
<joint name="j1" type="fixed"><parent link="a"/><child link="c"/></joint>
<joint name="j2" type="fixed"><parent link="b"/><child link="c"/></joint>"#);
    assert!(e.contains("joint 'j2'") && e.contains("two parents"), "{e}");
}

#[test]
fn several_roots() {
    let e = bad(r#"<link name="a"/><link name="b"/>"#);
    assert!(
        e.contains("several root links") && e.contains("a, b"),
        "{e}"
    );
}

#[test]
fn unknown_joint_type() {
    let e = bad(&format!(
        r#"{TWO_LINKS}
<joint name="hinge" type="hinge"><parent link="a"/><child link="b"/></joint>"#
    ));
    assert!(
        e.contains(":3") && e.contains("joint 'hinge'") && e.contains("unknown joint type 'hinge'"),
        "{e}"
    );
}

#[test]
fn missing_mesh_file() {
    let e = bad(
        r#"<link name="a"><collision><geometry><mesh filename="meshes/gone.stl"/></geometry></collision></link>"#,
    );
    assert!(
        e.contains("link 'a' collision 1") && e.contains("gone.stl") && e.contains("not found"),
        "{e}"
    );
}

#[test]
fn nan_origin() {
    let e = bad(&format!(
        r#"{TWO_LINKS}
<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 NaN 0"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    ));
    assert!(
        e.contains("joint 'j1'") && e.contains("origin is not finite"),
        "{e}"
    );
    let e = bad(
        r#"<link name="a"><visual><origin xyz="0 0 0" rpy="nan 0 0"/><geometry><sphere radius="0.1"/></geometry></visual></link>"#,
    );
    assert!(
        e.contains("link 'a' visual 1") && e.contains("origin is not finite"),
        "{e}"
    );
}

#[test]
fn zero_axis_and_bad_limits() {
    let e = bad(&format!(
        r#"{TWO_LINKS}
<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    ));
    assert!(
        e.contains("joint 'j1'") && e.contains("axis is zero"),
        "{e}"
    );
    let e = bad(&format!(
        r#"{TWO_LINKS}
<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><limit lower="-1" upper="inf" effort="1" velocity="1"/></joint>"#
    ));
    assert!(e.contains("limit upper is not finite"), "{e}");
    let e = bad(&format!(
        r#"{TWO_LINKS}
<joint name="j1" type="prismatic"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><limit lower="1" upper="-1" effort="1" velocity="1"/></joint>"#
    ));
    assert!(e.contains("lower (1) is above upper (-1)"), "{e}");
    let e = bad(&format!(
        r#"{TWO_LINKS}
<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint>"#
    ));
    assert!(e.contains("needs a <limit"), "{e}");
}

#[test]
fn bad_geometry_and_mimic() {
    let e = bad(
        r#"<link name="a"><collision><geometry><sphere radius="-1"/></geometry></collision></link>"#,
    );
    assert!(e.contains("sphere radius must be a positive"), "{e}");
    let e = bad(
        r#"<link name="a"><collision><geometry><cone radius="1"/></geometry></collision></link>"#,
    );
    assert!(e.contains("unknown shape <cone>"), "{e}");
    let e = bad(&format!(
        r#"{TWO_LINKS}
<joint name="j1" type="continuous"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><mimic joint="ghost"/></joint>"#
    ));
    assert!(e.contains("mimic joint 'ghost' is not defined"), "{e}");
    let e = bad("");
    assert!(e.contains("no <link>"), "{e}");
    let e = bad(r#"<link name="a"/><link name="a"/>"#);
    assert!(e.contains("link 'a'") && e.contains("defined twice"), "{e}");
}

#[test]
fn unreadable_and_malformed_files() {
    let e = Robot::from_urdf_file(
        Path::new("/tmp/definitely/missing.urdf"),
        &UrdfOptions::default(),
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("/tmp/definitely/missing.urdf")
            && e.to_string().contains("cannot read"),
        "{e}"
    );
    let e = Robot::from_urdf_str(
        "<robot><link name='a'>",
        Path::new("x.urdf"),
        &UrdfOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(e, RobotError::Urdf { .. }) && e.to_string().starts_with("x.urdf"),
        "{e}"
    );
    let e = Robot::from_urdf_str("<notarobot/>", Path::new("x.urdf"), &UrdfOptions::default())
        .unwrap_err();
    assert!(
        e.to_string().contains("root element must be <robot>"),
        "{e}"
    );
}
