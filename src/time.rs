//! The flight's one time type: [`Micros`], an instant in microseconds on the clock of whoever
//! feeds the flight core (the link's receive loop, the closed-loop stepper, a flight-log replay).
//! The flight, the arbiter, the controller and the Tello session take nothing else, so a flight
//! is a pure function of its timed inputs; [`Clock`] puts wall-clock `Instant`s on that line,
//! and [`now`] is the one reading of the wall clock (tokio's, so paused-time tests control it).

use std::ops::{Add, AddAssign, Sub};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

/// An instant, microseconds since the feeder's epoch.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(transparent)]
pub struct Micros(pub u64);

impl Micros {
    /// The epoch.
    pub const ZERO: Micros = Micros(0);

    /// Microseconds since the epoch.
    pub fn as_micros(self) -> u64 {
        self.0
    }

    /// The time from `earlier` to `self`, zero if `earlier` is later.
    pub fn saturating_duration_since(self, earlier: Micros) -> Duration {
        Duration::from_micros(self.0.saturating_sub(earlier.0))
    }

    /// The time since the epoch.
    pub fn since_epoch(self) -> Duration {
        Duration::from_micros(self.0)
    }
}

fn micros_of(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

impl Add<Duration> for Micros {
    type Output = Micros;
    fn add(self, d: Duration) -> Micros {
        Micros(self.0.saturating_add(micros_of(d)))
    }
}

impl AddAssign<Duration> for Micros {
    fn add_assign(&mut self, d: Duration) {
        *self = *self + d;
    }
}

/// Saturates at the epoch.
impl Sub<Duration> for Micros {
    type Output = Micros;
    fn sub(self, d: Duration) -> Micros {
        Micros(self.0.saturating_sub(micros_of(d)))
    }
}

/// Puts wall-clock instants on the [`Micros`] line of one epoch.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    epoch: Instant,
}

impl Clock {
    /// A clock whose epoch is `epoch`.
    pub fn at(epoch: Instant) -> Clock {
        Clock { epoch }
    }

    /// A clock whose epoch is [`now`].
    pub fn start() -> Clock {
        Clock::at(now())
    }

    /// The epoch as an `Instant`.
    pub fn epoch(&self) -> Instant {
        self.epoch
    }

    /// `t` on this clock (the epoch for instants before it).
    pub fn micros(&self, t: Instant) -> Micros {
        Micros(micros_of(t.saturating_duration_since(self.epoch)))
    }

    /// [`now`] on this clock.
    pub fn now(&self) -> Micros {
        self.micros(now())
    }

    /// `m` as a wall-clock instant.
    pub fn instant(&self, m: Micros) -> Instant {
        self.epoch + m.since_epoch()
    }
}

/// The wall clock: tokio's, so that tests under paused time move it.
pub fn now() -> Instant {
    tokio::time::Instant::now().into_std()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arithmetic_saturates_and_round_trips_through_a_clock() {
        let t = Micros(1_500);
        assert_eq!(t + Duration::from_millis(2), Micros(3_500));
        assert_eq!(t - Duration::from_secs(1), Micros::ZERO);
        assert_eq!(t.saturating_duration_since(Micros(2_000)), Duration::ZERO);
        assert_eq!(
            Micros(2_000).saturating_duration_since(t),
            Duration::from_micros(500)
        );
        let c = Clock::at(Instant::now());
        let m = Micros(123_456);
        assert_eq!(c.micros(c.instant(m)), m);
        assert_eq!(c.micros(c.epoch() - Duration::from_secs(1)), Micros::ZERO);
    }
}
