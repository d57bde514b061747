//! A progress bar on stderr.

use super::{FrameOutput, Sink, SinkError};

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub struct Progress(indicatif::ProgressBar);

impl Progress {
    /// A bar for `total` frames (or an unknown number).
    pub fn new(total: Option<u64>) -> Self {
        let bar = match total {
            Some(n) => indicatif::ProgressBar::new(n),
            None => indicatif::ProgressBar::no_length(),
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} frames {per_sec} {msg} [{elapsed_precise}]",
            )
            .expect("valid template"),
        );
        Self(bar)
    }
}

impl Sink for Progress {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        let poses = frame.record.poses();
        self.0
            .set_message(format!("{} buds, {poses} poses", frame.record.buds.len()));
        self.0.inc(1);
        Ok(())
    }

    fn flush(&mut self) -> Result<(), SinkError> {
        self.0.finish_and_clear();
        Ok(())
    }
}
