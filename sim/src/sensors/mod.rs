//! Simulated 3-D sensors: a ray-casting pinhole camera (rayon-parallel) with an ideal,
//! structured-light (Zivid-class) or RealSense D4xx measurement model.
//!
//! Frames: the camera frame is OpenCV's (x right, y down, z forward); `T_scene_camera` places it
//! in the scene (the robot base for the simulated cell). The structured-light projector and the
//! RealSense right imager sit at `T_camera_projector` = translation `(baseline, 0, 0)`.

pub mod bvh;
pub mod device;
mod frame_cast;

pub use bvh::{Checker, Instance, Material, MeshBvh, Scene};
pub use device::{RobotSample, RobotStateSource, SimSensorDevice};

use bvh::SceneHit;
use cell_types::{Intrinsics, PointCloud};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rayon::prelude::*;

type V3 = Vector3<f32>;

/// Measurement model.
#[derive(Clone, Debug, PartialEq)]
pub enum Model {
    /// Exact depth wherever the camera sees a surface.
    Ideal,
    StructuredLight(StructuredLight),
    Realsense(Realsense),
}

/// Zivid-class structured light: a projector beside the camera; pixels the projector cannot
/// illuminate are invalid (shadows); Gaussian depth noise σ(z) = `noise_a + noise_b · z²`;
/// surfaces seen steeper than `max_incidence` or, for specular materials, within
/// `specular_cone` of the mirror direction drop out.
#[derive(Clone, Debug, PartialEq)]
pub struct StructuredLight {
    /// Projector position along the camera's x axis (m).
    pub baseline: f64,
    pub noise_a: f64,
    pub noise_b: f64,
    /// Radians from the surface normal.
    pub max_incidence: f64,
    pub specular_cone: f64,
    pub min_range: f64,
    pub max_range: f64,
}

impl Default for StructuredLight {
    fn default() -> Self {
        StructuredLight {
            baseline: 0.12,
            noise_a: 0.0001,
            noise_b: 0.0002,
            max_incidence: 80f64.to_radians(),
            specular_cone: 3f64.to_radians(),
            min_range: 0.3,
            max_range: 2.0,
        }
    }
}

/// Intel RealSense D4xx stereo depth: RMS depth error `z² · subpixel / (f · baseline)` (f in
/// pixels), pixels the right imager cannot see are invalid, holes along depth edges, nothing
/// nearer than `min_range`.
#[derive(Clone, Debug, PartialEq)]
pub struct Realsense {
    pub baseline: f64,
    /// Horizontal field of view (rad) of the depth imager.
    pub hfov: f64,
    pub subpixel: f64,
    pub min_range: f64,
    pub max_range: f64,
    /// A pixel whose neighbour differs in depth by more than this fraction of its depth is a hole.
    pub edge_jump: f64,
}

impl Realsense {
    /// D415: 55 mm baseline, 65° HFOV, min-Z ≈ 0.45 m at full resolution.
    pub fn d415() -> Self {
        Realsense {
            baseline: 0.055,
            hfov: 65f64.to_radians(),
            subpixel: 0.08,
            min_range: 0.45,
            max_range: 3.0,
            edge_jump: 0.03,
        }
    }
    /// D435: 50 mm baseline, 90° HFOV, min-Z ≈ 0.28 m at full resolution.
    pub fn d435() -> Self {
        Realsense {
            baseline: 0.050,
            hfov: 90f64.to_radians(),
            subpixel: 0.08,
            min_range: 0.28,
            max_range: 3.0,
            edge_jump: 0.03,
        }
    }
    /// Intrinsics of a `width × height` depth image with this model's HFOV.
    pub fn intrinsics(&self, width: u32, height: u32) -> Intrinsics {
        let f = width as f64 / 2.0 / (self.hfov / 2.0).tan();
        Intrinsics {
            width: Some(width),
            height: Some(height),
            ..Intrinsics::pinhole(
                f,
                f,
                (width as f64 - 1.0) / 2.0,
                (height as f64 - 1.0) / 2.0,
            )
        }
    }
    /// Depth RMS error (m) at depth `z` for focal length `f` (pixels).
    pub fn depth_rms(&self, z: f64, f: f64) -> f64 {
        z * z * self.subpixel / (f * self.baseline)
    }
}

/// One rendered capture; every per-pixel vector is `width × height`, row-major.
#[derive(Clone, Debug)]
pub struct Capture {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// Ordered cloud in the camera frame, NaN where invalid, normals included.
    pub cloud: PointCloud,
    /// z in metres, NaN where invalid.
    pub depth: Vec<f32>,
    /// Noise-free z of whatever the camera sees (NaN: nothing), before the sensor model.
    pub true_depth: Vec<f32>,
    /// Lambertian intensity 0..255 (checkerboard textured, anti-aliased).
    pub intensity: Vec<u8>,
    /// Index into `label_names` of the object each pixel sees (0: nothing).
    pub labels: Vec<u16>,
    pub label_names: Vec<String>,
}

/// splitmix64's increment.
pub(crate) const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// splitmix64's output function.
pub(crate) fn splitmix_finalize(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// splitmix64: a counter-based generator, so that noise is a pure function of (seed, pixel).
fn mix(z: u64) -> u64 {
    splitmix_finalize(z.wrapping_add(GOLDEN_GAMMA))
}

/// A standard normal sample determined by `(seed, key)` (Box–Muller).
fn gauss(seed: u64, key: u64) -> f64 {
    let a = mix(seed ^ mix(key));
    let b = mix(a);
    let u1 = ((a >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Box-filtered 1-D square wave (−1)^floor(u) over `[u − w/2, u + w/2]`.
fn filtered_wave(u: f64, w: f64) -> f64 {
    let g = |x: f64| 1.0 - ((x.rem_euclid(2.0)) - 1.0).abs();
    if w < 1e-9 {
        return if u.floor().rem_euclid(2.0) == 0.0 {
            1.0
        } else {
            -1.0
        };
    }
    ((g(u + w / 2.0) - g(u - w / 2.0)) / w).clamp(-1.0, 1.0)
}

/// Reflectance of the board at `(x, y)` (target frame), box-filtered over a `wx × wy` footprint:
/// black and white squares, a white margin of one square.
pub fn checker_albedo(c: &Checker, x: f64, y: f64, wx: f64, wy: f64) -> f64 {
    let s = c.square;
    let (x0, x1) = (-s, c.cols as f64 * s);
    let (y0, y1) = (-s, c.rows as f64 * s);
    // Coverage of the squares' area in the footprint.
    let cover = |lo: f64, hi: f64, u: f64, w: f64| {
        let (a, b) = (u - w / 2.0, u + w / 2.0);
        if w < 1e-12 {
            return if u >= lo && u <= hi { 1.0 } else { 0.0 };
        }
        ((b.min(hi) - a.max(lo)) / w).clamp(0.0, 1.0)
    };
    let inside = cover(x0, x1, x, wx) * cover(y0, y1, y, wy);
    // (−1)^(i+j) with square (0,0) at [0, s)²: +1 → black.
    let v = filtered_wave(x / s, wx / s) * filtered_wave(y / s, wy / s);
    let black = 0.5 + 0.5 * v;
    let (white, dark) = (0.9, 0.06);
    let squares = white + (dark - white) * black;
    inside * squares + (1.0 - inside) * white
}

/// Unit ray directions (camera frame) through every pixel, distortion inverted.
pub fn pixel_rays(k: &Intrinsics, width: u32, height: u32) -> Vec<V3> {
    (0..width as usize * height as usize)
        .into_par_iter()
        .map(|i| {
            let (u, v) = ((i % width as usize) as f64, (i / width as usize) as f64);
            let (x, y) = k.undistort_pixel(u, v);
            Vector3::new(x, y, 1.0).normalize().cast::<f32>()
        })
        .collect()
}

/// Render one capture of `scene` from a camera at `T_scene_camera`.
pub fn render(
    scene: &Scene,
    t_scene_camera: &Isometry3<f64>,
    k: &Intrinsics,
    width: u32,
    height: u32,
    model: &Model,
    seed: u64,
) -> Capture {
    let rays = pixel_rays(k, width, height);
    render_with_rays(scene, t_scene_camera, k, width, height, &rays, model, seed)
}

/// What one pixel sees, before the sensor model.
struct Px {
    p: [f32; 3],
    n: [f32; 3],
    z_true: f32,
    intensity: u8,
    label: u16,
}

/// [`render`] with precomputed [`pixel_rays`] (reuse them across frames of one camera).
#[allow(clippy::too_many_arguments)]
pub fn render_with_rays(
    scene: &Scene,
    t_scene_camera: &Isometry3<f64>,
    k: &Intrinsics,
    width: u32,
    height: u32,
    rays: &[V3],
    model: &Model,
    seed: u64,
) -> Capture {
    let (w, h) = (width as usize, height as usize);
    let t_sc: Isometry3<f32> = t_scene_camera.cast();
    let (baseline, max_range) = match model {
        Model::Ideal => (0.0, 100.0),
        Model::StructuredLight(s) => (s.baseline, s.max_range),
        Model::Realsense(r) => (r.baseline, r.max_range),
    };
    let cam = PixelCaster {
        scene,
        rot_sc: t_sc.rotation,
        rot_cs: t_sc.rotation.inverse(),
        origin: t_sc.translation.vector,
        emitter: (t_sc * Point3::new(baseline as f32, 0.0, 0.0)).coords,
        baseline,
        tmax: max_range as f32 * 1.5,
        fpix: (k.fx + k.fy) / 2.0,
        cos_limits: match model {
            Model::StructuredLight(s) => (s.max_incidence.cos(), s.specular_cone.cos()),
            _ => (0.0, 0.0),
        },
        model,
        seed,
    };
    let n = w * h;
    let mut points = vec![[0f32; 3]; n];
    let mut normals = vec![[0f32; 3]; n];
    let mut depth = vec![0f32; n];
    let mut true_depth = vec![0f32; n];
    let mut intensity = vec![0u8; n];
    let mut labels = vec![0u16; n];
    // What every pixel's ray hits, the whole frame at once, shaded as it is found, with the
    // sensor model's cheap validity tests and its depth noise; then the shadow rays to the
    // emitter of the pixels that pass (a shadowed pixel has no measurement). Every buffer is
    // written in place, band by band, by the thread that casts the band.
    let band = (frame_cast::BAND_ROWS * w).max(1);
    let bands = (
        points.par_chunks_mut(band),
        normals.par_chunks_mut(band),
        depth.par_chunks_mut(band),
        true_depth.par_chunks_mut(band),
        intensity.par_chunks_mut(band),
        labels.par_chunks_mut(band),
    )
        .into_par_iter();
    let shadows = match model {
        Model::Ideal => None,
        Model::StructuredLight(StructuredLight {
            min_range,
            max_range,
            ..
        })
        | Model::Realsense(Realsense {
            min_range,
            max_range,
            ..
        }) => (baseline != 0.0).then_some(frame_cast::ShadowRays {
            emitter: cam.emitter,
            eps: 1e-4,
            depths: [*min_range as f32, *max_range as f32],
        }),
    };
    frame_cast::cast_frame(
        scene,
        &t_sc,
        rays,
        w,
        cam.tmax,
        shadows.as_ref(),
        bands,
        |(p, nr, z, zt, it, lb), j, i, hit| {
            let (mut px, shadow) = cam.pixel(&rays[i], hit.as_ref());
            match (cam.model, shadow) {
                (Model::Ideal, _) => {}
                (_, Some(_)) => cam.measure(i, &rays[i], &mut px.p),
                // Failed a validity test: no measurement.
                (_, None) => (px.p, px.n) = ([f32::NAN; 3], [f32::NAN; 3]),
            }
            p[j] = px.p;
            nr[j] = px.n;
            z[j] = px.p[2];
            zt[j] = px.z_true;
            it[j] = px.intensity;
            lb[j] = px.label;
            shadow
        },
        |(p, nr, z, ..), j| {
            p[j] = [f32::NAN; 3];
            nr[j] = [f32::NAN; 3];
            z[j] = f32::NAN;
        },
    );
    if let Model::Realsense(r) = model {
        // Edge holes: drop pixels next to a depth jump (on both sides).
        let zt = &true_depth;
        let edge: Vec<bool> = (0..n)
            .into_par_iter()
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let z = zt[i];
                let nb = [
                    (x > 0).then(|| i - 1),
                    (x + 1 < w).then(|| i + 1),
                    (y > 0).then(|| i - w),
                    (y + 1 < h).then(|| i + w),
                ];
                nb.iter().flatten().any(|&j| {
                    let zj = zt[j];
                    z.is_nan() != zj.is_nan()
                        || (!z.is_nan() && ((z - zj).abs() as f64) > r.edge_jump * z as f64)
                })
            })
            .collect();
        let nan = f32::NAN;
        for i in 0..n {
            if edge[i] {
                points[i] = [nan; 3];
                normals[i] = [nan; 3];
                depth[i] = nan;
            }
        }
    }
    Capture {
        width,
        height,
        intrinsics: Intrinsics {
            width: Some(width),
            height: Some(height),
            ..k.clone()
        },
        cloud: PointCloud {
            points,
            normals: Some(normals),
            colors: None,
            width: w,
            height: h,
            frame: "camera".into(),
        },
        depth,
        true_depth,
        intensity,
        labels,
        label_names: scene.labels.clone(),
    }
}

/// Everything a pixel's ray needs that is the same for the whole frame.
struct PixelCaster<'a> {
    scene: &'a Scene,
    /// Rotation of `T_scene_camera` and its inverse.
    rot_sc: UnitQuaternion<f32>,
    rot_cs: UnitQuaternion<f32>,
    /// Camera centre and emitter (projector / right imager) in the scene frame.
    origin: V3,
    emitter: V3,
    baseline: f64,
    tmax: f32,
    /// Mean focal length (pixels).
    fpix: f64,
    /// Structured light: cosines of `max_incidence` and `specular_cone`.
    cos_limits: (f64, f64),
    model: &'a Model,
    seed: u64,
}

impl PixelCaster<'_> {
    /// What pixel ray `dc` (camera frame, unit) sees through `hit`, before the sensor model,
    /// and for a pixel that passes the model's cheap validity tests, the scene point its shadow
    /// ray starts at (`None` for the ideal model, whose hits are all valid).
    #[inline]
    fn pixel(&self, dc: &V3, hit: Option<&SceneHit>) -> (Px, Option<V3>) {
        let nan = f32::NAN;
        let none = Px {
            p: [nan; 3],
            n: [nan; 3],
            z_true: nan,
            intensity: 0,
            label: 0,
        };
        let (scene, origin, emitter) = (self.scene, self.origin, self.emitter);
        let dc = *dc;
        let d = self.rot_sc * dc;
        let Some(hit) = hit else {
            return (none, None);
        };
        let inst = &scene.instances[hit.instance];
        let pc = dc * hit.t; // camera frame
        let ps = origin + d * hit.t;
        let n_s = hit.normal;
        let cos_view = (-d).dot(&n_s).max(0.0);
        // Lighting from the emitter (the camera for the ideal model).
        let light = if self.baseline != 0.0 {
            emitter
        } else {
            origin
        };
        let to_light = (light - ps).normalize();
        let cos_light = to_light.dot(&n_s).max(0.0);
        let mut albedo = inst.material.albedo as f64;
        if let Some(c) = &inst.checker {
            if hit.local.z.abs() < 1e-4 {
                // Pixel footprint on the board from the view distance and the slant.
                let foot = hit.t as f64 / self.fpix;
                let slant = 1.0 / (cos_view as f64).max(0.2);
                albedo = checker_albedo(
                    c,
                    hit.local.x as f64,
                    hit.local.y as f64,
                    foot * slant,
                    foot * slant,
                );
            }
        }
        let intensity = (255.0 * (0.08 + 0.92 * albedo * cos_light as f64)).clamp(0.0, 255.0) as u8;
        let n_c = self.rot_cs * n_s;
        let out = Px {
            p: pc.into(),
            n: n_c.into(),
            z_true: pc.z,
            intensity,
            label: inst.label,
        };
        let z = pc.z as f64;
        let needs_shadow = match self.model {
            Model::Ideal => false,
            Model::StructuredLight(s) => {
                // A steep, mirrored or out-of-range pixel needs no shadow ray.
                let (cos_incidence, cos_specular) = self.cos_limits;
                let steep = (cos_view as f64) < cos_incidence || (cos_light as f64) < cos_incidence;
                let mirror = inst.material.specular && {
                    let r = n_s * (2.0 * n_s.dot(&to_light)) - to_light;
                    (r.dot(&(-d)) as f64) > cos_specular
                };
                !steep && !mirror && z >= s.min_range && z <= s.max_range
            }
            Model::Realsense(r) => z >= r.min_range && z <= r.max_range,
        };
        (out, needs_shadow.then_some(ps))
    }

    /// Adds the model's depth noise (keyed by pixel index `i`) to the valid point `p`, the
    /// noise-free hit along pixel ray `dc`.
    #[inline]
    fn measure(&self, i: usize, dc: &V3, p: &mut [f32; 3]) {
        let z = p[2] as f64;
        let key = i as u64;
        let zn = match self.model {
            Model::Ideal => return,
            Model::StructuredLight(s) => {
                let sigma = s.noise_a + s.noise_b * z * z;
                z + sigma * gauss(self.seed, key)
            }
            Model::Realsense(r) => z + r.depth_rms(z, self.fpix) * gauss(self.seed, key),
        };
        *p = (dc * (zn as f32 / dc.z)).into();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filtered_checker_is_exact_away_from_edges_and_grey_on_them() {
        let c = Checker {
            cols: 4,
            rows: 3,
            square: 0.02,
        };
        assert!((checker_albedo(&c, 0.01, 0.01, 0.0, 0.0) - 0.06).abs() < 1e-12);
        assert!((checker_albedo(&c, 0.03, 0.01, 0.0, 0.0) - 0.9).abs() < 1e-12);
        // A footprint centred on an edge sees half of each.
        assert!((checker_albedo(&c, 0.02, 0.01, 0.004, 0.001) - 0.48).abs() < 1e-9);
        // Large footprints average to grey; the margin is white.
        assert!((checker_albedo(&c, 0.03, 0.02, 0.06, 0.06) - 0.48).abs() < 1e-9);
        assert!((checker_albedo(&c, -0.05, 0.01, 0.0, 0.0) - 0.9).abs() < 1e-12);
    }

    #[test]
    fn gaussian_samples_have_unit_variance() {
        let n = 20000;
        let s: Vec<f64> = (0..n).map(|i| gauss(7, i)).collect();
        let mean = s.iter().sum::<f64>() / n as f64;
        let var = s.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.04,
            "{mean} {var}"
        );
    }
}
