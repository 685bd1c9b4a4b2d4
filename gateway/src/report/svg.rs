//! Self-made SVG plots (no plotting crate): a panel is a set of named
//! polylines over shared axes with ticks; a figure stacks panels. Histograms
//! ([`histograms`]) stack bar panels with a linear or logarithmic x axis and
//! labelled vertical markers (percentiles).

use std::fmt::Write as _;

/// One line of a panel.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points (x, y).
    pub points: Vec<(f64, f64)>,
    /// Stroke colour.
    pub colour: &'static str,
}

/// One panel: axes, title, lines.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Title above the panel.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Same scale on both axes (XY paths).
    pub equal_axes: bool,
    /// Shaded spans of x with a label (the phases of a run over time).
    pub bands: Vec<Band>,
}

/// A shaded span of a panel's x axis.
#[derive(Debug, Clone)]
pub struct Band {
    /// From x.
    pub from: f64,
    /// To x.
    pub to: f64,
    /// Its name, written at its top when it is wide enough.
    pub label: String,
}

/// Colours for series 1..
pub const COLOURS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2",
];

/// Fills of the bands, in turn.
const BAND_COLOURS: [&str; 4] = ["#4e79a7", "#f28e2b", "#59a14f", "#b07aa1"];

/// Panels stacked vertically, `width` × `panel_height` each.
pub fn figure(title: &str, panels: &[Panel], width: f64, panel_height: f64) -> String {
    stacked(title, panels.len(), width, panel_height, |s, i, y| {
        panel(s, &panels[i], 0.0, y, width, panel_height);
    })
}

/// One histogram panel: counts per bin, bars, and vertical markers.
#[derive(Debug, Clone)]
pub struct Histogram {
    /// Title above the panel.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// Bin edges, ascending: bin i is `edges[i]..edges[i + 1]`.
    pub edges: Vec<f64>,
    /// Count per bin (`edges.len() - 1` of them; extra ones are ignored).
    pub counts: Vec<u64>,
    /// Logarithmic x axis (every edge must then be > 0).
    pub log_x: bool,
    /// The unit of x, written after each marker's value ("µs").
    pub unit: String,
    /// Labelled vertical lines at x (e.g. "p50").
    pub markers: Vec<(String, f64)>,
    /// Bar colour.
    pub colour: &'static str,
}

/// Histogram panels stacked vertically, `width` × `panel_height` each.
pub fn histograms(title: &str, panels: &[Histogram], width: f64, panel_height: f64) -> String {
    stacked(title, panels.len(), width, panel_height, |s, i, y| {
        histogram_panel(s, &panels[i], y, width, panel_height);
    })
}

/// The SVG frame of `n` panels stacked under a title: `draw(s, i, top)` draws
/// panel i with its top edge at `top`.
fn stacked(
    title: &str,
    n: usize,
    width: f64,
    panel_height: f64,
    mut draw: impl FnMut(&mut String, usize, f64),
) -> String {
    let h = 40.0 + n as f64 * panel_height;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{h}\" viewBox=\"0 0 {width} {h}\" \
         font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{}\" y=\"22\" text-anchor=\"middle\" font-size=\"15\">{}</text>\n",
        width / 2.0,
        esc(title)
    );
    for i in 0..n {
        draw(&mut s, i, 40.0 + i as f64 * panel_height);
    }
    s.push_str("</svg>\n");
    s
}

/// Bin edges for `values`: `per_decade` logarithmic bins per decade over the
/// positive finite values (None when there is none).
pub fn log_edges(values: &[f64], per_decade: u32) -> Option<Vec<f64>> {
    let k = f64::from(per_decade.max(1));
    let pos = values.iter().copied().filter(|v| v.is_finite() && *v > 0.0);
    let (lo, hi) = pos.fold(None, |acc: Option<(f64, f64)>, v| {
        Some(acc.map_or((v, v), |(a, b)| (a.min(v), b.max(v))))
    })?;
    let a = (lo.log10() * k).floor() as i32;
    let mut b = (hi.log10() * k).ceil() as i32;
    if b <= a {
        b = a + 1;
    }
    let mut edges: Vec<f64> = (a..=b).map(|e| 10f64.powf(f64::from(e) / k)).collect();
    // Rounding of powf must not leave the extremes outside.
    if let Some(first) = edges.first_mut() {
        *first = first.min(lo);
    }
    if let Some(last) = edges.last_mut() {
        *last = last.max(hi);
    }
    Some(edges)
}

/// Counts of `values` per bin of `edges` (the last bin includes its upper
/// edge; values outside, NaN included, are not counted).
pub fn bin_counts(values: &[f64], edges: &[f64]) -> Vec<u64> {
    let n = edges.len().saturating_sub(1);
    let mut c = vec![0u64; n];
    for v in values {
        if n == 0 || !(edges[0]..=edges[n]).contains(v) {
            continue;
        }
        // First edge above v, minus one; v == last edge goes to the last bin.
        let i = edges
            .partition_point(|e| e <= v)
            .saturating_sub(1)
            .min(n - 1);
        c[i] += 1;
    }
    c
}

fn histogram_panel(s: &mut String, p: &Histogram, y0: f64, w: f64, h: f64) {
    let (ml, mr, mt, mb) = (70.0, 150.0, 22.0, 38.0);
    let (pw, ph) = (w - ml - mr, h - mt - mb);
    let usable = |x: f64| x.is_finite() && (!p.log_x || x > 0.0);
    let edges: Vec<f64> = p.edges.iter().copied().filter(|e| usable(*e)).collect();
    let tx = |x: f64| if p.log_x { x.log10() } else { x };
    let (mut xmin, mut xmax) = match (edges.first(), edges.last()) {
        (Some(a), Some(b)) if edges.len() == p.edges.len() => (tx(*a), tx(*b)),
        _ => (0.0, 1.0),
    };
    for (_, m) in &p.markers {
        if usable(*m) {
            xmin = xmin.min(tx(*m));
            xmax = xmax.max(tx(*m));
        }
    }
    if xmax - xmin < 1e-12 {
        xmax = xmin + 1.0;
    }
    let cmax = p.counts.iter().copied().max().unwrap_or(0).max(1) as f64 * 1.1;
    let px = |x: f64| ml + (tx(x) - xmin) / (xmax - xmin) * pw;
    let py = |c: f64| y0 + mt + ph - c / cmax * ph;
    let _ = writeln!(
        s,
        "<text x=\"{ml}\" y=\"{}\" font-size=\"12\">{}</text>\n<rect x=\"{ml}\" y=\"{}\" width=\"{pw}\" height=\"{ph}\" \
         fill=\"none\" stroke=\"#888\"/>",
        y0 + mt - 6.0,
        esc(&p.title),
        y0 + mt
    );
    let xticks: Vec<f64> = if p.log_x {
        let mut t = Vec::new();
        let mut e = xmin.floor() as i32;
        while f64::from(e) <= xmax && t.len() < 40 {
            for m in [1.0, 2.0, 5.0] {
                let v = m * 10f64.powi(e);
                if (xmin..=xmax).contains(&v.log10()) {
                    t.push(v);
                }
            }
            e += 1;
        }
        t
    } else {
        ticks(xmin, xmax)
    };
    for t in xticks {
        let _ = writeln!(
            s,
            "<line x1=\"{0:.2}\" y1=\"{1}\" x2=\"{0:.2}\" y2=\"{2}\" stroke=\"#eee\"/><text x=\"{0:.2}\" y=\"{3}\" \
             text-anchor=\"middle\">{4}</text>",
            px(t),
            y0 + mt,
            y0 + mt + ph,
            y0 + mt + ph + 14.0,
            fmt_tick(t)
        );
    }
    for t in ticks(0.0, cmax) {
        let _ = writeln!(
            s,
            "<line x1=\"{ml}\" y1=\"{0:.2}\" x2=\"{1}\" y2=\"{0:.2}\" stroke=\"#eee\"/><text x=\"{2}\" y=\"{3:.2}\" \
             text-anchor=\"end\">{4}</text>",
            py(t),
            ml + pw,
            ml - 4.0,
            py(t) + 4.0,
            fmt_tick(t)
        );
    }
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n<text transform=\"translate(14,{}) rotate(-90)\" \
         text-anchor=\"middle\">count</text>",
        ml + pw / 2.0,
        y0 + h - 6.0,
        esc(&p.x_label),
        y0 + mt + ph / 2.0
    );
    if edges.len() == p.edges.len() {
        for (i, c) in p
            .counts
            .iter()
            .enumerate()
            .take(edges.len().saturating_sub(1))
        {
            if *c == 0 {
                continue;
            }
            let (a, b) = (px(edges[i]), px(edges[i + 1]));
            let _ = writeln!(
                s,
                "<rect x=\"{a:.2}\" y=\"{:.2}\" width=\"{:.2}\" height=\"{:.2}\" fill=\"{}\" fill-opacity=\"0.75\"/>",
                py(*c as f64),
                (b - a).max(0.5),
                y0 + mt + ph - py(*c as f64),
                p.colour
            );
        }
    }
    for (k, (label, x)) in p.markers.iter().enumerate() {
        if !usable(*x) {
            continue;
        }
        let _ = writeln!(
            s,
            "<line x1=\"{0:.2}\" y1=\"{1}\" x2=\"{0:.2}\" y2=\"{2}\" stroke=\"{3}\" stroke-dasharray=\"4 3\"/>\
             <text x=\"{0:.2}\" y=\"{4}\" font-size=\"10\" fill=\"{3}\">{5}</text>\
             <text x=\"{6}\" y=\"{7}\" fill=\"{3}\">{5} = {8} {9}</text>",
            px(*x),
            y0 + mt,
            y0 + mt + ph,
            COLOURS[(k + 1) % COLOURS.len()],
            y0 + mt + 10.0 + 11.0 * k as f64,
            esc(label),
            ml + pw + 10.0,
            y0 + mt + 14.0 + 14.0 * k as f64,
            fmt_value(*x),
            esc(&p.unit)
        );
    }
}

/// A marker's value with three significant digits or so.
fn fmt_value(v: f64) -> String {
    let a = v.abs();
    if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn panel(s: &mut String, p: &Panel, x0: f64, y0: f64, w: f64, h: f64) {
    // The legend's room right of the plot: its longest label at about 6.2
    // px a character of the 11 px font, so that none is cut off.
    let longest = p
        .series
        .iter()
        .map(|s| s.label.chars().count())
        .max()
        .unwrap_or(0);
    let mr = (40.0 + 6.2 * longest as f64).clamp(150.0, 0.45 * w);
    let (ml, mt, mb) = (70.0, 22.0, 38.0);
    let (pw, ph) = (w - ml - mr, h - mt - mb);
    let pts = p
        .series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in pts {
        xmin = xmin.min(*x);
        xmax = xmax.max(*x);
        ymin = ymin.min(*y);
        ymax = ymax.max(*y);
    }
    if !xmin.is_finite() {
        (xmin, xmax, ymin, ymax) = (0.0, 1.0, 0.0, 1.0);
    }
    if xmax - xmin < 1e-12 {
        xmax = xmin + 1.0;
    }
    if ymax - ymin < 1e-12 {
        ymax = ymin + 1.0;
    }
    let pad = 0.05 * (ymax - ymin);
    ymin -= pad;
    ymax += pad;
    let (mut sx, mut sy) = (pw / (xmax - xmin), ph / (ymax - ymin));
    if p.equal_axes {
        let k = sx.min(sy);
        sx = k;
        sy = k;
    }
    let px = |x: f64| x0 + ml + (x - xmin) * sx;
    let py = |y: f64| y0 + mt + ph - (y - ymin) * sy;
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" font-size=\"12\">{}</text>\n<rect x=\"{}\" y=\"{}\" width=\"{pw}\" height=\"{ph}\" \
         fill=\"none\" stroke=\"#888\"/>",
        x0 + ml,
        y0 + mt - 6.0,
        esc(&p.title),
        x0 + ml,
        y0 + mt
    );
    for t in ticks(xmin, xmin + pw / sx) {
        let _ = writeln!(
            s,
            "<line x1=\"{0}\" y1=\"{1}\" x2=\"{0}\" y2=\"{2}\" stroke=\"#eee\"/><text x=\"{0}\" y=\"{3}\" \
             text-anchor=\"middle\">{4}</text>",
            px(t),
            y0 + mt,
            y0 + mt + ph,
            y0 + mt + ph + 14.0,
            fmt_tick(t)
        );
    }
    for t in ticks(ymin, ymin + ph / sy) {
        let _ = writeln!(
            s,
            "<line x1=\"{1}\" y1=\"{0}\" x2=\"{2}\" y2=\"{0}\" stroke=\"#eee\"/><text x=\"{3}\" y=\"{4}\" \
             text-anchor=\"end\">{5}</text>",
            py(t),
            x0 + ml,
            x0 + ml + pw,
            x0 + ml - 4.0,
            py(t) + 4.0,
            fmt_tick(t)
        );
    }
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n<text transform=\"translate({},{}) rotate(-90)\" \
         text-anchor=\"middle\">{}</text>",
        x0 + ml + pw / 2.0,
        y0 + h - 6.0,
        esc(&p.x_label),
        x0 + 14.0,
        y0 + mt + ph / 2.0,
        esc(&p.y_label)
    );
    for (k, b) in p.bands.iter().enumerate() {
        let (a, z) = (px(b.from.max(xmin)), px(b.to.min(xmin + pw / sx)));
        if !(a.is_finite() && z.is_finite()) || z <= a {
            continue;
        }
        let _ = writeln!(
            s,
            "<rect x=\"{a:.2}\" y=\"{}\" width=\"{:.2}\" height=\"{ph}\" fill=\"{}\" fill-opacity=\"0.10\"/>",
            y0 + mt,
            z - a,
            BAND_COLOURS[k % BAND_COLOURS.len()]
        );
        // a label only where it fits (about 6 px a character at 10 px)
        if z - a > 6.0 * b.label.chars().count() as f64 + 4.0 {
            let _ = writeln!(
                s,
                "<text x=\"{:.2}\" y=\"{}\" font-size=\"10\" fill=\"#555\">{}</text>",
                a + 2.0,
                y0 + mt + 11.0,
                esc(&b.label)
            );
        }
    }
    for (k, ser) in p.series.iter().enumerate() {
        let mut d = String::new();
        // Decimate to at most ~2000 points per series.
        let step = (ser.points.len() / 2000).max(1);
        for (x, y) in ser
            .points
            .iter()
            .step_by(step)
            .filter(|(x, y)| x.is_finite() && y.is_finite())
        {
            let _ = write!(d, "{:.2},{:.2} ", px(*x), py(*y));
        }
        let _ = writeln!(
            s,
            "<polyline fill=\"none\" stroke=\"{}\" stroke-width=\"1.3\" points=\"{}\"/>\n<line x1=\"{}\" y1=\"{}\" \
             x2=\"{}\" y2=\"{}\" stroke=\"{}\" stroke-width=\"2\"/><text x=\"{}\" y=\"{}\">{}</text>",
            ser.colour,
            d.trim_end(),
            x0 + ml + pw + 10.0,
            y0 + mt + 10.0 + 14.0 * k as f64,
            x0 + ml + pw + 28.0,
            y0 + mt + 10.0 + 14.0 * k as f64,
            ser.colour,
            x0 + ml + pw + 32.0,
            y0 + mt + 14.0 + 14.0 * k as f64,
            esc(&ser.label)
        );
    }
}

fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = hi - lo;
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi && out.len() < 20 {
        out.push(t);
        t += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    // a tick at zero (-0.0, or a multiple of the step rounded off it)
    if v.abs() < 1e-9 {
        return "0".to_owned();
    }
    if v.abs() >= 1000.0 || (v != 0.0 && v.abs() < 0.01) {
        format!("{v:.2e}")
    } else {
        format!("{v:.3}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_owned()
    }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figure_is_wellformed_svg() {
        let p = Panel {
            title: "t <1>".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![Series {
                label: "a".into(),
                points: vec![(0.0, 0.0), (1.0, 2.0), (f64::NAN, 1.0)],
                colour: COLOURS[0],
            }],
            equal_axes: true,
            bands: Vec::new(),
        };
        let s = figure("f", &[p.clone(), p], 600.0, 250.0);
        assert!(s.starts_with("<svg") && s.ends_with("</svg>\n"));
        assert!(s.contains("t &lt;1&gt;"));
        assert_eq!(s.matches("<polyline").count(), 2);
        assert!(!s.contains("NaN"));
    }

    #[test]
    fn log_bins_cover_the_values_and_count_each_once() {
        let v = [12.0, 15.0, 30.0, 99.0, 0.0, f64::NAN, 1000.0];
        let e = log_edges(&v, 10).unwrap();
        // 10 per decade from 10^1.0 (≤ 12) to 10^3.0 (≥ 1000).
        assert_eq!(e.len(), 21);
        assert!((e[0] - 10.0).abs() < 1e-9 && (e[20] - 1000.0).abs() < 1e-6);
        let c = bin_counts(&v, &e);
        assert_eq!(c.iter().sum::<u64>(), 5, "0 and NaN are outside");
        assert_eq!(c[20 - 1], 1, "the top edge falls in the last bin");
        assert_eq!(c[0], 1, "12 in [10, 12.59)");
        assert_eq!(log_edges(&[0.0, -1.0], 10), None);
        let one = log_edges(&[5.0, 5.0], 4).unwrap();
        assert_eq!(bin_counts(&[5.0, 5.0], &one).iter().sum::<u64>(), 2);
    }

    #[test]
    fn histogram_draws_bars_and_markers() {
        let edges = vec![1.0, 10.0, 100.0];
        let p = Histogram {
            title: "mpc <N>".into(),
            x_label: "µs".into(),
            edges,
            counts: vec![3, 0],
            log_x: true,
            unit: "µs".into(),
            markers: vec![("p50".into(), 5.0), ("max".into(), f64::NAN)],
            colour: COLOURS[0],
        };
        let s = histograms("h", &[p], 800.0, 250.0);
        assert!(s.starts_with("<svg") && s.ends_with("</svg>\n"));
        assert!(s.contains("mpc &lt;N&gt;"));
        assert_eq!(s.matches("fill-opacity").count(), 1, "one non-empty bar");
        assert!(s.contains("p50 = 5"));
        assert!(!s.contains("max ="), "a NaN marker is not drawn");
        assert!(!s.contains("NaN") && !s.contains("inf"));
    }
}
