//! Annotated frames: a PNG per frame with boxes, pose axes and picking points.

use std::path::{Path, PathBuf};

use super::draw::Canvas;
use super::{FrameOutput, Sink, SinkError, create_dir, io_error};
use crate::source::image::write_rgb_png;

/// Frames with boxes (green: posed, yellow: posed without a stem in view, orange: no pose),
/// pose axes and picking points.
pub struct Annotate(PathBuf);

impl Annotate {
    /// Writes into `dir` (created).
    pub fn new(dir: &Path) -> Result<Self, SinkError> {
        Ok(Self(create_dir(dir)?))
    }
}

impl Sink for Annotate {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        let Some(color) = &frame.color else {
            return Ok(());
        };
        let mut canvas = Canvas::from_bytes(color.width, color.height, &color.rgb);
        for (bud, pose) in frame.record.buds.iter().zip(&frame.camera_poses) {
            // Caption: the bud's id in the record, its score, and the range to the origin
            // (or that no pose was found); "stem?" when the cloud showed no stem.
            let hidden = if bud.stem_hidden { " stem?" } else { "" };
            let (text, bg) = match pose {
                Some(p) => (
                    format!(
                        "{} {:.2} {:.0}mm{hidden}",
                        bud.id,
                        bud.score,
                        p.origin.norm() * 1e3
                    ),
                    [30, 140, 30],
                ),
                None => (
                    format!("{} {:.2} no pose", bud.id, bud.score),
                    [200, 110, 0],
                ),
            };
            canvas.label(bud.bbox[0], bud.bbox[1] - 10.0, &text, [255, 255, 255], bg);
            match pose {
                Some(p) => {
                    let frame_colour = if bud.stem_hidden {
                        [255, 230, 60]
                    } else {
                        [60, 255, 60]
                    };
                    canvas.rect(bud.bbox, frame_colour);
                    canvas.axes(p, &frame.camera, 0.015);
                    // The picking point, a white cross (its distance below the origin is the
                    // same in every frame the record may be in).
                    let d = bud.pose.as_ref().map_or(0.0, |r| {
                        let o = nalgebra::Vector3::from(r.origin);
                        (nalgebra::Vector3::from(r.picking_point) - o).norm()
                    });
                    let pick = p.picking_point(d);
                    let [u, v] =
                        frame
                            .camera
                            .project(&[pick.x as f32, pick.y as f32, pick.z as f32]);
                    canvas.line([u - 3.0, v], [u + 3.0, v], [255, 255, 255], 1);
                    canvas.line([u, v - 3.0], [u, v + 3.0], [255, 255, 255], 1);
                }
                None => canvas.rect(bud.bbox, [255, 150, 0]),
            }
        }
        let path = self.0.join(format!("{:06}.png", frame.record.index));
        write_rgb_png(&path, color.width, color.height, &canvas.rgb).map_err(|e| io_error(&path, e))
    }
}
