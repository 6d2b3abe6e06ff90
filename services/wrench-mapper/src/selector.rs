//! Which estimator's wrench goes out on `wf/{robot}/wrench`: the runtime "active" state of
//! the mapper, its live swaps and its fail-over. Pure logic over explicit clocks (no
//! Zenoh), so every rule is unit-tested; `lib.rs` is the shell around it.
//!
//! The active stream carries exactly one sample per source sequence number. Samples of
//! one seq arrive from the instances at slightly different times, so every instance's
//! recent wrenches are kept in a small ring indexed by seq. `next_seq` is the first seq
//! not yet published on the active stream. A swap or fail-over at a sample boundary just
//! changes whose ring `next_seq` is taken from: from seq N = `next_seq` on the stream
//! carries the new instance — published at once if the new one already delivered N (it
//! may be ahead of the old one), else as soon as it does. Nothing before N is repeated,
//! nothing from N on is skipped unless the new instance itself never had it.
//!
//! Health of a swap / fail-over target (the checks of `health`, in that order):
//! - running: its liveliness token is alive and it has delivered a sample;
//! - fresh: its last sample arrived within `fresh_s` (default 50 ms, the safety
//!   monitor's own staleness deadline: what the monitor would not accept is not fresh);
//! - not faulty: no rejected sample (malformed, non-finite, out of order) within
//!   `fault_hold_s`;
//! - warmed up: its last sample says `warmed_up` (the filter has converged);
//! - not lagging: its last seq is within `deadline_samples` of the newest seq seen.
//!
//! Deadline of the active instance: it must deliver seq N within `deadline_samples`
//! samples (counted only while it is silent for over a quarter of `deadline_s`: a
//! burst of another instance's samples does not fail over one that still delivers) or
//! `deadline_s` seconds of another instance delivering N; meanwhile the
//! active stream waits, so both bounds are kept well below the safety monitor's
//! staleness deadline (the shell's defaults: 0.4 of it). (Both criteria are
//! relative to another instance: when every instance is silent the source or the model
//! stage is the problem, which no fail-over fixes; the safety monitor's staleness rule
//! stops the arm then.) A late active with no healthy standby stays active (its late
//! samples are still the best data; the monitor judges their age); a vanished one with
//! no healthy standby leaves no active estimator: the active stream stops and a `Lost`
//! switch tells the safety monitor, which stops the arm at once.
//!
//! Fail-over order: the configured standbys, then the configured active (so after a swap
//! the original one is a fallback too), skipping the failed one and any unhealthy one.
//! A restarted instance rejoins as a shadow: only a swap makes it active again.

use wrenchflow_core::msg::{SwitchKind, Wrench};

/// The selector's tuning (see the module docs for what each bound means).
#[derive(Debug, Clone, PartialEq)]
pub struct SelectorConfig {
    /// Active at start-up.
    pub active: String,
    /// Fail-over order.
    pub standby: Vec<String>,
    pub deadline_samples: u64,
    pub deadline_s: f64,
    pub fresh_s: f64,
    pub fault_hold_s: f64,
    /// Samples kept per instance (a power of two is not required).
    pub ring: usize,
}

impl SelectorConfig {
    /// The defaults the mapper's flags have: the deadlines at `DEADLINE_FRACTION` of the
    /// safety monitor's staleness deadline.
    pub fn new(active: &str, standby: &[String]) -> Self {
        SelectorConfig {
            active: active.to_string(),
            standby: standby.to_vec(),
            deadline_samples: crate::default_deadline_samples(),
            deadline_s: crate::default_deadline_ms() / 1e3,
            fresh_s: 0.050,
            fault_hold_s: 0.100,
            ring: 256,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.active.is_empty() {
            return Err("the active estimator id is empty".into());
        }
        if self.deadline_samples == 0 {
            return Err("the deadline must be at least 1 sample".into());
        }
        for (name, v) in [("deadline", self.deadline_s), ("fresh", self.fresh_s), ("fault hold", self.fault_hold_s)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive time, got {v} s"));
            }
        }
        if self.ring < 2 * self.deadline_samples as usize {
            return Err(format!("the ring ({}) must hold at least twice the deadline ({} samples)", self.ring, self.deadline_samples));
        }
        Ok(())
    }
}

/// One change of the active estimator, for the log, the status and the bus.
#[derive(Debug, Clone, PartialEq)]
pub struct Switch {
    pub kind: SwitchKind,
    /// Empty: none.
    pub from: String,
    /// Empty: none (`Lost`).
    pub to: String,
    /// First seq of `to` on the active stream (0: not known yet).
    pub seq: u64,
    pub detail: String,
    /// Monotonic time of the decision, s.
    pub at_s: f64,
}

/// Why a target cannot become active.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    NotRunning(String),
    NotWarmedUp,
    Unhealthy(String),
}

impl Refusal {
    /// The text after `<id>` in a reply, e.g. "is not warmed up".
    pub fn describe(&self) -> String {
        match self {
            Refusal::NotRunning(why) => format!("is not running ({why})"),
            Refusal::NotWarmedUp => "is not warmed up (its estimate has not converged yet)".to_string(),
            Refusal::Unhealthy(why) => format!("is unhealthy: {why}"),
        }
    }
}

/// Outcome of a swap request.
#[derive(Debug, Clone, PartialEq)]
pub enum SwapOutcome {
    Swapped { from: String, to: String, seq: u64 },
    AlreadyActive,
}

struct Instance {
    id: String,
    alive: bool,
    ring: Vec<Option<Wrench>>,
    last_seq: Option<u64>,
    /// Arrival of the last accepted sample, s.
    last_at: f64,
    warmed_up: bool,
    fault: Option<(f64, String)>,
}

impl Instance {
    fn new(id: &str, ring: usize) -> Self {
        Instance {
            id: id.to_string(),
            alive: false,
            ring: (0..ring).map(|_| None).collect(),
            last_seq: None,
            last_at: f64::NEG_INFINITY,
            warmed_up: false,
            fault: None,
        }
    }
    fn slot(&self, seq: u64) -> usize {
        (seq % self.ring.len() as u64) as usize
    }
    fn has(&self, seq: u64) -> bool {
        self.ring[self.slot(seq)].as_ref().and_then(|w| w.header.as_ref()).is_some_and(|h| h.seq == seq)
    }
}

/// The active-estimator state machine.
pub struct Selector {
    cfg: SelectorConfig,
    instances: Vec<Instance>,
    /// Index into `instances`; None after a loss with no healthy standby.
    active: Option<usize>,
    next_seq: Option<u64>,
    newest_seq: Option<u64>,
    /// (seq, first arrival from any instance) per ring slot: the deadline clock.
    first_seen: Vec<(u64, f64)>,
    /// The seq whose miss was already handled without a standby (logged once).
    late_for: Option<u64>,
    switches: Vec<Switch>,
    counts: SelectorCounts,
}

/// Counters for the status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SelectorCounts {
    pub swaps: u64,
    pub refused: u64,
    pub failovers: u64,
    pub losses: u64,
    /// Deadline misses of the active with no healthy standby (it stayed active).
    pub late: u64,
    pub published: u64,
    /// Seqs the active instance never delivered (skipped on the active stream).
    pub skipped: u64,
}

impl Selector {
    pub fn new(cfg: SelectorConfig) -> Result<Self, String> {
        cfg.validate()?;
        let mut s = Selector {
            first_seen: vec![(u64::MAX, 0.0); cfg.ring],
            instances: Vec::new(),
            active: None,
            next_seq: None,
            newest_seq: None,
            late_for: None,
            switches: Vec::new(),
            counts: SelectorCounts::default(),
            cfg,
        };
        let a = s.index(&s.cfg.active.clone());
        s.active = Some(a);
        for id in s.cfg.standby.clone() {
            s.index(&id);
        }
        Ok(s)
    }

    fn index(&mut self, id: &str) -> usize {
        match self.instances.iter().position(|i| i.id == id) {
            Some(p) => p,
            None => {
                self.instances.push(Instance::new(id, self.cfg.ring));
                self.instances.len() - 1
            }
        }
    }

    pub fn config(&self) -> &SelectorConfig {
        &self.cfg
    }
    /// The active estimator id, if any.
    pub fn active(&self) -> Option<&str> {
        self.active.map(|a| self.instances[a].id.as_str())
    }
    pub fn is_active(&self, id: &str) -> bool {
        self.active().is_some_and(|a| a == id)
    }
    pub fn next_seq(&self) -> Option<u64> {
        self.next_seq
    }
    pub fn counts(&self) -> SelectorCounts {
        self.counts
    }
    /// Switches since the last call (the shell logs and publishes them).
    pub fn take_switches(&mut self) -> Vec<Switch> {
        std::mem::take(&mut self.switches)
    }

    /// One instance's health in a line, for the status: "a:active b:ok c:not warmed up".
    pub fn summary(&self, now_s: f64) -> String {
        let mut v = Vec::with_capacity(self.instances.len());
        for (k, inst) in self.instances.iter().enumerate() {
            let state = if Some(k) == self.active {
                "active".to_string()
            } else {
                match self.health(k, now_s) {
                    Ok(()) => "ok".to_string(),
                    Err(r) => match r {
                        Refusal::NotRunning(_) => "not running".to_string(),
                        Refusal::NotWarmedUp => "not warmed up".to_string(),
                        Refusal::Unhealthy(w) => format!("unhealthy ({w})"),
                    },
                }
            };
            v.push(format!("{}:{state}", inst.id));
        }
        v.join(" ")
    }

    /// Whether `id` could become active now, and if not why.
    pub fn check(&self, id: &str, now_s: f64) -> Result<(), Refusal> {
        match self.instances.iter().position(|i| i.id == id) {
            None => Err(Refusal::NotRunning("no liveliness token, no sample".into())),
            Some(k) => self.health(k, now_s),
        }
    }

    fn health(&self, k: usize, now_s: f64) -> Result<(), Refusal> {
        let inst = &self.instances[k];
        let Some(last) = inst.last_seq else {
            return Err(Refusal::NotRunning(
                if inst.alive { "liveliness token alive, but no sample yet" } else { "no liveliness token, no sample" }.into(),
            ));
        };
        if !inst.alive {
            return Err(Refusal::NotRunning("no liveliness token".into()));
        }
        let age = now_s - inst.last_at;
        if age > self.cfg.fresh_s {
            return Err(Refusal::Unhealthy(format!("stale: last sample {:.1} ms ago (limit {:.1} ms)", age * 1e3, self.cfg.fresh_s * 1e3)));
        }
        if let Some((at, why)) = &inst.fault {
            if now_s - at <= self.cfg.fault_hold_s {
                return Err(Refusal::Unhealthy(format!("{why} ({:.0} ms ago)", (now_s - at) * 1e3)));
            }
        }
        if !inst.warmed_up {
            return Err(Refusal::NotWarmedUp);
        }
        if let Some(newest) = self.newest_seq {
            if last + self.cfg.deadline_samples < newest {
                return Err(Refusal::Unhealthy(format!("lagging: last seq {last}, newest {newest}")));
            }
        }
        Ok(())
    }

    /// A liveliness token of estimator `id` appeared or vanished. Losing the active one
    /// fails over (or loses the active stream).
    pub fn on_liveliness(&mut self, id: &str, alive: bool, now_s: f64) {
        let k = self.index(id);
        let was = self.instances[k].alive;
        self.instances[k].alive = alive;
        if was && !alive && self.active == Some(k) {
            self.fail_over(format!("liveliness token of {id} vanished"), now_s);
        }
    }

    /// A rejected sample of `id` (malformed, non-finite, out of order): unhealthy for a while.
    pub fn on_fault(&mut self, id: &str, reason: String, now_s: f64) {
        let k = self.index(id);
        self.instances[k].fault = Some((now_s, reason));
    }

    /// An accepted wrench of `id` (its `active` flag false; set when it goes out on the
    /// active stream). Runs the deadline check; then drain `next_active`.
    pub fn on_sample(&mut self, id: &str, w: Wrench, now_s: f64) {
        let Some(seq) = w.header.as_ref().map(|h| h.seq) else { return };
        let k = self.index(id);
        let fs = (seq % self.first_seen.len() as u64) as usize;
        if self.first_seen[fs].0 != seq {
            self.first_seen[fs] = (seq, now_s);
        }
        self.newest_seq = Some(self.newest_seq.map_or(seq, |n| n.max(seq)));
        let inst = &mut self.instances[k];
        // Samples come in seq order per instance (the shell drops stale ones); a
        // restarted instance continues with the source's numbering.
        inst.last_seq = Some(inst.last_seq.map_or(seq, |l| l.max(seq)));
        inst.last_at = now_s;
        inst.warmed_up = w.warmed_up;
        let slot = inst.slot(seq);
        inst.ring[slot] = Some(w);
        if self.active != Some(k) {
            self.check_deadline(now_s);
        }
    }

    /// Timer check of the active instance's deadline (call every period or so).
    pub fn tick(&mut self, now_s: f64) {
        self.check_deadline(now_s);
    }

    fn check_deadline(&mut self, now_s: f64) {
        let (Some(a), Some(n), Some(newest)) = (self.active, self.next_seq, self.newest_seq) else { return };
        let Some(last) = self.instances[a].last_seq else { return };
        if last >= n || self.late_for == Some(n) {
            return;
        }
        // K samples from N on delivered by others, none of them by the active one, which
        // has also been silent for a quarter of the time bound: an active instance that
        // still delivers, only some samples behind another one's burst (two healthy
        // processes drifting apart on a loaded host), is judged by the time bound alone.
        let silent = now_s - self.instances[a].last_at > 0.25 * self.cfg.deadline_s;
        let by_samples = silent && newest + 1 >= n + self.cfg.deadline_samples;
        let (s, t) = self.first_seen[(n % self.first_seen.len() as u64) as usize];
        let by_time = s == n && now_s - t > self.cfg.deadline_s;
        if !(by_samples || by_time) {
            return;
        }
        let id = self.instances[a].id.clone();
        let why = if by_samples {
            format!(
                "{id} missed its deadline: no seq {n} while others delivered up to {newest} (limit {} samples)",
                self.cfg.deadline_samples
            )
        } else {
            format!(
                "{id} missed its deadline: no seq {n} {:.1} ms after another instance delivered it (limit {:.1} ms)",
                (now_s - t) * 1e3,
                self.cfg.deadline_s * 1e3
            )
        };
        if !self.fail_over_to_standby(why.clone(), now_s) {
            // Late but alive: stays active; counted and logged once per missed seq.
            self.late_for = Some(n);
            self.counts.late += 1;
            self.switches.push(Switch {
                kind: SwitchKind::Unspecified,
                from: id.clone(),
                to: id,
                seq: n,
                detail: format!("{why}; no healthy standby, it stays active"),
                at_s: now_s,
            });
        }
    }

    /// The fail-over candidates in order, without the current active.
    fn pool(&self) -> Vec<String> {
        let mut v: Vec<String> = Vec::with_capacity(self.cfg.standby.len() + 1);
        for id in self.cfg.standby.iter().chain(std::iter::once(&self.cfg.active)) {
            if !v.contains(id) && self.active().is_none_or(|a| a != id) {
                v.push(id.clone());
            }
        }
        v
    }

    /// Switches to the first healthy standby; false (and nothing changed) if none.
    fn fail_over_to_standby(&mut self, why: String, now_s: f64) -> bool {
        let mut refused = Vec::new();
        for id in self.pool() {
            match self.check(&id, now_s) {
                Ok(()) => {
                    let k = self.index(&id);
                    let from = self.active().unwrap_or("").to_string();
                    let seq = self.activate(k);
                    self.counts.failovers += 1;
                    let mut detail = why;
                    if !refused.is_empty() {
                        detail.push_str(&format!("; skipped {}", refused.join(", ")));
                    }
                    self.switches.push(Switch { kind: SwitchKind::Failover, from, to: id, seq, detail, at_s: now_s });
                    return true;
                }
                Err(r) => refused.push(format!("{id} {}", r.describe())),
            }
        }
        false
    }

    /// The active instance is gone: a standby, or no active estimator at all.
    fn fail_over(&mut self, why: String, now_s: f64) {
        if self.fail_over_to_standby(why.clone(), now_s) {
            return;
        }
        let from = self.active().unwrap_or("").to_string();
        let pool = self.pool();
        let standbys = if pool.is_empty() {
            "no standby configured".to_string()
        } else {
            pool.iter()
                .map(|id| match self.check(id, now_s) {
                    Ok(()) => format!("{id} ok"),
                    Err(r) => format!("standby {id} {}", r.describe()),
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        self.active = None;
        self.counts.losses += 1;
        self.switches.push(Switch {
            kind: SwitchKind::Lost,
            from,
            to: String::new(),
            seq: self.next_seq.unwrap_or(0),
            detail: format!("{why}; {standbys}"),
            at_s: now_s,
        });
    }

    /// Makes instance `k` active from the next boundary on; returns that seq.
    fn activate(&mut self, k: usize) -> u64 {
        self.late_for = None;
        let last = self.instances[k].last_seq;
        let n = match (self.active, self.next_seq) {
            // Continuing a live stream: the first seq not yet published.
            (Some(_), Some(n)) => n,
            // After a loss (or before the first sample): no burst of old samples, start
            // from the newest the new instance has.
            (_, n) => match (n, last) {
                (Some(n), Some(l)) => n.max(l),
                (None, Some(l)) => l,
                (n, None) => n.unwrap_or(0),
            },
        };
        self.active = Some(k);
        if n > 0 {
            self.next_seq = Some(n);
        }
        n
    }

    /// The operator's swap to `id`, at the next sample boundary.
    pub fn swap(&mut self, id: &str, now_s: f64) -> Result<SwapOutcome, String> {
        if self.is_active(id) {
            return Ok(SwapOutcome::AlreadyActive);
        }
        if let Err(r) = self.check(id, now_s) {
            self.counts.refused += 1;
            return Err(format!("refused: {id} {}", r.describe()));
        }
        let k = self.index(id);
        let from = self.active().unwrap_or("none").to_string();
        let seq = self.activate(k);
        self.counts.swaps += 1;
        self.switches.push(Switch {
            kind: SwitchKind::Swap,
            from: from.clone(),
            to: id.to_string(),
            seq,
            detail: "operator swap".to_string(),
            at_s: now_s,
        });
        Ok(SwapOutcome::Swapped { from, to: id.to_string(), seq })
    }

    /// The next sample for the active stream, if the active instance has it: call until
    /// None after every `on_sample`, swap and tick. Marks it active.
    pub fn next_active(&mut self) -> Option<&mut Wrench> {
        let a = self.active?;
        let cap = self.cfg.ring as u64;
        let inst = &self.instances[a];
        let last = inst.last_seq?;
        let n = self.next_seq.unwrap_or(last);
        if last < n {
            return None;
        }
        // Older than the ring: gone (only after a long stall of the active stream).
        let lo = n.max((last + 1).saturating_sub(cap));
        let found = (lo..=last).find(|&s| inst.has(s));
        let skipped = found.unwrap_or(last + 1) - n;
        self.counts.skipped += skipped;
        match found {
            None => {
                self.next_seq = Some(last + 1);
                None
            }
            Some(s) => {
                self.next_seq = Some(s + 1);
                self.counts.published += 1;
                let slot = (s % cap) as usize;
                let w = self.instances[a].ring[slot].as_mut()?;
                w.active = true;
                Some(w)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wrenchflow_core::msg::Header;

    const DT: f64 = 0.001;

    fn w(id: &str, seq: u64, warm: bool) -> Wrench {
        Wrench {
            header: Some(Header::source("r", seq, 0, seq as f64 * DT)),
            estimator_id: id.into(),
            warmed_up: warm,
            wrench: vec![seq as f64; 6],
            ..Default::default()
        }
    }

    /// Feeds one sample and returns (estimator, seq) of what went out on the active stream.
    fn feed(s: &mut Selector, id: &str, seq: u64, now: f64) -> Vec<(String, u64)> {
        s.on_sample(id, w(id, seq, true), now);
        drain(s)
    }
    fn drain(s: &mut Selector) -> Vec<(String, u64)> {
        let mut v = Vec::new();
        while let Some(x) = s.next_active() {
            assert!(x.active);
            v.push((x.estimator_id.clone(), x.header.as_ref().unwrap().seq));
        }
        v
    }

    fn two(standby: &[&str]) -> Selector {
        let sb: Vec<String> = standby.iter().map(|s| s.to_string()).collect();
        // The tight deadlines these cases were written for (the defaults are 20 / 20 ms).
        let cfg = SelectorConfig { deadline_samples: 5, deadline_s: 0.010, ..SelectorConfig::new("a", &sb) };
        let mut s = Selector::new(cfg).unwrap();
        s.on_liveliness("a", true, 0.0);
        s.on_liveliness("b", true, 0.0);
        s
    }

    /// Both instances deliver seqs `from..to` (a first, then b), 1 ms apart.
    fn run(s: &mut Selector, from: u64, to: u64, out: &mut Vec<(String, u64)>) {
        for q in from..to {
            let t = q as f64 * DT;
            out.extend(feed(s, "a", q, t));
            out.extend(feed(s, "b", q, t + 0.0002));
        }
    }

    fn assert_contiguous(out: &[(String, u64)], first: u64, last: u64) {
        let seqs: Vec<u64> = out.iter().map(|x| x.1).collect();
        assert_eq!(seqs, (first..=last).collect::<Vec<_>>(), "active stream seqs");
    }

    #[test]
    fn active_stream_has_one_sample_per_seq_and_swaps_at_a_boundary() {
        let mut s = two(&[]);
        let mut out = Vec::new();
        run(&mut s, 1, 11, &mut out);
        assert!(out.iter().all(|x| x.0 == "a"));
        // b is ahead of a by two samples when the swap comes: its buffered 11 and 12 go out at once.
        out.extend(feed(&mut s, "b", 11, 0.011));
        out.extend(feed(&mut s, "b", 12, 0.012));
        let r = s.swap("b", 0.0121).unwrap();
        assert_eq!(r, SwapOutcome::Swapped { from: "a".into(), to: "b".into(), seq: 11 });
        out.extend(drain(&mut s));
        // a's late 11 and 12 are shadows now.
        out.extend(feed(&mut s, "a", 11, 0.0122));
        out.extend(feed(&mut s, "a", 12, 0.0123));
        run(&mut s, 13, 20, &mut out);
        assert_contiguous(&out, 1, 19);
        assert!(out[..10].iter().all(|x| x.0 == "a") && out[10..].iter().all(|x| x.0 == "b"), "{out:?}");
        let sw = s.take_switches();
        assert_eq!(sw.len(), 1);
        assert_eq!((sw[0].kind, sw[0].seq), (SwitchKind::Swap, 11));
        assert_eq!(s.swap("b", 0.02).unwrap(), SwapOutcome::AlreadyActive);
    }

    #[test]
    fn a_swap_to_a_lagging_target_waits_for_its_sample_at_the_boundary() {
        let mut s = two(&[]);
        let mut out = Vec::new();
        run(&mut s, 1, 10, &mut out);
        // a delivers 10 and 11, b only 10 so far: the boundary is 12, b's 12 is awaited.
        out.extend(feed(&mut s, "a", 10, 0.010));
        out.extend(feed(&mut s, "b", 10, 0.0101));
        out.extend(feed(&mut s, "a", 11, 0.011));
        assert_eq!(s.swap("b", 0.0111).unwrap(), SwapOutcome::Swapped { from: "a".into(), to: "b".into(), seq: 12 });
        assert!(drain(&mut s).is_empty());
        out.extend(feed(&mut s, "b", 11, 0.0112)); // before the boundary: not repeated
        out.extend(feed(&mut s, "a", 12, 0.012)); // a is a shadow now
        out.extend(feed(&mut s, "b", 12, 0.0121));
        assert_contiguous(&out, 1, 12);
        assert_eq!(out.last().unwrap().0, "b");
    }

    #[test]
    fn swaps_are_refused_with_a_reason() {
        let mut s = two(&[]);
        // c: nothing at all.
        let e = s.swap("c", 0.0).unwrap_err();
        assert_eq!(e, "refused: c is not running (no liveliness token, no sample)");
        // b: alive, not yet warmed up.
        s.on_sample("a", w("a", 1, true), 0.001);
        s.on_sample("b", w("b", 1, false), 0.001);
        let e = s.swap("b", 0.001).unwrap_err();
        assert!(e.starts_with("refused: b is not warmed up"), "{e}");
        // b: warmed up, then silent for 60 ms.
        s.on_sample("b", w("b", 2, true), 0.002);
        s.on_sample("a", w("a", 2, true), 0.002);
        let e = s.swap("b", 0.062).unwrap_err();
        assert!(e.starts_with("refused: b is unhealthy: stale"), "{e}");
        // b: a rejected (non-finite) sample a moment ago.
        s.on_sample("b", w("b", 3, true), 0.063);
        s.on_fault("b", "seq 4: tau_ext[2] is not finite (NaN)".into(), 0.064);
        let e = s.swap("b", 0.065).unwrap_err();
        assert!(e.contains("unhealthy: seq 4: tau_ext[2] is not finite"), "{e}");
        // ... healthy again after the hold.
        s.on_sample("a", w("a", 3, true), 0.2);
        s.on_sample("b", w("b", 5, true), 0.2);
        assert!(s.check("b", 0.2).is_ok(), "{:?}", s.check("b", 0.2));
        // b's token gone: not running.
        s.on_liveliness("b", false, 0.2);
        let e = s.swap("b", 0.2).unwrap_err();
        assert!(e.starts_with("refused: b is not running (no liveliness token)"), "{e}");
        assert_eq!(s.counts().refused, 5);
        assert!(s.is_active("a"));
    }

    #[test]
    fn lost_token_fails_over_within_the_cycle_without_a_gap() {
        let mut s = two(&["b"]);
        let mut out = Vec::new();
        run(&mut s, 1, 20, &mut out);
        // b delivered 20 and 21; a died after 19.
        out.extend(feed(&mut s, "b", 20, 0.020));
        out.extend(feed(&mut s, "b", 21, 0.021));
        s.on_liveliness("a", false, 0.0211);
        out.extend(drain(&mut s));
        assert_contiguous(&out, 1, 21);
        assert_eq!(&out[19..], &[("b".to_string(), 20), ("b".to_string(), 21)]);
        let sw = s.take_switches();
        assert_eq!((sw[0].kind, sw[0].from.as_str(), sw[0].to.as_str(), sw[0].seq), (SwitchKind::Failover, "a", "b", 20));
        assert!(sw[0].detail.contains("liveliness token of a vanished"), "{}", sw[0].detail);
        // a restarts: a shadow, b stays active.
        s.on_liveliness("a", true, 0.5);
        out.clear();
        for q in 22..25 {
            out.extend(feed(&mut s, "a", q, 0.5 + q as f64 * DT));
            out.extend(feed(&mut s, "b", q, 0.5 + q as f64 * DT));
        }
        assert!(out.iter().all(|x| x.0 == "b"), "{out:?}");
    }

    #[test]
    fn a_burst_of_the_standby_does_not_fail_over_an_active_that_delivers() {
        // a delivers every period; b, delayed, delivers 1..=30 at once while a has only
        // reached 10: 20 samples ahead, but a was silent for less than 2.5 ms.
        let mut s = two(&["b"]);
        let mut out = Vec::new();
        for q in 1..=10 {
            out.extend(feed(&mut s, "a", q, q as f64 * DT));
        }
        for q in 1..=30 {
            out.extend(feed(&mut s, "b", q, 10.0 * DT + 1e-5 * q as f64));
        }
        s.tick(10.0 * DT + 1e-3);
        assert!(s.is_active("a"));
        assert!(s.take_switches().is_empty());
        // Once a is silent for longer, the samples bound applies again.
        s.tick(10.0 * DT + 0.0026);
        assert!(s.is_active("b"));
    }

    #[test]
    fn missed_deadline_fails_over_by_samples_and_by_time() {
        // By samples: a hangs (alive, silent), b runs 5 samples ahead.
        let mut s = two(&["b"]);
        let mut out = Vec::new();
        run(&mut s, 1, 10, &mut out);
        for q in 10..15 {
            out.extend(feed(&mut s, "b", q, q as f64 * DT));
        }
        assert!(s.is_active("b"));
        assert_contiguous(&out, 1, 14);
        let sw = s.take_switches();
        assert!(sw[0].detail.contains("missed its deadline: no seq 10"), "{}", sw[0].detail);

        // By time: b delivered seq 10, a not within 10 ms (checked by the timer).
        let mut s = two(&["b"]);
        let mut out = Vec::new();
        run(&mut s, 1, 10, &mut out);
        out.extend(feed(&mut s, "b", 10, 0.010));
        s.tick(0.0195);
        assert!(s.is_active("a"));
        s.tick(0.0201);
        assert!(s.is_active("b"));
        out.extend(drain(&mut s));
        assert_contiguous(&out, 1, 10);
    }

    #[test]
    fn no_healthy_standby_loses_the_active_stream_and_a_late_one_stays() {
        // Standby b not warmed up: a's loss leaves no active estimator.
        let mut s = two(&["b"]);
        s.on_sample("a", w("a", 1, true), 0.001);
        s.on_sample("b", w("b", 1, false), 0.001);
        drain(&mut s);
        s.on_liveliness("a", false, 0.002);
        assert_eq!(s.active(), None);
        let sw = s.take_switches();
        assert_eq!(sw[0].kind, SwitchKind::Lost);
        assert!(sw[0].detail.contains("standby b is not warmed up"), "{}", sw[0].detail);
        s.on_sample("b", w("b", 2, true), 0.003);
        assert!(drain(&mut s).is_empty(), "no active stream after a loss");
        // An operator swap brings it back, from b's newest sample (no burst of old ones).
        for q in 3..40 {
            s.on_sample("b", w("b", q, true), q as f64 * DT);
        }
        assert_eq!(s.swap("b", 0.04).unwrap(), SwapOutcome::Swapped { from: "none".into(), to: "b".into(), seq: 39 });
        assert_eq!(drain(&mut s), vec![("b".to_string(), 39)]);

        // A late active with a standby that is not healthy stays active (logged once).
        let mut s = two(&["b"]);
        s.on_sample("a", w("a", 1, true), 0.001);
        drain(&mut s);
        for q in 1..10 {
            s.on_sample("b", w("b", q, false), q as f64 * DT);
        }
        assert!(s.is_active("a"));
        assert_eq!(s.counts().late, 1);
        // No standby configured: the same.
        let mut s = two(&[]);
        s.on_sample("a", w("a", 1, true), 0.001);
        drain(&mut s);
        for q in 1..10 {
            s.on_sample("b", w("b", q, true), q as f64 * DT);
        }
        assert!(s.is_active("a"));
    }

    #[test]
    fn fails_back_to_the_configured_active_after_a_swap() {
        let mut s = two(&["b"]);
        let mut out = Vec::new();
        run(&mut s, 1, 5, &mut out);
        s.swap("b", 0.005).unwrap();
        run(&mut s, 5, 8, &mut out);
        s.on_liveliness("b", false, 0.009);
        out.extend(drain(&mut s));
        run(&mut s, 8, 10, &mut out);
        assert!(s.is_active("a"));
        assert_contiguous(&out, 1, 9);
    }

    #[test]
    fn gaps_of_the_active_instance_are_skipped_not_filled_from_others() {
        let mut s = two(&[]);
        let mut out = Vec::new();
        run(&mut s, 1, 5, &mut out);
        out.extend(feed(&mut s, "a", 7, 0.007));
        assert_eq!(out.last().unwrap(), &("a".to_string(), 7));
        assert_eq!(s.counts().skipped, 2);
    }
}
