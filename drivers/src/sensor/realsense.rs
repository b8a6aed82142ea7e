//! Intel RealSense backend (librealsense2 through `realsense-rust`), behind the cargo feature
//! `realsense`: a live camera picked by serial, or a `.bag` recording played back.
//!
//! Depth is aligned to the colour stream by librealsense's `align` block and deprojected by its
//! `pointcloud` block, so the cloud is ordered on the colour image grid, in the colour camera's
//! optical frame (x right, y down, z forward), with NaN where depth is 0 or out of range. The
//! frame's intrinsics are the colour stream profile's.
//!
//! librealsense calls block, so one worker thread owns the context, pipeline and processing
//! blocks; [`Sensor::capture`] sends it a request and waits for the answer with a timeout, so a
//! camera (or a finished recording) that stops answering gives [`SensorError::Timeout`].

use super::{BoxFuture, Frame, Health, Image, Sensor, SensorError, SensorInfo, SensorSettings};
use cell_types::{Intrinsics, PointCloud};
use realsense_rust::{
    config::Config,
    context::Context,
    frame::{ColorFrame, CompositeFrame, DepthFrame, FrameEx},
    kind::{Rs2CameraInfo, Rs2Format, Rs2ProductLine, Rs2StreamKind, Rs2TimestampDomain},
    pipeline::{ActivePipeline, InactivePipeline},
    processing_blocks::{align::Align, pointcloud::PointCloud as RsPointCloud},
};
use std::collections::HashSet;
use std::path::PathBuf;
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Where the frames come from.
#[derive(Clone, Debug, PartialEq)]
pub enum RealSenseSource {
    /// A connected camera; `None` takes the first one found.
    Device { serial: Option<String> },
    /// A `.bag` recording (librealsense playback device).
    Bag { path: PathBuf, looping: bool },
}

/// Stream configuration for a live camera (a `.bag` plays the streams it holds).
#[derive(Clone, Debug, PartialEq)]
pub struct RealSenseOptions {
    pub width: usize,
    pub height: usize,
    pub fps: usize,
    /// Name of the optical frame of the returned clouds (the colour camera).
    pub camera_frame: String,
}

impl Default for RealSenseOptions {
    fn default() -> Self {
        RealSenseOptions {
            width: 640,
            height: 480,
            fps: 30,
            camera_frame: "camera".into(),
        }
    }
}

/// A connected camera as enumeration reports it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RealSenseDevice {
    pub name: String,
    pub serial: String,
    pub firmware: Option<String>,
}

/// Lists the connected RealSense cameras.
pub fn enumerate() -> Result<Vec<RealSenseDevice>, SensorError> {
    let context = Context::new().map_err(|e| SensorError::Disconnected(e.to_string()))?;
    let mut mask = HashSet::new();
    mask.insert(Rs2ProductLine::Any);
    Ok(context
        .query_devices(mask)
        .iter()
        .map(|d| {
            let info = |k| d.info(k).map(|s| s.to_string_lossy().into_owned());
            RealSenseDevice {
                name: info(Rs2CameraInfo::Name).unwrap_or_default(),
                serial: info(Rs2CameraInfo::SerialNumber).unwrap_or_default(),
                firmware: info(Rs2CameraInfo::FirmwareVersion),
            }
        })
        .collect())
}

struct Request {
    timeout: Duration,
    settings: SensorSettings,
    reply: tokio::sync::oneshot::Sender<Result<Frame, SensorError>>,
}

/// A RealSense camera or `.bag` recording as a [`Sensor`].
pub struct RealSenseSensor {
    info: SensorInfo,
    intrinsics: Intrinsics,
    settings: SensorSettings,
    requests: Option<mpsc::Sender<Request>>,
    health: Arc<Mutex<Health>>,
    worker: Option<std::thread::JoinHandle<()>>,
}

impl Drop for RealSenseSensor {
    /// Stops the worker and waits for it, so librealsense objects are released before the
    /// process tears down librealsense's globals (a live worker at exit crashes it).
    fn drop(&mut self) {
        self.requests.take();
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}

impl RealSenseSensor {
    /// Opens the source and starts streaming depth and colour. Fails with
    /// [`SensorError::Disconnected`] when no such camera or file exists, and
    /// [`SensorError::Capture`] when it has no depth + colour streams.
    pub fn open(
        name: impl Into<String>,
        source: RealSenseSource,
        options: RealSenseOptions,
    ) -> Result<Self, SensorError> {
        let name = name.into();
        if let RealSenseSource::Bag { path, .. } = &source {
            if !path.is_file() {
                return Err(SensorError::Disconnected(format!(
                    "{}: no such .bag file",
                    path.display()
                )));
            }
        }
        let (ready_tx, ready_rx) = mpsc::channel();
        let (requests, request_rx) = mpsc::channel::<Request>();
        let health = Arc::new(Mutex::new(Health::Ok));
        let worker_health = health.clone();
        let camera_frame = options.camera_frame.clone();
        let worker = std::thread::Builder::new()
            .name(format!("realsense-{name}"))
            .spawn(move || {
                let mut stream = match Stream::start(&source, &options) {
                    Ok((stream, info, intrinsics)) => {
                        let _ = ready_tx.send(Ok((info, intrinsics)));
                        stream
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                for request in request_rx {
                    let result = stream.capture(request.timeout, &request.settings, &camera_frame);
                    *worker_health.lock().unwrap_or_else(|p| p.into_inner()) = match &result {
                        Ok(_) => Health::Ok,
                        Err(SensorError::Timeout(_)) => {
                            Health::Degraded("last capture timed out".into())
                        }
                        Err(e) => Health::Failed(e.to_string()),
                    };
                    let _ = request.reply.send(result);
                }
            })
            .map_err(|e| SensorError::Capture(format!("cannot start worker thread: {e}")))?;
        let (mut info, intrinsics) = ready_rx
            .recv()
            .map_err(|_| SensorError::Capture("RealSense worker stopped during start".into()))??;
        info.name = name;
        Ok(RealSenseSensor {
            info,
            intrinsics,
            settings: SensorSettings::default(),
            requests: Some(requests),
            health,
            worker: Some(worker),
        })
    }
}

impl Sensor for RealSenseSensor {
    fn info(&self) -> SensorInfo {
        self.info.clone()
    }

    fn intrinsics(&self) -> Intrinsics {
        self.intrinsics.clone()
    }

    fn settings(&self) -> SensorSettings {
        self.settings.clone()
    }

    fn set_settings(&mut self, settings: SensorSettings) -> Result<(), SensorError> {
        settings.validate()?;
        if settings.normals {
            return Err(SensorError::Settings {
                field: "normals",
                message: "the RealSense backend does not estimate normals".into(),
            });
        }
        // Exposure and gain stay under the camera's auto exposure; ranges are applied per frame.
        self.settings = settings;
        Ok(())
    }

    fn health(&self) -> Health {
        self.health
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    fn capture(&mut self, timeout: Duration) -> BoxFuture<'_, Result<Frame, SensorError>> {
        let (reply, answer) = tokio::sync::oneshot::channel();
        let request = Request {
            timeout,
            settings: self.settings.clone(),
            reply,
        };
        let sent = match &self.requests {
            Some(requests) => requests.send(request).map_err(|_| ()),
            None => Err(()),
        };
        Box::pin(async move {
            sent.map_err(|_| SensorError::Disconnected("RealSense worker has stopped".into()))?;
            // The worker honours the timeout itself; the margin covers a librealsense call that
            // does not return at all.
            match tokio::time::timeout(timeout + Duration::from_millis(200), answer).await {
                Ok(Ok(result)) => result,
                Ok(Err(_)) => Err(SensorError::Disconnected(
                    "RealSense worker has stopped".into(),
                )),
                Err(_) => Err(SensorError::Timeout(timeout)),
            }
        })
    }
}

/// What the worker thread owns.
struct Stream {
    pipeline: ActivePipeline,
    align: Align,
    pointcloud: RsPointCloud,
    /// Colour and depth frame numbers of the last set handed out.
    last_numbers: Option<(u64, u64)>,
    // Dropped last: the pipeline refers to it.
    _context: Context,
}

fn rs_err(what: &str) -> impl Fn(&dyn std::fmt::Display) -> SensorError + '_ {
    move |e| SensorError::Capture(format!("{what}: {e}"))
}

impl Stream {
    fn start(
        source: &RealSenseSource,
        options: &RealSenseOptions,
    ) -> Result<(Stream, SensorInfo, Intrinsics), SensorError> {
        let context = Context::new()
            .map_err(|e| SensorError::Disconnected(format!("librealsense context: {e}")))?;
        let pipeline = InactivePipeline::try_from(&context)
            .map_err(|e| rs_err("librealsense pipeline")(&e))?;
        let mut config = Config::new();
        match source {
            RealSenseSource::Bag { path, looping } => {
                config
                    .enable_device_from_file(path, *looping)
                    .map_err(|e| SensorError::Capture(format!("{}: {e}", path.display())))?;
            }
            RealSenseSource::Device { serial } => {
                if let Some(serial) = serial {
                    let c = std::ffi::CString::new(serial.as_str()).map_err(|_| {
                        SensorError::Settings {
                            field: "serial",
                            message: "contains a NUL byte".into(),
                        }
                    })?;
                    config
                        .enable_device_from_serial(&c)
                        .map_err(|e| SensorError::Disconnected(format!("camera {serial}: {e}")))?;
                }
                config
                    .enable_stream(
                        Rs2StreamKind::Depth,
                        None,
                        options.width,
                        options.height,
                        Rs2Format::Z16,
                        options.fps,
                    )
                    .map_err(|e| rs_err("depth stream")(&e))?
                    .enable_stream(
                        Rs2StreamKind::Color,
                        None,
                        options.width,
                        options.height,
                        Rs2Format::Rgb8,
                        options.fps,
                    )
                    .map_err(|e| rs_err("colour stream")(&e))?;
            }
        }
        let where_ = match source {
            RealSenseSource::Bag { path, .. } => path.display().to_string(),
            RealSenseSource::Device { serial } => {
                format!("camera {}", serial.as_deref().unwrap_or("(first found)"))
            }
        };
        let pipeline = pipeline
            .start(Some(config))
            .map_err(|e| SensorError::Disconnected(format!("{where_}: cannot start: {e}")))?;
        let profile = pipeline.profile();
        let streams = profile.streams();
        let depth = streams.iter().find(|s| s.kind() == Rs2StreamKind::Depth);
        let color = streams.iter().find(|s| s.kind() == Rs2StreamKind::Color);
        let (Some(_), Some(color)) = (depth, color) else {
            return Err(SensorError::Capture(format!(
                "{where_}: needs a depth and a colour stream"
            )));
        };
        let k = color
            .intrinsics()
            .map_err(|e| rs_err("colour intrinsics")(&e))?;
        // librealsense's Brown–Conrady coefficients are k1 k2 p1 p2 k3, the OpenCV order.
        let coeffs = k.distortion().coeffs;
        let intrinsics = Intrinsics {
            fx: k.fx() as f64,
            fy: k.fy() as f64,
            cx: k.ppx() as f64,
            cy: k.ppy() as f64,
            distortion: coeffs.map(|c| c as f64),
            width: Some(k.width() as u32),
            height: Some(k.height() as u32),
        };
        let device = profile.device();
        let info_of = |key| {
            device
                .info(key)
                .map(|s: &std::ffi::CStr| s.to_string_lossy().into_owned())
        };
        let info = SensorInfo {
            name: String::new(),
            model: format!(
                "RealSense {}",
                info_of(Rs2CameraInfo::Name).unwrap_or_default()
            ),
            serial: info_of(Rs2CameraInfo::SerialNumber).unwrap_or_default(),
            firmware: info_of(Rs2CameraInfo::FirmwareVersion),
        };
        let align = Align::new(Rs2StreamKind::Color, 1).map_err(|e| rs_err("align block")(&e))?;
        let pointcloud = RsPointCloud::new(1).map_err(|e| rs_err("pointcloud block")(&e))?;
        Ok((
            Stream {
                pipeline,
                align,
                pointcloud,
                last_numbers: None,
                _context: context,
            },
            info,
            intrinsics,
        ))
    }

    /// Waits up to `timeout` for a frame set whose depth and colour were taken together and that
    /// was not handed out before, aligned to colour.
    ///
    /// librealsense's pipeline hands out a set whenever either stream delivers: when its syncer
    /// finds no partner it pairs the new frame with the other stream's previous one, and the same
    /// pair can come out twice. Playback of a `.bag` shows both; a set mixing two instants would
    /// put one instant's colour on another's depth, so such sets are skipped.
    fn next_pair(&mut self, timeout: Duration) -> Result<(ColorFrame, DepthFrame), SensorError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let frames: CompositeFrame = self.pipeline.wait(Some(left)).map_err(|e| match e {
                realsense_rust::pipeline::FrameWaitError::DidTimeoutBeforeFrameArrival => {
                    SensorError::Timeout(timeout)
                }
                e => SensorError::Capture(e.to_string()),
            })?;
            self.align.queue(frames).map_err(|e| rs_err("align")(&e))?;
            let aligned = self.align.wait(timeout).map_err(|e| rs_err("align")(&e))?;
            let color = aligned
                .frames_of_type::<ColorFrame>()
                .pop()
                .ok_or_else(|| SensorError::Capture("frame set has no colour frame".into()))?;
            let depth = aligned
                .frames_of_type::<DepthFrame>()
                .pop()
                .ok_or_else(|| SensorError::Capture("frame set has no depth frame".into()))?;
            let numbers = (color.frame_number(), depth.frame_number());
            if self.last_numbers == Some(numbers) || !taken_together(&color, &depth) {
                continue;
            }
            self.last_numbers = Some(numbers);
            return Ok((color, depth));
        }
    }

    fn capture(
        &mut self,
        timeout: Duration,
        settings: &SensorSettings,
        camera_frame: &str,
    ) -> Result<Frame, SensorError> {
        let (color, depth) = self.next_pair(timeout)?;
        let (width, height) = (color.width(), color.height());
        if (depth.width(), depth.height()) != (width, height) {
            return Err(SensorError::Capture(format!(
                "aligned depth is {}×{}, colour is {width}×{height}",
                depth.width(),
                depth.height()
            )));
        }
        let timestamp = match color.timestamp_domain() {
            Rs2TimestampDomain::SystemTime | Rs2TimestampDomain::GlobalTime => {
                UNIX_EPOCH + Duration::from_secs_f64(color.timestamp().max(0.0) / 1000.0)
            }
            // The camera's own clock has no epoch.
            _ => SystemTime::now(),
        };
        let image = color_image(&color)?;
        self.pointcloud
            .queue(depth)
            .map_err(|e| rs_err("pointcloud")(&e))?;
        let points_frame = self
            .pointcloud
            .wait(timeout)
            .map_err(|e| rs_err("pointcloud")(&e))?;
        let vertices = points_frame.vertices();
        if vertices.len() != width * height {
            return Err(SensorError::Capture(format!(
                "pointcloud has {} points for a {width}×{height} image",
                vertices.len()
            )));
        }
        let (lo, hi) = (settings.min_range as f32, settings.max_range as f32);
        let points = vertices
            .iter()
            .map(|v| {
                let z = v.xyz[2];
                // librealsense marks a missing depth with z = 0
                if z > 0.0 && z >= lo && z <= hi && v.xyz.iter().all(|c| c.is_finite()) {
                    v.xyz
                } else {
                    [f32::NAN; 3]
                }
            })
            .collect();
        let colors = image
            .data
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        let cloud = PointCloud {
            points,
            normals: None,
            colors: Some(colors),
            width,
            height,
            frame: camera_frame.to_string(),
        };
        let mut intrinsics = Intrinsics::pinhole(0.0, 0.0, 0.0, 0.0);
        if let Ok(k) = color.stream_profile().intrinsics() {
            intrinsics = Intrinsics {
                fx: k.fx() as f64,
                fy: k.fy() as f64,
                cx: k.ppx() as f64,
                cy: k.ppy() as f64,
                distortion: k.distortion().coeffs.map(|c| c as f64),
                width: Some(width as u32),
                height: Some(height as u32),
            };
        }
        let frame = Frame {
            timestamp,
            cloud,
            image,
            intrinsics,
            camera_frame: camera_frame.to_string(),
        };
        frame.check().map_err(SensorError::Capture)?;
        Ok(frame)
    }
}

/// Whether a colour and a depth frame show the same instant: timestamps on one clock less than
/// half a frame period (of the slower stream) apart, the tolerance librealsense's timestamp
/// syncer itself matches with. Frames on different clocks cannot be compared and are taken as
/// paired, as the syncer paired them.
fn taken_together(color: &ColorFrame, depth: &DepthFrame) -> bool {
    if color.timestamp_domain() != depth.timestamp_domain() {
        return true;
    }
    let fps = color
        .stream_profile()
        .framerate()
        .min(depth.stream_profile().framerate())
        .max(1);
    (color.timestamp() - depth.timestamp()).abs() < 500.0 / fps as f64
}

/// Copies a colour frame into an RGB [`Image`], honouring the row stride.
fn color_image(color: &ColorFrame) -> Result<Image, SensorError> {
    let (w, h, stride) = (color.width(), color.height(), color.stride());
    let format = color.stream_profile().format();
    let swap = match format {
        Rs2Format::Rgb8 => false,
        Rs2Format::Bgr8 => true,
        f => {
            return Err(SensorError::Capture(format!(
                "colour format {f:?} not supported (rgb8 or bgr8)"
            )))
        }
    };
    if stride < w * 3 || color.get_data_size() < stride * h {
        return Err(SensorError::Capture(format!(
            "colour frame {w}×{h} has stride {stride} and {} bytes",
            color.get_data_size()
        )));
    }
    // SAFETY: librealsense owns `get_data_size()` bytes at this address for the frame's life.
    let bytes = unsafe {
        std::slice::from_raw_parts(
            (color.get_data() as *const std::os::raw::c_void).cast::<u8>(),
            color.get_data_size(),
        )
    };
    let mut data = Vec::with_capacity(w * h * 3);
    for row in bytes.chunks(stride).take(h) {
        for px in row[..w * 3].chunks_exact(3) {
            if swap {
                data.extend_from_slice(&[px[2], px[1], px[0]]);
            } else {
                data.extend_from_slice(px);
            }
        }
    }
    Ok(Image::rgb(w as u32, h as u32, data))
}
