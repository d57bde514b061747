//! `teabud record OUT` (feature `realsense`): the live camera to the directory format, and
//! the choice of `teabud run`'s source (`[source] input`).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use teabud::config::{Config, SourceInput};
use teabud::source::FrameSource;
use teabud::source::repeat::Repeat;

/// The source of `teabud run`: `[source] recording` played in real time (the default), or
/// the live camera of `[camera]` when `[source] input = "camera"` (a build with the
/// `realsense` feature; without it that is an error naming the feature).
pub fn run_source(config: &Config, stop: &Arc<AtomicBool>) -> anyhow::Result<Box<dyn FrameSource>> {
    let src = &config.source;
    match src.input {
        SourceInput::Recording => {
            tracing::info!(recording = %src.recording.display(), "teabud run: live service on a recording");
            let source = Repeat::open(&src.recording, src.repeat)
                .with_context(|| "opening source.recording")?;
            Ok(Box::new(source))
        }
        #[cfg(feature = "realsense")]
        SourceInput::Camera => {
            use teabud::source::retry::{Backoff, open_with_retry};
            // A camera that is not there yet (the robot booting, a cable out) is waited
            // for with the reconnection back-off, not an exit.
            let opened = open_with_retry(
                || teabud::source::realsense::CameraSource::open(&config.camera),
                &Backoff::of(&config.camera),
                stop,
                |tries, e, wait| {
                    tracing::warn!(tries, next_try_ms = wait.as_millis() as u64, error = %e, "the camera did not open; trying again");
                },
            )
            .context("opening the camera ([source] input = \"camera\")")?;
            let Some(mut camera) = opened else {
                anyhow::bail!("stopped while waiting for the camera");
            };
            camera.set_stop(Arc::clone(stop));
            tracing::info!("teabud run: live service on the RealSense camera");
            Ok(Box::new(camera))
        }
        #[cfg(not(feature = "realsense"))]
        SourceInput::Camera => {
            let _ = stop;
            anyhow::bail!(
                "[source] input = \"camera\": this teabud was built without the camera; build \
                 it with `cargo build --release --features realsense` (docs/deploy.md)"
            )
        }
    }
}

#[cfg(feature = "realsense")]
#[derive(clap::Args)]
pub struct RecordCmd {
    /// Output directory (created): the directory format (camera.json, frames.jsonl, PNGs).
    out: std::path::PathBuf,
    /// Frames to record; without it, until SIGINT / SIGTERM.
    #[arg(long)]
    frames: Option<u64>,
    /// Config file: its `[camera]` section sets resolution, rate, exposure and alignment.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
}

#[cfg(feature = "realsense")]
impl RecordCmd {
    pub fn run(self) -> anyhow::Result<std::process::ExitCode> {
        use std::sync::atomic::Ordering;
        use teabud::source::camera_file::CameraFile;
        use teabud::source::dir::DirWriter;
        use teabud::source::realsense::CameraSource;

        let config = match &self.config {
            Some(p) => Config::load(p)?,
            None => Config::default(),
        };
        let stop = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register_conditional_shutdown(sig, 1, Arc::clone(&stop))?;
            signal_hook::flag::register(sig, Arc::clone(&stop))?;
        }
        let mut camera = CameraSource::open(&config.camera).context("opening the camera")?;
        camera.set_stop(Arc::clone(&stop));
        let mut writer = DirWriter::create(&self.out, &CameraFile::of(camera.info()))?;
        let mut n = 0u64;
        let mut result = Ok(());
        while self.frames.is_none_or(|max| n < max) && !stop.load(Ordering::Relaxed) {
            match camera.next_frame() {
                None => break,
                Some(Ok(frame)) => {
                    writer.write(&frame)?;
                    n += 1;
                }
                Some(Err(e)) => {
                    result = Err(anyhow::Error::new(e)
                        .context(format!("recorded {n} frames to {}", self.out.display())));
                    break;
                }
            }
        }
        writer.finish()?;
        eprintln!(
            "recorded {n} frames to {} (camera dropped {} times, {} reconnections)",
            self.out.display(),
            camera.drops(),
            camera.reconnects()
        );
        result.map(|()| std::process::ExitCode::SUCCESS)
    }
}
