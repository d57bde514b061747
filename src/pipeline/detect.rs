//! The detection stage of a YOLO model, with its mirrored view on a thread of its own.

use crossbeam_channel::{Receiver, Sender, bounded};
use tracing::warn;

use crate::detect::stage::{Detect, DetectError};
use crate::detect::{DecodeParams, Detections, Detector};
use crate::frame::RgbdFrame;

/// The detector of a YOLO ONNX model. With `mirror` on, the mirrored view runs on a thread
/// of its own (a clone of the model) while this one runs the frame itself.
pub struct ModelDetect {
    detector: Detector,
    params: DecodeParams,
    mirror: Option<MirrorThread>,
}

impl ModelDetect {
    /// Wraps a loaded detector with its decoding settings; starts the mirrored view's
    /// thread when `params.mirror` is on (if the thread cannot start, both views run here).
    pub fn new(detector: Detector, params: DecodeParams) -> Self {
        let mirror = if params.mirror {
            MirrorThread::start(detector.model().clone())
                .map_err(|e| warn!("the mirrored view runs on the detect thread: {e}"))
                .ok()
        } else {
            None
        };
        Self {
            detector,
            params,
            mirror,
        }
    }
}

impl Detect for ModelDetect {
    fn names(&self) -> &[String] {
        self.detector.model().names()
    }

    fn detect(
        &mut self,
        frame: &RgbdFrame,
        hurry: bool,
        out: &mut Detections,
    ) -> Result<bool, DetectError> {
        let Some(c) = &frame.color else {
            out.clear();
            return Err(DetectError::NoColour);
        };
        let size = [c.width, c.height];
        if !self.params.mirror || hurry {
            let single = DecodeParams {
                mirror: false,
                ..self.params
            };
            self.detector.detect(&c.rgb, size, &single, out)?;
            return Ok(self.params.mirror);
        }
        let Some(mirror) = &mut self.mirror else {
            self.detector.detect(&c.rgb, size, &self.params, out)?;
            return Ok(false);
        };
        self.detector.prepare(&c.rgb, size);
        let (mut input, output) = mirror.buffers.take().unwrap_or_default();
        self.detector.mirrored_input(&mut input);
        let sent = mirror
            .to
            .as_ref()
            .is_some_and(|to| to.send((input, output)).is_ok());
        let own = self.detector.run();
        let back = if sent { mirror.from.recv().ok() } else { None };
        let Some((input, mut output, run)) = back else {
            // The thread is gone (it panicked): this frame fails, later ones run both views
            // on this thread.
            out.clear();
            self.mirror = None;
            return Err(DetectError::MirrorStopped);
        };
        let result = own.and(run).map_err(DetectError::from);
        if result.is_ok() {
            self.detector.finish(Some(&mut output), &self.params, out);
        } else {
            out.clear();
        }
        mirror.buffers = Some((input, output));
        result.map(|()| false)
    }
}

/// Input and output buffers of the mirrored view, passed to its thread and back.
type MirrorBuffers = (Vec<f32>, Vec<f32>);
/// The buffers back from the mirrored view's thread, with how its run went.
type MirrorRun = (Vec<f32>, Vec<f32>, Result<(), crate::detect::ModelError>);

/// The thread that runs the mirrored view: an input in, the model's raw output back, the
/// buffers reused across frames.
struct MirrorThread {
    to: Option<Sender<MirrorBuffers>>,
    from: Receiver<MirrorRun>,
    buffers: Option<MirrorBuffers>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl MirrorThread {
    fn start(model: crate::detect::Model) -> std::io::Result<Self> {
        let (to, inputs) = bounded::<MirrorBuffers>(1);
        let (outputs, from) = bounded(1);
        let thread = std::thread::Builder::new()
            .name("detect-mirror".into())
            .spawn(move || {
                for (input, mut output) in inputs {
                    let run = model.run(&input, &mut output);
                    if outputs.send((input, output, run)).is_err() {
                        return;
                    }
                }
            })?;
        Ok(Self {
            to: Some(to),
            from,
            buffers: None,
            thread: Some(thread),
        })
    }
}

impl Drop for MirrorThread {
    fn drop(&mut self) {
        // Closing the input channel ends the thread's loop.
        self.to = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
