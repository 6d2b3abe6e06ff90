//! Hand-written SVG plots (no plotting crate: nothing to build, no system fonts needed;
//! the viewer renders the text). Stacked time-series panels of estimate against truth,
//! and a scatter of estimate against truth with the fitted line.

use std::fmt::Write;

/// One line in a panel.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub color: &'static str,
    pub values: Vec<f64>,
}

/// One panel: a y label and its series, all sampled at the plot's common `t`.
#[derive(Debug, Clone)]
pub struct Panel {
    pub y_label: String,
    pub series: Vec<Series>,
}

pub const TRUTH_COLOR: &str = "#222222";
pub const ESTIMATE_COLOR: &str = "#d62728";
pub const VENDOR_COLOR: &str = "#1f77b4";
const BAND_COLOR: &str = "#fbe3c0";

const W: f64 = 1000.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 20.0;
const TOP: f64 = 56.0;
const PANEL_H: f64 = 170.0;
const GAP: f64 = 22.0;
const BOTTOM: f64 = 50.0;
/// Points per series after decimation: about two per horizontal pixel.
const MAX_BUCKETS: usize = 900;

/// Stacked panels sharing the time axis; `bands` (e.g. ground-truth contact intervals)
/// are shaded behind every panel.
pub fn time_series_svg(title: &str, t: &[f64], panels: &[Panel], bands: &[(f64, f64)]) -> String {
    let plot_w = W - LEFT - RIGHT;
    let h = TOP + panels.len() as f64 * (PANEL_H + GAP) - GAP + BOTTOM;
    let mut s = header(W, h);
    let _ = writeln!(s, r#"<text x="{:.1}" y="20" font-size="15" text-anchor="middle" font-weight="bold">{}</text>"#, W / 2.0, esc(title));
    legend(&mut s, panels, LEFT, 40.0);

    let (t_lo, t_hi) = range(t.iter().copied());
    let (t_lo, t_hi) = widen(t_lo, t_hi, 0.0);
    let xticks = nice_ticks(t_lo, t_hi, 10);
    let xstep = tick_step(t_lo, t_hi, 10);
    let xmap = |v: f64| LEFT + (v - t_lo) / (t_hi - t_lo) * plot_w;

    for (p, panel) in panels.iter().enumerate() {
        let y0 = TOP + p as f64 * (PANEL_H + GAP);
        let (lo, hi) = range(panel.series.iter().flat_map(|s| s.values.iter().copied()));
        let (lo, hi) = widen(lo, hi, 0.05);
        let ymap = |v: f64| y0 + PANEL_H - (v - lo) / (hi - lo) * PANEL_H;
        let clip = format!("clip{p}");
        let _ =
            writeln!(s, r#"<clipPath id="{clip}"><rect x="{LEFT:.1}" y="{y0:.1}" width="{plot_w:.1}" height="{PANEL_H:.1}"/></clipPath>"#);
        let _ = writeln!(s, r##"<rect x="{LEFT:.1}" y="{y0:.1}" width="{plot_w:.1}" height="{PANEL_H:.1}" fill="white" stroke="#888"/>"##);
        for &(b0, b1) in bands {
            let (x0, x1) = (xmap(b0.max(t_lo)), xmap(b1.min(t_hi)));
            if x1 > x0 {
                let _ = writeln!(s, r#"<rect x="{x0:.1}" y="{y0:.1}" width="{:.1}" height="{PANEL_H:.1}" fill="{BAND_COLOR}"/>"#, x1 - x0);
            }
        }
        // Grid and ticks.
        let ystep = tick_step(lo, hi, 5);
        for &v in &nice_ticks(lo, hi, 5) {
            let y = ymap(v);
            let _ = writeln!(s, r##"<line x1="{LEFT:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e4e4e4"/>"##, LEFT + plot_w);
            let _ = writeln!(s, r##"<line x1="{:.1}" y1="{y:.1}" x2="{LEFT:.1}" y2="{y:.1}" stroke="#444"/>"##, LEFT - 5.0);
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="end">{}</text>"#,
                LEFT - 8.0,
                y + 4.0,
                fmt_tick(v, ystep)
            );
        }
        for &v in &xticks {
            let x = xmap(v);
            let _ = writeln!(s, r##"<line x1="{x:.1}" y1="{y0:.1}" x2="{x:.1}" y2="{:.1}" stroke="#f0f0f0"/>"##, y0 + PANEL_H);
            let _ =
                writeln!(s, r##"<line x1="{x:.1}" y1="{:.1}" x2="{x:.1}" y2="{:.1}" stroke="#444"/>"##, y0 + PANEL_H, y0 + PANEL_H + 5.0);
            if p + 1 == panels.len() {
                let _ = writeln!(
                    s,
                    r#"<text x="{x:.1}" y="{:.1}" font-size="11" text-anchor="middle">{}</text>"#,
                    y0 + PANEL_H + 18.0,
                    fmt_tick(v, xstep)
                );
            }
        }
        let cy = y0 + PANEL_H / 2.0;
        let _ = writeln!(
            s,
            r#"<text x="18" y="{cy:.1}" font-size="12" text-anchor="middle" transform="rotate(-90 18 {cy:.1})">{}</text>"#,
            esc(&panel.y_label)
        );
        // Reverse: the reference (first) is drawn last, on top of a noisy estimate.
        for series in panel.series.iter().rev() {
            for seg in decimate(t, &series.values, MAX_BUCKETS) {
                if seg.is_empty() {
                    continue;
                }
                let _ =
                    write!(s, r#"<polyline clip-path="url(#{clip})" fill="none" stroke="{}" stroke-width="1.2" points=""#, series.color);
                for (x, y) in seg {
                    let _ = write!(s, "{:.1},{:.1} ", xmap(x), ymap(y));
                }
                let _ = writeln!(s, r#""/>"#);
            }
        }
    }
    let _ = writeln!(s, r#"<text x="{:.1}" y="{:.1}" font-size="12" text-anchor="middle">t [s]</text>"#, LEFT + plot_w / 2.0, h - 12.0);
    s.push_str("</svg>\n");
    s
}

/// Scatter of estimate (y) against truth (x) on equal axes, with the identity line and,
/// when given, the fitted line estimate = slope·truth + intercept.
pub fn scatter_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    truth: &[f64],
    est: &[f64],
    fit: Option<(f64, f64)>,
    fit_label: &str,
) -> String {
    const SIZE: f64 = 600.0;
    const M: f64 = 70.0;
    let side = SIZE - 2.0 * M;
    let mut s = header(SIZE, SIZE);
    let _ =
        writeln!(s, r#"<text x="{:.1}" y="22" font-size="15" text-anchor="middle" font-weight="bold">{}</text>"#, SIZE / 2.0, esc(title));
    let pairs: Vec<(f64, f64)> = truth.iter().zip(est).map(|(&a, &b)| (a, b)).filter(|(a, b)| a.is_finite() && b.is_finite()).collect();
    let (lo, hi) = range(pairs.iter().flat_map(|&(a, b)| [a, b]));
    let (lo, hi) = widen(lo, hi, 0.05);
    let map = |v: f64| (v - lo) / (hi - lo) * side;
    let (x0, y1) = (M, M + side);
    let _ = writeln!(s, r#"<clipPath id="sc"><rect x="{x0:.1}" y="{M:.1}" width="{side:.1}" height="{side:.1}"/></clipPath>"#);
    let _ = writeln!(s, r##"<rect x="{x0:.1}" y="{M:.1}" width="{side:.1}" height="{side:.1}" fill="white" stroke="#888"/>"##);
    let step = tick_step(lo, hi, 6);
    for &v in &nice_ticks(lo, hi, 6) {
        let p = map(v);
        let label = fmt_tick(v, step);
        let _ = writeln!(s, r##"<line x1="{:.1}" y1="{M:.1}" x2="{:.1}" y2="{y1:.1}" stroke="#eee"/>"##, x0 + p, x0 + p);
        let _ = writeln!(s, r##"<line x1="{x0:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#eee"/>"##, y1 - p, x0 + side, y1 - p);
        let _ = writeln!(s, r##"<line x1="{:.1}" y1="{y1:.1}" x2="{:.1}" y2="{:.1}" stroke="#444"/>"##, x0 + p, x0 + p, y1 + 5.0);
        let _ = writeln!(s, r##"<line x1="{:.1}" y1="{:.1}" x2="{x0:.1}" y2="{:.1}" stroke="#444"/>"##, x0 - 5.0, y1 - p, y1 - p);
        let _ = writeln!(s, r#"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="middle">{label}</text>"#, x0 + p, y1 + 18.0);
        let _ = writeln!(s, r#"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="end">{label}</text>"#, x0 - 8.0, y1 - p + 4.0);
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" font-size="12" text-anchor="middle">{}</text>"#,
        x0 + side / 2.0,
        SIZE - 20.0,
        esc(x_label)
    );
    let cy = M + side / 2.0;
    let _ = writeln!(
        s,
        r#"<text x="20" y="{cy:.1}" font-size="12" text-anchor="middle" transform="rotate(-90 20 {cy:.1})">{}</text>"#,
        esc(y_label)
    );
    // Identity line: where a perfect estimate lies.
    let _ = writeln!(
        s,
        r##"<line clip-path="url(#sc)" x1="{x0:.1}" y1="{y1:.1}" x2="{:.1}" y2="{M:.1}" stroke="#999" stroke-dasharray="5,4"/>"##,
        x0 + side
    );
    // At most ~5000 points: enough to show the spread, small enough to open quickly.
    let stride = pairs.len().div_ceil(5000).max(1);
    let _ = writeln!(s, r#"<g fill="{ESTIMATE_COLOR}" fill-opacity="0.35" clip-path="url(#sc)">"#);
    for &(a, b) in pairs.iter().step_by(stride) {
        let _ = writeln!(s, r#"<circle cx="{:.1}" cy="{:.1}" r="1.6"/>"#, x0 + map(a), y1 - map(b));
    }
    s.push_str("</g>\n");
    let mut legend_items = vec![("#999", "estimate = truth".to_string(), true)];
    if let Some((a, b)) = fit.filter(|(a, b)| a.is_finite() && b.is_finite()) {
        let (ya, yb) = (a * lo + b, a * hi + b);
        let _ = writeln!(
            s,
            r#"<line class="fit" clip-path="url(#sc)" x1="{x0:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{TRUTH_COLOR}" stroke-width="1.6"/>"#,
            y1 - map(ya),
            x0 + side,
            y1 - map(yb)
        );
        legend_items.push((TRUTH_COLOR, fit_label.to_string(), false));
    }
    for (i, (color, text, dashed)) in legend_items.iter().enumerate() {
        let y = M + 18.0 + 18.0 * i as f64;
        let dash = if *dashed { r#" stroke-dasharray="5,4""# } else { "" };
        let _ = writeln!(
            s,
            r#"<line x1="{:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="{color}" stroke-width="1.6"{dash}/>"#,
            x0 + 10.0,
            x0 + 34.0
        );
        let _ = writeln!(s, r#"<text x="{:.1}" y="{:.1}" font-size="12">{}</text>"#, x0 + 40.0, y + 4.0, esc(text));
    }
    s.push_str("</svg>\n");
    s
}

fn header(w: f64, h: f64) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{h:.0}\" viewBox=\"0 0 {w:.0} {h:.0}\" font-family=\"sans-serif\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    )
}

fn legend(s: &mut String, panels: &[Panel], x: f64, y: f64) {
    let mut seen: Vec<(&str, &str)> = Vec::new();
    for series in panels.iter().flat_map(|p| &p.series) {
        if !seen.iter().any(|(l, _)| *l == series.label) {
            seen.push((&series.label, series.color));
        }
    }
    let mut cx = x;
    for (label, color) in seen {
        let _ = writeln!(s, r#"<line x1="{cx:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="{color}" stroke-width="2"/>"#, cx + 24.0);
        let _ = writeln!(s, r#"<text x="{:.1}" y="{:.1}" font-size="12">{}</text>"#, cx + 30.0, y + 4.0, esc(label));
        cx += 50.0 + 7.0 * label.chars().count() as f64;
    }
}

/// Min/max of the finite values; (NaN, NaN) if none.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.filter(|v| v.is_finite()).fold((f64::NAN, f64::NAN), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

/// Pads a range by `pad` of its width; a degenerate or empty range becomes a unit one,
/// so the maps never divide by zero.
fn widen(lo: f64, hi: f64, pad: f64) -> (f64, f64) {
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let w = hi - lo;
    if w <= 1e-12 * (1.0 + lo.abs()) {
        return (lo - 1.0, hi + 1.0);
    }
    (lo - pad * w, hi + pad * w)
}

/// Tick positions at a 1-2-5 step, about `target` of them, inside [lo, hi].
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !lo.is_finite() || !hi.is_finite() || hi <= lo {
        return vec![];
    }
    let step = tick_step(lo, hi, target);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).take(100).map(|i| i as f64 * step).collect()
}

fn tick_step(lo: f64, hi: f64, target: usize) -> f64 {
    nice_step((hi - lo) / target.max(1) as f64)
}

fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let m = if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    m * mag
}

/// A tick label with just the decimals the tick step needs.
fn fmt_tick(v: f64, step: f64) -> String {
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    let v = if v.abs() < step * 1e-9 { 0.0 } else { v };
    format!("{v:.decimals$}")
}

/// Splits a series at non-finite values and reduces each piece to the min and max of
/// every bucket of samples, in time order, so a 1-kHz, minute-long recording stays a
/// small file while every peak (a 50-ms pulse) survives.
fn decimate(t: &[f64], y: &[f64], buckets: usize) -> Vec<Vec<(f64, f64)>> {
    let n = t.len().min(y.len());
    let per = n.div_ceil(buckets.max(1)).max(1);
    let mut segs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    let mut k = 0;
    while k < n {
        let end = (k + per).min(n);
        let (mut imin, mut imax): (Option<usize>, Option<usize>) = (None, None);
        for j in k..end {
            if !(t[j].is_finite() && y[j].is_finite()) {
                // A gap: close the bucket so far and start a new segment.
                push_bucket(&mut segs, t, y, imin, imax);
                imin = None;
                imax = None;
                if segs.last().is_some_and(|s| !s.is_empty()) {
                    segs.push(Vec::new());
                }
                continue;
            }
            if imin.is_none() || imin.is_some_and(|i| y[j] < y[i]) {
                imin = Some(j);
            }
            if imax.is_none() || imax.is_some_and(|i| y[j] > y[i]) {
                imax = Some(j);
            }
        }
        push_bucket(&mut segs, t, y, imin, imax);
        k = end;
    }
    segs.retain(|s| !s.is_empty());
    segs
}

fn push_bucket(segs: &mut [Vec<(f64, f64)>], t: &[f64], y: &[f64], imin: Option<usize>, imax: Option<usize>) {
    let Some(seg) = segs.last_mut() else { return };
    match (imin, imax) {
        (Some(a), Some(b)) if a == b => seg.push((t[a], y[a])),
        (Some(a), Some(b)) => {
            let (f, s) = if a < b { (a, b) } else { (b, a) };
            seg.push((t[f], y[f]));
            seg.push((t[s], y[s]));
        }
        _ => {}
    }
}

/// Escapes text for SVG.
fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_peaks_and_splits_at_gaps() {
        let t: Vec<f64> = (0..10_000).map(|k| k as f64 * 1e-3).collect();
        let mut y = vec![0.0; t.len()];
        y[5_000] = 50.0; // a one-sample spike must survive
        y[7_000] = f64::NAN; // a gap splits the line
        let segs = decimate(&t, &y, 100);
        assert_eq!(segs.len(), 2);
        let pts: usize = segs.iter().map(Vec::len).sum();
        assert!(pts <= 2 * 100 + 4, "{pts} points");
        assert!(segs.iter().flatten().any(|&(_, v)| v == 50.0));
        assert!(segs.iter().flatten().all(|&(x, v)| x.is_finite() && v.is_finite()));
    }

    #[test]
    fn tick_labels_have_the_decimals_of_the_step() {
        assert_eq!(fmt_tick(0.25, tick_step(0.0, 0.5, 10)), "0.25");
        assert_eq!(fmt_tick(20.0, tick_step(0.0, 80.0, 5)), "20");
        assert_eq!(fmt_tick(-1e-17, 0.1), "0.0");
        assert_eq!(esc("a<b & \"c\""), "a&lt;b &amp; &quot;c&quot;");
    }
}
