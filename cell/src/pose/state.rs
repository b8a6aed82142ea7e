//! Which state a part is in: its pose is found on the base (the mesh every state shares), then
//! each component that some states have and others lack is judged from the evidence at that
//! pose, and the state is the one whose components agree with every judgement.
//!
//! Only a component's *discriminative* surface counts: its samples farther than
//! [`SEPARATION`] from the base and from every other component, so that a bracket's foot lying
//! on the part's face (where the face itself would be measured without the bracket) says
//! nothing. Of those samples, the ones predicted visible at the pose are
//! - explained by the scene: evidence the component is fitted;
//! - in measured free space (the sensor saw past where the component would be): evidence it is
//!   absent;
//! - occluded (something is in front) or unmeasured: no evidence either way.
//!
//! A component with too little evidence, or evidence both ways, is undecided; when states
//! differ by an undecided component the answer is "ambiguous", naming it and why, never a guess.

use super::icp::Model;
use super::io;
use super::localize::PreparedScene;
use super::sample::sample_surface_spacing;
use super::verify::{score_with_depth, tally, Tally, Thresholds};
use crate::pose::kdtree::KdTree3;
use cell_types::cell::Part as PartDescription;
use cell_types::PointCloud;
use nalgebra::Isometry3;
use serde::Serialize;

/// A component sample within this distance (m) of the base or another component is not
/// discriminative (it lies where other surface is measured anyway). At least three model
/// spacings, and more than the free-space tolerance, so a sample counted as free space is
/// clearly off every surface the component could be confused with.
pub const SEPARATION: f64 = 0.005;

/// Fewest samples with evidence (explained or in free space) to decide a component.
pub const MIN_EVIDENCE: usize = 20;

/// Share of the evidence one way needed to decide a component.
pub const AGREEMENT: f64 = 0.75;

/// The states of a part and the models to judge them.
pub struct StateModel {
    components: Vec<ComponentModel>,
    states: Vec<StateDef>,
    /// The separation used (m): [`SEPARATION`], or three model spacings when larger.
    separation: f64,
}

struct ComponentModel {
    name: String,
    /// The discriminative samples (frame `part`); `None` when nothing of the component is
    /// apart from the rest of the part.
    discriminative: Option<Model>,
}

struct StateDef {
    name: String,
    /// Indices into `components`.
    components: Vec<usize>,
    /// Base and fitted components (frame `part`), for the state's fitness.
    model: Model,
}

/// Whether a component is there.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "verdict", rename_all = "snake_case")]
pub enum Presence {
    Present,
    Absent,
    Undecided { why: String },
}

/// The evidence for and against one component.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ComponentEvidence {
    pub component: String,
    #[serde(flatten)]
    pub presence: Presence,
    /// Counts over its discriminative samples predicted visible.
    pub tally: Tally,
}

/// One candidate state scored at the pose.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StateScore {
    pub state: String,
    /// Of the state's whole model (base and its components).
    pub fitness: f64,
    pub rmse_m: f64,
    pub free_space: f64,
    /// Whether its components agree with every decided component.
    pub consistent: bool,
}

/// The decision.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum StateVerdict {
    /// `confidence`: the weakest share of agreeing evidence over the decided components that
    /// tell this state from the others.
    Found { state: String, confidence: f64 },
    /// More than one state agrees with the evidence.
    Ambiguous {
        candidates: Vec<String>,
        reason: String,
    },
    /// No declared state agrees with the evidence.
    Unrecognised { reason: String },
}

/// What [`StateModel::assess`] found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StateReport {
    #[serde(flatten)]
    pub verdict: StateVerdict,
    pub components: Vec<ComponentEvidence>,
    pub states: Vec<StateScore>,
}

impl StateReport {
    /// The state found, if one was.
    pub fn state(&self) -> Option<&str> {
        match &self.verdict {
            StateVerdict::Found { state, .. } => Some(state),
            _ => None,
        }
    }
}

/// Sample points and their normals (frame `part`).
type Samples = (Vec<[f32; 3]>, Vec<[f32; 3]>);

fn sample(mesh: &super::mesh::Mesh, spacing: f64, what: &str) -> Result<Samples, String> {
    let c = sample_surface_spacing(mesh, spacing, 400_000, 7, "part")
        .map_err(|e| format!("{what}: {e}"))?;
    let normals = c.normals.ok_or_else(|| format!("{what}: no normals"))?;
    Ok((c.points, normals))
}

fn model_of(points: Vec<[f32; 3]>, normals: Vec<[f32; 3]>, what: &str) -> Result<Model, String> {
    let mut cloud = PointCloud::unordered(points, "part");
    cloud.normals = Some(normals);
    Model::from_cloud(&cloud).map_err(|e| format!("{what}: {e}"))
}

impl StateModel {
    /// From a part of the cell description whose base mesh is already sampled as `base` (the
    /// localization model, frame `part`); its components are read from their paths and sampled
    /// at `spacing` (m), the base's. `None` for a part without states.
    pub fn from_description(
        part: &PartDescription,
        base: &Model,
        spacing: f64,
    ) -> Result<Option<StateModel>, String> {
        if part.states.is_empty() {
            return Ok(None);
        }
        let base: Samples = (base.points.clone(), base.normals.clone());
        let mut samples = Vec::with_capacity(part.components.len());
        for c in &part.components {
            let mesh = io::read_mesh(&c.mesh, 1.0)
                .map_err(|e| format!("{}: {e}", c.mesh.display()))?
                .transformed(c.pose.iso());
            samples.push(sample(
                &mesh,
                spacing,
                &format!("{}/{}", part.name, c.name),
            )?);
        }
        let separation = SEPARATION.max(3.0 * spacing);
        let mut components = Vec::with_capacity(samples.len());
        for (i, c) in part.components.iter().enumerate() {
            let others: Vec<[f32; 3]> = base
                .0
                .iter()
                .chain(
                    samples
                        .iter()
                        .enumerate()
                        .filter(|(j, _)| *j != i)
                        .flat_map(|(_, s)| s.0.iter()),
                )
                .copied()
                .collect();
            let tree = KdTree3::new(&others);
            let d2 = (separation * separation) as f32;
            let (pts, nrm): (Vec<_>, Vec<_>) = samples[i]
                .0
                .iter()
                .zip(&samples[i].1)
                .filter(|(p, _)| tree.nearest_within(p, d2).is_none())
                .map(|(p, n)| (*p, *n))
                .unzip();
            let name = format!("{}/{}", part.name, c.name);
            components.push(ComponentModel {
                name: c.name.clone(),
                discriminative: if pts.is_empty() {
                    None
                } else {
                    Some(model_of(pts, nrm, &name)?)
                },
            });
        }
        let mut states = Vec::with_capacity(part.states.len());
        for s in &part.states {
            let idx: Vec<usize> = s
                .components
                .iter()
                .map(|n| {
                    part.components
                        .iter()
                        .position(|c| &c.name == n)
                        .ok_or_else(|| format!("state `{}`: no component `{n}`", s.name))
                })
                .collect::<Result<_, _>>()?;
            let (mut pts, mut nrm) = base.clone();
            for &i in &idx {
                pts.extend_from_slice(&samples[i].0);
                nrm.extend_from_slice(&samples[i].1);
            }
            states.push(StateDef {
                name: s.name.clone(),
                model: model_of(pts, nrm, &format!("{} state {}", part.name, s.name))?,
                components: idx,
            });
        }
        Ok(Some(StateModel {
            components,
            states,
            separation,
        }))
    }

    /// Judge every component and state with the part at `t_scene_part` in `scene`.
    pub fn assess(
        &self,
        scene: &PreparedScene,
        t_scene_part: &Isometry3<f64>,
        th: &Thresholds,
    ) -> StateReport {
        let view = Some(&scene.view);
        let depth = Some(&scene.depth);
        let components: Vec<ComponentEvidence> = self
            .components
            .iter()
            .map(|c| {
                let Some(model) = &c.discriminative else {
                    return ComponentEvidence {
                        component: c.name.clone(),
                        presence: Presence::Undecided {
                            why: format!(
                                "none of its surface is more than {:.1} mm from the rest of the part",
                                self.separation * 1e3
                            ),
                        },
                        tally: Tally::default(),
                    };
                };
                let t = tally(model, &scene.target, t_scene_part, th, view, depth);
                ComponentEvidence {
                    component: c.name.clone(),
                    presence: judge(&t),
                    tally: t,
                }
            })
            .collect();
        let agrees = |s: &StateDef| {
            components.iter().enumerate().all(|(i, e)| {
                let fitted = s.components.contains(&i);
                match e.presence {
                    Presence::Present => fitted,
                    Presence::Absent => !fitted,
                    Presence::Undecided { .. } => true,
                }
            })
        };
        let states: Vec<StateScore> = self
            .states
            .iter()
            .map(|s| {
                let sc = score_with_depth(&s.model, &scene.target, t_scene_part, th, view, depth);
                StateScore {
                    state: s.name.clone(),
                    fitness: sc.fitness,
                    rmse_m: sc.rmse,
                    free_space: sc.free_space,
                    consistent: agrees(s),
                }
            })
            .collect();
        let candidates: Vec<&StateDef> = self.states.iter().filter(|s| agrees(s)).collect();
        let verdict = match candidates.as_slice() {
            [one] => {
                // The decided components that tell `one` from some other state, and how
                // clearly (an undecided one did not decide anything: the others excluded
                // every other state).
                let confidence = components
                    .iter()
                    .enumerate()
                    .filter(|(_, e)| !matches!(e.presence, Presence::Undecided { .. }))
                    .filter(|(i, _)| {
                        let fitted = one.components.contains(i);
                        self.states
                            .iter()
                            .any(|s| s.components.contains(i) != fitted)
                    })
                    .map(|(_, e)| share(&e.tally))
                    .fold(1.0f64, f64::min);
                StateVerdict::Found {
                    state: one.name.clone(),
                    confidence,
                }
            }
            [] => StateVerdict::Unrecognised {
                reason: format!(
                    "no declared state has {} (states: {})",
                    describe(&components),
                    self.states
                        .iter()
                        .map(|s| s.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            },
            many => {
                let names: Vec<String> = many.iter().map(|s| s.name.clone()).collect();
                let splitting: Vec<String> = components
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| {
                        let first = many[0].components.contains(i);
                        many.iter().any(|s| s.components.contains(i) != first)
                    })
                    .filter_map(|(_, e)| match &e.presence {
                        Presence::Undecided { why } => Some(format!(
                            "component `{}` could not be decided: {why}",
                            e.component
                        )),
                        _ => None,
                    })
                    .collect();
                StateVerdict::Ambiguous {
                    reason: format!(
                        "states {} all agree with the evidence; {}",
                        names.join(", "),
                        splitting.join("; ")
                    ),
                    candidates: names,
                }
            }
        };
        StateReport {
            verdict,
            components,
            states,
        }
    }
}

/// The share of a component's evidence that points the way it was decided (the larger share).
fn share(t: &Tally) -> f64 {
    let n = t.explained + t.in_free_space;
    if n == 0 {
        0.0
    } else {
        t.explained.max(t.in_free_space) as f64 / n as f64
    }
}

fn judge(t: &Tally) -> Presence {
    let n = t.explained + t.in_free_space;
    if n < MIN_EVIDENCE {
        return Presence::Undecided {
            why: format!(
                "hidden: {n} of its {} visible samples gave evidence ({} occluded, {} not measured; at least {MIN_EVIDENCE} needed)",
                t.visible, t.occluded, t.unmeasured
            ),
        };
    }
    let present = t.explained as f64 / n as f64;
    if present >= AGREEMENT {
        Presence::Present
    } else if 1.0 - present >= AGREEMENT {
        Presence::Absent
    } else {
        Presence::Undecided {
            why: format!(
                "conflicting: {} samples measured where it would be, {} where the sensor saw empty space",
                t.explained, t.in_free_space
            ),
        }
    }
}

/// "component `a` fitted, component `b` missing" over the decided components.
fn describe(components: &[ComponentEvidence]) -> String {
    let parts: Vec<String> = components
        .iter()
        .filter_map(|e| match e.presence {
            Presence::Present => Some(format!("`{}` fitted", e.component)),
            Presence::Absent => Some(format!("`{}` missing", e.component)),
            Presence::Undecided { .. } => None,
        })
        .collect();
    if parts.is_empty() {
        "no decided component".into()
    } else {
        parts.join(" and ")
    }
}
