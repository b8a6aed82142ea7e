//! The cell description, `cell.toml` (DESIGN §4), and its loader.
//!
//! Every pose in the file is given in the robot's `base_link` frame unless its field says
//! otherwise (`tcp` is `T_flange_tcp`, a flange-mounted sensor's `pose` is `T_flange_camera`).
//! Paths are relative to the file and are resolved when it is loaded. Unknown keys are errors,
//! and every error names the file, the line and column, and the field:
//! `cell.toml:12:9: obstacles[1].box: expected 3 numbers, got 2`.

use crate::{Intrinsics, Pose};
use serde::{Deserialize, Deserializer};
use std::collections::HashSet;
use std::fmt;
use std::path::{Path, PathBuf};

/// A located error in a cell description.
#[derive(Debug, Clone, PartialEq)]
pub struct DescriptionError {
    pub file: PathBuf,
    /// 1-based line and column of the offending value, where it could be located.
    pub location: Option<(usize, usize)>,
    /// Dotted path of the field, e.g. `obstacles[1].box`; empty for the document itself.
    pub field: String,
    pub message: String,
}

impl fmt::Display for DescriptionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some((line, col)) = self.location {
            write!(f, ":{line}:{col}")?;
        }
        if !self.field.is_empty() {
            write!(f, ": {}", self.field)?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for DescriptionError {}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellDescription {
    /// The file this description was read from.
    #[serde(skip)]
    pub path: PathBuf,
    pub robot: RobotSection,
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    #[serde(default)]
    pub tools: Vec<Tool>,
    #[serde(default)]
    pub sensors: Vec<Sensor>,
    #[serde(default)]
    pub calibration_target: Option<CalibrationTarget>,
    #[serde(default)]
    pub parts: Vec<Part>,
    #[serde(default)]
    pub programs: Vec<ProgramRef>,
    #[serde(default)]
    pub peripherals: Vec<Peripheral>,
    #[serde(default)]
    pub sim: Option<SimSection>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    pub urdf: PathBuf,
    /// Frame every pose of the file is given in.
    pub base_link: String,
    pub flange_link: String,
    /// Analytic IK family (`ur5e`, …); numeric IK otherwise.
    #[serde(default)]
    pub kinematics: Option<String>,
    /// Folder that `package://NAME/…` mesh paths of the URDF resolve against.
    #[serde(default)]
    pub package_root: Option<PathBuf>,
    /// Optional SRDF whose `disable_collisions` entries extend the allowed-collision matrix.
    #[serde(default)]
    pub srdf: Option<PathBuf>,
    #[serde(default)]
    pub controller: Option<ControllerSection>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSection {
    pub host: String,
    #[serde(default = "default_dashboard_port")]
    pub dashboard_port: u16,
    #[serde(default = "default_script_port")]
    pub script_port: u16,
    #[serde(default = "default_rtde_port")]
    pub rtde_port: u16,
}

fn default_dashboard_port() -> u16 {
    29999
}
fn default_script_port() -> u16 {
    30002
}
fn default_rtde_port() -> u16 {
    30004
}

/// A primitive or mesh shape. Box sizes are full side lengths; cylinders run along their z axis.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Box { size: [f64; 3] },
    Sphere { radius: f64 },
    Cylinder { radius: f64, length: f64 },
    Mesh { path: PathBuf, scale: [f64; 3] },
}

/// A fixed obstacle of the cell; `pose` is `T_baselink_obstacle`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(try_from = "ObstacleIn")]
pub struct Obstacle {
    pub name: String,
    pub shape: Shape,
    pub pose: Pose,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CylinderIn {
    #[serde(deserialize_with = "positive")]
    pub radius: f64,
    #[serde(deserialize_with = "positive")]
    pub length: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ObstacleIn {
    name: String,
    #[serde(default, rename = "box", deserialize_with = "opt_positive3")]
    box_: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "opt_positive")]
    sphere: Option<f64>,
    #[serde(default)]
    cylinder: Option<CylinderIn>,
    #[serde(default)]
    mesh: Option<PathBuf>,
    #[serde(default, deserialize_with = "opt_positive3")]
    scale: Option<[f64; 3]>,
    #[serde(default)]
    pose: Pose,
}

impl TryFrom<ObstacleIn> for Obstacle {
    type Error = String;
    fn try_from(o: ObstacleIn) -> Result<Self, String> {
        let given = [
            o.box_.is_some(),
            o.sphere.is_some(),
            o.cylinder.is_some(),
            o.mesh.is_some(),
        ];
        if given.iter().filter(|g| **g).count() != 1 {
            return Err(format!(
                "obstacle `{}`: give exactly one of `box`, `sphere`, `cylinder` or `mesh`",
                o.name
            ));
        }
        if o.scale.is_some() && o.mesh.is_none() {
            return Err(format!(
                "obstacle `{}`: `scale` applies to `mesh` only",
                o.name
            ));
        }
        let shape = if let Some(size) = o.box_ {
            Shape::Box { size }
        } else if let Some(radius) = o.sphere {
            Shape::Sphere { radius }
        } else if let Some(c) = o.cylinder {
            Shape::Cylinder {
                radius: c.radius,
                length: c.length,
            }
        } else {
            Shape::Mesh {
                path: o.mesh.unwrap_or_default(),
                scale: o.scale.unwrap_or([1.0; 3]),
            }
        };
        Ok(Obstacle {
            name: o.name,
            shape,
            pose: o.pose,
        })
    }
}

/// A tool on the flange: `tcp` is `T_flange_tcp`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tool {
    pub name: String,
    pub tcp: Pose,
    #[serde(default)]
    pub mesh: Option<PathBuf>,
    /// Primitive collision shapes of the tool, in the flange frame, when no mesh is given.
    #[serde(default)]
    pub shapes: Vec<ToolShape>,
}

/// A primitive shape attached to the flange (`pose` is `T_flange_shape`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(try_from = "ObstacleIn")]
pub struct ToolShape {
    pub name: String,
    pub shape: Shape,
    pub pose: Pose,
}

impl TryFrom<ObstacleIn> for ToolShape {
    type Error = String;
    fn try_from(o: ObstacleIn) -> Result<Self, String> {
        let Obstacle { name, shape, pose } = Obstacle::try_from(o)?;
        Ok(ToolShape { name, shape, pose })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorKind {
    StructuredLight,
    Realsense,
    Replay,
    Sim,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mount {
    /// Eye-in-hand: the sensor rides on the flange.
    Flange,
    /// Eye-to-hand: the sensor is fixed in the cell.
    World,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    pub name: String,
    pub kind: SensorKind,
    pub mount: Mount,
    /// Nominal mounting pose: `T_flange_camera` (flange mount) or `T_base_camera` (world mount).
    /// The calibration file, once written, supersedes it.
    #[serde(default)]
    pub pose: Option<Pose>,
    /// Written by `cell calibrate`.
    #[serde(default)]
    pub calibration: Option<PathBuf>,
    #[serde(default)]
    pub intrinsics: Option<Intrinsics>,
    /// Intrinsics JSON file, as an alternative to inline `intrinsics`.
    #[serde(default)]
    pub intrinsics_file: Option<PathBuf>,
    /// Device serial number of a real sensor.
    #[serde(default)]
    pub serial: Option<String>,
    /// Folder or file of recorded captures (kind = replay).
    #[serde(default)]
    pub source: Option<PathBuf>,
    /// Backend-specific settings, passed through to the driver.
    #[serde(default)]
    pub settings: Option<toml::Table>,
    /// Collision box of the sensor housing: full side lengths (m), centred on the sensor
    /// frame (`pose`). A flange-mounted sensor with one is checked against the cell when
    /// programs are validated.
    #[serde(default)]
    pub collision_box: Option<[f64; 3]>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationTarget {
    pub board: Board,
    /// Where the board is (`T_base_target` for a fixed board): the simulated cell places it
    /// there; the calibration routine plans its views around it.
    #[serde(default)]
    pub pose: Option<Pose>,
}

/// A checkerboard: `cols` × `rows` inner corners, `square` metres apart (DESIGN §5).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Board {
    #[serde(deserialize_with = "at_least_two")]
    pub cols: u32,
    #[serde(deserialize_with = "at_least_two")]
    pub rows: u32,
    #[serde(deserialize_with = "positive")]
    pub square: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Part {
    pub name: String,
    pub mesh: PathBuf,
    #[serde(default = "default_symmetry")]
    pub symmetry: String,
    #[serde(default)]
    pub estimator: Option<PathBuf>,
    #[serde(default)]
    pub icp_layers: Vec<IcpLayer>,
    /// Components that are fitted in some states and not in others (`mesh` is the base, in
    /// every state).
    #[serde(default)]
    pub components: Vec<Component>,
    /// The states the part arrives in; none: the part has one state, its `mesh`.
    #[serde(default)]
    pub states: Vec<PartState>,
    /// Which state can follow which (`[from, to]`: a component added or removed).
    #[serde(default)]
    pub transitions: Vec<[String; 2]>,
}

/// A component of a part: its own mesh at `pose`, `T_part_component` (the part's frame is the
/// base mesh's, shared by every state).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Component {
    pub name: String,
    pub mesh: PathBuf,
    pub pose: Pose,
}

/// One state of a part: the base mesh with these components fitted.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartState {
    pub name: String,
    #[serde(default)]
    pub components: Vec<String>,
}

impl Part {
    /// The state named `name`.
    pub fn state(&self, name: &str) -> Option<&PartState> {
        self.states.iter().find(|s| s.name == name)
    }

    /// The state named `name`, or why there is none: "part `box` has no such state `x`
    /// (states: bare, bracket, complete)".
    pub fn require_state(&self, name: &str) -> Result<&PartState, String> {
        self.state(name).ok_or_else(|| {
            let known: Vec<&str> = self.states.iter().map(|s| s.name.as_str()).collect();
            format!(
                "part `{}` has no such state `{name}` (states: {})",
                self.name,
                if known.is_empty() {
                    "none".to_string()
                } else {
                    known.join(", ")
                }
            )
        })
    }

    /// The component named `name`.
    pub fn component(&self, name: &str) -> Option<&Component> {
        self.components.iter().find(|c| c.name == name)
    }

    /// Whether the state graph lets `to` follow `from` (the same state always may).
    pub fn may_follow(&self, from: &str, to: &str) -> bool {
        from == to || self.transitions.iter().any(|[a, b]| a == from && b == to)
    }
}

fn default_symmetry() -> String {
    "none".into()
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IcpLayer {
    #[serde(deserialize_with = "positive")]
    pub max_distance: f64,
    #[serde(default)]
    pub iterations: Option<u32>,
    /// `point_to_point`, `point_to_plane` or `generalized`.
    #[serde(default)]
    pub method: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProgramRef {
    pub name: String,
    pub file: PathBuf,
    #[serde(default)]
    pub part: Option<String>,
    #[serde(default)]
    pub tool: Option<String>,
    /// The states of `part` the program is valid for; empty: every state.
    #[serde(default)]
    pub states: Vec<String>,
}

impl ProgramRef {
    /// Whether the program may run on its part in state `state`.
    pub fn valid_for(&self, state: &str) -> bool {
        self.states.is_empty() || self.states.iter().any(|s| s == state)
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Peripheral {
    pub name: String,
    /// `modbus_rtu`.
    pub kind: String,
    pub port: String,
    #[serde(default = "default_baud")]
    pub baud: u32,
    #[serde(default = "default_unit")]
    pub unit: u8,
}

fn default_baud() -> u32 {
    115200
}
fn default_unit() -> u8 {
    1
}

/// Read only by the simulated cell: where things really are.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    #[serde(default)]
    pub seed: u64,
    /// One placement or a list of them.
    #[serde(default, deserialize_with = "one_or_many")]
    pub part_placement: Vec<PartPlacement>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartPlacement {
    pub part: String,
    /// Nominal `T_baselink_part`.
    pub around: Pose,
    #[serde(default)]
    pub spread: Spread,
    /// The state the part is spawned in (one of its `states`); none: its first state.
    #[serde(default)]
    pub state: Option<String>,
}

/// Uniform random offset around the nominal placement: ± translation (m) and ± yaw (rad) about z.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spread {
    #[serde(default, deserialize_with = "non_negative3")]
    pub translation: [f64; 3],
    #[serde(default)]
    pub yaw: f64,
}

fn one_or_many<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<PartPlacement>, D::Error> {
    // A visitor rather than an untagged enum, so that the inner error (and its field) survives.
    struct OneOrMany;
    impl<'de> serde::de::Visitor<'de> for OneOrMany {
        type Value = Vec<PartPlacement>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a placement table or a list of them")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
            let one =
                PartPlacement::deserialize(serde::de::value::MapAccessDeserializer::new(map))?;
            Ok(vec![one])
        }
        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, seq: A) -> Result<Self::Value, A::Error> {
            Vec::<PartPlacement>::deserialize(serde::de::value::SeqAccessDeserializer::new(seq))
        }
    }
    d.deserialize_any(OneOrMany)
}

fn finite_value<E: serde::de::Error>(v: f64) -> Result<f64, E> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(E::custom(format!("expected a finite number, got {v}")))
    }
}

fn positive<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    let v = finite_value(f64::deserialize(d)?)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(serde::de::Error::custom(format!(
            "expected a positive number, got {v}"
        )))
    }
}

fn opt_positive<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    positive(d).map(Some)
}

fn three<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    let v = Vec::<f64>::deserialize(d)?;
    let a: [f64; 3] = v
        .as_slice()
        .try_into()
        .map_err(|_| serde::de::Error::custom(format!("expected 3 numbers, got {}", v.len())))?;
    for x in a {
        finite_value::<D::Error>(x)?;
    }
    Ok(a)
}

fn opt_positive3<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[f64; 3]>, D::Error> {
    let a = three(d)?;
    if a.iter().any(|&x| x <= 0.0) {
        return Err(serde::de::Error::custom(format!(
            "expected 3 positive numbers, got {a:?}"
        )));
    }
    Ok(Some(a))
}

fn non_negative3<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    let a = three(d)?;
    if a.iter().any(|&x| x < 0.0) {
        return Err(serde::de::Error::custom(format!(
            "expected 3 numbers ≥ 0, got {a:?}"
        )));
    }
    Ok(a)
}

fn at_least_two<'de, D: Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    let v = u32::deserialize(d)?;
    if v >= 2 {
        Ok(v)
    } else {
        Err(serde::de::Error::custom(format!(
            "expected at least 2 inner corners, got {v}"
        )))
    }
}

impl CellDescription {
    /// Read, parse, resolve paths and check a cell description.
    pub fn load(path: &Path) -> Result<CellDescription, DescriptionError> {
        let text = std::fs::read_to_string(path).map_err(|e| DescriptionError {
            file: path.to_path_buf(),
            location: None,
            field: String::new(),
            message: format!("cannot read: {e}"),
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parse a description held in memory; `path` names it in errors and anchors relative paths.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<CellDescription, DescriptionError> {
        let doc = Located { text, file: path };
        let de = toml::Deserializer::parse(text).map_err(|e| doc.toml_error("", &e))?;
        let mut cell: CellDescription = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            let field = if field == "." { String::new() } else { field };
            doc.toml_error(&field, e.inner())
        })?;
        cell.path = path.to_path_buf();
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        cell.resolve_paths(&dir);
        cell.check(&doc)?;
        Ok(cell)
    }

    fn resolve_paths(&mut self, dir: &Path) {
        let join = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        };
        join(&mut self.robot.urdf);
        self.robot.package_root.as_mut().map(join);
        self.robot.srdf.as_mut().map(join);
        for o in &mut self.obstacles {
            if let Shape::Mesh { path, .. } = &mut o.shape {
                join(path);
            }
        }
        for t in &mut self.tools {
            t.mesh.as_mut().map(join);
        }
        for s in &mut self.sensors {
            s.calibration.as_mut().map(join);
            s.intrinsics_file.as_mut().map(join);
            s.source.as_mut().map(join);
        }
        for p in &mut self.parts {
            join(&mut p.mesh);
            p.estimator.as_mut().map(join);
            for c in &mut p.components {
                join(&mut c.mesh);
            }
        }
        for p in &mut self.programs {
            join(&mut p.file);
        }
    }

    /// Checks that need the whole document: files exist, names are unique, references resolve.
    fn check(&self, doc: &Located) -> Result<(), DescriptionError> {
        let must_exist = |field: String, p: &Path| -> Result<(), DescriptionError> {
            if p.is_file() {
                Ok(())
            } else {
                Err(doc.error(&field, format!("file not found: {}", p.display())))
            }
        };
        must_exist("robot.urdf".into(), &self.robot.urdf)?;
        if let Some(srdf) = &self.robot.srdf {
            must_exist("robot.srdf".into(), srdf)?;
        }
        unique(
            doc,
            "obstacles",
            self.obstacles.iter().map(|o| o.name.as_str()),
        )?;
        unique(doc, "tools", self.tools.iter().map(|t| t.name.as_str()))?;
        unique(doc, "sensors", self.sensors.iter().map(|s| s.name.as_str()))?;
        unique(doc, "parts", self.parts.iter().map(|p| p.name.as_str()))?;
        unique(
            doc,
            "programs",
            self.programs.iter().map(|p| p.name.as_str()),
        )?;
        unique(
            doc,
            "peripherals",
            self.peripherals.iter().map(|p| p.name.as_str()),
        )?;
        for (i, o) in self.obstacles.iter().enumerate() {
            if let Shape::Mesh { path, .. } = &o.shape {
                must_exist(format!("obstacles[{i}].mesh"), path)?;
            }
        }
        for (i, t) in self.tools.iter().enumerate() {
            if let Some(m) = &t.mesh {
                must_exist(format!("tools[{i}].mesh"), m)?;
            }
        }
        for (i, s) in self.sensors.iter().enumerate() {
            if let Some(f) = &s.intrinsics_file {
                must_exist(format!("sensors[{i}].intrinsics_file"), f)?;
            }
            if let Some(b) = s.collision_box {
                if b.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                    return Err(doc.error(
                        &format!("sensors[{i}].collision_box"),
                        format!("side lengths must be finite and > 0, got {b:?}"),
                    ));
                }
            }
            if s.intrinsics.is_some() && s.intrinsics_file.is_some() {
                return Err(doc.error(
                    &format!("sensors[{i}]"),
                    "give `intrinsics` or `intrinsics_file`, not both".into(),
                ));
            }
        }
        for (i, p) in self.parts.iter().enumerate() {
            must_exist(format!("parts[{i}].mesh"), &p.mesh)?;
            if let Some(e) = &p.estimator {
                must_exist(format!("parts[{i}].estimator"), e)?;
            }
            check_states(doc, i, p, &must_exist)?;
            for (j, l) in p.icp_layers.iter().enumerate().skip(1) {
                if l.max_distance > p.icp_layers[j - 1].max_distance {
                    return Err(doc.error(
                        &format!("parts[{i}].icp_layers[{j}].max_distance"),
                        format!(
                            "layers must not grow: {} m after {} m",
                            l.max_distance,
                            p.icp_layers[j - 1].max_distance
                        ),
                    ));
                }
            }
        }
        let part_names: Vec<&str> = self.parts.iter().map(|p| p.name.as_str()).collect();
        let tool_names: Vec<&str> = self.tools.iter().map(|t| t.name.as_str()).collect();
        for (i, p) in self.programs.iter().enumerate() {
            must_exist(format!("programs[{i}].file"), &p.file)?;
            if let Some(part) = &p.part {
                known(
                    doc,
                    &format!("programs[{i}].part"),
                    "part",
                    part,
                    &part_names,
                )?;
            }
            if let Some(tool) = &p.tool {
                known(
                    doc,
                    &format!("programs[{i}].tool"),
                    "tool",
                    tool,
                    &tool_names,
                )?;
            }
            if !p.states.is_empty() {
                let field = format!("programs[{i}].states");
                let part = p
                    .part
                    .as_deref()
                    .and_then(|n| self.part(n))
                    .ok_or_else(|| doc.error(&field, "states need the program's `part`".into()))?;
                for (j, s) in p.states.iter().enumerate() {
                    known_state(doc, &field, &format!("{field}[{j}]"), part, s)?;
                }
            }
        }
        if let Some(sim) = &self.sim {
            for (i, p) in sim.part_placement.iter().enumerate() {
                let field = if sim.part_placement.len() == 1 {
                    "sim.part_placement.part".to_string()
                } else {
                    format!("sim.part_placement[{i}].part")
                };
                known(doc, &field, "part", &p.part, &part_names)?;
                if let (Some(state), Some(part)) = (&p.state, self.part(&p.part)) {
                    let field = format!("{}.state", field.strip_suffix(".part").unwrap_or(&field));
                    known_state(doc, &field, &field, part, state)?;
                }
            }
        }
        Ok(())
    }

    pub fn tool(&self, name: &str) -> Option<&Tool> {
        self.tools.iter().find(|t| t.name == name)
    }

    pub fn part(&self, name: &str) -> Option<&Part> {
        self.parts.iter().find(|p| p.name == name)
    }

    pub fn sensor(&self, name: &str) -> Option<&Sensor> {
        self.sensors.iter().find(|s| s.name == name)
    }

    pub fn program(&self, name: &str) -> Option<&ProgramRef> {
        self.programs.iter().find(|p| p.name == name)
    }
}

/// `state` must be a state of `part`: `field` names the list (or value) that refers to states,
/// `item` the entry itself.
fn known_state(
    doc: &Located,
    field: &str,
    item: &str,
    part: &Part,
    state: &str,
) -> Result<(), DescriptionError> {
    if part.states.is_empty() {
        return Err(doc.error(field, format!("part `{}` declares no states", part.name)));
    }
    let names: Vec<&str> = part.states.iter().map(|s| s.name.as_str()).collect();
    known(doc, item, "state", state, &names)
}

/// The components, states and state graph of part `i`: names unique and known, every component
/// mesh present, no two states with the same components, and every transition adding or
/// removing components.
fn check_states(
    doc: &Located,
    i: usize,
    p: &Part,
    must_exist: &dyn Fn(String, &Path) -> Result<(), DescriptionError>,
) -> Result<(), DescriptionError> {
    unique(
        doc,
        &format!("parts[{i}].components"),
        p.components.iter().map(|c| c.name.as_str()),
    )?;
    for (j, c) in p.components.iter().enumerate() {
        must_exist(format!("parts[{i}].components[{j}].mesh"), &c.mesh)?;
    }
    if p.states.is_empty() {
        if !p.components.is_empty() {
            return Err(doc.error(
                &format!("parts[{i}].states"),
                "a part with components needs the states they make".into(),
            ));
        }
        if !p.transitions.is_empty() {
            return Err(doc.error(
                &format!("parts[{i}].transitions"),
                "transitions need states".into(),
            ));
        }
        return Ok(());
    }
    unique(
        doc,
        &format!("parts[{i}].states"),
        p.states.iter().map(|s| s.name.as_str()),
    )?;
    let component_names: Vec<&str> = p.components.iter().map(|c| c.name.as_str()).collect();
    let mut sets: Vec<Vec<&str>> = Vec::new();
    for (j, s) in p.states.iter().enumerate() {
        let mut set: Vec<&str> = Vec::new();
        for (k, c) in s.components.iter().enumerate() {
            let field = format!("parts[{i}].states[{j}].components[{k}]");
            known(doc, &field, "component", c, &component_names)?;
            if set.contains(&c.as_str()) {
                return Err(doc.error(&field, format!("component `{c}` listed twice")));
            }
            set.push(c);
        }
        set.sort_unstable();
        if let Some(k) = sets.iter().position(|o| *o == set) {
            return Err(doc.error(
                &format!("parts[{i}].states[{j}].components"),
                format!(
                    "state `{}` has the same components as state `{}`: no evidence could tell them apart",
                    s.name, p.states[k].name
                ),
            ));
        }
        sets.push(set);
    }
    let state_names: Vec<&str> = p.states.iter().map(|s| s.name.as_str()).collect();
    for (j, [from, to]) in p.transitions.iter().enumerate() {
        let field = format!("parts[{i}].transitions[{j}]");
        known(doc, &field, "state", from, &state_names)?;
        known(doc, &field, "state", to, &state_names)?;
        if from == to {
            return Err(doc.error(&field, format!("`{from}` to itself is not a transition")));
        }
    }
    Ok(())
}

fn unique<'a>(
    doc: &Located,
    section: &str,
    names: impl Iterator<Item = &'a str>,
) -> Result<(), DescriptionError> {
    let mut seen = HashSet::new();
    for (i, n) in names.enumerate() {
        if !seen.insert(n) {
            return Err(doc.error(
                &format!("{section}[{i}].name"),
                format!("duplicate name `{n}`"),
            ));
        }
    }
    Ok(())
}

fn known(
    doc: &Located,
    field: &str,
    what: &str,
    name: &str,
    names: &[&str],
) -> Result<(), DescriptionError> {
    if names.contains(&name) {
        Ok(())
    } else {
        Err(doc.error(
            field,
            format!("unknown {what} `{name}` (known: {})", names.join(", ")),
        ))
    }
}

/// The source text, to turn byte spans and field paths into line and column.
struct Located<'a> {
    text: &'a str,
    file: &'a Path,
}

impl Located<'_> {
    fn line_col(&self, offset: usize) -> (usize, usize) {
        let before = &self.text[..offset.min(self.text.len())];
        let line = before.matches('\n').count() + 1;
        let col = before
            .rfind('\n')
            .map_or(before.len(), |nl| before.len() - nl - 1)
            + 1;
        (line, col)
    }

    fn toml_error(&self, field: &str, e: &toml::de::Error) -> DescriptionError {
        let location = e
            .span()
            .map(|s| self.line_col(s.start))
            .or_else(|| self.find(field));
        DescriptionError {
            file: self.file.to_path_buf(),
            location,
            field: field.to_string(),
            message: e.message().trim().to_string(),
        }
    }

    fn error(&self, field: &str, message: String) -> DescriptionError {
        DescriptionError {
            file: self.file.to_path_buf(),
            location: self.find(field),
            field: field.to_string(),
            message,
        }
    }

    /// Line and column of the value at a dotted field path such as `programs[1].part`.
    fn find(&self, field: &str) -> Option<(usize, usize)> {
        use toml::de::{DeTable, DeValue};
        let root = DeTable::parse(self.text).ok()?;
        let mut table: &DeTable = root.get_ref();
        let mut span = root.span();
        let mut segments = field.split('.').filter(|s| !s.is_empty()).peekable();
        while let Some(seg) = segments.next() {
            let (key, index) = match seg.find('[') {
                Some(b) => (
                    &seg[..b],
                    seg[b + 1..].trim_end_matches(']').parse::<usize>().ok(),
                ),
                None => (seg, None),
            };
            let value = table.get(key)?;
            span = value.span();
            let mut v = value.get_ref();
            if let (Some(i), DeValue::Array(items)) = (index, v) {
                let item = items.get(i)?;
                span = item.span();
                v = item.get_ref();
            }
            match v {
                DeValue::Table(t) => table = t,
                _ if segments.peek().is_none() => {}
                _ => return Some(self.line_col(span.start)),
            }
        }
        Some(self.line_col(span.start))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp_cell(name: &str, toml_text: &str) -> Result<CellDescription, DescriptionError> {
        let dir = std::env::temp_dir().join(format!("cell-desc-{}-{name}", std::process::id()));
        std::fs::create_dir_all(dir.join("robots")).unwrap();
        std::fs::write(dir.join("robots/r.urdf"), "<robot name='r'/>").unwrap();
        std::fs::write(dir.join("door.stl"), "solid x\nendsolid x\n").unwrap();
        std::fs::write(dir.join("spray.toml"), "").unwrap();
        let path = dir.join("cell.toml");
        std::fs::write(&path, toml_text).unwrap();
        CellDescription::load(&path)
    }

    const GOOD: &str = r#"
[robot]
urdf = "robots/r.urdf"
base_link = "base_link"
flange_link = "tool0"

[robot.controller]
host = "127.0.0.1"

[[obstacles]]
name = "table"
box = [1.2, 0.8, 0.05]
pose = { translation = [0.5, 0.0, -0.025], rotation = [0, 0, 0, 1] }

[[obstacles]]
name = "post"
cylinder = { radius = 0.05, length = 0.3 }
pose = { ur_pose = [0.5, 0.5, 0.15, 0, 0, 0] }

[[tools]]
name = "spray_gun"
tcp = { translation = [0, 0, 0.18], rotation = [0, 0, 0, 1] }

[[parts]]
name = "door"
mesh = "door.stl"
icp_layers = [{ max_distance = 0.05 }, { max_distance = 0.01 }]

[[programs]]
name = "spray_door"
file = "spray.toml"
part = "door"
tool = "spray_gun"

[sim]
seed = 1
part_placement = { part = "door", around = { translation = [0.6, 0, 0.1], rotation = [0, 0, 0, 1] }, spread = { translation = [0.1, 0.1, 0.0], yaw = 0.35 } }
"#;

    #[test]
    fn design_example_loads() {
        let c = tmp_cell("good", GOOD).unwrap();
        assert_eq!(c.obstacles.len(), 2);
        assert_eq!(
            c.obstacles[0].shape,
            Shape::Box {
                size: [1.2, 0.8, 0.05]
            }
        );
        assert_eq!(
            c.obstacles[1].shape,
            Shape::Cylinder {
                radius: 0.05,
                length: 0.3
            }
        );
        assert!(c.robot.urdf.is_absolute() || c.robot.urdf.starts_with(std::env::temp_dir()));
        assert_eq!(c.robot.controller.as_ref().unwrap().rtde_port, 30004);
        assert_eq!(c.sim.as_ref().unwrap().part_placement.len(), 1);
        assert_eq!(c.parts[0].icp_layers[1].max_distance, 0.01);
    }

    /// Each broken field gives its own message with file, line, column and field path.
    #[test]
    fn errors_name_file_line_and_field() {
        let cases: &[(&str, &str, &str)] = &[
            (
                "box = [1.2, 0.8, 0.05]",
                "box = [1.2, 0.8]",
                "cell.toml:12:7: obstacles[0].box: expected 3 numbers, got 2",
            ),
            (
                "box = [1.2, 0.8, 0.05]",
                "box = [1.2, -0.8, 0.05]",
                "obstacles[0].box: expected 3 positive numbers",
            ),
            (
                "flange_link = \"tool0\"",
                "flange_link = \"tool0\"\nreach = 3",
                "unknown field `reach`",
            ),
            (
                "base_link = \"base_link\"\n",
                "",
                "robot: missing field `base_link`",
            ),
            (
                "rotation = [0, 0, 0, 1] }\n\n[[obstacles]]",
                "rotation = [0, 0, 0, 0] }\n\n[[obstacles]]",
                "obstacles[0].pose: rotation: quaternion has zero length",
            ),
            (
                "radius = 0.05, length",
                "radius = -0.05, length",
                "obstacles[1].cylinder.radius: expected a positive number",
            ),
            (
                "box = [1.2, 0.8, 0.05]",
                "box = [1.2, 0.8, 0.05]\nsphere = 0.1",
                "obstacles[0]: obstacle `table`: give exactly one of",
            ),
            (
                "part = \"door\"\ntool",
                "part = \"dor\"\ntool",
                "cell.toml:32:8: programs[0].part: unknown part `dor` (known: door)",
            ),
            (
                "tool = \"spray_gun\"",
                "tool = \"brush\"",
                "programs[0].tool: unknown tool `brush`",
            ),
            (
                "mesh = \"door.stl\"",
                "mesh = \"window.stl\"",
                "parts[0].mesh: file not found",
            ),
            (
                "urdf = \"robots/r.urdf\"",
                "urdf = \"robots/missing.urdf\"",
                "cell.toml:3:8: robot.urdf: file not found",
            ),
            (
                "{ max_distance = 0.01 }",
                "{ max_distance = 0.1 }",
                "parts[0].icp_layers[1].max_distance: layers must not grow",
            ),
            (
                "name = \"post\"",
                "name = \"table\"",
                "obstacles[1].name: duplicate name `table`",
            ),
            (
                "seed = 1",
                "seed = \"one\"",
                "sim.seed: invalid type: string \"one\"",
            ),
            (
                "[robot.controller]",
                "[robot.controler]",
                "unknown field `controler`",
            ),
            (
                "yaw = 0.35",
                "yaw = 0.35, pitch = 1",
                "unknown field `pitch`",
            ),
            (
                "name = \"spray_gun\"\ntcp = { translation = [0, 0, 0.18]",
                "name = \"spray_gun\"\ntcp = { translation = [0, 0, nan]",
                "tools[0].tcp: translation: value 2 is not finite",
            ),
            ("[robot]", "[robot", "cell.toml:2:"),
        ];
        for (from, to, want) in cases {
            assert!(GOOD.contains(from), "fixture lacks {from:?}");
            let text = GOOD.replacen(from, to, 1);
            let err = tmp_cell("bad", &text).unwrap_err().to_string();
            assert!(
                err.contains(want),
                "replacing {from:?} by {to:?}:\n  got  {err}\n  want {want}"
            );
            assert!(err.contains("cell.toml"), "{err}");
        }
    }

    /// The door with two components and three states; its program only for `fitted`.
    fn states_cell() -> String {
        GOOD.replace(
            "icp_layers = [{ max_distance = 0.05 }, { max_distance = 0.01 }]\n",
            r#"icp_layers = [{ max_distance = 0.05 }, { max_distance = 0.01 }]
components = [
  { name = "bracket", mesh = "door.stl", pose = { translation = [0.1, 0, 0], rotation = [0, 0, 0, 1] } },
  { name = "clip", mesh = "door.stl", pose = { translation = [-0.1, 0, 0], rotation = [0, 0, 0, 1] } },
]
states = [
  { name = "bare" },
  { name = "bracket", components = ["bracket"] },
  { name = "fitted", components = ["bracket", "clip"] },
]
transitions = [["bare", "bracket"], ["bracket", "fitted"]]
"#,
        )
        .replace(
            "tool = \"spray_gun\"\n\n[sim]",
            "tool = \"spray_gun\"\nstates = [\"fitted\"]\n\n[sim]",
        )
        .replace("yaw = 0.35 } }", "yaw = 0.35 }, state = \"bracket\" }")
    }

    #[test]
    fn part_states_load() {
        let c = tmp_cell("states", &states_cell()).unwrap();
        let door = c.part("door").unwrap();
        assert_eq!(door.components.len(), 2);
        assert!(door.components[0].mesh.is_absolute() || door.components[0].mesh.exists());
        assert_eq!(
            door.state("fitted").unwrap().components,
            ["bracket", "clip"]
        );
        assert!(door.state("bare").unwrap().components.is_empty());
        assert!(door.may_follow("bare", "bracket") && door.may_follow("bare", "bare"));
        assert!(!door.may_follow("bare", "fitted") && !door.may_follow("bracket", "bare"));
        let prog = c.program("spray_door").unwrap();
        assert!(prog.valid_for("fitted") && !prog.valid_for("bracket"));
        let placement = &c.sim.as_ref().unwrap().part_placement[0];
        assert_eq!(placement.state.as_deref(), Some("bracket"));
    }

    #[test]
    fn bad_part_states_are_named() {
        let good = states_cell();
        let cases: &[(&str, &str, &str)] = &[
            (
                "components = [\"bracket\"] }",
                "components = [\"brace\"] }",
                "parts[0].states[1].components[0]: unknown component `brace` (known: bracket, clip)",
            ),
            (
                "components = [\"bracket\"] }",
                "components = [\"bracket\", \"clip\"] }",
                "parts[0].states[2].components: state `fitted` has the same components as state `bracket`",
            ),
            (
                "components = [\"bracket\"] }",
                "components = [\"bracket\", \"bracket\"] }",
                "component `bracket` listed twice",
            ),
            (
                "{ name = \"clip\", mesh = \"door.stl\"",
                "{ name = \"clip\", mesh = \"clip.stl\"",
                "parts[0].components[1].mesh: file not found",
            ),
            (
                "{ name = \"clip\", mesh",
                "{ name = \"bracket\", mesh",
                "parts[0].components[1].name: duplicate name `bracket`",
            ),
            (
                "[\"bracket\", \"fitted\"]]",
                "[\"bracket\", \"painted\"]]",
                "parts[0].transitions[1]: unknown state `painted`",
            ),
            (
                "[\"bracket\", \"fitted\"]]",
                "[\"fitted\", \"fitted\"]]",
                "`fitted` to itself is not a transition",
            ),
            (
                "states = [\"fitted\"]",
                "states = [\"painted\"]",
                "programs[0].states[0]: unknown state `painted` (known: bare, bracket, fitted)",
            ),
            (
                "state = \"bracket\" }",
                "state = \"loose\" }",
                "sim.part_placement.state: unknown state `loose`",
            ),
        ];
        for (from, to, want) in cases {
            assert!(good.contains(from), "fixture lacks {from:?}");
            let text = good.replacen(from, to, 1);
            let err = tmp_cell("bad-states", &text).unwrap_err().to_string();
            assert!(
                err.contains(want),
                "replacing {from:?} by {to:?}:\n  got  {err}\n  want {want}"
            );
        }
        // states on a program or a placement whose part has none
        let err = tmp_cell(
            "bad-states-none",
            &GOOD.replace(
                "tool = \"spray_gun\"\n\n[sim]",
                "tool = \"spray_gun\"\nstates = [\"x\"]\n\n[sim]",
            ),
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("programs[0].states: part `door` declares no states"),
            "{err}"
        );
        // components without states
        let err = tmp_cell(
            "bad-states-comp",
            &GOOD.replace(
                "icp_layers = [{ max_distance = 0.05 }, { max_distance = 0.01 }]\n",
                "icp_layers = [{ max_distance = 0.05 }, { max_distance = 0.01 }]\ncomponents = [{ name = \"c\", mesh = \"door.stl\", pose = { translation = [0, 0, 0], rotation = [0, 0, 0, 1] } }]\n",
            ),
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("parts[0].states: a part with components needs the states"),
            "{err}"
        );
    }

    const SENSOR: &str = r#"
[[sensors]]
name = "zivid"
kind = "structured_light"
mount = "flange"
pose = { translation = [0.0, -0.075, 0.03], rotation = [0, 0, 0, 1] }
collision_box = [0.17, 0.06, 0.09]
"#;

    #[test]
    fn sensor_collision_box_loads() {
        let c = tmp_cell("sensorbox", &format!("{GOOD}{SENSOR}")).unwrap();
        assert_eq!(c.sensors[0].collision_box, Some([0.17, 0.06, 0.09]));
    }

    #[test]
    fn sensor_collision_box_must_be_positive() {
        let bad = SENSOR.replace("[0.17, 0.06, 0.09]", "[0.17, -0.06, 0.09]");
        let e = tmp_cell("sensorbox-bad", &format!("{GOOD}{bad}")).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("sensors[0].collision_box"), "{text}");
        assert!(e.location.is_some(), "{text}");
    }
}
