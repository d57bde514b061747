//! A recording played several times in a row (long replays from a short recording, for
//! soak tests and steady-state memory measurements).

use std::path::PathBuf;

use super::open;
use crate::frame::{FrameSource, RgbdFrame, SourceError, StreamInfo};

/// Plays the recording at `path` `times` times (0: forever). Frames keep their `seq` within
/// a pass; timestamps continue across passes (each pass starts one frame interval after the
/// last frame of the one before), so `--realtime` pacing stays smooth.
pub struct Repeat {
    path: PathBuf,
    times: u64,
    pass: u64,
    current: Box<dyn FrameSource>,
    info: StreamInfo,
    offset_ms: f64,
    first_ms: Option<f64>,
    last_ms: f64,
    step_ms: f64,
    /// Frames the current pass has given.
    in_pass: u64,
}

impl Repeat {
    /// Opens the first pass.
    pub fn open(path: impl Into<PathBuf>, times: u64) -> Result<Self, SourceError> {
        let path = path.into();
        let current = open(&path)?;
        let info = current.info().clone();
        Ok(Self {
            path,
            times,
            pass: 0,
            current,
            info,
            offset_ms: 0.0,
            first_ms: None,
            last_ms: 0.0,
            step_ms: 0.0,
            in_pass: 0,
        })
    }
}

impl FrameSource for Repeat {
    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn next_frame(&mut self) -> Option<Result<RgbdFrame, SourceError>> {
        loop {
            match self.current.next_frame() {
                Some(Ok(mut f)) => {
                    self.in_pass += 1;
                    let ts = f.depth_timestamp_ms;
                    let first = *self.first_ms.get_or_insert(ts);
                    if self.pass == 0 {
                        if ts > self.last_ms && self.last_ms > first {
                            self.step_ms = ts - self.last_ms;
                        } else if self.step_ms == 0.0 && ts > first {
                            self.step_ms = ts - first;
                        }
                        self.last_ms = ts;
                    }
                    f.depth_timestamp_ms += self.offset_ms;
                    if let Some(c) = f.color_timestamp_ms.as_mut() {
                        *c += self.offset_ms;
                    }
                    return Some(Ok(f));
                }
                Some(Err(e)) => return Some(Err(e)),
                None => {
                    self.pass += 1;
                    // A pass without a frame: the recording is empty, and playing it again
                    // (forever, with times 0) would only spin.
                    if self.in_pass == 0 || (self.times != 0 && self.pass >= self.times) {
                        return None;
                    }
                    self.in_pass = 0;
                    let span = self.last_ms - self.first_ms.unwrap_or(0.0) + self.step_ms;
                    self.offset_ms += span.max(1.0);
                    match open(&self.path) {
                        Ok(s) => self.current = s,
                        Err(e) => return Some(Err(e)),
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plays_the_sample_twice_with_increasing_timestamps() {
        let sample = concat!(env!("CARGO_MANIFEST_DIR"), "/samples/field");
        let mut r = Repeat::open(sample, 2).unwrap();
        let mut ts = Vec::new();
        let mut seqs = Vec::new();
        while let Some(f) = r.next_frame() {
            let f = f.unwrap();
            ts.push(f.depth_timestamp_ms);
            seqs.push(f.seq);
        }
        assert_eq!(seqs, [0, 1, 2, 3, 0, 1, 2, 3]);
        assert!(ts.windows(2).all(|w| w[1] > w[0]), "{ts:?}");
        let step = ts[1] - ts[0];
        assert!((ts[4] - ts[3] - step).abs() < 1e-6, "{ts:?}");
    }

    /// An empty recording played forever ends at once instead of spinning.
    #[test]
    fn an_empty_recording_played_forever_ends() {
        let dir = tempfile::tempdir().unwrap();
        let sample = concat!(env!("CARGO_MANIFEST_DIR"), "/samples/field");
        std::fs::copy(
            format!("{sample}/camera.json"),
            dir.path().join("camera.json"),
        )
        .unwrap();
        std::fs::write(dir.path().join("frames.jsonl"), "").unwrap();
        let mut r = Repeat::open(dir.path(), 0).unwrap();
        assert!(r.next_frame().is_none());
    }
}
