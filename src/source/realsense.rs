//! Frames through librealsense (feature `realsense`, the `realsense-rust` crate): the live
//! D4xx camera ([`CameraSource`]) and librealsense's own playback of a `.bag` or `.db3`
//! recording ([`PlaybackSource`]), a second path beside the native readers
//! [`crate::source::bag`] and [`crate::source::db3`].
//!
//! Both deliver colour (RGB8) and depth (Z16) framesets from a librealsense pipeline,
//! optionally with the depth aligned to colour by librealsense's align block; the
//! intrinsics, the depth-to-colour extrinsics and the depth unit are read from the device
//! (or the recording's device description). Timestamps are librealsense's frame timestamps
//! (ms). The camera is a [`Device`] of [`crate::source::live`], which waits for it, reconnects
//! it with back-off when it stops delivering and counts every drop and reconnection.

use std::ffi::{CStr, CString};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use realsense_rust::base::{Rs2Extrinsics, Rs2Intrinsics};
use realsense_rust::config::Config as RsConfig;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, CompositeFrame, DepthFrame, FrameEx};
use realsense_rust::kind::{Rs2CameraInfo, Rs2Extension, Rs2Format, Rs2Option, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, FrameWaitError, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;
use realsense_sys as sys;

use super::live::{Device, Fault, LiveSource};
use super::retry::Backoff;
use crate::cloud::camera::{Distortion, Extrinsics, Intrinsics};
use crate::config::CameraConfig;
use crate::frame::{ColorImage, FrameSource, RgbdFrame, SourceError, StreamInfo};

/// The name errors of the live camera carry in place of a file.
const CAMERA: &str = "realsense camera";

fn device_error(device: impl Into<String>, message: impl Into<String>) -> SourceError {
    SourceError::Device {
        device: device.into(),
        message: message.into(),
    }
}

/// librealsense's intrinsics in teabud's camera model; `stream` names it in the error.
pub fn intrinsics_of(i: &Rs2Intrinsics, stream: &str) -> Result<Intrinsics, String> {
    let raw = &i.0;
    #[allow(non_upper_case_globals)]
    let model = match raw.model {
        sys::rs2_distortion_RS2_DISTORTION_NONE => Distortion::None,
        sys::rs2_distortion_RS2_DISTORTION_BROWN_CONRADY => Distortion::BrownConrady,
        sys::rs2_distortion_RS2_DISTORTION_INVERSE_BROWN_CONRADY => Distortion::InverseBrownConrady,
        sys::rs2_distortion_RS2_DISTORTION_KANNALA_BRANDT4 => Distortion::KannalaBrandt4,
        // Zero coefficients are no distortion under any model.
        _ if raw.coeffs.iter().all(|&c| c == 0.0) => Distortion::None,
        other => {
            return Err(format!(
                "{stream} stream: distortion model {other} (rs2_distortion) is not supported"
            ));
        }
    };
    if raw.width <= 0 || raw.height <= 0 {
        return Err(format!(
            "{stream} stream: intrinsics of size {} x {}",
            raw.width, raw.height
        ));
    }
    Ok(Intrinsics {
        width: raw.width as u32,
        height: raw.height as u32,
        fx: raw.fx,
        fy: raw.fy,
        ppx: raw.ppx,
        ppy: raw.ppy,
        model,
        coeffs: raw.coeffs,
    })
}

fn extrinsics_of(e: &Rs2Extrinsics) -> Extrinsics {
    Extrinsics {
        rotation: e.rotation(),
        translation: e.translation(),
    }
}

/// Turns librealsense framesets into [`RgbdFrame`]s: copies the images, aligns when asked,
/// numbers the frames and keeps the stream description current.
struct Assembler {
    /// Name for errors (the file, or the camera).
    name: String,
    info: StreamInfo,
    /// librealsense's align-to-colour block, when aligning.
    align: Option<Align>,
    timeout: Duration,
    seq: u64,
    /// Whether `info` has been read from a frameset.
    described: bool,
    /// Depth frames skipped: no colour to align them to.
    skipped: u64,
}

impl Assembler {
    fn new(name: String, align: bool, timeout: Duration) -> Result<Self, SourceError> {
        let align = if align {
            Some(
                Align::new(Rs2StreamKind::Color, 1)
                    .map_err(|e| device_error(&name, format!("creating the align block: {e}")))?,
            )
        } else {
            None
        };
        Ok(Self {
            name,
            info: StreamInfo {
                kind: "realsense",
                depth: Intrinsics::pinhole(1, 1, 1.0, 1.0, 0.0, 0.0),
                color: None,
                depth_scale: 0.001,
                depth_to_color: Extrinsics::IDENTITY,
                aligned: false,
            },
            align,
            timeout,
            seq: 0,
            described: false,
            skipped: 0,
        })
    }

    fn err(&self, message: impl Into<String>) -> SourceError {
        device_error(&self.name, message)
    }

    /// Reads the streams' intrinsics, extrinsics and depth unit off a raw (unaligned)
    /// frameset's depth and colour frames.
    fn describe(&mut self, depth: &DepthFrame, color: &ColorFrame) -> Result<(), SourceError> {
        let dp = depth.stream_profile();
        let cp = color.stream_profile();
        let di = dp
            .intrinsics()
            .map_err(|e| self.err(format!("depth intrinsics: {e}")))?;
        let ci = cp
            .intrinsics()
            .map_err(|e| self.err(format!("colour intrinsics: {e}")))?;
        let ext = dp
            .extrinsics(cp)
            .map_err(|e| self.err(format!("depth-to-colour extrinsics: {e}")))?;
        let scale = depth
            .depth_units()
            .map_err(|e| self.err(format!("depth units: {e}")))?;
        let depth_intrinsics = intrinsics_of(&di, "depth").map_err(|m| self.err(m))?;
        let color_intrinsics = intrinsics_of(&ci, "colour").map_err(|m| self.err(m))?;
        let aligned = self.align.is_some();
        self.info = StreamInfo {
            kind: "realsense",
            // Aligned depth takes the colour stream's geometry.
            depth: if aligned {
                color_intrinsics
            } else {
                depth_intrinsics
            },
            color: Some(color_intrinsics),
            depth_scale: scale,
            depth_to_color: if aligned {
                Extrinsics::IDENTITY
            } else {
                extrinsics_of(&ext)
            },
            aligned,
        };
        self.described = true;
        Ok(())
    }

    /// One frameset to a frame; `None` for a frameset without depth (or, when aligning,
    /// without colour).
    fn frame(&mut self, frames: CompositeFrame) -> Result<Option<RgbdFrame>, SourceError> {
        let depth = frames.frames_of_type::<DepthFrame>().into_iter().next();
        let color = frames.frames_of_type::<ColorFrame>().into_iter().next();
        let (Some(depth), Some(color)) = (depth, color) else {
            self.skipped += 1;
            tracing::debug!(source = %self.name, skipped = self.skipped, "frameset without both depth and colour skipped");
            return Ok(None);
        };
        if !self.described {
            self.describe(&depth, &color)?;
        }
        let color_ts = color.timestamp();
        let depth_ts = depth.timestamp();
        let rgb = color_image(&color).map_err(|m| self.err(m))?;
        let depth = match &mut self.align {
            None => depth_image(&depth).map_err(|m| self.err(m))?,
            Some(align) => {
                drop((depth, color));
                align
                    .queue(frames)
                    .map_err(|e| device_error(&self.name, format!("align block: {e}")))?;
                let out = align
                    .wait(self.timeout)
                    .map_err(|e| device_error(&self.name, format!("align block: {e}")))?;
                let aligned = out
                    .frames_of_type::<DepthFrame>()
                    .into_iter()
                    .next()
                    .ok_or_else(|| self.err("the align block returned no depth frame"))?;
                depth_image(&aligned).map_err(|m| self.err(m))?
            }
        };
        let (w, h, data) = depth;
        if (w, h) != (self.info.depth.width, self.info.depth.height) {
            return Err(self.err(format!(
                "a {w} x {h} depth frame in a {} x {} stream",
                self.info.depth.width, self.info.depth.height
            )));
        }
        let color_intrinsics = self.info.color.unwrap_or(self.info.depth);
        let frame = RgbdFrame {
            seq: self.seq,
            depth_timestamp_ms: depth_ts,
            color_timestamp_ms: Some(color_ts),
            color: Some(Arc::new(rgb)),
            depth: data,
            depth_scale: self.info.depth_scale,
            depth_intrinsics: self.info.depth,
            color_intrinsics,
            depth_to_color: self.info.depth_to_color,
            aligned: self.info.aligned,
            up: None,
        };
        self.seq += 1;
        Ok(Some(frame))
    }
}

/// The bytes of a video frame, row by row without the stride's padding.
fn rows<K>(frame: &realsense_rust::frame::ImageFrame<K>, bytes_per_pixel: usize) -> Vec<u8> {
    let (w, h, stride) = (frame.width(), frame.height(), frame.stride());
    let size = frame.get_data_size();
    let row = w * bytes_per_pixel;
    if h == 0 || stride < row || size < stride * (h - 1) + row {
        return Vec::new();
    }
    // SAFETY: librealsense owns `size` bytes of pixel data behind this pointer for as long as
    // the frame lives; we only read them while borrowing the frame.
    let data = unsafe {
        std::slice::from_raw_parts(
            frame.get_data() as *const std::os::raw::c_void as *const u8,
            size,
        )
    };
    let mut out = Vec::with_capacity(row * h);
    for y in 0..h {
        out.extend_from_slice(&data[y * stride..y * stride + row]);
    }
    out
}

fn depth_image(frame: &DepthFrame) -> Result<(u32, u32, Vec<u16>), String> {
    let format = frame.stream_profile().format();
    if format != Rs2Format::Z16 {
        return Err(format!("depth frame in format {format:?}, expected Z16"));
    }
    let bytes = rows(frame, 2);
    if bytes.is_empty() {
        return Err("depth frame without data".into());
    }
    let data = bytes
        .chunks_exact(2)
        .map(|b| u16::from_ne_bytes([b[0], b[1]]))
        .collect();
    Ok((frame.width() as u32, frame.height() as u32, data))
}

fn color_image(frame: &ColorFrame) -> Result<ColorImage, String> {
    let format = frame.stream_profile().format();
    let mut rgb = match format {
        Rs2Format::Rgb8 | Rs2Format::Bgr8 => rows(frame, 3),
        other => return Err(format!("colour frame in format {other:?}, expected RGB8")),
    };
    if rgb.is_empty() {
        return Err("colour frame without data".into());
    }
    if format == Rs2Format::Bgr8 {
        for px in rgb.chunks_exact_mut(3) {
            px.swap(0, 2);
        }
    }
    Ok(ColorImage {
        width: frame.width() as u32,
        height: frame.height() as u32,
        rgb,
    })
}

/// The live RealSense camera as a [`Device`]: colour and depth at the configured resolution
/// and rate, the configured exposure, depth aligned to colour by librealsense when `align` is
/// set. [`CameraSource`] adds the waits, reconnections and skipped frames.
pub struct RealsenseCamera {
    settings: CameraConfig,
    context: Context,
    pipeline: Option<ActivePipeline>,
    asm: Assembler,
    /// The serial number of the camera opened (kept across reconnections).
    serial: String,
    /// The frame read while connecting (it described the streams).
    pending: Option<RgbdFrame>,
}

// SAFETY: librealsense's context, pipeline and processing blocks may be used from any thread
// (the library synchronises internally); the camera is used by one thread at a time.
unsafe impl Send for RealsenseCamera {}

/// The live camera, waited for, reconnected and its bad frames skipped.
pub type CameraSource = LiveSource<RealsenseCamera>;

impl RealsenseCamera {
    /// The camera of `settings` (`serial`, or the first one connected), not opened yet:
    /// checks the settings and creates librealsense's context.
    pub fn new(settings: &CameraConfig) -> Result<Self, SourceError> {
        settings
            .validate()
            .map_err(|m| device_error(CAMERA, format!("settings: {m}")))?;
        let context = Context::new()
            .map_err(|e| device_error(CAMERA, format!("creating a librealsense context: {e}")))?;
        let timeout = Duration::from_millis(settings.frame_timeout_ms);
        Ok(Self {
            settings: settings.clone(),
            context,
            pipeline: None,
            asm: Assembler::new(CAMERA.into(), settings.align, timeout)?,
            serial: settings.serial.clone(),
            pending: None,
        })
    }

    /// The serial number of the camera (once opened).
    pub fn serial(&self) -> &str {
        &self.serial
    }
}

/// Opens the camera of `settings` and keeps it delivering, waiting with `[camera]
/// reconnect_*`'s back-off while it is not there; `Ok(None)` when `stop` was set first.
pub fn open_camera(
    settings: &CameraConfig,
    stop: Arc<AtomicBool>,
) -> Result<Option<CameraSource>, SourceError> {
    LiveSource::start(RealsenseCamera::new(settings)?, Backoff::of(settings), stop)
}

impl Device for RealsenseCamera {
    /// Finds the camera, starts the pipeline, sets the exposure and reads the streams.
    fn open(&mut self) -> Result<(), SourceError> {
        let devices = self.context.query_devices(Default::default());
        if devices.is_empty() {
            return Err(device_error(
                CAMERA,
                "no RealSense camera connected (is it plugged in, and are the udev rules \
                 deploy/99-realsense-libusb.rules installed?)",
            ));
        }
        let serial_of = |d: &realsense_rust::device::Device| {
            d.info(Rs2CameraInfo::SerialNumber)
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        let device = if self.serial.is_empty() {
            &devices[0]
        } else {
            devices
                .iter()
                .find(|d| serial_of(d) == self.serial)
                .ok_or_else(|| {
                    let found: Vec<String> = devices.iter().map(serial_of).collect();
                    device_error(
                        CAMERA,
                        format!(
                            "no camera with serial {} connected (found {})",
                            self.serial,
                            found.join(", ")
                        ),
                    )
                })?
        };
        let serial = serial_of(device);
        let name = device
            .info(Rs2CameraInfo::Name)
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "RealSense".into());
        let s = &self.settings;
        let (w, h, fps) = (s.width as usize, s.height as usize, s.fps as usize);
        let cserial = CString::new(serial.clone())
            .map_err(|_| device_error(CAMERA, "serial number with a NUL byte"))?;
        let mut config = RsConfig::new();
        config
            .enable_device_from_serial(&cserial)
            .and_then(|c| c.enable_stream(Rs2StreamKind::Depth, None, w, h, Rs2Format::Z16, fps))
            .and_then(|c| c.enable_stream(Rs2StreamKind::Color, None, w, h, Rs2Format::Rgb8, fps))
            .map_err(|e| device_error(CAMERA, format!("configuring the streams: {e}")))?;
        let pipeline = InactivePipeline::try_from(&self.context)
            .map_err(|e| device_error(CAMERA, format!("creating a pipeline: {e}")))?;
        let mut pipeline = pipeline.start(Some(config)).map_err(|e| {
            device_error(
                CAMERA,
                format!(
                    "{name} {serial}: starting depth Z16 and colour RGB8 at {w} x {h}, {fps} \
                     frames/s: {e}"
                ),
            )
        })?;
        for mut sensor in pipeline.profile().device().sensors() {
            let exposure = if sensor.extension() == Rs2Extension::ColorSensor {
                s.color_exposure_us
            } else if sensor.extension() == Rs2Extension::DepthSensor
                || sensor.extension() == Rs2Extension::DepthStereoSensor
            {
                s.depth_exposure_us
            } else {
                continue;
            };
            let set = |sensor: &mut realsense_rust::sensor::Sensor, o: Rs2Option, v: f32| {
                if sensor.supports_option(o) {
                    sensor
                        .set_option(o, v)
                        .map_err(|e| device_error(CAMERA, format!("setting {o:?} = {v}: {e}")))
                } else {
                    Ok(())
                }
            };
            if exposure == 0.0 {
                set(&mut sensor, Rs2Option::EnableAutoExposure, 1.0)?;
            } else {
                set(&mut sensor, Rs2Option::EnableAutoExposure, 0.0)?;
                set(&mut sensor, Rs2Option::Exposure, exposure)?;
            }
        }
        // The streams are read off the first frameset (also proves frames flow).
        self.asm.described = false;
        let deadline = Instant::now() + self.asm.timeout.max(Duration::from_secs(5));
        let first = loop {
            let frames = pipeline
                .wait(Some(self.asm.timeout.max(Duration::from_secs(5))))
                .map_err(|e| device_error(CAMERA, format!("{name} {serial}: first frames: {e}")))?;
            if let Some(f) = self.asm.frame(frames)? {
                break f;
            }
            if Instant::now() > deadline {
                return Err(device_error(
                    CAMERA,
                    format!("{name} {serial}: no frameset with both depth and colour"),
                ));
            }
        };
        self.pending = Some(first);
        tracing::info!(camera = %name, serial = %serial, width = w, height = h, fps, "realsense camera started");
        self.serial = serial;
        self.pipeline = Some(pipeline);
        Ok(())
    }

    fn close(&mut self) {
        self.pending = None;
        if let Some(p) = self.pipeline.take() {
            drop(p.stop());
        }
    }

    fn read(&mut self) -> Result<Option<RgbdFrame>, Fault> {
        if let Some(f) = self.pending.take() {
            return Ok(Some(f));
        }
        let Some(pipeline) = self.pipeline.as_mut() else {
            return Err(Fault::Dropped("not open".into()));
        };
        match pipeline.wait(Some(self.asm.timeout)) {
            Ok(frames) => self
                .asm
                .frame(frames)
                .map_err(|e| Fault::Frame(e.to_string())),
            Err(FrameWaitError::DidTimeoutBeforeFrameArrival) => Err(Fault::Dropped(format!(
                "{}: no frame for {} ms",
                self.serial, self.settings.frame_timeout_ms
            ))),
            Err(e) => Err(Fault::Dropped(format!("{}: {e}", self.serial))),
        }
    }

    fn info(&self) -> &StreamInfo {
        &self.asm.info
    }
}

/// Takes a librealsense error: its message (with the call that failed), freeing it.
fn take_error(err: *mut sys::rs2_error) -> Option<String> {
    if err.is_null() {
        return None;
    }
    // SAFETY: a non-null error from librealsense, read and then freed once.
    unsafe {
        let msg = CStr::from_ptr(sys::rs2_get_error_message(err))
            .to_string_lossy()
            .into_owned();
        let func = sys::rs2_get_failed_function(err);
        let func = if func.is_null() {
            String::new()
        } else {
            format!("{}: ", CStr::from_ptr(func).to_string_lossy())
        };
        sys::rs2_free_error(err);
        Some(format!("{func}{msg}"))
    }
}

/// A `.bag` or `.db3` recording played by librealsense itself (its rosbag readers and, when
/// asked, its align block), not in real time. The second path beside the native
/// [`crate::source::bag::BagSource`] and [`crate::source::db3::Db3Source`], to check one
/// against the other and to read what the native readers do not.
///
/// Not lossless: librealsense's pipeline keeps only the latest frameset, and its syncer
/// pairs the streams its own way. On the test fixtures a 2-frame bag plays 1 frameset, a
/// 3-frame db3 1 to 4 (`tests/librealsense.rs` compares each frame it does play with the
/// native reader's). Now and then a short recording plays out before the first read (in 7
/// of 250 runs of that test binary, one of its playbacks did): `open` then plays it again,
/// up to [`PLAYBACK_OPEN_TRIES`] times (0 of 200 runs failed since). (A lossless variant,
/// the pipeline's frame callback with a waiting hand-off, hung in librealsense 2.56's
/// non-real-time playback after 2 frames of the db3.) For every frame of a recording use the
/// native readers.
pub struct PlaybackSource {
    path: PathBuf,
    context: NonNull<sys::rs2_context>,
    pipeline: NonNull<sys::rs2_pipeline>,
    device: NonNull<sys::rs2_device>,
    asm: Assembler,
    pending: Option<RgbdFrame>,
    done: bool,
}

// SAFETY: as for the camera: librealsense's objects may be used from any thread; the source
// is used by one thread at a time.
unsafe impl Send for PlaybackSource {}

/// How often [`PlaybackSource::open`] plays a recording that gave no frameset with both
/// depth and colour.
pub const PLAYBACK_OPEN_TRIES: u32 = 3;

/// How long playback may go without a frameset before it counts as stalled.
const PLAYBACK_STALL: Duration = Duration::from_secs(10);

impl PlaybackSource {
    /// Opens `path` with librealsense (`rs2_config_enable_device_from_file`, no repeat), plays
    /// it not in real time, and reads the first frameset for the stream description; `align`
    /// aligns the depth to colour with librealsense's align block. A recording that plays
    /// no frameset with both depth and colour is played again, up to
    /// [`PLAYBACK_OPEN_TRIES`] times in all, before that is an error.
    pub fn open(path: impl AsRef<Path>, align: bool) -> Result<Self, SourceError> {
        let path = path.as_ref();
        let mut tries = 1;
        loop {
            match Self::open_once(path, align) {
                Err(SourceError::Missing { .. }) if tries < PLAYBACK_OPEN_TRIES => {
                    tracing::warn!(recording = %path.display(), tries, "librealsense played no frameset with both depth and colour; playing it again");
                    tries += 1;
                }
                r => return r,
            }
        }
    }

    fn open_once(path: &Path, align: bool) -> Result<Self, SourceError> {
        let path = path.to_path_buf();
        if let Err(source) = std::fs::metadata(&path) {
            return Err(SourceError::Io { path, source });
        }
        let device_name = format!("librealsense playback of {}", path.display());
        let fail = |what: &str, m: String| SourceError::Device {
            device: device_name.clone(),
            message: format!("{what}: {m}"),
        };
        let cpath = CString::new(path.to_string_lossy().as_bytes())
            .map_err(|_| fail("path", "contains a NUL byte".into()))?;
        // Before any librealsense object exists, so that its failure leaks none.
        let asm = Assembler::new(path.display().to_string(), align, PLAYBACK_STALL)?;
        let mut err = std::ptr::null_mut();
        // SAFETY: plain librealsense C calls; every pointer is checked before use and owned by
        // the source (released in Drop) or released here on failure.
        unsafe {
            let context = sys::rs2_create_context(sys::RS2_API_VERSION as i32, &mut err);
            if let Some(m) = take_error(err) {
                return Err(fail("creating a context", m));
            }
            let context = NonNull::new(context).ok_or_else(|| fail("context", "null".into()))?;
            let pipeline = sys::rs2_create_pipeline(context.as_ptr(), &mut err);
            if let Some(m) = take_error(err) {
                sys::rs2_delete_context(context.as_ptr());
                return Err(fail("creating a pipeline", m));
            }
            let pipeline = NonNull::new(pipeline).ok_or_else(|| fail("pipeline", "null".into()))?;
            let cleanup = || {
                sys::rs2_delete_pipeline(pipeline.as_ptr());
                sys::rs2_delete_context(context.as_ptr());
            };
            let config = sys::rs2_create_config(&mut err);
            if let Some(m) = take_error(err) {
                cleanup();
                return Err(fail("creating a config", m));
            }
            sys::rs2_config_enable_device_from_file_repeat_option(
                config,
                cpath.as_ptr(),
                0,
                &mut err,
            );
            let mut result = take_error(err).map(|m| ("reading the recording", m));
            for (stream, format, what) in [
                (
                    sys::rs2_stream_RS2_STREAM_DEPTH,
                    sys::rs2_format_RS2_FORMAT_Z16,
                    "a depth stream",
                ),
                (
                    sys::rs2_stream_RS2_STREAM_COLOR,
                    sys::rs2_format_RS2_FORMAT_ANY,
                    "a colour stream",
                ),
            ] {
                if result.is_none() {
                    sys::rs2_config_enable_stream(config, stream, -1, 0, 0, format, 0, &mut err);
                    result = take_error(err).map(|m| (what, m));
                }
            }
            let profile = if result.is_none() {
                let p = sys::rs2_pipeline_start_with_config(pipeline.as_ptr(), config, &mut err);
                result = take_error(err).map(|m| ("starting playback (depth Z16 and colour)", m));
                p
            } else {
                std::ptr::null_mut()
            };
            sys::rs2_delete_config(config);
            if let Some((what, m)) = result {
                cleanup();
                return Err(fail(what, m));
            }
            let device = sys::rs2_pipeline_profile_get_device(profile, &mut err);
            let r = take_error(err);
            sys::rs2_delete_pipeline_profile(profile);
            let device = match (r, NonNull::new(device)) {
                (None, Some(d)) => d,
                (r, _) => {
                    sys::rs2_pipeline_stop(pipeline.as_ptr(), &mut err);
                    let _ = take_error(err);
                    cleanup();
                    return Err(fail(
                        "the playback device",
                        r.unwrap_or_else(|| "null".into()),
                    ));
                }
            };
            let mut src = Self {
                asm,
                path: path.clone(),
                context,
                pipeline,
                device,
                pending: None,
                done: false,
            };
            sys::rs2_playback_device_set_real_time(device.as_ptr(), 0, &mut err);
            if let Some(m) = take_error(err) {
                return Err(fail("switching real-time playback off", m));
            }
            match src.read() {
                Some(Ok(f)) => src.pending = Some(f),
                Some(Err(e)) => return Err(e),
                None => {
                    return Err(SourceError::Missing {
                        path: src.path.clone(),
                        message: "librealsense plays no frameset with both depth and colour".into(),
                    });
                }
            }
            Ok(src)
        }
    }

    fn read(&mut self) -> Option<Result<RgbdFrame, SourceError>> {
        let mut idle = Duration::ZERO;
        let step = Duration::from_millis(200);
        while !self.done {
            let mut err = std::ptr::null_mut();
            let mut frame = std::ptr::null_mut();
            // SAFETY: the pipeline is live until Drop; a frame returned is owned by the
            // CompositeFrame made of it (released when it drops).
            let got = unsafe {
                sys::rs2_pipeline_try_wait_for_frames(
                    self.pipeline.as_ptr(),
                    &mut frame,
                    step.as_millis() as u32,
                    &mut err,
                )
            };
            if let Some(m) = take_error(err) {
                self.done = true;
                return Some(Err(self.asm.err(format!("waiting for frames: {m}"))));
            }
            if got != 0
                && let Some(frame) = NonNull::new(frame)
            {
                idle = Duration::ZERO;
                match self.asm.frame(CompositeFrame::from(frame)) {
                    Ok(Some(f)) => return Some(Ok(f)),
                    Ok(None) => continue,
                    Err(e) => {
                        self.done = true;
                        return Some(Err(e));
                    }
                }
            }
            // SAFETY: the device is live until Drop.
            let status = unsafe {
                sys::rs2_playback_device_get_current_status(self.device.as_ptr(), &mut err)
            };
            if let Some(m) = take_error(err) {
                self.done = true;
                return Some(Err(self.asm.err(format!("playback status: {m}"))));
            }
            if status == sys::rs2_playback_status_RS2_PLAYBACK_STATUS_STOPPED {
                self.done = true;
                return None;
            }
            idle += step;
            if idle >= PLAYBACK_STALL {
                self.done = true;
                return Some(Err(self.asm.err(format!(
                    "no frameset for {} s and playback not at its end",
                    PLAYBACK_STALL.as_secs()
                ))));
            }
        }
        None
    }
}

impl FrameSource for PlaybackSource {
    fn info(&self) -> &StreamInfo {
        &self.asm.info
    }

    fn next_frame(&mut self) -> Option<Result<RgbdFrame, SourceError>> {
        if let Some(f) = self.pending.take() {
            return Some(Ok(f));
        }
        self.read()
    }
}

impl Drop for PlaybackSource {
    fn drop(&mut self) {
        // The align block holds frames of this pipeline: release it first.
        self.asm.align = None;
        let mut err = std::ptr::null_mut();
        // SAFETY: each pointer was created in `open`, is released once, here.
        unsafe {
            sys::rs2_pipeline_stop(self.pipeline.as_ptr(), &mut err);
            let _ = take_error(err);
            sys::rs2_delete_device(self.device.as_ptr());
            sys::rs2_delete_pipeline(self.pipeline.as_ptr());
            sys::rs2_delete_context(self.context.as_ptr());
        }
    }
}
