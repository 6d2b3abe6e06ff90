//! Ground-truth events (when an external load acts), collision detection against them,
//! and the behaviour of the estimate around a change: error variance before/after and
//! response time.

use std::path::Path;

use serde::Serialize;

use super::metrics;
use super::EvalError;

/// One interval during which an external load acts, [onset, end] in s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Event {
    pub onset: f64,
    pub end: f64,
}

/// What a recording's sidecar `.json` tells about its events.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Sidecar {
    /// `events.pulses[*].t_start / t_end` (collision_pulse).
    pub pulses: Vec<Event>,
    /// `events.t_on / t_off` (constant and sinusoidal wrench, payload).
    pub on_off: Option<Event>,
    /// `contact_time_intervals_s` (every scenario; sample-rounded).
    pub contact_intervals: Vec<Event>,
}

impl Sidecar {
    /// The best-resolved event list the sidecar offers, and its name: pulse times are
    /// exact, `t_on/t_off` too, contact intervals are rounded to samples.
    pub fn events(&self) -> Option<(&'static str, Vec<Event>)> {
        if !self.pulses.is_empty() {
            Some(("sidecar events.pulses", self.pulses.clone()))
        } else if let Some(e) = self.on_off {
            Some(("sidecar events.t_on/t_off", vec![e]))
        } else if !self.contact_intervals.is_empty() {
            Some(("sidecar contact_time_intervals_s", self.contact_intervals.clone()))
        } else {
            None
        }
    }
}

/// Reads the sidecar. Unknown fields are ignored; a field of the wrong shape is an error.
pub fn read_sidecar(path: &Path) -> Result<Sidecar, EvalError> {
    let text = std::fs::read_to_string(path).map_err(|e| EvalError::Io { path: path.to_path_buf(), source: e })?;
    parse_sidecar(path, &text)
}

pub fn parse_sidecar(path: &Path, text: &str) -> Result<Sidecar, EvalError> {
    let bad = |message: String| EvalError::Sidecar { path: path.to_path_buf(), message };
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
    let num = |v: &serde_json::Value, what: &str| v.as_f64().ok_or_else(|| bad(format!("`{what}` is not a number")));
    let mut out = Sidecar::default();
    if let Some(ev) = v.get("events") {
        if let Some(pulses) = ev.get("pulses") {
            let arr = pulses.as_array().ok_or_else(|| bad("`events.pulses` is not an array".into()))?;
            for (i, p) in arr.iter().enumerate() {
                let s = num(p.get("t_start").unwrap_or(&serde_json::Value::Null), &format!("events.pulses[{i}].t_start"))?;
                let e = num(p.get("t_end").unwrap_or(&serde_json::Value::Null), &format!("events.pulses[{i}].t_end"))?;
                out.pulses.push(Event { onset: s, end: e });
            }
        }
        if let Some(on) = ev.get("t_on") {
            let onset = num(on, "events.t_on")?;
            let end = match ev.get("t_off") {
                Some(off) => num(off, "events.t_off")?,
                None => f64::INFINITY, // payload: acts until the end
            };
            out.on_off = Some(Event { onset, end });
        }
    }
    if let Some(iv) = v.get("contact_time_intervals_s") {
        let arr = iv.as_array().ok_or_else(|| bad("`contact_time_intervals_s` is not an array".into()))?;
        for (i, p) in arr.iter().enumerate() {
            let pair =
                p.as_array().filter(|a| a.len() == 2).ok_or_else(|| bad(format!("`contact_time_intervals_s[{i}]` is not a pair")))?;
            let what = format!("contact_time_intervals_s[{i}]");
            out.contact_intervals.push(Event { onset: num(&pair[0], &what)?, end: num(&pair[1], &what)? });
        }
    }
    Ok(out)
}

/// Intervals where `flag` holds: onset = first sample with the flag, end = first sample
/// without it after (the last sample if it never drops), as the sidecar intervals are.
pub fn events_from_flags(t: &[f64], flag: impl Fn(usize) -> bool) -> Vec<Event> {
    let mut out = Vec::new();
    let mut onset = None;
    for (k, &tk) in t.iter().enumerate() {
        match (flag(k), onset) {
            (true, None) => onset = Some(tk),
            (false, Some(s)) => {
                out.push(Event { onset: s, end: tk });
                onset = None;
            }
            _ => {}
        }
    }
    if let (Some(s), Some(&last)) = (onset, t.last()) {
        out.push(Event { onset: s, end: last });
    }
    out
}

/// Joins events separated by less than `gap` s (a hand push that dips under the
/// threshold for a moment is one push).
pub fn merge_close(mut events: Vec<Event>, gap: f64) -> Vec<Event> {
    events.sort_by(|a, b| a.onset.total_cmp(&b.onset));
    let mut out: Vec<Event> = Vec::with_capacity(events.len());
    for e in events {
        match out.last_mut() {
            Some(last) if e.onset - last.end < gap => last.end = last.end.max(e.end),
            _ => out.push(e),
        }
    }
    out
}

/// Detection of one event.
#[derive(Debug, Clone, Serialize)]
pub struct EventDetection {
    pub onset: f64,
    pub end: f64,
    /// False when the load already acts at the first sample: its onset is not in the
    /// data, so a delay cannot be measured; it counts neither as detected nor missed, but
    /// still keeps collision flags during it from counting as false alarms.
    pub onset_observed: bool,
    pub detected: bool,
    pub delay_s: Option<f64>,
    /// Largest reference |F| during the event, N (when the reference has a force).
    pub peak_force_n: Option<f64>,
    /// A collision the rule should detect: the reference |F| exceeds the rule's limit
    /// at some point (always true when no reference force or no limit is known). A
    /// load that never does (a 15 N tool load against a 35 N rule) is not a collision:
    /// not scored, and a flag during it is a false alarm.
    pub collision: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct Detection {
    pub event_source: String,
    pub tolerance_s: f64,
    pub events: Vec<EventDetection>,
    /// The collision limit events are judged against, N (`None`: every event counts).
    pub force_limit_n: Option<f64>,
    /// Collisions with an observed onset.
    pub scored: usize,
    /// Events below the limit (not collisions).
    pub not_collisions: usize,
    pub detected: usize,
    pub missed: usize,
    /// Times of collision rising edges outside every [onset, end + tolerance].
    pub false_alarms: Vec<f64>,
    pub mean_delay_s: Option<f64>,
    pub max_delay_s: Option<f64>,
}

/// Scores the collision flags `collision[k]` at times `t[k]` (ascending) against
/// `events`, every event counting as a collision. See [`detect_collisions`].
pub fn detect(t: &[f64], collision: &[bool], events: &[Event], tolerance: f64, event_source: &str) -> Detection {
    detect_collisions(t, collision, events, tolerance, event_source, None)
}

/// Scores the collision flags `collision[k]` at times `t[k]` (ascending) against
/// `events`. With `reference = Some((|F|[k], limit))`, only events whose reference |F|
/// exceeds `limit` somewhere in [onset, end] are collisions; the others are reported as
/// "not a collision" and neither scored nor excusing a flag. A collision is detected by
/// the first flagged sample in [onset, end + tolerance]; a rising edge of the flag (0→1,
/// or 1 on the first sample) outside every collision's window is a false alarm. Events
/// entirely outside [t first, t last] are dropped.
pub fn detect_collisions(
    t: &[f64],
    collision: &[bool],
    events: &[Event],
    tolerance: f64,
    event_source: &str,
    reference: Option<(&[f64], f64)>,
) -> Detection {
    let force_limit_n = reference.map(|(_, l)| l);
    let (Some(&t0), Some(&t1)) = (t.first(), t.last()) else {
        return Detection {
            event_source: event_source.to_string(),
            tolerance_s: tolerance,
            events: vec![],
            force_limit_n,
            scored: 0,
            not_collisions: 0,
            detected: 0,
            missed: 0,
            false_alarms: vec![],
            mean_delay_s: None,
            max_delay_s: None,
        };
    };
    let n = t.len().min(collision.len());
    let events: Vec<Event> = events.iter().copied().filter(|e| e.end + tolerance >= t0 && e.onset <= t1).collect();
    let mut per_event = Vec::with_capacity(events.len());
    for e in &events {
        // A load acting from the first sample on has no onset in the data to measure a
        // delay from (and a detector has no unloaded baseline).
        let onset_observed = e.onset > t0;
        let peak_force_n = reference.and_then(|(f, _)| {
            (0..n.min(f.len())).filter(|&k| t[k] >= e.onset && t[k] <= e.end && f[k].is_finite()).map(|k| f[k]).reduce(f64::max)
        });
        let is_collision = match (peak_force_n, force_limit_n) {
            (Some(p), Some(l)) => p > l,
            _ => true,
        };
        let first = (0..n).find(|&k| t[k] >= e.onset && t[k] <= e.end + tolerance && collision[k]);
        let delay = first.map(|k| t[k] - e.onset).filter(|_| is_collision && onset_observed);
        per_event.push(EventDetection {
            onset: e.onset,
            end: e.end,
            onset_observed,
            detected: delay.is_some(),
            delay_s: delay,
            peak_force_n,
            collision: is_collision,
        });
    }
    let in_event = |tk: f64| per_event.iter().any(|e| e.collision && tk >= e.onset && tk <= e.end + tolerance);
    let false_alarms: Vec<f64> =
        (0..n).filter(|&k| collision[k] && (k == 0 || !collision[k - 1]) && !in_event(t[k])).map(|k| t[k]).collect();
    let scored = per_event.iter().filter(|e| e.onset_observed && e.collision).count();
    let not_collisions = per_event.iter().filter(|e| !e.collision).count();
    let delays: Vec<f64> = per_event.iter().filter_map(|e| e.delay_s).collect();
    let detected = delays.len();
    Detection {
        event_source: event_source.to_string(),
        tolerance_s: tolerance,
        force_limit_n,
        scored,
        not_collisions,
        detected,
        missed: scored - detected,
        false_alarms,
        mean_delay_s: (!delays.is_empty()).then(|| delays.iter().sum::<f64>() / delays.len() as f64),
        max_delay_s: delays.iter().copied().reduce(f64::max),
        events: per_event,
    }
}

/// Times where `x` jumps by at least `threshold` between consecutive samples; after a
/// jump, the next `min_gap` s are skipped so one edge spread over samples is one step.
pub fn detect_steps(t: &[f64], x: &[f64], threshold: f64, min_gap: f64) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for k in 1..t.len().min(x.len()) {
        let d = x[k] - x[k - 1];
        if d.is_finite() && d.abs() >= threshold && !out.last().is_some_and(|&l| t[k] - l < min_gap) {
            out.push(t[k]);
        }
    }
    out
}

/// The estimate around one change of the truth.
#[derive(Debug, Clone, Serialize)]
pub struct ChangeWindow {
    pub t_change: f64,
    /// Error (estimate − truth) variance over [max(t − W, previous change), t).
    pub var_before: f64,
    pub n_before: usize,
    /// ... and over [t, min(t + W, next change)).
    pub var_after: f64,
    pub n_after: usize,
    /// Truth after (mean over the second half of the after-window, the settled part) −
    /// truth before (mean over the before-window).
    pub truth_step: f64,
    /// Time from the change until the estimate has moved by `fraction` of the truth's
    /// step from its own level before; `None` if it does not within the after-window,
    /// or the step is below the minimum.
    pub response_s: Option<f64>,
    /// The same for the truth itself: ≈ 0 for a step, the rise time for a ramp (a
    /// contact building up). `response_s − truth_response_s` is the estimate's own lag.
    pub truth_response_s: Option<f64>,
}

/// Analyses the change at `tc` for `truth`/`est` sampled at ascending `t`. `prev`/`next`
/// are the neighbouring change times (±∞ if none), `window` W the half-window length.
#[allow(clippy::too_many_arguments)]
pub fn analyse_change(
    t: &[f64],
    truth: &[f64],
    est: &[f64],
    tc: f64,
    prev: f64,
    next: f64,
    window: f64,
    fraction: f64,
    min_step: f64,
) -> ChangeWindow {
    let n = t.len().min(truth.len()).min(est.len());
    let (b0, a1) = ((tc - window).max(prev), (tc + window).min(next));
    let before: Vec<usize> = (0..n).filter(|&k| t[k] >= b0 && t[k] < tc).collect();
    let after: Vec<usize> = (0..n).filter(|&k| t[k] >= tc && t[k] < a1).collect();
    let err = |k: &usize| est[*k] - truth[*k];
    let (var_before, n_before) = metrics::variance(before.iter().map(err));
    let (var_after, n_after) = metrics::variance(after.iter().map(err));
    let mean = |idx: &[usize], x: &[f64]| metrics::tare_offset(&idx.iter().map(|&k| x[k]).collect::<Vec<_>>(), usize::MAX);
    let settled = &after[after.len() / 2..];
    let truth_step = mean(settled, truth) - mean(&before, truth);
    // Each side from its own level before, so a constant bias of the estimate does not
    // shift its response.
    let reach = |x: &[f64]| {
        let level = mean(&before, x);
        if !(truth_step.is_finite() && level.is_finite() && truth_step.abs() >= min_step) {
            return None;
        }
        let target = fraction * truth_step.abs();
        after.iter().find(|&&k| (x[k] - level) * truth_step.signum() >= target).map(|&k| t[k] - tc)
    };
    let (response_s, truth_response_s) = (reach(est), reach(truth));
    ChangeWindow { t_change: tc, var_before, n_before, var_after, n_after, truth_step, response_s, truth_response_s }
}
