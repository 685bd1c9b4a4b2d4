//! Time as a parameter: a point on the caller's monotonic clock.

use core::ops::{Add, AddAssign, Sub};
use core::time::Duration;

/// A point in time on the caller's monotonic clock, measured from an arbitrary
/// epoch chosen by the driver (for example the instant the process started).
///
/// Protocol state machines never read a clock: the driver converts its own
/// clock (tokio's `Instant`, a simulated cycle counter) into a `Timestamp` and
/// passes it in. Arithmetic saturates at zero rather than panicking.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Timestamp(Duration);

impl Timestamp {
    /// The epoch of the caller's clock.
    pub const ZERO: Timestamp = Timestamp(Duration::ZERO);

    /// The point `since_epoch` after the caller's epoch.
    pub const fn from_duration(since_epoch: Duration) -> Self {
        Timestamp(since_epoch)
    }

    /// The point `micros` microseconds after the caller's epoch.
    pub const fn from_micros(micros: u64) -> Self {
        Timestamp(Duration::from_micros(micros))
    }

    /// The time elapsed since the epoch.
    pub const fn since_epoch(self) -> Duration {
        self.0
    }

    /// `self - earlier`, or zero when `earlier` is later than `self`.
    pub fn saturating_duration_since(self, earlier: Timestamp) -> Duration {
        self.0.saturating_sub(earlier.0)
    }
}

impl Add<Duration> for Timestamp {
    type Output = Timestamp;
    fn add(self, rhs: Duration) -> Timestamp {
        Timestamp(self.0.saturating_add(rhs))
    }
}

impl AddAssign<Duration> for Timestamp {
    fn add_assign(&mut self, rhs: Duration) {
        self.0 = self.0.saturating_add(rhs);
    }
}

impl Sub<Timestamp> for Timestamp {
    type Output = Duration;
    fn sub(self, rhs: Timestamp) -> Duration {
        self.saturating_duration_since(rhs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arithmetic_saturates() {
        let a = Timestamp::from_micros(1_000);
        let b = a + Duration::from_micros(500);
        assert_eq!(b - a, Duration::from_micros(500));
        assert_eq!(a - b, Duration::ZERO);
        assert!(b > a);
    }
}
