//! Sequence-number bookkeeping: every stage detects gaps, duplicates and reordering
//! of its input by the source's `header.seq`.

/// Verdict on one incoming sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqCheck {
    /// The expected next one (or the first ever).
    Next,
    /// Newer, but `n` samples were skipped.
    Gap(u64),
    /// A duplicate or older sample: must be dropped.
    Stale,
}

#[derive(Debug, Clone, Default)]
pub struct SeqTracker {
    last: Option<u64>,
    gaps: u64,
    missing: u64,
    stale: u64,
    epoch: Option<u32>,
    restarts: u64,
}

impl SeqTracker {
    /// [`Self::check`] within the source's run (`Header::epoch`): a sample of another run
    /// that starts over (a restarted drive bridge counts from 1 again) begins a new
    /// sequence instead of being dropped as old; within one run, as `check`.
    pub fn check_in_run(&mut self, seq: u64, epoch: u32) -> SeqCheck {
        let other_run = self.epoch.is_some_and(|e| e != epoch);
        self.epoch = Some(epoch);
        if other_run && self.last.is_some_and(|last| seq <= last) {
            self.last = None;
            self.restarts += 1;
        }
        self.check(seq)
    }
    /// How many times a new run started the sequence over.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    pub fn check(&mut self, seq: u64) -> SeqCheck {
        let verdict = match self.last {
            None => SeqCheck::Next,
            // No `last + 1`: a header's seq at u64::MAX (corrupt or hostile) must not overflow.
            Some(last) if seq > last => match seq - last - 1 {
                0 => SeqCheck::Next,
                missing => SeqCheck::Gap(missing),
            },
            Some(_) => SeqCheck::Stale,
        };
        match verdict {
            SeqCheck::Stale => self.stale += 1,
            SeqCheck::Gap(n) => {
                self.gaps += 1;
                self.missing += n;
                self.last = Some(seq);
            }
            SeqCheck::Next => self.last = Some(seq),
        }
        verdict
    }
    pub fn last(&self) -> Option<u64> {
        self.last
    }
    /// (gap events, samples missing, stale samples dropped)
    pub fn counts(&self) -> (u64, u64, u64) {
        (self.gaps, self.missing, self.stale)
    }
    pub fn reset(&mut self) {
        *self = SeqTracker::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn a_new_run_starts_the_sequence_over_and_within_a_run_old_is_old() {
        let mut s = SeqTracker::default();
        assert_eq!(s.check_in_run(10, 7), SeqCheck::Next);
        assert_eq!(s.check_in_run(11, 7), SeqCheck::Next);
        assert_eq!(s.check_in_run(5, 7), SeqCheck::Stale, "same run: old");
        assert_eq!(s.check_in_run(1, 8), SeqCheck::Next, "a restarted source");
        assert_eq!((s.restarts(), s.last()), (1, Some(1)));
        assert_eq!(s.check_in_run(2, 8), SeqCheck::Next);
        assert_eq!(s.check_in_run(12, 9), SeqCheck::Gap(9), "a wrap that counts on is no restart");
        assert_eq!(s.restarts(), 1);
    }

    #[test]
    fn the_largest_seq_does_not_overflow() {
        let mut s = SeqTracker::default();
        assert_eq!(s.check(u64::MAX - 2), SeqCheck::Next);
        assert_eq!(s.check(u64::MAX), SeqCheck::Gap(1));
        assert_eq!(s.check(u64::MAX), SeqCheck::Stale);
        assert_eq!(s.check(0), SeqCheck::Stale);
    }
    #[test]
    fn detects_gaps_and_duplicates() {
        let mut s = SeqTracker::default();
        assert_eq!(s.check(5), SeqCheck::Next);
        assert_eq!(s.check(6), SeqCheck::Next);
        assert_eq!(s.check(6), SeqCheck::Stale);
        assert_eq!(s.check(9), SeqCheck::Gap(2));
        assert_eq!(s.check(3), SeqCheck::Stale);
        assert_eq!(s.check(10), SeqCheck::Next);
        assert_eq!(s.counts(), (1, 2, 2));
    }
}
