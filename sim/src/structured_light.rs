//! The camera images a structured-light sensor captures while its projector shows a pattern
//! sequence: what `drivers::sensor::structured_light` decodes.
//!
//! Per camera pixel the scene is ray-cast once; the hit point is lit by the projector when it
//! projects inside the projector image, faces it and nothing lies between (otherwise: shadow).
//! Grey level = albedo · (ambient + projector irradiance · pattern) with the irradiance falling
//! off with distance² and the cosine of incidence; specular materials saturate near the mirror
//! direction; shot and read noise; 12-bit output. The pattern is averaged over the pixel's
//! footprint on the projector image plus the projector's defocus, so stripe edges blur as in a
//! real camera (the decoder's masks see the same difficulties as on hardware).
//!
//! Frames: `T_scene_camera` places the camera (OpenCV optical frame) in the scene;
//! the projector sits at `T_camera_projector` from the projector model.

use crate::sensors::{checker_albedo, pixel_rays, Scene};
use cell_types::Intrinsics;
use drivers::sensor::structured_light::{
    Acquisition, PatternSequence, PatternSource, ProjectorModel,
};
use drivers::sensor::{BoxFuture, SensorError, SensorInfo, SensorSettings};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::sync::Arc;
use std::time::SystemTime;

/// Light and camera response, in digital numbers (DN) of a 12-bit camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Lighting {
    /// Ambient irradiance reaching every surface (DN for albedo 1).
    pub ambient: f64,
    /// Projector irradiance at `reference_distance`, normal incidence (DN for albedo 1).
    pub projector_power: f64,
    pub reference_distance: f64,
    /// Read noise σ (DN).
    pub read_noise: f64,
    /// Shot noise: variance grows by this many DN² per DN of signal.
    pub shot_noise: f64,
    /// Full scale (4095 for 12 bits).
    pub max_dn: u16,
    /// Projector defocus, projector pixels (box width added to the pixel footprint).
    pub projector_blur: f64,
    /// Mirror reflections of the projector within this angle (rad) saturate specular materials.
    pub specular_cone: f64,
}

impl Default for Lighting {
    fn default() -> Self {
        Lighting {
            ambient: 150.0,
            projector_power: 3000.0,
            reference_distance: 0.7,
            read_noise: 2.0,
            shot_noise: 0.25,
            max_dn: 4095,
            projector_blur: 0.5,
            specular_cone: 3f64.to_radians(),
        }
    }
}

/// A structured-light sensor in the scene.
#[derive(Clone, Debug)]
pub struct PatternCamera {
    pub intrinsics: Intrinsics,
    pub width: u32,
    pub height: u32,
    /// `T_scene_camera`.
    pub pose: Isometry3<f64>,
    pub projector: ProjectorModel,
    pub sequence: PatternSequence,
    pub lighting: Lighting,
    /// Nothing farther than this is seen (m).
    pub max_range: f64,
}

/// The captured sequence plus the truth tests compare with.
#[derive(Clone, Debug)]
pub struct PatternCapture {
    pub width: u32,
    pub height: u32,
    /// One 12-bit image per sequence frame, row-major.
    pub images: Vec<Vec<u16>>,
    /// Noise-free z (camera frame) of what each pixel sees, NaN: nothing.
    pub true_depth: Vec<f32>,
    /// Whether the projector illuminates what the pixel sees.
    pub lit: Vec<bool>,
}

/// Samples of the pattern across a pixel footprint.
const FOOTPRINT_SAMPLES: usize = 4;

struct PixelLight {
    z: f32,
    lit: bool,
    /// Grey level = base + gain · pattern, before noise.
    base: f64,
    gain: f64,
    /// Projector column at the centre and footprint width (projector pixels).
    u: f64,
    w: f64,
    saturate: bool,
}

/// Render the whole pattern sequence as seen by `cam`, noise drawn from `seed`.
pub fn render_patterns(scene: &Scene, cam: &PatternCamera, seed: u64) -> PatternCapture {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let rays = pixel_rays(&cam.intrinsics, cam.width, cam.height);
    let t_sc = cam.pose;
    let t_sp = cam.pose * cam.projector.t_camera_projector;
    let t_ps = t_sp.inverse();
    let p_center = t_sp.translation.vector;
    let pk = &cam.projector.projector;
    let (pw, ph) = (cam.sequence.width as f64, cam.sequence.height as f64);
    let light = &cam.lighting;
    let origin: Vector3<f32> = t_sc.translation.vector.cast();
    let project_u = |x: &Vector3<f64>| -> Option<(f64, f64)> {
        let q = t_ps * Point3::from(*x);
        (q.z > 1e-6).then(|| (pk.fx * q.x / q.z + pk.cx, pk.fy * q.y / q.z + pk.cy))
    };
    let px: Vec<PixelLight> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let dark = PixelLight {
                z: f32::NAN,
                lit: false,
                base: 0.0,
                gain: 0.0,
                u: 0.0,
                w: 0.0,
                saturate: false,
            };
            let d_cam = rays[i];
            let d: Vector3<f32> = t_sc.rotation.cast() * d_cam;
            let Some(hit) = scene.cast(&origin, &d, cam.max_range as f32) else {
                return dark;
            };
            let inst = &scene.instances[hit.instance];
            let x = (origin + d * hit.t).cast::<f64>();
            let n = hit.normal.cast::<f64>();
            let z = d_cam.z * hit.t;
            let albedo = match &inst.checker {
                Some(c) => checker_albedo(c, hit.local.x as f64, hit.local.y as f64, 0.0, 0.0),
                None => inst.material.albedo as f64,
            };
            let base_dark = albedo * light.ambient;
            let unlit = PixelLight {
                z,
                base: base_dark,
                ..dark
            };
            let Some((u, v)) = project_u(&x) else {
                return unlit;
            };
            if !(-0.5..pw - 0.5).contains(&u) || !(-0.5..ph - 0.5).contains(&v) {
                return unlit;
            }
            let to_p = p_center - x;
            let dist = to_p.norm();
            let l = to_p / dist;
            let cos_i = n.dot(&l);
            if cos_i <= 0.0 {
                return unlit;
            }
            let xf: Vector3<f32> = x.cast();
            let pf: Vector3<f32> = p_center.cast();
            if scene.occluded(&xf, &pf, 1e-4) {
                return unlit;
            }
            let irr = light.projector_power * cos_i * (light.reference_distance / dist).powi(2);
            // Footprint: where the neighbouring pixels' rays meet the tangent plane, in projector
            // columns.
            let o64 = origin.cast::<f64>();
            let plane_d = n.dot(&(x - o64));
            let mut wfoot = 0.0;
            for (du, dv) in [(1.0, 0.0), (0.0, 1.0)] {
                let (uc, vc) = ((i % w) as f64 + du, (i / w) as f64 + dv);
                let (xn, yn) = cam.intrinsics.undistort_pixel(uc, vc);
                let dn = t_sc.rotation * Vector3::new(xn, yn, 1.0);
                let den = n.dot(&dn);
                if den.abs() > 1e-9 {
                    let xq = o64 + dn * (plane_d / den);
                    if let Some((uq, _)) = project_u(&xq) {
                        wfoot += (uq - u).abs();
                    }
                }
            }
            let saturate = inst.material.specular && {
                let view = (o64 - x).normalize();
                let mirror = 2.0 * cos_i * n - l;
                mirror.dot(&view).clamp(-1.0, 1.0).acos() < light.specular_cone
            };
            PixelLight {
                z,
                lit: true,
                base: base_dark,
                gain: albedo * irr,
                u,
                w: wfoot.min(cam.sequence.period as f64) + light.projector_blur,
                saturate,
            }
        })
        .collect();
    let max = light.max_dn as f64;
    let images = (0..cam.sequence.len())
        .into_par_iter()
        .map(|k| {
            let mut img = vec![0u16; w * h];
            for (r, row) in img.chunks_mut(w).enumerate() {
                let mut rng = ChaCha8Rng::seed_from_u64(
                    seed ^ ((k as u64) << 40) ^ ((r as u64) << 8) ^ 0x5eed,
                );
                for (c, out) in row.iter_mut().enumerate() {
                    let p = &px[r * w + c];
                    if p.z.is_nan() {
                        *out = gauss(&mut rng)
                            .mul_add(light.read_noise, 0.0)
                            .clamp(0.0, max) as u16;
                        continue;
                    }
                    let mut signal = p.base;
                    if p.lit {
                        let pattern = (0..FOOTPRINT_SAMPLES)
                            .map(|s| {
                                let f = (s as f64 + 0.5) / FOOTPRINT_SAMPLES as f64 - 0.5;
                                cam.sequence.intensity(k, p.u + f * p.w)
                            })
                            .sum::<f64>()
                            / FOOTPRINT_SAMPLES as f64;
                        signal += p.gain * pattern;
                        if p.saturate && pattern > 0.05 {
                            signal = max;
                        }
                    }
                    let sigma = (light.read_noise.powi(2) + light.shot_noise * signal).sqrt();
                    *out = (signal + sigma * gauss(&mut rng)).round().clamp(0.0, max) as u16;
                }
            }
            img
        })
        .collect();
    PatternCapture {
        width: cam.width,
        height: cam.height,
        images,
        true_depth: px.iter().map(|p| p.z).collect(),
        lit: px.iter().map(|p| p.lit).collect(),
    }
}

/// A standard normal sample (Box–Muller).
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Where the scene and the camera are at the instant of a capture (the simulated cell moves the
/// robot, and with it an eye-in-hand sensor): the scene and `T_scene_camera`.
pub type SceneProvider = Box<dyn FnMut() -> (Arc<Scene>, Isometry3<f64>) + Send>;

/// The simulated projector + camera behind `drivers`' [`StructuredLightSensor`]
/// (`drivers::sensor::structured_light::StructuredLightSensor`): every capture renders the
/// sequence in the provider's current scene, with fresh noise.
pub struct SimPatternSource {
    /// Camera, projector and lighting; `pose` is replaced by the provider's at each capture.
    pub camera: PatternCamera,
    pub info: SensorInfo,
    provider: SceneProvider,
    seed: u64,
    captures: u64,
}

impl SimPatternSource {
    pub fn new(
        camera: PatternCamera,
        info: SensorInfo,
        provider: SceneProvider,
        seed: u64,
    ) -> Self {
        SimPatternSource {
            camera,
            info,
            provider,
            seed,
            captures: 0,
        }
    }
}

impl PatternSource for SimPatternSource {
    fn info(&self) -> SensorInfo {
        self.info.clone()
    }

    fn acquire<'a>(
        &'a mut self,
        sequence: &'a PatternSequence,
        _settings: &'a SensorSettings,
    ) -> BoxFuture<'a, Result<Acquisition, SensorError>> {
        Box::pin(async move {
            if *sequence != self.camera.sequence {
                return Err(SensorError::Settings {
                    field: "sequence",
                    message: "the simulated projector is set up for another pattern sequence"
                        .into(),
                });
            }
            let (scene, pose) = (self.provider)();
            let mut cam = self.camera.clone();
            cam.pose = pose;
            let seed = self
                .seed
                .wrapping_add(self.captures.wrapping_mul(0x9E37_79B9));
            self.captures += 1;
            let timestamp = SystemTime::now();
            let cap = tokio::task::spawn_blocking(move || render_patterns(&scene, &cam, seed))
                .await
                .map_err(|e| SensorError::Capture(format!("render task failed: {e}")))?;
            Ok(Acquisition {
                width: cap.width,
                height: cap.height,
                bits: 12,
                images: cap.images,
                timestamp,
            })
        })
    }
}
