//! Step clocks. Lockstep: steps come from the coordinator. Realtime: step
//! k starts at start_time + k * period on the wall clock, or, with
//! use_sim_time, when /clock reaches k * sample_time.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Nanoseconds since the Unix epoch.
pub fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The tokio instant of a wall-clock time (ns since the Unix epoch).
pub fn instant_of_wall_ns(target: u64) -> tokio::time::Instant {
    let now = wall_ns();
    let now_i = tokio::time::Instant::now();
    if target >= now {
        now_i + Duration::from_nanos(target - now)
    } else {
        now_i
            .checked_sub(Duration::from_nanos(now - target))
            .unwrap_or(now_i)
    }
}

/// The wall-clock schedule of a realtime run.
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    pub start_ns: u64,
    pub period_ns: u64,
}

impl Schedule {
    pub fn new(start_ns: u64, period_ms: f64) -> Schedule {
        Schedule {
            start_ns,
            period_ns: ((period_ms * 1e6).round() as u64).max(1),
        }
    }

    /// When step k starts, plus `phase` of a period.
    pub fn at(&self, k: u64, phase: f64) -> tokio::time::Instant {
        instant_of_wall_ns(
            self.start_ns + k * self.period_ns + (phase * self.period_ns as f64) as u64,
        )
    }

    /// The step the wall clock is in (None before step 0).
    pub fn current(&self) -> Option<u64> {
        let now = wall_ns();
        (now >= self.start_ns).then(|| (now - self.start_ns) / self.period_ns)
    }
}

/// The step a /clock time is in: floor(t / sample_time).
pub fn step_of(t: &ftc_msgs::builtin_interfaces::Time, sample_ns: u64) -> u64 {
    t.as_nanos() / sample_ns
}
