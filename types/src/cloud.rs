//! Point clouds, ordered (width × height, row-major, NaN where a pixel has no point) or not
//! (height 1).

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PointCloud {
    /// Points in metres, in the frame named by `frame`.
    pub points: Vec<[f32; 3]>,
    /// Unit normals, one per point, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normals: Option<Vec<[f32; 3]>>,
    /// RGB colours, one per point, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub colors: Option<Vec<[u8; 3]>>,
    pub width: usize,
    pub height: usize,
    /// Name of the frame the points are expressed in (e.g. `camera`, `base`).
    pub frame: String,
}

impl PointCloud {
    /// An unordered cloud (height 1).
    pub fn unordered(points: Vec<[f32; 3]>, frame: impl Into<String>) -> Self {
        let width = points.len();
        PointCloud {
            points,
            normals: None,
            colors: None,
            width,
            height: 1,
            frame: frame.into(),
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    pub fn is_ordered(&self) -> bool {
        self.height > 1
    }

    /// Number of points with all three coordinates finite.
    pub fn valid_count(&self) -> usize {
        self.points
            .iter()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .count()
    }

    /// Check that the sizes agree with each other.
    pub fn check(&self) -> Result<(), String> {
        if self.width * self.height != self.points.len() {
            return Err(format!(
                "width × height = {} × {} but {} points",
                self.width,
                self.height,
                self.points.len()
            ));
        }
        if let Some(n) = &self.normals {
            if n.len() != self.points.len() {
                return Err(format!(
                    "{} normals for {} points",
                    n.len(),
                    self.points.len()
                ));
            }
        }
        if let Some(c) = &self.colors {
            if c.len() != self.points.len() {
                return Err(format!(
                    "{} colours for {} points",
                    c.len(),
                    self.points.len()
                ));
            }
        }
        Ok(())
    }
}
