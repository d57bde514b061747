//! The true boxes as a detector, for scoring the stages after detection on their own.

use super::replay::*;

/// A detector that returns a recording's true boxes (score 1), for measuring the stages
/// after detection on their own (`teabud replay --detector truth`).
pub struct TruthDetect {
    names: Vec<String>,
    boxes: std::collections::HashMap<u64, Vec<(u32, [f32; 4])>>,
}

impl TruthDetect {
    /// The true boxes of the labelled buds ([`SceneTruthBud::labelled`]).
    pub fn new(truth: &SceneTruth, min_visible: f64) -> Self {
        let boxes = truth
            .frames
            .iter()
            .map(|f| {
                let b = f
                    .buds
                    .iter()
                    .filter(|b| b.labelled(min_visible))
                    .map(|b| (b.class, b.bbox))
                    .collect();
                (f.seq, b)
            })
            .collect();
        Self {
            names: truth.classes.clone(),
            boxes,
        }
    }
}

impl crate::pipeline::Detect for TruthDetect {
    fn names(&self) -> &[String] {
        &self.names
    }

    fn detect(
        &mut self,
        frame: &crate::source::RgbdFrame,
        _hurry: bool,
        out: &mut crate::detect::Detections,
    ) -> Result<bool, crate::pipeline::DetectError> {
        out.clear();
        for &(class_id, bbox) in self.boxes.get(&frame.seq).into_iter().flatten() {
            let d = crate::detect::Detection {
                class_id,
                score: 1.0,
                bbox,
            };
            if out.push(d).is_err() {
                break;
            }
        }
        Ok(false)
    }
}
