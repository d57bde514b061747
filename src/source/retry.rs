//! Opening a device that may not be there yet: tries again with a capped exponential
//! back-off until it opens, the stop flag is set, or the tries run out. A robot that boots
//! before its camera is ready, or whose camera is unplugged, waits for it instead of exiting.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::config::CameraConfig;

/// How long to wait between tries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    /// The wait after the first failure; doubled after each further one.
    pub initial: Duration,
    /// The longest wait.
    pub max: Duration,
    /// Tries before giving up (0: never).
    pub attempts: u32,
}

impl Backoff {
    /// The camera's reconnection settings (`[camera] reconnect_*`).
    pub fn of(c: &CameraConfig) -> Self {
        Self {
            initial: Duration::from_millis(c.reconnect_initial_ms),
            max: Duration::from_millis(c.reconnect_max_ms),
            attempts: c.reconnect_attempts,
        }
    }
}

/// Calls `open` until it succeeds (`Ok(Some(device))`), `stop` is set while waiting
/// (`Ok(None)`), or `backoff.attempts` tries failed (the last error). `failed` hears of each
/// failure with its count and the wait before the next try.
pub fn open_with_retry<T, E>(
    open: impl FnMut() -> Result<T, E>,
    backoff: &Backoff,
    stop: &AtomicBool,
    failed: impl FnMut(u32, &E, Duration),
) -> Result<Option<T>, E> {
    retry(open, backoff, stop, false, failed)
}

/// [`open_with_retry`] for a device that just dropped out: waits `backoff.initial` before
/// the first try too (a device that was just lost is rarely back at once).
pub fn reopen_with_retry<T, E>(
    open: impl FnMut() -> Result<T, E>,
    backoff: &Backoff,
    stop: &AtomicBool,
    failed: impl FnMut(u32, &E, Duration),
) -> Result<Option<T>, E> {
    retry(open, backoff, stop, true, failed)
}

fn retry<T, E>(
    mut open: impl FnMut() -> Result<T, E>,
    backoff: &Backoff,
    stop: &AtomicBool,
    wait_first: bool,
    mut failed: impl FnMut(u32, &E, Duration),
) -> Result<Option<T>, E> {
    let mut wait = backoff.initial;
    if wait_first {
        if !sleep_unless_stopped(wait, stop) {
            return Ok(None);
        }
        wait = (wait * 2).min(backoff.max);
    }
    let mut failures = 0u32;
    loop {
        match open() {
            Ok(device) => return Ok(Some(device)),
            Err(e) => {
                failures += 1;
                if backoff.attempts > 0 && failures >= backoff.attempts {
                    return Err(e);
                }
                failed(failures, &e, wait);
                if !sleep_unless_stopped(wait, stop) {
                    return Ok(None);
                }
                wait = (wait * 2).min(backoff.max);
            }
        }
    }
}

/// Sleeps `wait` in short slices, so that a stop request is served within 20 ms; `false`
/// when stopped.
fn sleep_unless_stopped(wait: Duration, stop: &AtomicBool) -> bool {
    let until = Instant::now() + wait;
    loop {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        let now = Instant::now();
        if now >= until {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20).min(until - now));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FAST: Backoff = Backoff {
        initial: Duration::from_millis(1),
        max: Duration::from_millis(4),
        attempts: 0,
    };

    /// A device that is away for its first `away` tries.
    fn device(away: u32) -> impl FnMut() -> Result<&'static str, String> {
        let mut tries = 0;
        move || {
            tries += 1;
            if tries <= away {
                Err(format!("no camera (try {tries})"))
            } else {
                Ok("camera")
            }
        }
    }

    #[test]
    fn a_device_that_comes_late_is_opened_with_growing_waits() {
        let mut waits = Vec::new();
        let got = open_with_retry(device(4), &FAST, &AtomicBool::new(false), |n, _, w| {
            waits.push((n, w.as_millis()))
        });
        assert_eq!(got, Ok(Some("camera")));
        assert_eq!(waits, [(1, 1), (2, 2), (3, 4), (4, 4)]);
    }

    #[test]
    fn a_reopen_waits_before_its_first_try() {
        let mut waits = Vec::new();
        let got = reopen_with_retry(device(2), &FAST, &AtomicBool::new(false), |n, _, w| {
            waits.push((n, w.as_millis()))
        });
        assert_eq!(got, Ok(Some("camera")));
        // 1 ms before the first try, then 2 and 4.
        assert_eq!(waits, [(1, 2), (2, 4)]);
        let stopped = reopen_with_retry(device(0), &FAST, &AtomicBool::new(true), |_, _, _| {});
        assert_eq!(stopped, Ok(None));
    }

    #[test]
    fn tries_run_out_with_the_last_error_and_a_stop_ends_the_wait() {
        let limited = Backoff {
            attempts: 3,
            ..FAST
        };
        let got = open_with_retry(device(10), &limited, &AtomicBool::new(false), |_, _, _| {});
        assert_eq!(got, Err("no camera (try 3)".to_string()));
        let stop = AtomicBool::new(true);
        let slow = Backoff {
            initial: Duration::from_secs(3600),
            ..FAST
        };
        let t = Instant::now();
        let got = open_with_retry(device(10), &slow, &stop, |_, _, _| {});
        assert_eq!(got, Ok(None));
        assert!(t.elapsed() < Duration::from_secs(60));
    }
}
