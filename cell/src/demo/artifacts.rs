//! The demo's pictures: the clearance profile of each part's validated program (SVG, from
//! `programs::validate::plot`) and the localization as a PNG of the capture with the part model
//! drawn over it at the located pose (green) and at the true pose (red).

use crate::jobs::{CellRuntime, JobOutcome};
use anyhow::{anyhow, Context};
use cell_types::Pose;
use image::{Rgb, RgbImage};
use nalgebra::Point3;
use std::path::Path;

/// Writes the artifacts of one part's job; returns their paths.
pub fn write_part(
    out: &Path,
    part: &str,
    rt: &CellRuntime,
    o: &JobOutcome,
    truth: &Pose,
) -> anyhow::Result<Vec<String>> {
    let mut written = Vec::new();
    let svg = out.join(format!("clearance_{part}.svg"));
    std::fs::write(
        &svg,
        programs::validate::plot::clearance_svg(&o.prepared.report, rt.limits.margin),
    )
    .with_context(|| format!("{}: cannot write", svg.display()))?;
    written.push(svg.display().to_string());
    if let (Some(cap), Some(loc)) = (&o.capture, &o.located) {
        let model = rt.part_model(part).map_err(|e| anyhow!("{e}"))?;
        let img = &cap.frame.image;
        let (w, h) = (img.width, img.height);
        let mut pic = RgbImage::new(w, h);
        for (i, px) in pic.pixels_mut().enumerate() {
            let v = match img.channels {
                1 => img.data.get(i).copied().unwrap_or(0),
                _ => img.data.get(3 * i).copied().unwrap_or(0),
            };
            // dimmed, so the overlay stands out
            let v = (v as f32 * 0.7) as u8;
            *px = Rgb([v, v, v]);
        }
        let t_camera_base = cap.t_base_camera.iso().inverse();
        let k = &cap.frame.intrinsics;
        let stride = (model.model.points.len() / 30_000).max(1);
        for (pose, colour) in [
            (truth, Rgb([255, 40, 40])),
            (&loc.t_base_part, Rgb([40, 255, 40])),
        ] {
            let t = t_camera_base * pose.iso();
            for p in model.model.points.iter().step_by(stride) {
                let q = t * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                if let Some([u, v]) = k.project([q.x, q.y, q.z]) {
                    let (u, v) = (u.round(), v.round());
                    if u >= 0.0 && v >= 0.0 && (u as u32) < w && (v as u32) < h {
                        pic.put_pixel(u as u32, v as u32, colour);
                    }
                }
            }
        }
        let png = out.join(format!("localization_{part}.png"));
        pic.save(&png)
            .with_context(|| format!("{}: cannot write", png.display()))?;
        written.push(png.display().to_string());
    }
    Ok(written)
}
