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
//! - `*.pcd` / `*.ply` clouds (PCD `ascii`/`binary`, PLY `ascii`/`binary_little_endian`/
//!   `binary_big_endian`), in name order; a PLY cloud is ordered when the intrinsics' width ×
//!   height equals its vertex count.
//!
//! Depth-image sources have no stored time: their frames are stamped when captured.
//! After the last frame, `capture` fails with a clear "end of recording" error unless the
//! sensor loops (`loop = true`). With `realtime = true` a recording is replayed at its
//! recorded pace: a capture waits for the recorded interval since the previous one (and so
//! times out, as a real camera would, when the timeout is shorter).
//!
//! The cloud readers are small and local because `drivers` cannot use `cell::pose::io`
//! (dependency direction, DESIGN §2).

use super::record::{FrameEntry, Manifest, FORMAT, MANIFEST};
use super::{BoxFuture, Frame, Health, Image, Sensor, SensorError, SensorInfo, SensorSettings};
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
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|x| x.to_str())
                    .is_some_and(|x| exts.contains(&x.to_ascii_lowercase().as_str()))
        })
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
            let is_ply = path
                .extension()
                .is_some_and(|x| x.eq_ignore_ascii_case("ply"));
            let mut cloud = if is_ply {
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

/// Scalar types of PCD (`TYPE` + `SIZE`) and PLY property types.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn from_ply(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn from_pcd(ty: &str, size: &str) -> Option<Scalar> {
        Some(match (ty, size) {
            ("I", "1") => Scalar::I8,
            ("U", "1") => Scalar::U8,
            ("I", "2") => Scalar::I16,
            ("U", "2") => Scalar::U16,
            ("I", "4") => Scalar::I32,
            ("U", "4") => Scalar::U32,
            ("F", "4") => Scalar::F32,
            ("F", "8") => Scalar::F64,
            _ => return None,
        })
    }

    /// The value as f64 and its raw bits (for packed colours), from `b` in the given order.
    fn decode(self, b: &[u8], big_endian: bool) -> (f64, u64) {
        let mut raw = [0u8; 8];
        let n = self.size();
        raw[..n].copy_from_slice(&b[..n]);
        if big_endian {
            raw[..n].reverse();
        }
        let bits = u64::from_le_bytes(raw);
        let v = match self {
            Scalar::I8 => bits as u8 as i8 as f64,
            Scalar::U8 => bits as u8 as f64,
            Scalar::I16 => bits as u16 as i16 as f64,
            Scalar::U16 => bits as u16 as f64,
            Scalar::I32 => bits as u32 as i32 as f64,
            Scalar::U32 => bits as u32 as f64,
            Scalar::F32 => f32::from_bits(bits as u32) as f64,
            Scalar::F64 => f64::from_bits(bits),
        };
        (v, bits)
    }

    /// An ASCII token as f64 and its bits (a packed `rgb` written as a float keeps its bits).
    fn parse(self, tok: &str) -> Option<(f64, u64)> {
        match self {
            Scalar::F32 => tok
                .parse::<f32>()
                .ok()
                .map(|v| (v as f64, v.to_bits() as u64)),
            Scalar::F64 => tok.parse::<f64>().ok().map(|v| (v, v.to_bits())),
            _ => tok.parse::<i64>().ok().map(|v| (v as f64, v as u64)),
        }
    }
}

/// Where the fields a cloud needs sit in a record.
#[derive(Default)]
struct Layout {
    xyz: [Option<(usize, Scalar)>; 3],
    normal: [Option<(usize, Scalar)>; 3],
    rgb_packed: Option<(usize, Scalar)>,
    rgb: [Option<(usize, Scalar)>; 3],
}

impl Layout {
    fn assign(&mut self, name: &str, at: (usize, Scalar)) {
        let slot = match name {
            "x" => &mut self.xyz[0],
            "y" => &mut self.xyz[1],
            "z" => &mut self.xyz[2],
            "normal_x" | "nx" => &mut self.normal[0],
            "normal_y" | "ny" => &mut self.normal[1],
            "normal_z" | "nz" => &mut self.normal[2],
            "rgb" | "rgba" => &mut self.rgb_packed,
            "red" => &mut self.rgb[0],
            "green" => &mut self.rgb[1],
            "blue" => &mut self.rgb[2],
            _ => return,
        };
        *slot = Some(at);
    }

    fn check(&self, path: &Path) -> Result<(), ReplayError> {
        if self.xyz.iter().any(|f| f.is_none()) {
            return Err(file_err(path, "the cloud has no x, y and z fields"));
        }
        Ok(())
    }

    fn has_normals(&self) -> bool {
        self.normal.iter().all(|f| f.is_some())
    }

    fn has_colours(&self) -> bool {
        self.rgb_packed.is_some() || self.rgb.iter().all(|f| f.is_some())
    }
}

/// Builds a cloud from records, `get(i, field) -> (value, bits)`.
fn assemble(
    layout: &Layout,
    n: usize,
    width: usize,
    height: usize,
    mut get: impl FnMut(usize, (usize, Scalar)) -> Result<(f64, u64), ReplayError>,
) -> Result<PointCloud, ReplayError> {
    let mut points = Vec::with_capacity(n);
    let mut normals = layout.has_normals().then(|| Vec::with_capacity(n));
    let mut colors = layout.has_colours().then(|| Vec::with_capacity(n));
    for i in 0..n {
        let mut p = [0f32; 3];
        for (k, f) in layout.xyz.iter().enumerate() {
            p[k] = get(i, f.expect("checked"))?.0 as f32;
        }
        points.push(p);
        if let Some(ns) = normals.as_mut() {
            let mut q = [0f32; 3];
            for (k, f) in layout.normal.iter().enumerate() {
                q[k] = get(i, f.expect("checked"))?.0 as f32;
            }
            ns.push(q);
        }
        if let Some(cs) = colors.as_mut() {
            let c = match layout.rgb_packed {
                Some(f) => {
                    let bits = get(i, f)?.1 as u32;
                    [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8]
                }
                None => {
                    let mut c = [0u8; 3];
                    for (k, f) in layout.rgb.iter().enumerate() {
                        c[k] = get(i, f.expect("checked"))?.0.clamp(0.0, 255.0) as u8;
                    }
                    c
                }
            };
            cs.push(c);
        }
    }
    Ok(PointCloud {
        points,
        normals,
        colors,
        width,
        height,
        frame: String::new(),
    })
}

/// Splits a file into its header text (up to and including the line `last_key …`) and the
/// data after it.
fn split_header<'a>(
    path: &Path,
    bytes: &'a [u8],
    is_last: impl Fn(&str) -> bool,
) -> Result<(Vec<String>, &'a [u8]), ReplayError> {
    let mut lines = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let end = bytes[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| at + i);
        let line = std::str::from_utf8(&bytes[at..end])
            .map_err(|_| file_err(path, format!("header line {} is not text", lines.len() + 1)))?
            .trim()
            .to_string();
        at = (end + 1).min(bytes.len());
        let last = is_last(&line);
        lines.push(line);
        if last {
            return Ok((lines, &bytes[at..]));
        }
        if lines.len() > 1000 {
            break;
        }
    }
    Err(file_err(path, "header never ends"))
}

/// Reads a PCD file (v0.7, `DATA ascii` or `binary`).
pub fn read_pcd(path: &Path) -> Result<PointCloud, ReplayError> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e.to_string()))?;
    let (header, data) = split_header(path, &bytes, |l| l.starts_with("DATA"))?;
    let mut key = std::collections::HashMap::new();
    for (i, l) in header.iter().enumerate() {
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let (k, v) = l.split_once(' ').unwrap_or((l, ""));
        key.insert(
            k.to_string(),
            (i + 1, v.split_whitespace().collect::<Vec<_>>()),
        );
    }
    let get = |k: &str| {
        key.get(k)
            .ok_or_else(|| file_err(path, format!("header has no {k} line")))
    };
    let (_, fields) = get("FIELDS")?;
    let (l_size, sizes) = get("SIZE")?;
    let (l_type, types) = get("TYPE")?;
    let counts = match key.get("COUNT") {
        Some((l, c)) => c
            .iter()
            .map(|c| {
                c.parse::<usize>()
                    .map_err(|_| file_err(path, format!("line {l}: COUNT {c:?} is not a number")))
            })
            .collect::<Result<Vec<_>, _>>()?,
        None => vec![1; fields.len()],
    };
    if sizes.len() != fields.len() || types.len() != fields.len() || counts.len() != fields.len() {
        return Err(file_err(
            path,
            format!("line {l_size}/{l_type}: FIELDS, SIZE, TYPE and COUNT differ in length"),
        ));
    }
    let num = |k: &str| -> Result<usize, ReplayError> {
        let (l, v) = get(k)?;
        v.first()
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| file_err(path, format!("line {l}: {k} is not a number")))
    };
    let (width, height, n) = (num("WIDTH")?, num("HEIGHT")?, num("POINTS")?);
    if width.checked_mul(height) != Some(n) {
        return Err(file_err(
            path,
            format!("WIDTH × HEIGHT = {width} × {height} but POINTS {n}"),
        ));
    }
    let mut layout = Layout::default();
    let mut offset = 0;
    let mut column = 0;
    let mut at_bytes = Vec::new();
    for i in 0..fields.len() {
        let s = Scalar::from_pcd(types[i], sizes[i]).ok_or_else(|| {
            file_err(
                path,
                format!(
                    "field {}: TYPE {} SIZE {} is not supported",
                    fields[i], types[i], sizes[i]
                ),
            )
        })?;
        if counts[i] == 0 {
            return Err(file_err(path, format!("field {}: COUNT 0", fields[i])));
        }
        at_bytes.push((offset, column));
        layout.assign(fields[i], (i, s));
        offset += s.size() * counts[i];
        column += counts[i];
    }
    layout.check(path)?;
    let stride = offset;
    let (l_data, mode) = get("DATA")?;
    match mode.first().copied() {
        Some("binary") => {
            if n.checked_mul(stride).is_none_or(|need| data.len() < need) {
                return Err(file_err(
                    path,
                    format!(
                        "truncated: {} data bytes for {n} points of {stride} bytes",
                        data.len()
                    ),
                ));
            }
            let cloud = assemble(&layout, n, width, height, |p, (f, s)| {
                let o = p * stride + at_bytes[f].0;
                Ok(s.decode(&data[o..], false))
            })?;
            Ok(cloud)
        }
        Some("ascii") => {
            let text =
                std::str::from_utf8(data).map_err(|_| file_err(path, "ASCII data is not text"))?;
            let rows: Vec<Vec<&str>> = text
                .lines()
                .map(|l| l.split_whitespace().collect::<Vec<_>>())
                .filter(|t| !t.is_empty())
                .collect();
            if rows.len() != n {
                return Err(file_err(
                    path,
                    format!("{} data rows for POINTS {n}", rows.len()),
                ));
            }
            let first_row = l_data + 1;
            assemble(&layout, n, width, height, |p, (f, s)| {
                let tok = rows[p].get(at_bytes[f].1).ok_or_else(|| {
                    file_err(path, format!("line {}: too few values", first_row + p))
                })?;
                s.parse(tok).ok_or_else(|| {
                    file_err(
                        path,
                        format!("line {}: {tok:?} is not a number", first_row + p),
                    )
                })
            })
        }
        Some(other) => Err(file_err(
            path,
            format!("line {l_data}: DATA {other} is not supported (ascii or binary)"),
        )),
        None => Err(file_err(path, format!("line {l_data}: DATA has no mode"))),
    }
}

/// Reads the vertices of a PLY file; ordered as `ordered` (width, height) when that many.
pub fn read_ply(path: &Path, ordered: Option<(u32, u32)>) -> Result<PointCloud, ReplayError> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e.to_string()))?;
    if !bytes.starts_with(b"ply") {
        return Err(file_err(path, "not a PLY file (no `ply` magic)"));
    }
    let (header, data) = split_header(path, &bytes, |l| l == "end_header")?;
    let mut format = None;
    let mut n = None;
    let mut layout = Layout::default();
    let mut props: Vec<Scalar> = Vec::new();
    let mut in_vertex = false;
    for (i, l) in header.iter().enumerate() {
        let t: Vec<&str> = l.split_whitespace().collect();
        match t.as_slice() {
            ["format", f, _] => format = Some(f.to_string()),
            ["element", "vertex", c] => {
                if n.is_some() {
                    return Err(file_err(
                        path,
                        format!("line {}: second vertex element", i + 1),
                    ));
                }
                n = Some(c.parse::<usize>().map_err(|_| {
                    file_err(
                        path,
                        format!("line {}: vertex count {c:?} is not a number", i + 1),
                    )
                })?);
                in_vertex = true;
            }
            ["element", ..] => {
                if n.is_none() {
                    return Err(file_err(
                        path,
                        format!("line {}: elements before `vertex` are not supported", i + 1),
                    ));
                }
                in_vertex = false;
            }
            ["property", "list", ..] if in_vertex => {
                return Err(file_err(
                    path,
                    format!("line {}: list property in vertex", i + 1),
                ))
            }
            ["property", ty, name] if in_vertex => {
                let s = Scalar::from_ply(ty).ok_or_else(|| {
                    file_err(
                        path,
                        format!("line {}: property type {ty:?} is unknown", i + 1),
                    )
                })?;
                layout.assign(name, (props.len(), s));
                props.push(s);
            }
            _ => {}
        }
    }
    let n = n.ok_or_else(|| file_err(path, "no `element vertex` in the header"))?;
    layout.check(path)?;
    let (width, height) = match ordered {
        Some((w, h)) if w as usize * h as usize == n => (w as usize, h as usize),
        _ => (n, 1),
    };
    let mut offsets = Vec::new();
    let mut stride = 0;
    for s in &props {
        offsets.push(stride);
        stride += s.size();
    }
    match format.as_deref() {
        Some(f @ ("binary_little_endian" | "binary_big_endian")) => {
            let big = f == "binary_big_endian";
            if n.checked_mul(stride).is_none_or(|need| data.len() < need) {
                return Err(file_err(
                    path,
                    format!(
                        "truncated: {} data bytes for {n} vertices of {stride} bytes",
                        data.len()
                    ),
                ));
            }
            assemble(&layout, n, width, height, |p, (f, s)| {
                Ok(s.decode(&data[p * stride + offsets[f]..], big))
            })
        }
        Some("ascii") => {
            let text =
                std::str::from_utf8(data).map_err(|_| file_err(path, "ASCII data is not text"))?;
            let rows: Vec<Vec<&str>> = text
                .lines()
                .map(|l| l.split_whitespace().collect::<Vec<_>>())
                .filter(|t| !t.is_empty())
                .take(n)
                .collect();
            if rows.len() != n {
                return Err(file_err(
                    path,
                    format!("{} vertex rows for {n} vertices", rows.len()),
                ));
            }
            let first_row = header.len() + 1;
            assemble(&layout, n, width, height, |p, (f, s)| {
                let tok = rows[p].get(f).ok_or_else(|| {
                    file_err(path, format!("line {}: too few values", first_row + p))
                })?;
                s.parse(tok).ok_or_else(|| {
                    file_err(
                        path,
                        format!("line {}: {tok:?} is not a number", first_row + p),
                    )
                })
            })
        }
        other => Err(file_err(path, format!("format {other:?} is not supported"))),
    }
}
