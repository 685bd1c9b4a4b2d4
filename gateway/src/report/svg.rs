//! Self-made SVG line plots (no plotting crate): a panel is a set of named
//! polylines over shared axes with ticks; a figure stacks panels.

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
}

/// Colours for series 1..
pub const COLOURS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2",
];

/// Panels stacked vertically, `width` × `panel_height` each.
pub fn figure(title: &str, panels: &[Panel], width: f64, panel_height: f64) -> String {
    let h = 40.0 + panels.len() as f64 * panel_height;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{h}\" viewBox=\"0 0 {width} {h}\" \
         font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{}\" y=\"22\" text-anchor=\"middle\" font-size=\"15\">{}</text>\n",
        width / 2.0,
        esc(title)
    );
    for (i, p) in panels.iter().enumerate() {
        panel(
            &mut s,
            p,
            0.0,
            40.0 + i as f64 * panel_height,
            width,
            panel_height,
        );
    }
    s.push_str("</svg>\n");
    s
}

fn panel(s: &mut String, p: &Panel, x0: f64, y0: f64, w: f64, h: f64) {
    let (ml, mr, mt, mb) = (70.0, 150.0, 22.0, 38.0);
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
        };
        let s = figure("f", &[p.clone(), p], 600.0, 250.0);
        assert!(s.starts_with("<svg") && s.ends_with("</svg>\n"));
        assert!(s.contains("t &lt;1&gt;"));
        assert_eq!(s.matches("<polyline").count(), 2);
        assert!(!s.contains("NaN"));
    }
}
