//! The demo box as the demo captures it, for the tests and the benchmark of part states: the
//! capture view `cell demo --seed 3` plans for the box (the same at every seed: it is planned
//! from the nominal placement) and the work volume around the box's whole `[sim]` spread.
#![allow(dead_code)] // each includer uses its own share

use cell_types::cell::CellDescription;
use sim::world::World;

/// The joints `cell demo --seed 3` captures the box from (its capture-view planner's choice).
pub const CAPTURE_Q: [f64; 6] = [
    -2.7634316972904722,
    -2.543298877562459,
    0.3643052119613168,
    -2.3706689093225792,
    1.5425578862911005,
    -2.763054531408242,
];

/// The demo's work volume of the box (`base_link` min and max corners).
pub const CROP: ([f64; 3], [f64; 3]) = (
    [0.47383157713493557, -0.090575337902325, -0.046],
    [0.980259014117685, 0.3793028635004542, 0.18000000298023225],
);

/// [`CROP`] as a job request gives it: `[xmin, ymin, zmin, xmax, ymax, zmax]`.
pub fn crop6() -> [f64; 6] {
    let (lo, hi) = CROP;
    [lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]]
}

/// `cell` with the box spawned in `state`.
pub fn with_box_in(cell: &CellDescription, state: &str) -> CellDescription {
    let mut cell = cell.clone();
    for p in &mut cell
        .sim
        .as_mut()
        .expect("the demo cell has [sim]")
        .part_placement
    {
        if p.part == "box" {
            p.state = Some(state.into());
        }
    }
    cell
}

/// The simulated world of `cell` at `seed` with the box in `state` and the arm at
/// [`CAPTURE_Q`].
pub fn world_with_box_in(cell: &CellDescription, state: &str, seed: u64) -> World {
    let mut w = World::new(&with_box_in(cell, state), Some(seed)).unwrap();
    w.set_joint_targets(&CAPTURE_Q).unwrap();
    w.step(0.0);
    w
}
