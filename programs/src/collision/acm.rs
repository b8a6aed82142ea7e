//! Allowed-collision matrix: pairs of bodies (links, attached shapes, obstacles, by name) that
//! are never checked, with the reason. Filled from adjacency, from sampling random
//! configurations (pairs that never or always collide, as MoveIt's setup assistant does) and
//! from an SRDF's `<disable_collisions>`; saved and loaded as JSON so sampling runs once.

use super::CollisionError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Why a pair is not checked.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// Parent and child across a joint (through geometry-less links).
    Adjacent,
    /// Never in collision in any sampled configuration.
    Never,
    /// In collision in at least the `always` fraction of sampled configurations.
    Always,
    /// A shape attached to a link, with that link (or a touch link).
    Attached,
    /// Read from an SRDF `<disable_collisions>` (its `reason` attribute is kept in the file).
    Srdf,
    /// Given by the user.
    User,
}

/// One allowed pair in the file form.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcmEntry {
    pub link1: String,
    pub link2: String,
    pub reason: Reason,
}

/// The file form: `{ "robot": NAME, "pairs": [{ "link1", "link2", "reason" }, ...] }`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcmFile {
    pub robot: String,
    pub pairs: Vec<AcmEntry>,
}

/// Allowed pairs, order-independent.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Acm {
    pairs: BTreeMap<(String, String), Reason>,
}

fn key(a: &str, b: &str) -> (String, String) {
    if a <= b {
        (a.to_string(), b.to_string())
    } else {
        (b.to_string(), a.to_string())
    }
}

impl Acm {
    pub fn new() -> Acm {
        Acm::default()
    }

    /// Allow the pair (keeps the first reason given).
    pub fn allow(&mut self, a: &str, b: &str, reason: Reason) {
        self.pairs.entry(key(a, b)).or_insert(reason);
    }

    pub fn is_allowed(&self, a: &str, b: &str) -> bool {
        self.pairs.contains_key(&key(a, b))
    }

    pub fn reason(&self, a: &str, b: &str) -> Option<Reason> {
        self.pairs.get(&key(a, b)).copied()
    }

    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// All pairs, each `(a, b, reason)` with `a <= b`.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &str, Reason)> {
        self.pairs
            .iter()
            .map(|((a, b), r)| (a.as_str(), b.as_str(), *r))
    }

    /// Add every pair of `other`.
    pub fn extend(&mut self, other: &Acm) {
        for (a, b, r) in other.iter() {
            self.allow(a, b, r);
        }
    }

    pub fn to_file(&self, robot: &str) -> AcmFile {
        AcmFile {
            robot: robot.to_string(),
            pairs: self
                .iter()
                .map(|(a, b, r)| AcmEntry {
                    link1: a.into(),
                    link2: b.into(),
                    reason: r,
                })
                .collect(),
        }
    }

    pub fn save(&self, path: &Path, robot: &str) -> Result<(), CollisionError> {
        let text = serde_json::to_string_pretty(&self.to_file(robot)).expect("ACM serializes");
        std::fs::write(path, text)
            .map_err(|e| CollisionError::Acm(format!("{}: cannot write: {e}", path.display())))
    }

    /// Load a saved matrix; `known` names every body it may mention (unknown names are errors).
    pub fn load(path: &Path, known: &[&str]) -> Result<Acm, CollisionError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| CollisionError::Acm(format!("{}: cannot read: {e}", path.display())))?;
        let f: AcmFile = serde_json::from_str(&text).map_err(|e| {
            CollisionError::Acm(format!(
                "{}:{}:{}: {e}",
                path.display(),
                e.line(),
                e.column()
            ))
        })?;
        let mut acm = Acm::new();
        for (i, p) in f.pairs.iter().enumerate() {
            for name in [&p.link1, &p.link2] {
                if !known.contains(&name.as_str()) {
                    return Err(CollisionError::Acm(format!(
                        "{}: pairs[{i}]: `{name}` is not a link, attached shape or obstacle of this model",
                        path.display()
                    )));
                }
            }
            acm.allow(&p.link1, &p.link2, p.reason);
        }
        Ok(acm)
    }

    /// Read `<disable_collisions link1=".." link2=".." reason=".."/>` from SRDF text.
    pub fn from_srdf_str(text: &str, source: &str, known: &[&str]) -> Result<Acm, CollisionError> {
        let doc = roxmltree::Document::parse(text)
            .map_err(|e| CollisionError::Acm(format!("{source}: invalid XML: {e}")))?;
        let mut acm = Acm::new();
        for n in doc
            .descendants()
            .filter(|n| n.has_tag_name("disable_collisions"))
        {
            let pos = doc.text_pos_at(n.range().start);
            let attr = |a: &str| {
                n.attribute(a).ok_or_else(|| {
                    CollisionError::Acm(format!(
                        "{source}:{}:{}: disable_collisions: missing attribute `{a}`",
                        pos.row, pos.col
                    ))
                })
            };
            let (l1, l2) = (attr("link1")?, attr("link2")?);
            for l in [l1, l2] {
                if !known.contains(&l) {
                    return Err(CollisionError::Acm(format!(
                        "{source}:{}:{}: disable_collisions: `{l}` is not a link of the robot",
                        pos.row, pos.col
                    )));
                }
            }
            acm.allow(l1, l2, Reason::Srdf);
        }
        Ok(acm)
    }

    pub fn from_srdf_file(path: &Path, known: &[&str]) -> Result<Acm, CollisionError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| CollisionError::Acm(format!("{}: cannot read: {e}", path.display())))?;
        Acm::from_srdf_str(&text, &path.display().to_string(), known)
    }
}
