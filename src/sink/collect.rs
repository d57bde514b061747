//! The outputs kept in memory, for scoring a replay against its ground truth.

use std::sync::{Arc, Mutex};

use super::{FrameOutput, Sink, SinkError};

/// Collects every frame's output, without its colour image (scorers need the records,
/// clouds and poses).
#[derive(Clone, Default)]
pub struct Collect(pub Arc<Mutex<Vec<FrameOutput>>>);

impl Sink for Collect {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        let mut f = frame.clone();
        f.color = None;
        self.0.lock().expect("not poisoned").push(f);
        Ok(())
    }
}
