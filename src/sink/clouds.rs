//! Bud clouds as PLY files, with their fitted graph.

use std::path::{Path, PathBuf};

use super::{FrameOutput, Sink, SinkError, create_dir, io_error};
use crate::cloud::ply::{self, WriteFormat};

/// A PLY per bud: its cloud (grey), the searched vertices (red) and the graph's edges
/// (yellow, sampled as points, so any point-cloud viewer shows them).
pub struct SaveClouds(PathBuf);

impl SaveClouds {
    /// Writes into `dir` (created).
    pub fn new(dir: &Path) -> Result<Self, SinkError> {
        Ok(Self(create_dir(dir)?))
    }
}

impl Sink for SaveClouds {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        for (id, c) in frame.clouds.iter().enumerate() {
            let Some(c) = c else { continue };
            let mut points = c.points.clone();
            let mut colors = vec![[170, 170, 170]; points.len()];
            if let Some(v0) = c.vertices.first() {
                for v in &c.vertices[1..] {
                    for k in 1..20 {
                        let t = k as f32 / 20.0;
                        points.push([0, 1, 2].map(|i| v0[i] + (v[i] - v0[i]) * t));
                        colors.push([255, 220, 0]);
                    }
                }
            }
            points.extend_from_slice(&c.vertices);
            colors.extend(std::iter::repeat_n([255, 0, 0], c.vertices.len()));
            let path = self
                .0
                .join(format!("{:06}_bud{id:02}.ply", frame.record.index));
            ply::write(&path, &points, Some(&colors), WriteFormat::BinaryLe)
                .map_err(|e| io_error(&path, e))?;
        }
        Ok(())
    }
}
