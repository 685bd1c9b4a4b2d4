//! `report.html`: one self-contained page per run — the run's facts,
//! every table of `summary.json`, and the figures inline as SVG. No script,
//! no style sheet, no font or image from anywhere else: it opens offline.
//!
//! Guarantees: every text from the summary is HTML-escaped; the SVGs are the
//! report's own (written by [`super::svg`]), embedded as they are.
//!
//! What it does not do: plot anything itself, or read anything but the
//! summary and the figures it is given.

use std::fmt::Write as _;

use serde_json::Value;

/// The comparison of the tracking rows (`tracking.rows`, in the order run):
/// one line per row with its errors on the per-SYNC basis, energy,
/// antagonism, peak torque and step times; nothing without tracking.
fn rows_table(h: &mut String, summary: &Value) {
    let t = &summary["tracking"];
    let Some(rows) = t.get("rows").and_then(Value::as_array) else {
        return;
    };
    let world = summary["run"]["world"].as_str().unwrap_or("no truth log");
    let _ = writeln!(
        h,
        "<h2>tracking rows</h2>\n<p>World: <b>{}</b>. Errors: {}.</p>",
        esc(world),
        esc(t["error_basis"].as_str().unwrap_or("?"))
    );
    let cols: [(&str, &str, usize); 13] = [
        ("Ts [ms]", "ts_s", 1000),
        ("rms [mm]", "rms_error_mm", 1),
        ("max [mm]", "max_error_mm", 1),
        ("contour rms [mm]", "contour_rms_error_mm", 1),
        ("contour max [mm]", "contour_max_error_mm", 1),
        ("φ rms [mrad]", "phi_rms_error_mrad", 1),
        ("energy [N²m²s]", "energy_nm2s", 1),
        ("antagonism", "antagonism_share", 1),
        ("peak [N·m]", "peak_torque_nm", 1),
        ("step p50 [µs]", "solve_time_us_p50", 1),
        ("step p99 [µs]", "solve_time_us_p99", 1),
        ("step max [µs]", "solve_time_us_max", 1),
        ("fallbacks", "fallback_cycles", 1),
    ];
    h.push_str("<table><tr><th>row</th><th>law</th>");
    for (head, _, _) in cols {
        let _ = write!(h, "<th>{}</th>", esc(head));
    }
    h.push_str("</tr>\n");
    for r in rows {
        let name = r.as_str().unwrap_or("?");
        let v = &t[name];
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td>",
            esc(name),
            esc(v["law"].as_str().unwrap_or("?"))
        );
        for (_, key, scale) in cols {
            let cell = match v[key].as_f64() {
                Some(x) => format!("{:.4}", x * scale as f64),
                None => "—".to_owned(),
            };
            let _ = write!(h, "<td>{}</td>", esc(&cell));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
}

/// The page for `summary` with `figures` (title, SVG text) in this order.
pub fn page(summary: &Value, figures: &[(&str, &str)]) -> String {
    let mut h = String::with_capacity(64 * 1024);
    let ok = summary.get("success").and_then(Value::as_bool) == Some(true);
    let plan = summary.get("plan").and_then(Value::as_str).unwrap_or("?");
    h.push_str(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>Moving Slide gateway report</title>\n<style>\
         body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}\
         table{border-collapse:collapse;margin:0.5em 0 1.5em}\
         td,th{border:1px solid #ccc;padding:2px 8px;text-align:left;vertical-align:top;font-size:90%}\
         th{background:#f3f3f3}.ok{color:#1a7f37}.bad{color:#b3261e}\
         figure{margin:1em 0}figcaption{font-size:90%;color:#555}\
         </style></head><body>\n",
    );
    let _ = writeln!(
        h,
        "<h1>Moving Slide gateway report</h1>\n<p>Plan <b>{}</b>: <b class=\"{}\">{}</b>{}</p>",
        esc(plan),
        if ok { "ok" } else { "bad" },
        if ok {
            "every phase succeeded"
        } else {
            "FAILED"
        },
        summary
            .get("failure")
            .and_then(Value::as_str)
            .map(|f| format!(" — {}", esc(f)))
            .unwrap_or_default()
    );
    let _ = writeln!(
        h,
        "<p>gateway {} · the numbers against the truth come from the simulator's truth log, \
         read only for this evaluation.</p>",
        esc(env!("CARGO_PKG_VERSION"))
    );
    rows_table(&mut h, summary);
    if let Value::Object(map) = summary {
        for (section, v) in map {
            match v {
                Value::Object(_) => {
                    let _ = writeln!(h, "<h2>{}</h2>", esc(section));
                    table(&mut h, v);
                }
                // `drives`: one table per node (what bring-up found and did).
                Value::Array(items) if items.iter().all(|i| matches!(i, Value::Object(_))) => {
                    let _ = writeln!(h, "<h2>{}</h2>", esc(section));
                    for i in items {
                        table(&mut h, i);
                    }
                }
                _ => {}
            }
        }
    }
    if !figures.is_empty() {
        h.push_str("<h2>Figures</h2>\n");
    }
    for (title, svg) in figures {
        let _ = writeln!(
            h,
            "<figure>{}<figcaption>{}</figcaption></figure>",
            strip_prolog(svg),
            esc(title)
        );
    }
    h.push_str("</body></html>\n");
    h
}

/// A two-column table of an object; nested objects become nested tables,
/// arrays of numbers one line.
fn table(h: &mut String, v: &Value) {
    let Value::Object(map) = v else {
        h.push_str(&esc(&cell(v)));
        return;
    };
    h.push_str("<table>\n");
    for (k, v) in map {
        let _ = write!(h, "<tr><th>{}</th><td>", esc(k));
        match v {
            Value::Object(_) => table(h, v),
            Value::Array(items) if items.iter().any(|i| matches!(i, Value::Object(_))) => {
                for i in items {
                    table(h, i);
                }
            }
            _ => h.push_str(&esc(&cell(v))),
        }
        h.push_str("</td></tr>\n");
    }
    h.push_str("</table>\n");
}

/// One value as text: numbers with up to 6 significant digits.
fn cell(v: &Value) -> String {
    match v {
        Value::Null => "—".into(),
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => match (n.as_i64(), n.as_f64()) {
            (Some(i), _) => i.to_string(),
            (None, Some(f)) => short(f),
            _ => n.to_string(),
        },
        Value::String(s) => s.clone(),
        Value::Array(a) => a.iter().map(cell).collect::<Vec<_>>().join(", "),
        Value::Object(_) => "{…}".into(),
    }
}

fn short(f: f64) -> String {
    if f == 0.0 || !f.is_finite() {
        return f.to_string();
    }
    let mag = f.abs().log10().floor() as i32;
    if (-4..6).contains(&mag) {
        let decimals = (5 - mag).clamp(0, 9) as usize;
        let s = format!("{f:.decimals$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_owned()
        } else {
            s
        }
    } else {
        format!("{f:.5e}")
    }
}

/// HTML-escapes text.
fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// An SVG document without its XML declaration (inline SVG in HTML has none).
fn strip_prolog(svg: &str) -> &str {
    let s = svg.trim_start();
    if s.starts_with("<?xml") {
        s.find("?>").map_or(s, |i| s[i + 2..].trim_start())
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn the_page_is_self_contained_and_escapes_the_summary() {
        let s = json!({
            "plan": "run",
            "success": false,
            "failure": "drive 2: <lost> & gone",
            "homing": {"success": true, "time_s": 3.0123456789, "home_counts": [1, 2, 3, 4]},
            "tracking": {"mpc": {"rms_error_mm": 0.139, "estimate": {"rms_error_mm": 0.1}}},
            "run": {"cycles": 7},
            "drives": [{"node": 1, "bringup": {"workarounds": ["0x607C: absent"]}}, {"node": 2}],
        });
        let svg = "<?xml version=\"1.0\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\"><text>x</text></svg>";
        let p = page(&s, &[("Fig. 6 <homing>", svg)]);
        assert!(p.starts_with("<!DOCTYPE html>"));
        assert!(p.contains("drive 2: &lt;lost&gt; &amp; gone"));
        assert!(p.contains("Fig. 6 &lt;homing&gt;"));
        assert!(p.contains("<svg xmlns"));
        assert!(!p.contains("<?xml"));
        assert!(p.contains("3.01235"), "{p}");
        assert!(p.contains("1, 2, 3, 4"));
        assert!(p.contains("<h2>tracking</h2>"));
        assert!(p.contains("<h2>drives</h2>"));
        assert!(p.contains("0x607C: absent"));
        // Nothing is fetched: no script, no external reference but the SVG namespace.
        assert!(!p.contains("<script"));
        assert!(!p.contains("src="));
        assert!(!p.contains("href="));
        assert_eq!(p.matches("http").count(), 1);
    }

    #[test]
    fn numbers_are_short() {
        assert_eq!(short(0.123456789), "0.123457");
        assert_eq!(short(1234.5678), "1234.57");
        assert_eq!(short(2.5e-7), "2.50000e-7");
        assert_eq!(short(3.0), "3");
    }
}
