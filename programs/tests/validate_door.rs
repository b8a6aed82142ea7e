//! The demo door program (`assets/programs/door_spray.toml`, 5 mm blends between its process
//! moves) on the demo cell: blended, validated, timed, with its spray actions at their times.

use cell_types::cell::CellDescription;
use cell_types::Pose;
use programs::plan::EventKind;
use programs::program::Program;
use programs::timing::{JointLimits, TimingOptions};
use programs::validate::{cell_scene, check_program, CellSceneOptions, CheckOptions};
use std::path::Path;

#[test]
fn the_demo_door_program_passes_blended_with_spray_on_and_off_at_their_times() {
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
    let cell = CellDescription::load(&assets.join("cell/cell.toml")).unwrap();
    let pose: Pose = serde_json::from_str(
        &std::fs::read_to_string(assets.join("programs/door_pose.json")).unwrap(),
    )
    .unwrap();
    let program = Program::load(&assets.join("programs/door_spray.toml")).unwrap();
    let part = ("door".to_string(), *pose.iso());
    let (scene, arm, tcp) = cell_scene(
        &cell,
        &CellSceneOptions {
            tool: Some("spray_gun".into()),
            part: Some(part.clone()),
            acm_samples: 2000,
            seed: 1,
            part_state: None,
        },
    )
    .unwrap();
    let options = CheckOptions {
        timing: Some((
            JointLimits {
                vmax: vec![std::f64::consts::PI; 6],
                amax: vec![2.5; 6],
            },
            TimingOptions::default(),
        )),
        ..Default::default()
    };
    let r = check_program(
        &program,
        &scene,
        &arm,
        &tcp,
        Some((&part.0, &part.1)),
        &options,
    )
    .unwrap();
    assert!(r.pass, "{}", r.text());
    // Spray on after the approach, off at the end of the raster, in that order, in the path.
    let io: Vec<_> = r
        .events
        .iter()
        .filter_map(|e| match e.kind {
            EventKind::SetDigitalOut { pin, value } => Some((pin, value, e.time)),
            _ => None,
        })
        .collect();
    assert_eq!(io.len(), 2, "{:?}", r.events);
    assert_eq!((io[0].0, io[0].1, io[1].0, io[1].1), (0, true, 0, false));
    let duration = r.duration.unwrap();
    assert!(
        io[0].2 > 0.0 && io[0].2 < io[1].2 && io[1].2 <= duration,
        "{io:?} {duration}"
    );
}
