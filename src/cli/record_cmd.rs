//! `teabud record OUT` (feature `realsense`): the live camera to the directory format.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use teabud::config::Config;
use teabud::source::FrameSource;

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

impl RecordCmd {
    pub fn run(self) -> anyhow::Result<std::process::ExitCode> {
        use std::sync::atomic::Ordering;
        use teabud::source::camera_file::CameraFile;
        use teabud::source::dir::DirWriter;
        use teabud::source::realsense::open_camera;

        let config = match &self.config {
            Some(p) => Config::load(p)?,
            None => Config::default(),
        };
        let stop = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register_conditional_shutdown(sig, 1, Arc::clone(&stop))?;
            signal_hook::flag::register(sig, Arc::clone(&stop))?;
        }
        let Some(mut camera) =
            open_camera(&config.camera, Arc::clone(&stop)).context("opening the camera")?
        else {
            eprintln!("stopped while waiting for the camera");
            return Ok(std::process::ExitCode::SUCCESS);
        };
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
            camera.counts().drops,
            camera.counts().reconnects
        );
        result.map(|()| std::process::ExitCode::SUCCESS)
    }
}
