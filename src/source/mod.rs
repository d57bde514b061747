//! Frame and cloud sources: recordings (ROS 1 and ROS 2 bags as librealsense writes them,
//! the plain directory format), their camera description and images, the live camera, and
//! synthetic data with ground truth. [`open`] tells a recording's kind from its content;
//! [`open_input`] is `teabud run`'s choice between the camera and a recording.

pub mod bag;
pub mod camera_file;
pub mod db3;
pub mod dir;
pub mod image;
pub mod live;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod repeat;
pub mod retry;
pub mod ros;
pub mod synth;

pub use crate::frame::{ColorImage, FrameSource, RgbdFrame, SourceError, StreamInfo};

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use crate::config::{Config, SourceInput};
#[cfg(feature = "realsense")]
use live::LiveSource;
use repeat::Repeat;
#[cfg(feature = "realsense")]
use retry::Backoff;

/// Opens a recording by path; its kind is told from its content (a directory with
/// `camera.json`, a ROS 1 bag, a ROS 2 sqlite bag or the rosbag2 directory holding it).
pub fn open(path: impl AsRef<Path>) -> Result<Box<dyn FrameSource>, SourceError> {
    let path = path.as_ref();
    if path.is_dir() {
        if path.join("camera.json").is_file() {
            return Ok(Box::new(dir::DirSource::open(path)?));
        }
        // A rosbag2 directory: metadata.yaml and one .db3.
        let db3 = std::fs::read_dir(path)
            .map_err(|source| SourceError::Io {
                path: path.into(),
                source,
            })?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|e| e == "db3"));
        if let Some(db3) = db3 {
            return Ok(Box::new(db3::Db3Source::open(db3)?));
        }
        return Err(SourceError::Unknown {
            path: path.into(),
            why: "a directory with neither camera.json nor a .db3".into(),
        });
    }
    let mut head = [0u8; 16];
    let n = {
        use std::io::Read;
        let mut f = std::fs::File::open(path).map_err(|source| SourceError::Io {
            path: path.into(),
            source,
        })?;
        let mut n = 0;
        while n < head.len() {
            match f.read(&mut head[n..]) {
                Ok(0) => break,
                Ok(k) => n += k,
                Err(source) => {
                    return Err(SourceError::Io {
                        path: path.into(),
                        source,
                    });
                }
            }
        }
        n
    };
    if head[..n].starts_with(bag::MAGIC) {
        return Ok(Box::new(bag::BagSource::open(path)?));
    }
    if head[..n].starts_with(db3::MAGIC) {
        return Ok(Box::new(db3::Db3Source::open(path)?));
    }
    Err(SourceError::Unknown {
        path: path.into(),
        why: format!("starts with {:?}", String::from_utf8_lossy(&head[..n])),
    })
}

/// The frames of `teabud run`: `[source] recording` (played `repeat` times), or the live
/// camera of `[camera]` when `[source] input = "camera"`, waited for while it is not there.
/// `Ok(None)`: `stop` was set while waiting for the camera.
pub fn open_input(
    config: &Config,
    stop: &Arc<AtomicBool>,
) -> Result<Option<Box<dyn FrameSource>>, SourceError> {
    let src = &config.source;
    match src.input {
        SourceInput::Recording => {
            tracing::info!(recording = %src.recording.display(), "teabud run: live service on a recording");
            Ok(Some(Box::new(Repeat::open(&src.recording, src.repeat)?)))
        }
        #[cfg(feature = "realsense")]
        SourceInput::Camera => {
            let camera = realsense::RealsenseCamera::new(&config.camera)?;
            let live = LiveSource::start(camera, Backoff::of(&config.camera), Arc::clone(stop))?;
            if live.is_some() {
                tracing::info!("teabud run: live service on the RealSense camera");
            }
            Ok(live.map(|l| Box::new(l) as Box<dyn FrameSource>))
        }
        #[cfg(not(feature = "realsense"))]
        SourceInput::Camera => {
            let _ = stop;
            Err(SourceError::Device {
                device: "[source] input = \"camera\"".into(),
                message: "this teabud was built without the camera; build it with `cargo \
                          build --release --features realsense` (docs/deploy.md)"
                    .into(),
            })
        }
    }
}
