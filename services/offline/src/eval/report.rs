//! The printable report: aligned text tables.

use std::fmt;

use super::{EvalReport, Metrics, Segment};

/// A number in a fixed-width cell; "—" for undefined (NaN / None).
fn num(v: f64) -> String {
    if !v.is_finite() {
        "—".into()
    } else if v != 0.0 && (v.abs() >= 1e5 || v.abs() < 1e-4) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), num)
}

fn ms(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), |s| format!("{:.1}", s * 1e3))
}

fn metric_row(f: &mut fmt::Formatter<'_>, name: &str, m: &Metrics) -> fmt::Result {
    writeln!(
        f,
        "  {:<10} {:>7} {:>10} {:>10} {:>10} {:>10} {:>10} {:>8} {:>8} {:>10}",
        name,
        m.n,
        num(m.rmse),
        num(m.mae),
        num(m.mse),
        num(m.max_abs),
        num(m.bias),
        m.r.map_or_else(|| "—".into(), |r| format!("{r:.4}")),
        m.slope.map_or_else(|| "—".into(), |a| format!("{a:.4}")),
        opt(m.intercept),
    )
}

impl fmt::Display for EvalReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = &self.rows;
        writeln!(f, "wrenchflow eval")?;
        writeln!(f, "  recording  {} ({} rows)", self.input.display(), r.input_rows)?;
        writeln!(f, "  estimate   {} ({} rows)", self.estimate.display(), r.estimate_rows)?;
        write!(
            f,
            "  rows       matched {} · estimate rows not in recording {} · recording rows without estimate {} · scored {}",
            r.matched, r.estimate_unmatched, r.input_without_estimate, r.scored
        )?;
        if self.options.from.is_some() || self.options.to.is_some() {
            let b = |v: Option<f64>, d: &str| v.map_or(d.to_string(), |v| format!("{v}"));
            write!(f, " in [{}, {}] s", b(self.options.from, "start"), b(self.options.to, "end"))?;
        }
        writeln!(f)?;
        if let (Some(m), Some(s)) = (r.moving, r.standing) {
            writeln!(
                f,
                "  segments   moving {m} · standing still {s} (max |qd| above / at or below {} rad/s)",
                self.options.standstill_qd
            )?;
        }

        for t in &self.tables {
            // A split with an empty side repeats the "all" table: say so in one line
            // (the JSON keeps every table).
            if t.segment != Segment::All && (r.moving == Some(0) || r.standing == Some(0)) {
                if t.segment == Segment::Moving {
                    writeln!(f)?;
                    writeln!(
                        f,
                        "{}: every scored row is {}; no separate moving / standing-still tables",
                        t.source,
                        if r.moving == Some(0) { "standing still" } else { "moving" }
                    )?;
                }
                continue;
            }
            writeln!(f)?;
            writeln!(f, "{} vs {} — {} ({} rows)", t.source, t.reference, t.segment.name(), t.rows)?;
            writeln!(
                f,
                "  {:<10} {:>7} {:>10} {:>10} {:>10} {:>10} {:>10} {:>8} {:>8} {:>10}",
                "channel", "n", "RMSE", "MAE", "MSE", "max|e|", "bias", "R", "α", "β"
            )?;
            for c in &t.channels {
                metric_row(f, &c.channel, &c.metrics)?;
            }
            let skipped: usize = t.channels.iter().map(|c| c.metrics.skipped).sum();
            if skipped > 0 {
                writeln!(f, "  ({skipped} non-finite values skipped)")?;
            }
        }

        if let Some(src) = &self.change_source {
            for c in &self.changes {
                writeln!(f)?;
                writeln!(
                    f,
                    "{} around changes of {} — {}; error variance over W = {} s before / after; time to {:.0} % of the step (estimate, truth)",
                    c.source,
                    c.channel,
                    src,
                    self.options.change_window,
                    self.options.response_fraction * 100.0
                )?;
                writeln!(
                    f,
                    "  {:>10} {:>10} {:>12} {:>12} {:>8} {:>8} {:>13} {:>11}",
                    "t [s]", "step", "var before", "var after", "n bef.", "n aft.", "response [ms]", "truth [ms]"
                )?;
                for w in &c.windows {
                    writeln!(
                        f,
                        "  {:>10.4} {:>10} {:>12} {:>12} {:>8} {:>8} {:>13} {:>11}",
                        w.t_change,
                        num(w.truth_step),
                        num(w.var_before),
                        num(w.var_after),
                        w.n_before,
                        w.n_after,
                        ms(w.response_s),
                        ms(w.truth_response_s)
                    )?;
                }
            }
        }

        if let Some(d) = &self.detection {
            writeln!(f)?;
            let limit = d.force_limit_n.filter(|l| *l > 0.0).map(|l| format!("; collisions: reference |F| > {l} N")).unwrap_or_default();
            writeln!(
                f,
                "collision detection — events: {}; tolerance {} ms after an event's end{limit}",
                d.event_source,
                d.tolerance_s * 1e3
            )?;
            if !d.events.is_empty() {
                writeln!(
                    f,
                    "  {:>5} {:>10} {:>10} {:>10} {:>16} {:>11}",
                    "event", "onset [s]", "end [s]", "peak |F| [N]", "detected", "delay [ms]"
                )?;
                for (i, e) in d.events.iter().enumerate() {
                    let det = if !e.collision {
                        "not a collision"
                    } else if !e.onset_observed {
                        "(at start)"
                    } else if e.detected {
                        "yes"
                    } else {
                        "MISSED"
                    };
                    let peak = e.peak_force_n.map_or("—".to_string(), |p| format!("{p:.1}"));
                    writeln!(f, "  {:>5} {:>10.4} {:>10.4} {:>12} {:>16} {:>11}", i + 1, e.onset, e.end, peak, det, ms(e.delay_s))?;
                }
            }
            write!(
                f,
                "  detected {}/{} · missed {} · not collisions {} · false alarms {}",
                d.detected,
                d.scored,
                d.missed,
                d.not_collisions,
                d.false_alarms.len()
            )?;
            if !d.false_alarms.is_empty() {
                let shown: Vec<String> = d.false_alarms.iter().take(8).map(|t| format!("{t:.3}")).collect();
                write!(f, " (at {} s{})", shown.join(", "), if d.false_alarms.len() > 8 { ", …" } else { "" })?;
            }
            writeln!(f, " · delay mean {} ms, max {} ms", ms(d.mean_delay_s), ms(d.max_delay_s))?;
        }

        if !self.warnings.is_empty() {
            writeln!(f)?;
            writeln!(f, "notes")?;
            for w in &self.warnings {
                writeln!(f, "  - {w}")?;
            }
        }
        Ok(())
    }
}
