//! The live input: a camera behind the [`Device`] trait, kept delivering by [`LiveSource`]
//! through start-up waits, drop-outs and bad frames.
//!
//! The policy lives here and the device only opens, reads and closes, so the policy is tested
//! with a scripted device (no camera needed) and the RealSense camera
//! (`source::realsense::RealsenseCamera`, feature `realsense`) is one such device.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use super::retry::{Backoff, open_with_retry, reopen_with_retry};
use crate::frame::{FrameSource, RgbdFrame, SourceError, StreamInfo};

/// Why a device's read gave no frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// This frame could not be assembled (a missing stream, an alignment error): it is
    /// skipped; [`MAX_FRAME_FAULTS`] in a row count as a drop-out.
    Frame(String),
    /// The device stopped delivering (unplugged, USB reset, a frame timeout): it is closed
    /// and opened again with the back-off.
    Dropped(String),
}

/// A camera as [`LiveSource`] drives it.
pub trait Device: Send {
    /// Finds the device and starts its streams (may block for the first frames).
    fn open(&mut self) -> Result<(), SourceError>;
    /// Stops the streams of a device that dropped out (it may be gone already).
    fn close(&mut self);
    /// The next frame; `Ok(None)` when a read delivered no complete frame (read again).
    fn read(&mut self) -> Result<Option<RgbdFrame>, Fault>;
    /// The streams (valid once opened).
    fn info(&self) -> &StreamInfo;
}

/// Frames in a row that fail to assemble before the device is treated as dropped out (one
/// second at 30 frames/s).
pub const MAX_FRAME_FAULTS: u32 = 30;

/// What a [`LiveSource`] has been through.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct LiveCounts {
    /// Frames delivered.
    pub delivered: u64,
    /// Times the device dropped out.
    pub drops: u64,
    /// Times it was opened again after a drop-out.
    pub reconnects: u64,
    /// Frames skipped because they could not be assembled.
    pub frame_faults: u64,
}

/// A [`Device`] kept delivering: waited for at start, reopened with capped back-off after
/// it drops out, bad frames skipped. Ends (`None`) only when `stop` is set, or with an
/// error when `[camera] reconnect_attempts` tries to reopen it failed.
pub struct LiveSource<D> {
    device: D,
    backoff: Backoff,
    stop: Arc<AtomicBool>,
    connected: bool,
    faults_in_row: u32,
    counts: LiveCounts,
}

impl<D: Device> LiveSource<D> {
    /// Opens `device`, trying again with the back-off while it is not there (a robot that
    /// boots before its camera, a cable out); `Ok(None)` when `stop` was set first.
    pub fn start(
        mut device: D,
        backoff: Backoff,
        stop: Arc<AtomicBool>,
    ) -> Result<Option<Self>, SourceError> {
        let opened = open_with_retry(
            || device.open(),
            &backoff,
            &stop,
            |tries, e, wait| {
                tracing::warn!(tries, next_try_ms = wait.as_millis() as u64, error = %e, "the camera did not open; trying again");
            },
        )?;
        Ok(opened.map(|()| Self {
            device,
            backoff,
            stop,
            connected: true,
            faults_in_row: 0,
            counts: LiveCounts::default(),
        }))
    }

    /// Drops, reconnections and skipped frames so far.
    pub fn counts(&self) -> LiveCounts {
        self.counts
    }

    /// The device driven.
    pub fn device(&self) -> &D {
        &self.device
    }

    fn dropped(&mut self, why: &str) {
        self.counts.drops += 1;
        self.connected = false;
        self.faults_in_row = 0;
        self.device.close();
        tracing::warn!(
            drops = self.counts.drops,
            delivered = self.counts.delivered,
            "the camera dropped out ({why}); reconnecting"
        );
    }

    /// Opens the device again; `Ok(false)` when stopped meanwhile.
    fn reconnect(&mut self) -> Result<bool, SourceError> {
        let device = &mut self.device;
        let reopened = reopen_with_retry(
            || device.open(),
            &self.backoff,
            &self.stop,
            |tries, e, wait| {
                tracing::warn!(tries, next_try_ms = wait.as_millis() as u64, error = %e, "camera reconnection failed");
            },
        );
        match reopened {
            Ok(Some(())) => {
                self.connected = true;
                self.counts.reconnects += 1;
                tracing::warn!(
                    reconnects = self.counts.reconnects,
                    drops = self.counts.drops,
                    "the camera reconnected"
                );
                Ok(true)
            }
            Ok(None) => Ok(false),
            Err(SourceError::Device { device, message }) => Err(SourceError::Device {
                device,
                message: format!(
                    "gave up reconnecting after {} tries: {message}",
                    self.backoff.attempts
                ),
            }),
            Err(e) => Err(e),
        }
    }
}

impl<D: Device> FrameSource for LiveSource<D> {
    fn info(&self) -> &StreamInfo {
        self.device.info()
    }

    fn next_frame(&mut self) -> Option<Result<RgbdFrame, SourceError>> {
        loop {
            if self.stop.load(Ordering::Relaxed) {
                return None;
            }
            if !self.connected {
                match self.reconnect() {
                    Ok(true) => {}
                    Ok(false) => return None,
                    Err(e) => return Some(Err(e)),
                }
            }
            match self.device.read() {
                Ok(Some(frame)) => {
                    self.counts.delivered += 1;
                    self.faults_in_row = 0;
                    return Some(Ok(frame));
                }
                Ok(None) => {}
                Err(Fault::Frame(why)) => {
                    self.counts.frame_faults += 1;
                    self.faults_in_row += 1;
                    let n = self.counts.frame_faults;
                    // 1, 10, 100, ..: a camera that keeps sending bad frames does not flood
                    // the log.
                    if n == 10u64.pow(n.ilog10()) {
                        tracing::warn!(skipped = n, "camera frame skipped: {why}");
                    }
                    if self.faults_in_row >= MAX_FRAME_FAULTS {
                        self.dropped(&format!("{MAX_FRAME_FAULTS} bad frames in a row: {why}"));
                    }
                }
                Err(Fault::Dropped(why)) => self.dropped(&why),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;
    use std::time::Duration;

    use super::*;
    use crate::cloud::camera::{Extrinsics, Intrinsics};

    /// What the scripted camera does at each step.
    #[derive(Debug, Clone, Copy)]
    enum Step {
        /// `open` fails (the camera is away).
        Away,
        /// `open` succeeds.
        Opens,
        /// `read` delivers a frame.
        Frame,
        /// `read` delivers a frame that cannot be assembled.
        Bad,
        /// `read` finds the camera gone.
        Drop,
    }
    use Step::*;

    /// A camera following a script; reads after its end set `stop` (the SIGTERM of a test).
    struct Scripted {
        script: VecDeque<Step>,
        info: StreamInfo,
        seq: u64,
        closes: u32,
        stop: Arc<AtomicBool>,
    }

    fn scripted(script: &[Step], stop: &Arc<AtomicBool>) -> Scripted {
        Scripted {
            script: script.iter().copied().collect(),
            info: StreamInfo {
                kind: "scripted",
                depth: Intrinsics::pinhole(4, 4, 1.0, 1.0, 2.0, 2.0),
                color: None,
                depth_scale: 0.001,
                depth_to_color: Extrinsics::IDENTITY,
                aligned: false,
            },
            seq: 0,
            closes: 0,
            stop: Arc::clone(stop),
        }
    }

    impl Scripted {
        fn next(&mut self) -> Option<Step> {
            let step = self.script.pop_front();
            if step.is_none() {
                self.stop.store(true, Ordering::Relaxed);
            }
            step
        }
    }

    impl Device for Scripted {
        fn open(&mut self) -> Result<(), SourceError> {
            match self.next() {
                Some(Opens) => Ok(()),
                other => Err(SourceError::Device {
                    device: "scripted".into(),
                    message: format!("not there ({other:?})"),
                }),
            }
        }

        fn close(&mut self) {
            self.closes += 1;
        }

        fn read(&mut self) -> Result<Option<RgbdFrame>, Fault> {
            match self.next() {
                Some(Frame) => {
                    self.seq += 1;
                    let d = self.info.depth;
                    Ok(Some(RgbdFrame {
                        seq: self.seq,
                        depth_timestamp_ms: self.seq as f64 * 33.0,
                        color_timestamp_ms: None,
                        color: None,
                        depth: vec![500; 16],
                        depth_scale: 0.001,
                        depth_intrinsics: d,
                        color_intrinsics: d,
                        depth_to_color: Extrinsics::IDENTITY,
                        aligned: false,
                        up: None,
                    }))
                }
                Some(Bad) => Err(Fault::Frame("no colour".into())),
                Some(Drop) | None => Err(Fault::Dropped("gone".into())),
                Some(s) => panic!("script: {s:?} at a read"),
            }
        }

        fn info(&self) -> &StreamInfo {
            &self.info
        }
    }

    const FAST: Backoff = Backoff {
        initial: Duration::from_millis(1),
        max: Duration::from_millis(2),
        attempts: 0,
    };

    fn drain(src: &mut LiveSource<Scripted>) -> (Vec<u64>, Option<String>) {
        let mut seqs = Vec::new();
        while let Some(f) = src.next_frame() {
            match f {
                Ok(f) => seqs.push(f.seq),
                Err(e) => return (seqs, Some(e.to_string())),
            }
        }
        (seqs, None)
    }

    #[test]
    fn a_camera_that_comes_late_and_drops_out_twice_delivers_every_frame_it_sends() {
        let stop = Arc::new(AtomicBool::new(false));
        let script = [
            Away, Away, Opens, Frame, Frame, Drop, Away, Away, Away, Opens, Frame, Bad, Frame,
            Drop, Opens, Frame,
        ];
        let mut src = LiveSource::start(scripted(&script, &stop), FAST, Arc::clone(&stop))
            .unwrap()
            .unwrap();
        let (seqs, error) = drain(&mut src);
        assert_eq!(seqs, [1, 2, 3, 4, 5]);
        assert_eq!(error, None);
        let c = src.counts();
        assert_eq!(
            (c.delivered, c.drops, c.reconnects, c.frame_faults),
            (5, 3, 2, 1)
        );
        // Two drop-outs in the script, and the third when the script ran out (the stop).
        assert_eq!(src.device().closes, 3);
    }

    #[test]
    fn bad_frames_in_a_row_count_as_a_drop_out() {
        let stop = Arc::new(AtomicBool::new(false));
        let mut script = vec![Opens, Frame];
        script.extend([Bad; MAX_FRAME_FAULTS as usize]);
        script.extend([Opens, Frame]);
        let mut src = LiveSource::start(scripted(&script, &stop), FAST, Arc::clone(&stop))
            .unwrap()
            .unwrap();
        assert_eq!(drain(&mut src).0, [1, 2]);
        let c = src.counts();
        assert_eq!((c.drops, c.reconnects), (2, 1));
        assert_eq!(c.frame_faults, u64::from(MAX_FRAME_FAULTS));
    }

    #[test]
    fn reconnection_gives_up_after_the_configured_tries_with_the_last_error() {
        let stop = Arc::new(AtomicBool::new(false));
        let limited = Backoff {
            attempts: 3,
            ..FAST
        };
        let script = [Opens, Frame, Drop, Away, Away, Away, Opens];
        let mut src = LiveSource::start(scripted(&script, &stop), limited, Arc::clone(&stop))
            .unwrap()
            .unwrap();
        let (seqs, error) = drain(&mut src);
        assert_eq!(seqs, [1]);
        let e = error.unwrap();
        assert!(
            e.contains("gave up reconnecting after 3 tries") && e.contains("Away"),
            "{e}"
        );
    }

    #[test]
    fn a_stop_while_the_camera_is_away_ends_the_source() {
        // Away for ever (the script runs out during the waits, which sets the stop): start
        // returns None rather than waiting on.
        let stop = Arc::new(AtomicBool::new(false));
        let slow = Backoff {
            initial: Duration::from_millis(5),
            max: Duration::from_secs(3600),
            attempts: 0,
        };
        let got = LiveSource::start(scripted(&[Away; 4], &stop), slow, Arc::clone(&stop));
        assert!(got.unwrap().is_none());
        // Stopped during a reconnection's back-off.
        let stop = Arc::new(AtomicBool::new(false));
        let mut src = LiveSource::start(
            scripted(&[Opens, Frame, Drop, Away, Away], &stop),
            slow,
            Arc::clone(&stop),
        )
        .unwrap()
        .unwrap();
        assert_eq!(drain(&mut src), (vec![1], None));
        assert_eq!(src.counts().reconnects, 0);
    }
}
