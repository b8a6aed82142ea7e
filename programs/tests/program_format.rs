//! The program file format (TOML/JSON), URScript and CSV import.

// Joint values such as 1.5708 are the literal values of UR programs, not approximations of π/2.
#![allow(clippy::approx_constant)]

use programs::program::import_csv::{import_csv, CsvImport};
use programs::program::import_urscript::import_urscript;
use programs::program::{Frame, MoveKind, Program, Step, Target};
use std::path::Path;

const PROG: &str = r#"
name = "demo"
frame = "part:door"
tool = "spray_gun"

[[steps]]
type = "movej"
joints = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]

[[steps]]
type = "movel"
pose = { translation = [0.1, 0.0, 0.2], rotation = [1, 0, 0, 0] }
speed = 0.1
blend = 0.01

[[steps]]
type = "set_digital_out"
pin = 0
value = true

[[steps]]
type = "movep"
pose = { translation = [0.2, 0.0, 0.2], rotation = [0, 1, 0, 0] }
speed = 0.2

[[steps]]
type = "dwell"
seconds = 0.5
"#;

fn p_ok() -> Program {
    Program::from_toml_str(PROG, Path::new("p.toml")).unwrap()
}

fn err_of(text: &str) -> String {
    Program::from_toml_str(text, Path::new("p.toml"))
        .unwrap_err()
        .to_string()
}

#[test]
fn toml_program_loads_and_round_trips_through_toml_and_json() {
    let p = Program::from_toml_str(PROG, Path::new("p.toml")).unwrap();
    assert_eq!(p.frame, Frame::Part("door".into()));
    assert_eq!(p.tool.as_deref(), Some("spray_gun"));
    assert_eq!(p.steps.len(), 5);
    let Step::Move(m) = &p.steps[1] else { panic!() };
    assert_eq!((m.kind, m.speed, m.blend), (MoveKind::L, Some(0.1), 0.01));
    assert_eq!(
        p.steps[2],
        Step::SetDigitalOut {
            pin: 0,
            value: true
        }
    );
    assert_eq!(p.steps[4], Step::Dwell { seconds: 0.5 });
    let back = Program::from_toml_str(&p.to_toml_string(), Path::new("q.toml")).unwrap();
    assert_eq!(back, p);
    let json = Program::from_json_str(&p.to_json_string(), Path::new("q.json")).unwrap();
    assert_eq!(json, p);
}

#[test]
fn errors_name_file_line_and_field() {
    let e = err_of(&PROG.replace("speed = 0.1", "speed = -1.0"));
    assert!(
        e.starts_with("p.toml:13:9: steps[1].speed: must be finite and > 0"),
        "{e}"
    );
    let e = err_of(&PROG.replace("blend = 0.01", "blend = 0.01\nsped = 1"));
    assert!(
        e.contains("p.toml:") && e.contains("unknown field `sped`"),
        "{e}"
    );
    let e = err_of(&PROG.replace("frame = \"part:door\"", "frame = \"world\""));
    assert!(
        e.starts_with("p.toml:3:9: frame: unknown frame `world`"),
        "{e}"
    );
    let e = err_of(&PROG.replace("-1.5708, 0.0]", "-1.5708, nan]"));
    assert!(
        e.contains("steps[0].joints[5]: joint value must be finite"),
        "{e}"
    );
    assert!(e.starts_with("p.toml:8:51: "), "{e}");
    let e = err_of(&PROG.replace("speed = 0.2", ""));
    assert!(e.contains("steps[3].speed: a `movep`"), "{e}");
    let e = err_of(&PROG.replace("seconds = 0.5", "seconds = 0.5\npin = 3"));
    assert!(e.contains("steps[4].pin: `pin` does not apply"), "{e}");
    let ur = Program::from_toml_str(
        &PROG.replace(
            "translation = [0.2, 0.0, 0.2], rotation = [0, 1, 0, 0]",
            "ur_pose = [0.2, 0.0, 0.2, 0.0, 3.141592653589793, 0.0]",
        ),
        Path::new("p.toml"),
    )
    .unwrap();
    let (Step::Move(a), Step::Move(b)) = (&ur.steps[3], &p_ok().steps[3]) else {
        panic!()
    };
    let (Target::Pose(a), Target::Pose(b)) = (&a.target, &b.target) else {
        panic!()
    };
    let (dt, dr) = a.error_to(b);
    assert!(dt < 1e-12 && dr < 1e-9, "{dt} {dr}");
    let e = err_of(&PROG.replace("[1, 0, 0, 0]", "[1, 0, 0]"));
    assert!(e.contains("p.toml:") && e.contains("rotation"), "{e}");
    let e = Program::from_json_str(
        r#"{"name": "x", "frame": "base", "steps": [{"type": "jump"}]}"#,
        Path::new("p.json"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.starts_with("p.json:1:") && e.contains("steps[0].type"),
        "{e}"
    );
}

#[test]
fn the_shipped_door_program_loads() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/programs/door_spray.toml");
    let p = Program::load(&path).unwrap();
    assert_eq!(p.frame, Frame::Part("door".into()));
    assert!(p.moves().filter(|(_, m)| m.kind == MoveKind::P).count() >= 50);
}

const SCRIPT: &str = r#"
def door_spray():
  # exported by an OLP tool
  set_tcp(p[0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
  set_payload(1.2, [0, 0, 0.1])
  global Home = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
  global Waypoint_1_p = p[0.1, -0.05, 0.12, 3.14159, 0.0, 0.0]
  $ 1 "Robot Program"
  movej(Home, a=1.4, v=1.05)
  movel(Waypoint_1_p, a=1.2, v=0.25, r=0.005)
  set_standard_digital_out(0, True)
  movep(p[0.2, -0.05, 0.12, 3.14159, 0.0, 0.0], 1.2, 0.2, 0.002)
  movel(p[0.3, -0.05, 0.12, 3.14159, 0.0, 0.0], t=1.5)
  set_standard_digital_out(0, False)
  sleep(0.25)
  movej(p[0.3, -0.05, 0.3, 3.14159, 0.0, 0.0])
end
"#;

#[test]
fn urscript_import_reads_moves_io_sleep_variables_and_tcp() {
    let p = import_urscript(SCRIPT, Path::new("s.script"), Frame::Part("door".into())).unwrap();
    assert_eq!(p.name, "door_spray");
    assert!(p.tcp.is_some());
    let kinds: Vec<String> = p
        .steps
        .iter()
        .map(|s| match s {
            Step::Move(m) => m.kind.name().to_string(),
            Step::SetDigitalOut { value, .. } => format!("io{}", *value as u8),
            Step::Dwell { .. } => "dwell".into(),
        })
        .collect();
    assert_eq!(
        kinds,
        ["movej", "movel", "io1", "movep", "movel", "io0", "dwell", "movej"]
    );
    let Step::Move(m) = &p.steps[0] else { panic!() };
    assert_eq!(
        m.target,
        Target::Joints(vec![0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
    );
    assert_eq!((m.acceleration, m.speed), (Some(1.4), Some(1.05)));
    let Step::Move(m) = &p.steps[1] else { panic!() };
    assert_eq!((m.speed, m.blend), (Some(0.25), 0.005));
    let Target::Pose(pose) = &m.target else {
        panic!()
    };
    assert!((pose.translation()[1] + 0.05).abs() < 1e-12);
    let Step::Move(m) = &p.steps[3] else { panic!() };
    assert_eq!(
        (m.acceleration, m.speed, m.blend),
        (Some(1.2), Some(0.2), 0.002)
    );
    let Step::Move(m) = &p.steps[4] else { panic!() };
    assert_eq!(m.time, Some(1.5));
    // Imported then written and read back: the same program.
    let back = Program::from_toml_str(&p.to_toml_string(), Path::new("x.toml")).unwrap();
    assert_eq!(back, p);
}

#[test]
fn urscript_errors_name_the_line() {
    let bad = SCRIPT.replace("  sleep(0.25)", "  while True:");
    let e = import_urscript(&bad, Path::new("s.script"), Frame::Base)
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("s.script:15: unsupported statement `while True:`"),
        "{e}"
    );
    let bad = SCRIPT.replace(
        "p[0.2, -0.05, 0.12, 3.14159, 0.0, 0.0]",
        "p[0.2, -0.05, 0.12]",
    );
    let e = import_urscript(&bad, Path::new("s.script"), Frame::Base)
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("s.script:12: ") && e.contains("needs 6 values"),
        "{e}"
    );
    let bad = SCRIPT.replace("movel(Waypoint_1_p", "movel(Waypoint_9_p");
    let e = import_urscript(&bad, Path::new("s.script"), Frame::Base)
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("s.script:10: ") && e.contains("unknown variable `Waypoint_9_p`"),
        "{e}"
    );
    let e = import_urscript(
        "def a():\n  movel(p[0,0,0,0,0,0])\n",
        Path::new("s.script"),
        Frame::Base,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("missing `end`"), "{e}");
}

#[test]
fn csv_import_with_and_without_header() {
    let text =
        "x,y,z,rx,ry,rz\n0.1,0,0.2,3.14159,0,0\n0.2,0,0.2,3.14159,0,0\n\n0.3,0,0.2,3.14159,0,0\n";
    let p = import_csv(
        text,
        Path::new("door.csv"),
        Frame::Part("door".into()),
        &CsvImport::default(),
    )
    .unwrap();
    assert_eq!(p.name, "door");
    assert_eq!(p.steps.len(), 3);
    let kinds: Vec<MoveKind> = p.moves().map(|(_, m)| m.kind).collect();
    assert_eq!(kinds, [MoveKind::J, MoveKind::P, MoveKind::P]);
    let no_header = text.lines().skip(1).collect::<Vec<_>>().join("\n");
    let q = import_csv(
        &no_header,
        Path::new("door.csv"),
        Frame::Part("door".into()),
        &CsvImport::default(),
    )
    .unwrap();
    assert_eq!(q, p);
    let e = import_csv(
        &format!("{text}0.4,0,abc,0,0,0\n"),
        Path::new("d.csv"),
        Frame::Base,
        &CsvImport::default(),
    )
    .unwrap_err()
    .to_string();
    assert_eq!(e, "d.csv:6: column 3: `abc` is not a number");
    let e = import_csv(
        "0.1,0,0.2\n",
        Path::new("d.csv"),
        Frame::Base,
        &CsvImport::default(),
    )
    .unwrap_err()
    .to_string();
    assert_eq!(e, "d.csv:1: expected 6 values x,y,z,rx,ry,rz, got 3");
    let e = import_csv(
        "0.1,0,0.2,nan,0,0\n",
        Path::new("d.csv"),
        Frame::Base,
        &CsvImport::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.starts_with("d.csv:1: pose:"), "{e}");
}
