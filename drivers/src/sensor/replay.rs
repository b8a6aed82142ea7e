//! A [`Sensor`] that replays recorded captures from a folder (or one cloud file):
//!
//! - a recording written by [`super::record::Recorder`] (`recording.json` + PCD + PNG):
//!   replayed exactly, with the recorded timestamps, intrinsics and frame names;
//! - a BOP scene folder (`scene_camera.json` with `cam_K` and `depth_scale`, `depth/*.png`,
//!   optional `rgb/*.png` or `gray/*.png`);
//! - PNG16 depth images with intrinsics JSON (`intrinsics.json` next to `depth/`, or the
//!   sensor's `intrinsics`/`intrinsics_file`), depth in units of `depth_scale` metres
//!   (default 0.001), optional `rgb/` or `gray/` images of the same name; pixels are
//!   back-projected through the intrinsics, lens distortion removed;
//! - `*.pcd` / `*.ply` clouds ([`crate::cloud_file`]: PCD `ascii`/`binary`/`binary_compressed`,
//!   PLY `ascii`/`binary_little_endian`/`binary_big_endian`), in name order; a PLY cloud the file
//!   does not order itself is ordered when the intrinsics' width × height equals its vertex count.
//!
//! Depth-image sources have no stored time: their frames are stamped when captured.
//! After the last frame, `capture` fails with a clear "end of recording" error unless the
//! sensor loops (`loop = true`). With `realtime = true` a recording is replayed at its
//! recorded pace: a capture waits for the recorded interval since the previous one (and so
//! times out, as a real camera would, when the timeout is shorter).

use super::record::{FrameEntry, Manifest, FORMAT, MANIFEST};
use super::{BoxFuture, Frame, Health, Image, Sensor, SensorError, SensorInfo, SensorSettings};
use crate::cloud_file::{extension, pcd, ply};
use cell_types::{Intrinsics, PointCloud};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    #[error("{path}: {problem}")]
    File { path: PathBuf, problem: String },
    #[error("replay source {path}: {problem}")]
    Source { path: PathBuf, problem: String },
}

fn file_err(path: &Path, problem: impl Into<String>) -> ReplayError {
    ReplayError::File {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

/// How a replay sensor behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOptions {
    /// Start again at the first frame after the last one (otherwise: an end-of-recording error).
    pub looping: bool,
    /// Replay a recording at its recorded pace.
    pub realtime: bool,
    /// Metres per unit of a PNG16 depth image (not used for BOP, which has its own).
    pub depth_scale: f64,
    /// Camera frame name of frames whose source does not store one.
    pub camera_frame: String,
    /// Intrinsics for sources that do not store them (depth images, clouds); overrides an
    /// `intrinsics.json` in the folder.
    pub intrinsics: Option<Intrinsics>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            looping: false,
            realtime: false,
            depth_scale: 0.001,
            camera_frame: "camera".into(),
            intrinsics: None,
        }
    }
}

/// One frame of the source, found when the sensor opens and read when it is captured.
#[derive(Debug, Clone)]
enum Item {
    Recorded(Box<FrameEntry>),
    Depth {
        depth: PathBuf,
        image: Option<PathBuf>,
        intrinsics: Intrinsics,
        /// metres per unit
        scale: f64,
    },
    Cloud(PathBuf),
}

/// The replay sensor.
pub struct ReplaySensor {
    name: String,
    source: PathBuf,
    dir: PathBuf,
    items: Vec<Item>,
    next: usize,
    options: ReplayOptions,
    settings: SensorSettings,
    intrinsics: Intrinsics,
    health: Health,
    /// When the previous frame was delivered, and its recorded timestamp.
    last: Option<(Instant, u64)>,
}

impl ReplaySensor {
    /// Opens `source` (a folder or one `.pcd`/`.ply` file) and indexes its frames; nothing is
    /// decoded until captured, except what the intrinsics need.
    pub fn open(
        name: impl Into<String>,
        source: impl Into<PathBuf>,
        options: ReplayOptions,
    ) -> Result<Self, ReplayError> {
        let source: PathBuf = source.into();
        let src_err = |problem: String| ReplayError::Source {
            path: source.clone(),
            problem,
        };
        if !(options.depth_scale.is_finite() && options.depth_scale > 0.0) {
            return Err(src_err(format!(
                "depth_scale must be > 0 m, got {}",
                options.depth_scale
            )));
        }
        let (dir, items) = if source.is_file() {
            let dir = source.parent().unwrap_or(Path::new(".")).to_path_buf();
            (dir, vec![Item::Cloud(source.clone())])
        } else if source.is_dir() {
            (source.clone(), index_folder(&source, &options)?)
        } else {
            return Err(src_err("no such file or folder".into()));
        };
        if items.is_empty() {
            return Err(src_err(
                "holds no frames (expected recording.json, scene_camera.json, depth/*.png or *.pcd/*.ply)"
                    .into(),
            ));
        }
        let intrinsics = match &items[0] {
            Item::Recorded(e) => e.intrinsics.clone(),
            Item::Depth { intrinsics, .. } => intrinsics.clone(),
            Item::Cloud(p) => cloud_intrinsics(&dir, &options, p)?,
        };
        Ok(ReplaySensor {
            name: name.into(),
            source,
            dir,
            items,
            next: 0,
            options,
            settings: SensorSettings {
                min_range: 0.0,
                max_range: 1000.0,
                ..SensorSettings::default()
            },
            intrinsics,
            health: Health::Ok,
            last: None,
        })
    }

    /// Number of frames in the source.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Index of the frame the next capture returns.
    pub fn position(&self) -> usize {
        self.next
    }

    /// Reads frame `index` of the source now (blocking file I/O).
    pub fn read_frame(&self, index: usize) -> Result<Frame, ReplayError> {
        let item = self.items.get(index).ok_or_else(|| ReplayError::Source {
            path: self.source.clone(),
            problem: format!("frame {index} does not exist ({} frames)", self.items.len()),
        })?;
        load(item, &self.dir, &self.options, &self.settings)
    }
}

impl Sensor for ReplaySensor {
    fn info(&self) -> SensorInfo {
        SensorInfo {
            name: self.name.clone(),
            model: "replay".into(),
            serial: self.source.display().to_string(),
            firmware: None,
        }
    }

    fn intrinsics(&self) -> Intrinsics {
        self.intrinsics.clone()
    }

    fn settings(&self) -> SensorSettings {
        self.settings.clone()
    }

    /// Exposure and gain are what was recorded and cannot change (any value is accepted and
    /// ignored); the range limits drop points; normals are returned when the source has them.
    fn set_settings(&mut self, settings: SensorSettings) -> Result<(), SensorError> {
        settings.validate()?;
        self.settings = settings;
        Ok(())
    }

    fn health(&self) -> Health {
        self.health.clone()
    }

    fn capture(&mut self, timeout: Duration) -> BoxFuture<'_, Result<Frame, SensorError>> {
        Box::pin(async move {
            if self.next >= self.items.len() {
                if !self.options.looping {
                    return Err(SensorError::Capture(format!(
                        "replay {:?}: end of recording: all {} frames of {} were returned",
                        self.name,
                        self.items.len(),
                        self.source.display()
                    )));
                }
                self.next = 0;
                self.last = None;
            }
            let item = self.items[self.next].clone();
            let wait = match (&item, self.last, self.options.realtime) {
                (Item::Recorded(e), Some((at, ts)), true) => {
                    let interval = Duration::from_nanos(e.timestamp_ns.saturating_sub(ts));
                    interval.saturating_sub(at.elapsed())
                }
                _ => Duration::ZERO,
            };
            let (dir, options, settings) = (
                self.dir.clone(),
                self.options.clone(),
                self.settings.clone(),
            );
            let work = async move {
                tokio::time::sleep(wait).await;
                tokio::task::spawn_blocking(move || load(&item, &dir, &options, &settings))
                    .await
                    .map_err(|e| SensorError::Capture(format!("replay reader: {e}")))
            };
            let result = tokio::time::timeout(timeout, work)
                .await
                .map_err(|_| SensorError::Timeout(timeout))?;
            match result? {
                Ok(frame) => {
                    let ts = match &self.items[self.next] {
                        Item::Recorded(e) => e.timestamp_ns,
                        _ => 0,
                    };
                    self.last = Some((Instant::now(), ts));
                    self.next += 1;
                    self.health = Health::Ok;
                    Ok(frame)
                }
                Err(e) => {
                    // A corrupt frame is skipped, so the next capture moves on.
                    self.next += 1;
                    self.health = Health::Degraded(e.to_string());
                    Err(SensorError::Capture(e.to_string()))
                }
            }
        })
    }
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ReplayError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| file_err(path, format!("invalid JSON: {e}")))
}

/// Files of `dir` with one of `exts` (lower case), sorted by name.
fn files_with(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>, ReplayError> {
    let rd = std::fs::read_dir(dir).map_err(|e| file_err(dir, e.to_string()))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && exts.contains(&extension(p).as_str()))
        .collect();
    v.sort();
    Ok(v)
}

fn folder_intrinsics(
    dir: &Path,
    options: &ReplayOptions,
) -> Result<Option<Intrinsics>, ReplayError> {
    if let Some(k) = &options.intrinsics {
        return Ok(Some(k.clone()));
    }
    let p = dir.join("intrinsics.json");
    if p.is_file() {
        Ok(Some(read_json(&p)?))
    } else {
        Ok(None)
    }
}

fn cloud_intrinsics(
    dir: &Path,
    options: &ReplayOptions,
    cloud: &Path,
) -> Result<Intrinsics, ReplayError> {
    folder_intrinsics(dir, options)?.ok_or_else(|| {
        file_err(
            cloud,
            "a replayed cloud needs intrinsics: give the sensor `intrinsics` or `intrinsics_file`, or put intrinsics.json next to it",
        )
    })
}

/// The image of the same name in `rgb/` or `gray/`, if there is one.
fn companion_image(dir: &Path, stem: &str) -> Option<PathBuf> {
    ["rgb", "gray"]
        .iter()
        .map(|sub| dir.join(sub).join(format!("{stem}.png")))
        .find(|p| p.is_file())
}

fn index_folder(dir: &Path, options: &ReplayOptions) -> Result<Vec<Item>, ReplayError> {
    let manifest = dir.join(MANIFEST);
    if manifest.is_file() {
        let m: Manifest = read_json(&manifest)?;
        if m.format != FORMAT || m.version != super::record::VERSION {
            return Err(file_err(
                &manifest,
                format!(
                    "format {:?} version {} is not {FORMAT:?} version {}",
                    m.format,
                    m.version,
                    super::record::VERSION
                ),
            ));
        }
        return Ok(m
            .frames
            .into_iter()
            .map(|e| Item::Recorded(Box::new(e)))
            .collect());
    }
    let bop = dir.join("scene_camera.json");
    if bop.is_file() {
        return index_bop(dir, &bop);
    }
    let depth_dir = dir.join("depth");
    if depth_dir.is_dir() {
        let k = folder_intrinsics(dir, options)?.ok_or_else(|| ReplayError::Source {
            path: dir.to_path_buf(),
            problem: "PNG16 depth needs intrinsics: intrinsics.json in the folder, or the sensor's `intrinsics`/`intrinsics_file`".into(),
        })?;
        return files_with(&depth_dir, &["png"])?
            .into_iter()
            .map(|depth| {
                let stem = depth.file_stem().and_then(|s| s.to_str()).unwrap_or("");
                let image = companion_image(dir, stem);
                Ok(Item::Depth {
                    intrinsics: sized(&k, &depth)?,
                    depth,
                    image,
                    scale: options.depth_scale,
                })
            })
            .collect();
    }
    Ok(files_with(dir, &["pcd", "ply"])?
        .into_iter()
        .map(Item::Cloud)
        .collect())
}

/// `k` with the size of the image at `depth`; an error when `k` says another size.
fn sized(k: &Intrinsics, depth: &Path) -> Result<Intrinsics, ReplayError> {
    let (w, h) = image::image_dimensions(depth)
        .map_err(|e| file_err(depth, format!("not a readable PNG: {e}")))?;
    if k.width.is_some_and(|kw| kw != w) || k.height.is_some_and(|kh| kh != h) {
        return Err(file_err(
            depth,
            format!(
                "image is {w}×{h} but the intrinsics are for {}×{}",
                k.width.unwrap_or(0),
                k.height.unwrap_or(0)
            ),
        ));
    }
    Ok(Intrinsics {
        width: Some(w),
        height: Some(h),
        ..k.clone()
    })
}

#[derive(serde::Deserialize)]
struct BopCamera {
    #[serde(rename = "cam_K")]
    cam_k: [f64; 9],
    #[serde(default = "one")]
    depth_scale: f64,
}

fn one() -> f64 {
    1.0
}

fn index_bop(dir: &Path, scene_camera: &Path) -> Result<Vec<Item>, ReplayError> {
    let cams: std::collections::BTreeMap<String, serde_json::Value> = read_json(scene_camera)?;
    let mut ids = Vec::new();
    for (key, v) in cams {
        let id: u64 = key
            .parse()
            .map_err(|_| file_err(scene_camera, format!("key {key:?} is not an image id")))?;
        let cam: BopCamera = serde_json::from_value(v)
            .map_err(|e| file_err(scene_camera, format!("image {key}: {e}")))?;
        if !(cam.depth_scale.is_finite() && cam.depth_scale > 0.0) {
            return Err(file_err(
                scene_camera,
                format!(
                    "image {key}: depth_scale must be > 0, got {}",
                    cam.depth_scale
                ),
            ));
        }
        ids.push((id, cam));
    }
    ids.sort_by_key(|(id, _)| *id);
    ids.into_iter()
        .map(|(id, cam)| {
            let stem = format!("{id:06}");
            let depth = dir.join("depth").join(format!("{stem}.png"));
            let k = cam.cam_k;
            let intrinsics = Intrinsics::pinhole(k[0], k[4], k[2], k[5]);
            Ok(Item::Depth {
                intrinsics: sized(&intrinsics, &depth)?,
                image: companion_image(dir, &stem),
                depth,
                // BOP: depth_mm = value × depth_scale
                scale: cam.depth_scale * 1e-3,
            })
        })
        .collect()
}

/// Reads one frame.
fn load(
    item: &Item,
    dir: &Path,
    options: &ReplayOptions,
    settings: &SensorSettings,
) -> Result<Frame, ReplayError> {
    let mut frame = match item {
        Item::Recorded(e) => {
            let cloud_path = dir.join(&e.cloud);
            let mut cloud = read_pcd(&cloud_path)?;
            cloud.frame = e.cloud_frame.clone();
            let image = read_image8(&dir.join(&e.image))?;
            Frame {
                timestamp: UNIX_EPOCH + Duration::from_nanos(e.timestamp_ns),
                cloud,
                image,
                intrinsics: e.intrinsics.clone(),
                camera_frame: e.camera_frame.clone(),
            }
        }
        Item::Depth {
            depth,
            image,
            intrinsics,
            scale,
        } => {
            let cloud = back_project(depth, intrinsics, *scale, &options.camera_frame)?;
            let image = match image {
                Some(p) => read_image8(p)?,
                None => Image::mono(
                    cloud.width as u32,
                    cloud.height as u32,
                    vec![0; cloud.points.len()],
                ),
            };
            Frame {
                timestamp: SystemTime::now(),
                cloud,
                image,
                intrinsics: intrinsics.clone(),
                camera_frame: options.camera_frame.clone(),
            }
        }
        Item::Cloud(path) => {
            let k = cloud_intrinsics(dir, options, path)?;
            let mut cloud = if extension(path) == "ply" {
                read_ply(path, k.width.zip(k.height))?
            } else {
                read_pcd(path)?
            };
            cloud.frame = options.camera_frame.clone();
            // An unordered cloud (height 1) has no pixel grid for sized intrinsics to describe.
            let mut k = k;
            if cloud.height == 1
                && k.width.zip(k.height) != Some((cloud.width as u32, cloud.height as u32))
            {
                k.width = None;
                k.height = None;
            }
            let image = match &cloud.colors {
                Some(c) => Image::rgb(
                    cloud.width as u32,
                    cloud.height as u32,
                    c.iter().flatten().copied().collect(),
                ),
                None => Image::mono(
                    cloud.width as u32,
                    cloud.height as u32,
                    vec![0; cloud.points.len()],
                ),
            };
            Frame {
                timestamp: SystemTime::now(),
                cloud,
                image,
                intrinsics: k,
                camera_frame: options.camera_frame.clone(),
            }
        }
    };
    let source = match item {
        Item::Recorded(e) => dir.join(&e.cloud),
        Item::Depth { depth, .. } => depth.clone(),
        Item::Cloud(p) => p.clone(),
    };
    // A frame whose parts disagree (e.g. a 640×480 image next to a 320×240 cloud) is corrupt.
    frame.check().map_err(|e| file_err(&source, e))?;
    apply_range(&mut frame.cloud, settings);
    if !settings.normals {
        frame.cloud.normals = None;
    }
    Ok(frame)
}

/// Drops points whose z lies outside the settings' range (NaN, as for no measurement).
fn apply_range(cloud: &mut PointCloud, s: &SensorSettings) {
    let (lo, hi) = (s.min_range as f32, s.max_range as f32);
    for (i, p) in cloud.points.iter_mut().enumerate() {
        if p[2].is_finite() && (p[2] < lo || p[2] > hi) {
            *p = [f32::NAN; 3];
            if let Some(n) = cloud.normals.as_mut() {
                n[i] = [f32::NAN; 3];
            }
        }
    }
}

/// An 8-bit grey or RGB image (16-bit grey is reduced to its high byte, RGBA loses alpha).
fn read_image8(path: &Path) -> Result<Image, ReplayError> {
    let img =
        image::open(path).map_err(|e| file_err(path, format!("not a readable image: {e}")))?;
    let (w, h) = (img.width(), img.height());
    Ok(match img {
        image::DynamicImage::ImageLuma8(b) => Image::mono(w, h, b.into_raw()),
        image::DynamicImage::ImageLuma16(b) => {
            Image::mono(w, h, b.into_raw().iter().map(|v| (v >> 8) as u8).collect())
        }
        other => Image::rgb(w, h, other.to_rgb8().into_raw()),
    })
}

/// A PNG16 depth image back-projected through `k` (undistorted): z = value × scale, 0 → NaN.
fn back_project(
    path: &Path,
    k: &Intrinsics,
    scale: f64,
    frame: &str,
) -> Result<PointCloud, ReplayError> {
    let img = image::open(path).map_err(|e| file_err(path, format!("not a readable PNG: {e}")))?;
    let image::DynamicImage::ImageLuma16(depth) = img else {
        return Err(file_err(
            path,
            format!(
                "depth must be a 16-bit single-channel PNG, got {:?}",
                img.color()
            ),
        ));
    };
    let (w, h) = depth.dimensions();
    let mut points = Vec::with_capacity(w as usize * h as usize);
    for (u, v, px) in depth.enumerate_pixels() {
        let raw = px.0[0];
        if raw == 0 {
            points.push([f32::NAN; 3]);
            continue;
        }
        let z = raw as f64 * scale;
        let (x, y) = k.undistort_pixel(u as f64, v as f64);
        points.push([(x * z) as f32, (y * z) as f32, z as f32]);
    }
    Ok(PointCloud {
        points,
        normals: None,
        colors: None,
        width: w as usize,
        height: h as usize,
        frame: frame.into(),
    })
}

/// Reads a PCD file (`DATA ascii`, `binary` or `binary_compressed`).
pub fn read_pcd(path: &Path) -> Result<PointCloud, ReplayError> {
    pcd::read(path).map_err(|e| file_err(path, e.msg))
}

/// Reads the vertices of a PLY file. A cloud the file does not order itself (`obj_info width`
/// and `height`) is ordered as `ordered` (width, height) when it has that many vertices.
pub fn read_ply(path: &Path, ordered: Option<(u32, u32)>) -> Result<PointCloud, ReplayError> {
    let mut cloud = ply::read(path).map_err(|e| file_err(path, e.msg))?.cloud;
    if let Some((w, h)) = ordered {
        if cloud.height == 1 && w as usize * h as usize == cloud.points.len() {
            (cloud.width, cloud.height) = (w as usize, h as usize);
        }
    }
    Ok(cloud)
}
