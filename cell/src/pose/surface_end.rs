//! Where the visible surface ends, along a motion ICP cannot see.
//!
//! The search of [`super::slide`] sets the door's slide along its axis to within 1-2.5 mm (8 mm
//! where its far edge is a sliver at the image's border), and no better: its agreement (a truncated chamfer distance over model samples 2.4 mm apart) is
//! flat over that range, because only the strip at the skin's far edge changes with the slide,
//! and each point's distance to the nearest sample across is set as much by the spacing as by
//! the slide. The end of the surface is far sharper evidence, measured over the whole edge at
//! once: the captured points stop at the edge (to within a pixel), and so do the model's
//! samples, which lie exactly on the mesh. So the slide is set by measuring both ends along
//! the motion and moving the model by their difference, a few times over:
//! - The scene's points (the capture itself, every pixel, not voxel centroids) have an even
//!   density along the motion near the end, blurred by the noise along the rays. The mean of
//!   their coordinates from before the end to a point `b` past it lies halfway between the end
//!   and `b`: noise moves as many points each way.
//! - The model's samples are random over the surface (a Poisson process) and exact, so the
//!   `k`-th smallest coordinate lies `k / ρ` past the end on average (`ρ`: samples per metre
//!   along the motion), within `√k / ρ`.
//! - The end need not be square to the motion (the door's is tilted 2·10⁻² to it), so both
//!   are measured on the coordinate less a line fitted along the end.
//!
//! Only an end that is the surface's own counts. Where the image cuts the surface, the scene
//! and the visible model end together at every pose, and say nothing.
//!
//! On the demo's door capture at seed 3 this takes the pose from 0.2-2.5 mm off the truth along
//! the axis (six frames of noise) to within 0.03 mm.

use super::icp::Model;
use super::kdtree::KdTree3;
use super::slide::{point, WeakMotion};
use super::visibility::View;
use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use rayon::prelude::*;

/// The result of [`align_surface_end`].
#[derive(Clone, Debug, PartialEq)]
pub struct EndAlignment {
    /// The pose with the model's end on the scene's.
    pub t_scene_model: Isometry3<f64>,
    /// How far the model moved along the motion (m, signed along its translation).
    pub shift: f64,
    /// How many of the surface's two ends along the motion were its own (1 or 2).
    pub ends: usize,
}

/// Width of the band past the model's end that its samples are counted in (m), at least
/// [`BAND_SPACINGS`] model spacings.
const BAND: f64 = 0.010;
const BAND_SPACINGS: f64 = 4.0;
/// How far before the model's end the scene's points are taken (m), at least two spacings:
/// it bounds the slide this step can mend, which the search leaves within 1-2 mm.
const BEFORE: f64 = 0.012;
/// Fewest model samples and scene points in a band for its end to be measured.
const MIN_BAND_POINTS: usize = 40;
/// The model's end is its `k`-th smallest coordinate less `k / ρ`: a larger `k` averages
/// over more samples but leans on the density being even right up to the end; on the door,
/// `k` = 8 put the end 0.1 mm out, 2 within 0.02 mm.
const END_ORDER: usize = 2;
/// The scene's end is measured over this far past the model's (m). Its points sit on a lattice
/// cut by the window's far side; the nearer that is, the fewer of them the cut moves
/// (0.1 mm on the door over 10 mm, 0.02 mm over 3 mm), while the end's blur (the noise along
/// the rays, 0.3 mm) stays well inside it.
const SCENE_BAND: f64 = 0.003;
/// An end is not the surface's own when more samples than this share of its band's, facing
/// the same way (normals within [`SAME_FACING`], a cosine), lie in a band as wide beyond it.
const RUNS_ON: f64 = 0.25;
const SAME_FACING: f64 = 0.9;
/// The stretches along the end that its tilt is measured over (m).
const STRETCH: f64 = 0.040;
/// Rounds of measuring and moving (the visible samples change a little with each move).
const ROUNDS: usize = 4;

fn median(v: &mut [f64]) -> f64 {
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1
}

/// The extent of the windows an end is measured in (m).
#[derive(Clone, Copy)]
struct Window {
    /// Past the model's end.
    band: f64,
    /// Before it (scene points only).
    before: f64,
    /// Squared reach from a scene point to the nearest visible model sample.
    reach2: f32,
    /// Largest distance of a scene point from the model's surface.
    off_surface: f64,
}

/// One end, measured on both sides (m, along the coordinate).
struct End {
    model: f64,
    scene: f64,
}

/// The end where the coordinate along `dir` (model frame) is smallest over the `visible`
/// model samples (`tree` over them), on the model and on the `scene` points (model frame):
/// `Ok(None)` when it is not measured (too few points, or the surface runs on past it, hidden
/// by the image's edge or by the part: [`RUNS_ON`]), `Err(())` when the scene runs on to the
/// start of its window, farther than this step reaches.
///
/// The end need not be square to the motion: the door's weak motion is tilted 2·10⁻² from
/// its axis (the taper of its swage line sets it), which spreads its end over 20 mm along the
/// motion across the 0.9 m of it in view, far more than the precision sought. So the end is
/// measured on the coordinate less its tilt, a line along it: first through the model's least
/// coordinates in stretches along the end, then, on what is left, through the scene's ends in
/// those stretches.
fn measure_end(
    model: &Model,
    visible: &[usize],
    tree: &KdTree3,
    scene: &[Point3<f64>],
    dir: &Vector3<f64>,
    w: Window,
) -> Result<Option<End>, ()> {
    let normal = |i: usize| {
        let n = model.normals[i];
        Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64)
    };
    let facing = visible.iter().map(|&i| normal(i)).sum::<Vector3<f64>>();
    // The lateral coordinate: along the surface, square to the motion.
    let Some(lateral_dir) = dir.cross(&facing).try_normalize(1e-9) else {
        tracing::debug!("surface end: the motion is along the surface's facing");
        return Ok(None);
    };
    let facing = facing.normalize();
    let raw = |p: &Point3<f64>| (p.coords.dot(dir), p.coords.dot(&lateral_dir));
    // The model's tilt, through the least coordinate of each stretch: random samples leave
    // each some way short of the end, alike on average.
    let model_raw: Vec<(f64, f64)> = visible
        .iter()
        .map(|&i| raw(&point(&model.points[i])))
        .collect();
    let mut least = std::collections::BTreeMap::<i64, (f64, f64)>::new();
    for &(c, l) in &model_raw {
        let e = least.entry((l / STRETCH).floor() as i64).or_insert((l, c));
        if c < e.1 {
            *e = (l, c);
        }
    }
    let least: Vec<(f64, f64, f64)> = least.into_values().map(|(l, c)| (l, c, 1.0)).collect();
    let tilt = robust_slope(&least, w.before);
    let level0 = |c: f64, l: f64| c - tilt * l;
    let start = model_raw
        .iter()
        .map(|&(c, l)| level0(c, l))
        .fold(f64::INFINITY, f64::min);
    // The band is widened by what is left of the tilt (at most `before`).
    let band: Vec<usize> = visible
        .iter()
        .zip(&model_raw)
        .filter(|(_, &(c, l))| level0(c, l) <= start + w.band + w.before)
        .map(|(&i, _)| i)
        .collect();
    if band.len() < MIN_BAND_POINTS {
        tracing::debug!(
            band = band.len(),
            "surface end: too few model samples at the end"
        );
        return Ok(None);
    }
    // Where the image (or the part itself) hides the surface, the model's samples facing the
    // same way run on past the end; where the surface ends, none do.
    let beyond = (0..model.points.len())
        .filter(|&i| {
            let (c, l) = raw(&point(&model.points[i]));
            let c = level0(c, l);
            c < start && c >= start - w.band && normal(i).dot(&facing) > SAME_FACING
        })
        .count();
    if beyond as f64 > RUNS_ON * band.len() as f64 {
        tracing::debug!(
            beyond,
            band = band.len(),
            "surface end: the surface runs on past it"
        );
        return Ok(None);
    }
    // The measured points on the visible skin (its surface carried on past the model's end:
    // it does not change along the motion) in the window, within three (robust) standard
    // deviations of it.
    let (lo, hi) = (start - w.before, start + w.band + w.before);
    let near: Vec<(f64, f64, f64)> = scene
        .par_iter()
        .filter_map(|m| {
            let (c, l) = raw(m);
            let c = level0(c, l);
            if c < lo || c > hi {
                return None;
            }
            let m32 = [m.x as f32, m.y as f32, m.z as f32];
            let (j, _) = tree.nearest_within(&m32, w.reach2)?;
            let i = visible[j];
            let off = (m - point(&model.points[i])).dot(&normal(i));
            (off.abs() <= w.off_surface).then_some((c, l, off))
        })
        .collect();
    if near.len() < MIN_BAND_POINTS {
        tracing::debug!(
            near = near.len(),
            "surface end: too few scene points at the end"
        );
        return Ok(None);
    }
    let mut offs: Vec<f64> = near.iter().map(|p| p.2).collect();
    let centre = median(&mut offs);
    let mut dev: Vec<f64> = offs.iter().map(|o| (o - centre).abs()).collect();
    let tolerance = (3.0 * 1.4826 * median(&mut dev)).max(1e-5);
    let near: Vec<(f64, f64)> = near
        .into_iter()
        .filter(|p| (p.2 - centre).abs() <= tolerance)
        .map(|p| (p.0, p.1))
        .collect();
    // The mean of an even density of points from the end `e` to `top` is (e + top) / 2.
    let end_below = |pts: &mut dyn Iterator<Item = (f64, f64)>, top: f64| {
        let (n, sum, lsum) = pts
            .filter(|p| p.0 <= top)
            .fold((0usize, 0.0, 0.0), |a, p| (a.0 + 1, a.1 + p.0, a.2 + p.1));
        (n >= MIN_BAND_POINTS).then(|| (2.0 * sum / n as f64 - top, lsum / n as f64, n))
    };
    // What is left of the tilt: the scene's ends in the stretches, a weighted line through them.
    let top = start + w.band;
    let mut stretches = std::collections::BTreeMap::<i64, Vec<(f64, f64)>>::new();
    for &p in &near {
        stretches
            .entry((p.1 / STRETCH).floor() as i64)
            .or_default()
            .push(p);
    }
    let ends: Vec<(f64, f64, f64)> = stretches
        .values()
        .filter_map(|pts| end_below(&mut pts.iter().copied(), top))
        .map(|(e, l, n)| (l, e, n as f64))
        .collect();
    let residual = robust_slope(&ends, w.before);
    let level = |c: f64, l: f64| c - residual * l;
    // The model: its k-th least coordinate, less k / ρ.
    let mut model_c: Vec<f64> = band
        .iter()
        .map(|&i| {
            let (c, l) = raw(&point(&model.points[i]));
            level(level0(c, l), l)
        })
        .collect();
    model_c.sort_by(|a, b| a.total_cmp(b));
    let model_start = model_c[0];
    let in_band = model_c
        .iter()
        .filter(|c| **c <= model_start + w.band)
        .count();
    let k = END_ORDER.min(in_band);
    let model_end = model_c[k - 1] - k as f64 * w.band / in_band as f64;
    let levelled: Vec<(f64, f64)> = near.iter().map(|p| (level(p.0, p.1), p.1)).collect();
    // The scene: the mean over the whole window, then over [`SCENE_BAND`] past what that
    // gave (its end may lie anywhere in the window).
    let Some((coarse, _, _)) = end_below(&mut levelled.iter().copied(), top) else {
        tracing::debug!("surface end: too few scene points before the window's top");
        return Ok(None);
    };
    let Some((scene_end, _, _)) = end_below(&mut levelled.iter().copied(), coarse + SCENE_BAND)
    else {
        tracing::debug!("surface end: too few scene points before the coarse end");
        return Ok(None);
    };
    // A scene running on to the window's start ends farther than this step reaches.
    if scene_end < lo + 0.25 * w.before {
        tracing::debug!(
            scene_end_mm = (scene_end - start) * 1e3,
            "surface end: the scene runs on to the window's start"
        );
        return Err(());
    }
    Ok(Some(End {
        model: model_end,
        scene: scene_end,
    }))
}

/// The slope of a line through weighted points `(x, y, weight)`, fitted by least squares, then
/// again without the points more than `outlier` off it; 0 with fewer than three points.
fn robust_slope(points: &[(f64, f64, f64)], outlier: f64) -> f64 {
    let fit = |pts: &[&(f64, f64, f64)]| -> Option<(f64, f64)> {
        if pts.len() < 3 {
            return None;
        }
        let sw: f64 = pts.iter().map(|p| p.2).sum();
        let xm = pts.iter().map(|p| p.2 * p.0).sum::<f64>() / sw;
        let ym = pts.iter().map(|p| p.2 * p.1).sum::<f64>() / sw;
        let sxx: f64 = pts.iter().map(|p| p.2 * (p.0 - xm).powi(2)).sum();
        let sxy: f64 = pts.iter().map(|p| p.2 * (p.0 - xm) * (p.1 - ym)).sum();
        (sxx > 0.0).then(|| (sxy / sxx, ym - sxy / sxx * xm))
    };
    let all: Vec<&(f64, f64, f64)> = points.iter().collect();
    let Some((slope, intercept)) = fit(&all) else {
        return 0.0;
    };
    let kept: Vec<&(f64, f64, f64)> = points
        .iter()
        .filter(|p| (p.1 - slope * p.0 - intercept).abs() <= outlier)
        .collect();
    fit(&kept).map_or(slope, |f| f.0)
}

/// Move `t_scene_model` along `motion` (a slide: its translation share at least 0.95) until
/// the end of the model's visible surface lies on the end of the `measured` points (scene
/// frame; the capture itself, not voxel centroids, which lie inside a surface's end by up to
/// half a voxel: [`super::localize::PreparedScene::measured`]). `None` when the
/// motion is not a slide, the view has no image size (the image's ends cannot be told from
/// the surface's), neither end is the surface's own, or the scene's end lies farther than the
/// window reaches.
pub fn align_surface_end(
    model: &Model,
    measured: &[[f32; 3]],
    t_scene_model: &Isometry3<f64>,
    view: &View,
    motion: &WeakMotion,
    off_surface: f64,
) -> Option<EndAlignment> {
    if motion.translation.norm() < 0.95 {
        return None;
    }
    // Without the image's size the visible model runs on past the image's edge, where the
    // scene stops.
    let image = view.image.as_ref()?;
    image.width?;
    image.height?;
    let band = BAND.max(BAND_SPACINGS * model.spacing);
    let before = BEFORE.max(2.0 * model.spacing);
    let reach = before + 2.0 * model.spacing;
    let reach2 = (reach * reach) as f32;
    // The motion along the model's own axes; each move is a translation, so it stays put.
    let u = (t_scene_model.rotation.inverse() * motion.translation).normalize();
    let mut t = *t_scene_model;
    let mut shift = 0.0;
    let mut ends = 0;
    for _ in 0..ROUNDS {
        let visible = model.visible(&t, Some(view));
        if visible.len() < MIN_BAND_POINTS {
            return None;
        }
        let tree = KdTree3::new(&visible.iter().map(|&i| model.points[i]).collect::<Vec<_>>());
        let t_model_scene = t.inverse();
        let scene: Vec<Point3<f64>> = measured
            .par_iter()
            .map(|q| t_model_scene * point(q))
            .collect();
        let mut moves = Vec::new();
        // Each end as the smallest coordinate along `side · u`.
        for side in [1.0, -1.0] {
            let Some(end) = measure_end(
                model,
                &visible,
                &tree,
                &scene,
                &(u * side),
                Window {
                    band,
                    before,
                    reach2,
                    off_surface,
                },
            )
            .ok()?
            else {
                continue;
            };
            tracing::debug!(
                side,
                move_mm = side * (end.scene - end.model) * 1e3,
                "surface end: one end"
            );
            moves.push(side * (end.scene - end.model));
        }
        if moves.is_empty() {
            return None;
        }
        ends = moves.len();
        let step = moves.iter().sum::<f64>() / moves.len() as f64;
        t *= Translation3::from(u * step);
        shift += step;
        if step.abs() < 1e-5 {
            break;
        }
    }
    (shift.abs() <= before).then_some(EndAlignment {
        t_scene_model: t,
        shift,
        ends,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cell_types::Intrinsics;

    /// A flat strip of the plane z = 0, x ∈ [-0.2, 0.2], y from -0.3 up to `y_end`, sampled at
    /// random (`n` points, normals +z), as the model samples a mesh.
    fn random_strip(n: usize, y_end: f64, seed: u64) -> Model {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let points: Vec<[f32; 3]> = (0..n)
            .map(|_| {
                let x = -0.2 + 0.4 * next();
                let y = -0.3 + (y_end + 0.3) * next();
                [x as f32, y as f32, 0.0]
            })
            .collect();
        Model {
            normals: vec![[0.0, 0.0, 1.0]; points.len()],
            points,
            spacing: (0.4 * (y_end + 0.3) / n as f64).sqrt(),
        }
    }

    /// A camera 0.45 m above the strip, tilted 30° toward -y, its image covering
    /// y ∈ [-0.58, 0.07]: the strip's end at y = -0.3 is in view, seen 42° off the vertical
    /// (so that noise along the rays moves the points along the strip too), and the image cuts
    /// the strip at y = 0.07. The camera is turned 5° about its axis, so that the pixel rows
    /// cross the end at every offset, as they do in a real capture.
    fn view() -> View {
        let f = 1000.0;
        let mut k = Intrinsics::pinhole(f, f, 500.0, 500.0);
        (k.width, k.height) = (Some(f as u32), Some(f as u32));
        View {
            t_scene_camera: Isometry3::translation(0.0, 0.1, 0.45)
                * Isometry3::rotation(Vector3::z() * 5f64.to_radians())
                * Isometry3::rotation(Vector3::x() * std::f64::consts::PI)
                * Isometry3::rotation(Vector3::x() * -30f64.to_radians()),
            image: Some(k),
            ..View::default()
        }
    }

    /// What the camera of [`view`] measures of the strip at `t_scene_model`: one point per
    /// pixel ray (every `stride`-th pixel) that hits it, with Gaussian noise `sigma` along the ray.
    fn capture(
        view: &View,
        t_scene_model: &Isometry3<f64>,
        stride: usize,
        sigma: f64,
    ) -> Vec<[f32; 3]> {
        capture_within(view, t_scene_model, stride, sigma, f64::INFINITY)
    }

    /// [`capture`] by a sensor that measures nothing deeper than `range` (camera-frame z).
    fn capture_within(
        view: &View,
        t_scene_model: &Isometry3<f64>,
        stride: usize,
        sigma: f64,
        range: f64,
    ) -> Vec<[f32; 3]> {
        let k = view.image.as_ref().unwrap();
        let (w, h) = (k.width.unwrap() as usize, k.height.unwrap() as usize);
        let mut s = 7u64;
        let mut gauss = || {
            let mut u = || {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            (-2.0 * u().ln()).sqrt() * (std::f64::consts::TAU * u()).cos()
        };
        let t_model_camera = t_scene_model.inverse() * view.t_scene_camera;
        let mut pts = Vec::new();
        for idx in (0..w * h).step_by(stride) {
            let (px, py) = ((idx % w) as f64, (idx / w) as f64);
            let d = Vector3::new((px - k.cx) / k.fx, (py - k.cy) / k.fy, 1.0).normalize();
            let (o, dm) = (
                t_model_camera * Point3::origin(),
                t_model_camera.rotation * d,
            );
            let r = -o.z / dm.z;
            let hit = o + dm * r;
            if hit.x.abs() <= 0.2 && (-0.3..=0.25).contains(&hit.y) && d.z * r <= range {
                let q = view.t_scene_camera * Point3::from(d * (r + sigma * gauss()));
                pts.push([q.x as f32, q.y as f32, q.z as f32]);
            }
        }
        pts
    }

    /// The strip's slide along y (a plane leaves three motions unobserved; this is the one
    /// its end along y sets).
    fn along_y() -> WeakMotion {
        WeakMotion {
            center: Vector3::zeros(),
            rotation: Vector3::zeros(),
            translation: Vector3::y(),
            radius: 0.1,
            ratio: 0.0,
        }
    }

    #[test]
    fn the_slide_is_set_by_the_surface_end_and_not_by_the_image_edge() {
        // The true pose is the identity; the model starts slid 1.5 or 8 mm either way along y.
        let model = random_strip(60_000, 0.25, 3);
        let view = view();
        let truth = Isometry3::identity();
        for (sigma, bar) in [(0.0, 0.05e-3), (0.2e-3, 0.05e-3)] {
            let scene = capture(&view, &truth, 1, sigma);
            let ys = scene.iter().map(|p| p[1] as f64);
            let (lo, hi) = ys.fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
            assert!(lo < -0.299 && (0.05..0.1).contains(&hi), "{lo}..{hi}");
            for slid in [-0.0015, 0.0015, -0.008, 0.008] {
                let start = Isometry3::translation(0.0, slid, 0.0);
                let a = align_surface_end(&model, &scene, &start, &view, &along_y(), 0.002)
                    .expect("the end at y = -0.3 is measured");
                let err = a.t_scene_model.translation.vector.norm();
                assert!(
                    err <= bar,
                    "σ {sigma}: from {slid} ended {:.3} mm off ({a:?})",
                    err * 1e3
                );
                eprintln!("σ {sigma}, from {slid}: {:.4} mm off", err * 1e3);
                // Only the end at y = -0.3 is the surface's: the image cuts it at y = 0.07.
                assert_eq!(a.ends, 1);
            }
        }
    }

    #[test]
    fn an_end_cut_by_the_sensor_range_is_not_taken_for_the_surface_end() {
        // The strip seen along y (no turn about the vertical: the range cuts it square to y),
        // its end at y = -0.3 the deepest part of it; the sensor's range stops the capture at
        // y = -0.295 instead.
        let model = random_strip(60_000, 0.25, 3);
        let mut view = view();
        view.t_scene_camera = Isometry3::translation(0.0, 0.1, 0.45)
            * Isometry3::rotation(Vector3::x() * std::f64::consts::PI)
            * Isometry3::rotation(Vector3::x() * -30f64.to_radians());
        let depth_at =
            |view: &View, y: f64| (view.t_scene_camera.inverse() * Point3::new(0.0, y, 0.0)).z;
        assert!(depth_at(&view, -0.3) > depth_at(&view, 0.0));
        let range = depth_at(&view, -0.295);
        let scene = capture_within(&view, &Isometry3::identity(), 1, 0.0, range);
        let start = Isometry3::translation(0.0, 0.0015, 0.0);
        // Told nothing of the range, the step takes where the capture stops for the strip's
        // end and moves the strip 5 mm off the truth.
        let a = align_surface_end(&model, &scene, &start, &view, &along_y(), 0.002)
            .expect("an end is measured where the capture stops");
        assert!(
            (a.t_scene_model.translation.y - 0.005).abs() < 0.5e-3,
            "{a:?}"
        );
        // With the range short of the deepest measured point (as `prepare_scene` sets it), the
        // visible model ends first, the strip runs on past it, and neither end says anything.
        view.max_depth = Some(range - 0.002);
        assert_eq!(
            align_surface_end(&model, &scene, &start, &view, &along_y(), 0.002),
            None
        );
        // A range past the end changes nothing: the end is measured as without one.
        let whole = capture(&view, &Isometry3::identity(), 1, 0.0);
        view.max_depth = None;
        let unbounded = align_surface_end(&model, &whole, &start, &view, &along_y(), 0.002)
            .expect("the end at y = -0.3 is measured");
        view.max_depth = Some(depth_at(&view, -0.31));
        assert_eq!(
            align_surface_end(&model, &whole, &start, &view, &along_y(), 0.002),
            Some(unbounded)
        );
    }

    #[test]
    fn a_surface_cut_by_the_image_at_both_ends_is_left_alone() {
        // Looking at the middle of a strip far longer than the view: both ends are the image's.
        let model = random_strip(60_000, 0.25, 5);
        let mut view = view();
        view.t_scene_camera = Isometry3::translation(0.0, -0.02, 0.3)
            * Isometry3::rotation(Vector3::x() * std::f64::consts::PI);
        let scene = capture(&view, &Isometry3::identity(), 1, 0.0);
        let start = Isometry3::translation(0.0, 0.001, 0.0);
        assert_eq!(
            align_surface_end(&model, &scene, &start, &view, &along_y(), 0.002),
            None
        );
    }
}
