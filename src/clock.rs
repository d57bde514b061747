//! Monotonic time as the caller hands it to the algorithms: the pose search's deadline and
//! the extraction's step timings read time only through a [`Clock`] they are given, so a
//! test (or a replay that must not depend on the machine) can give them one that advances
//! by rule instead of with the host.

use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// A monotonic clock: time since an origin of the clock's own choosing.
#[derive(Clone, Copy)]
pub struct Clock {
    now: fn() -> Duration,
}

impl Clock {
    /// A clock that reads `now`.
    pub const fn new(now: fn() -> Duration) -> Self {
        Self { now }
    }

    /// The host's monotonic clock (`Instant`), from the first time any code read it.
    pub fn monotonic() -> Self {
        Self::new(monotonic_now)
    }

    /// The time now.
    pub fn now(&self) -> Duration {
        (self.now)()
    }
}

impl Default for Clock {
    /// The host's monotonic clock.
    fn default() -> Self {
        Self::monotonic()
    }
}

impl std::fmt::Debug for Clock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Clock")
    }
}

impl PartialEq for Clock {
    fn eq(&self, other: &Self) -> bool {
        std::ptr::fn_addr_eq(self.now, other.now)
    }
}

fn monotonic_now() -> Duration {
    static ORIGIN: OnceLock<Instant> = OnceLock::new();
    ORIGIN.get_or_init(Instant::now).elapsed()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back() {
        let c = Clock::monotonic();
        let a = c.now();
        let b = c.now();
        assert!(b >= a);
        assert_eq!(c, Clock::default());
    }
}
