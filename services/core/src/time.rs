//! Wall-clock timestamps in nanoseconds, as the wire carries them.
use std::time::{SystemTime, UNIX_EPOCH};

/// Nanoseconds since the UNIX epoch.
pub fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// A source's time, sample after sample: each must come after the previous one. A lone
/// sample stamped far ahead (a corrupt stamp, a clock that jumped and came back) must not
/// wedge the stream for the jump's length, as a plain "after the previous one" rule does:
/// after [`SourceClock::RESYNC_AFTER`] samples in a row that are not after it — samples
/// the sequence check has already admitted as new — the clock moves to the stream's time
/// and says so, and the caller forgets what spans samples (filters, a controller's phase).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SourceClock {
    prev: Option<f64>,
    behind: u32,
}

/// What [`SourceClock::check`] made of a sample's time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClockCheck {
    /// The first sample, or the first after [`SourceClock::reset`].
    First,
    /// `dt` after the previous sample.
    After(f64),
    /// The time base moved back to the stream's (the previous samples' time was `from`):
    /// a new start, nothing may span it.
    Resync { from: f64 },
}

impl SourceClock {
    /// Consecutive samples not after the previous time that are rejected before the
    /// clock resyncs: a stray sample costs this many, not the jump's length.
    pub const RESYNC_AFTER: u32 = 2;

    /// `Err(prev)`: `t` is not after the previous time `prev`; the sample is rejected.
    pub fn check(&mut self, t: f64) -> Result<ClockCheck, f64> {
        match self.prev {
            None => {
                self.prev = Some(t);
                Ok(ClockCheck::First)
            }
            Some(prev) if t > prev => {
                self.prev = Some(t);
                self.behind = 0;
                Ok(ClockCheck::After(t - prev))
            }
            Some(prev) if self.behind < Self::RESYNC_AFTER => {
                self.behind += 1;
                Err(prev)
            }
            Some(prev) => {
                self.prev = Some(t);
                self.behind = 0;
                Ok(ClockCheck::Resync { from: prev })
            }
        }
    }

    /// The time of the last sample taken.
    pub fn last(&self) -> Option<f64> {
        self.prev
    }

    /// Forgets the time base (a new run of the source).
    pub fn reset(&mut self) {
        *self = SourceClock::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stray_stamp_ahead_costs_a_few_samples_not_the_jump() {
        let mut c = SourceClock::default();
        assert_eq!(c.check(1.000), Ok(ClockCheck::First));
        assert_eq!(c.check(1.001), Ok(ClockCheck::After(1.001 - 1.000)));
        assert_eq!(c.check(3601.0), Ok(ClockCheck::After(3601.0 - 1.001)), "a jump ahead looks like any gap");
        assert_eq!(c.check(1.003), Err(3601.0));
        assert_eq!(c.check(1.004), Err(3601.0));
        assert_eq!(c.check(1.005), Ok(ClockCheck::Resync { from: 3601.0 }));
        assert_eq!(c.check(1.006), Ok(ClockCheck::After(1.006 - 1.005)));
    }

    #[test]
    fn one_sample_out_of_time_is_rejected_and_the_count_starts_over() {
        let mut c = SourceClock::default();
        c.check(1.0).unwrap();
        c.check(1.002).unwrap();
        assert_eq!(c.check(1.001), Err(1.002));
        assert_eq!(c.check(1.002), Err(1.002), "stood still");
        assert!(matches!(c.check(1.003), Ok(ClockCheck::After(_))));
        assert_eq!(c.check(1.0025), Err(1.003), "the count of rejects starts over after a good sample");
        assert!(matches!(c.check(1.004), Ok(ClockCheck::After(_))));
        c.reset();
        assert_eq!(c.check(0.5), Ok(ClockCheck::First));
    }
}
