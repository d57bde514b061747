//! `teabud frames info|export`: what a recording holds, and any recording to the directory
//! format.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use teabud::cloud::align::Aligner;
use teabud::source::camera_file::CameraFile;
use teabud::source::dir::DirWriter;
use teabud::source::image::{depth_preview, write_rgb_png};
use teabud::source::{RgbdFrame, open};

#[derive(Subcommand)]
pub enum FramesCmd {
    /// Streams, sizes, intrinsics, depth scale, frame counts and duration of a recording.
    Info(InfoCmd),
    /// Any recording to the directory format (camera.json, frames.jsonl, PNGs), with a
    /// colourised depth preview per frame.
    Export(ExportCmd),
}

#[derive(Args)]
pub struct InfoCmd {
    /// A recording: .bag, or a directory in the directory format.
    path: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct ExportCmd {
    /// A recording: .bag, or a directory in the directory format.
    path: PathBuf,
    /// Output directory (created).
    out: PathBuf,
    /// Align depth to colour (as librealsense's align block); without it the depth pixels
    /// are exactly the recorded ones.
    #[arg(long)]
    align: bool,
}

impl FramesCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        match self {
            FramesCmd::Info(c) => c.run(),
            FramesCmd::Export(c) => c.run(),
        }
    }
}

impl InfoCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        let mut src = open(&self.path)?;
        let info = src.info().clone();
        let (mut depth_frames, mut colour_stamps, mut first, mut last) =
            (0usize, Vec::new(), f64::NAN, f64::NAN);
        let mut error = None;
        while let Some(f) = src.next_frame() {
            match f {
                Ok(f) => {
                    depth_frames += 1;
                    if first.is_nan() {
                        first = f.depth_timestamp_ms;
                    }
                    last = f.depth_timestamp_ms;
                    if let Some(t) = f.color_timestamp_ms
                        && !colour_stamps.contains(&t)
                    {
                        colour_stamps.push(t);
                    }
                }
                Err(e) => error = Some(e.to_string()),
            }
        }
        let duration_s = if depth_frames > 1 {
            (last - first) / 1e3
        } else {
            0.0
        };
        if self.json {
            let j = serde_json::json!({
                "path": self.path, "kind": info.kind, "depth": info.depth, "color": info.color,
                "depth_scale": info.depth_scale, "depth_to_color": info.depth_to_color, "aligned": info.aligned,
                "depth_frames": depth_frames, "color_frames": colour_stamps.len(), "duration_s": duration_s,
                "error": error,
            });
            outln!("{}", serde_json::to_string_pretty(&j)?);
        } else {
            outln!("{} ({} recording)", self.path.display(), info.kind);
            let d = &info.depth;
            outln!(
                "depth  {}x{}  fx {} fy {} ppx {} ppy {}  {:?} {:?}  scale {} m",
                d.width,
                d.height,
                d.fx,
                d.fy,
                d.ppx,
                d.ppy,
                d.model,
                d.coeffs,
                info.depth_scale
            );
            match &info.color {
                Some(c) => outln!(
                    "colour {}x{}  fx {} fy {} ppx {} ppy {}  {:?} {:?}",
                    c.width,
                    c.height,
                    c.fx,
                    c.fy,
                    c.ppx,
                    c.ppy,
                    c.model,
                    c.coeffs
                ),
                None => outln!("colour none"),
            }
            outln!(
                "depth to colour: rotation (column-major) {:?}, translation {:?} m; aligned: {}",
                info.depth_to_color.rotation,
                info.depth_to_color.translation,
                info.aligned
            );
            outln!(
                "{depth_frames} depth frames, {} colour frames, {duration_s:.3} s",
                colour_stamps.len()
            );
            if let Some(e) = &error {
                outln!("stopped early: {e}");
            }
        }
        Ok(if error.is_some() {
            ExitCode::from(2)
        } else {
            ExitCode::SUCCESS
        })
    }
}

impl ExportCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        let mut src = open(&self.path)?;
        let info = src.info().clone();
        let aligning = self.align && !info.aligned;
        let mut camera = CameraFile::of(&info);
        if aligning {
            // Aligned depth takes the colour stream's geometry.
            camera.depth = camera.color;
            camera.depth_to_color = Default::default();
            camera.aligned = true;
        }
        let mut writer = DirWriter::create(&self.out, &camera)?;
        let mut aligner = Aligner::new();
        let mut n = 0;
        while let Some(frame) = src.next_frame() {
            let mut frame: RgbdFrame = match frame {
                Ok(f) => f,
                Err(e) => {
                    writer.finish()?;
                    return Err(anyhow::Error::new(e).context(format!(
                        "exported {n} frames to {} before the damage",
                        self.out.display()
                    )));
                }
            };
            if aligning {
                frame.align_to_color(&mut aligner)?;
            }
            writer.write(&frame)?;
            let preview = depth_preview(&frame.depth);
            let path = self.out.join(format!("{:06}.preview.png", frame.seq));
            write_rgb_png(
                &path,
                frame.depth_intrinsics.width,
                frame.depth_intrinsics.height,
                &preview,
            )
            .with_context(|| format!("writing {}", path.display()))?;
            n += 1;
        }
        writer.finish()?;
        eprintln!("exported {n} frames to {}", self.out.display());
        Ok(ExitCode::SUCCESS)
    }
}
