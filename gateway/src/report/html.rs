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
        "<p>World: <b>{}</b>. Errors: {}.</p>",
        esc(world),
        esc(t["error_basis"].as_str().unwrap_or("?"))
    );
    // (head, key, scale, decimals)
    let cols: [(&str, &str, f64, usize); 13] = [
        ("Ts [ms]", "ts_s", 1000.0, 0),
        ("RMS [mm]", "rms_error_mm", 1.0, 3),
        ("max [mm]", "max_error_mm", 1.0, 3),
        ("contour RMS [mm]", "contour_rms_error_mm", 1.0, 3),
        ("contour max [mm]", "contour_max_error_mm", 1.0, 3),
        ("φ RMS [mrad]", "phi_rms_error_mrad", 1.0, 3),
        ("energy [N²m²s]", "energy_nm2s", 1.0, 5),
        ("antagonism [%]", "antagonism_share", 100.0, 2),
        ("peak torque [N·m]", "peak_torque_nm", 1.0, 3),
        ("step p50 [µs]", "solve_time_us_p50", 1.0, 1),
        ("step p99 [µs]", "solve_time_us_p99", 1.0, 1),
        ("step max [µs]", "solve_time_us_max", 1.0, 0),
        ("fallbacks", "fallback_cycles", 1.0, 0),
    ];
    h.push_str("<div class=\"wide\"><table class=\"num\"><tr><th>controller row</th><th>law</th>");
    for (head, ..) in cols {
        let _ = write!(h, "<th>{}</th>", esc(head));
    }
    h.push_str("</tr>\n");
    for r in rows {
        let name = r.as_str().unwrap_or("?");
        let v = &t[name];
        let _ = write!(
            h,
            "<tr><td class=\"t\">{}</td><td class=\"t\">{}</td>",
            esc(name),
            esc(v["law"].as_str().unwrap_or("?"))
        );
        for (_, key, scale, decimals) in cols {
            let _ = write!(
                h,
                "<td>{}</td>",
                esc(&fixed(v[key].as_f64().map(|x| x * scale), decimals))
            );
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table></div>\n");
}

/// A number with `decimals` places, "—" for none.
fn fixed(x: Option<f64>, decimals: usize) -> String {
    match x {
        Some(x) if x.is_finite() => format!("{x:.decimals$}"),
        _ => "—".to_owned(),
    }
}

/// A per-drive table of a section: one row per drive, one column per
/// `(head, key, scale, decimals)` whose value is an array of one number per
/// drive; columns the section lacks are left out.
fn per_drive(h: &mut String, section: &Value, cols: &[(&str, &str, f64, usize)]) {
    let present: Vec<_> = cols
        .iter()
        .filter(|c| section[c.1].as_array().is_some())
        .collect();
    if present.is_empty() {
        return;
    }
    h.push_str("<table class=\"num\"><tr><th>drive</th>");
    for (head, ..) in &present {
        let _ = write!(h, "<th>{}</th>", esc(head));
    }
    h.push_str("</tr>\n");
    for i in 0..4 {
        let _ = write!(h, "<tr><td>{}</td>", i + 1);
        for (_, key, scale, decimals) in &present {
            let x = section[*key]
                .get(i)
                .and_then(Value::as_f64)
                .map(|x| x * scale);
            let _ = write!(h, "<td>{}</td>", esc(&fixed(x, *decimals)));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
}

/// A two-column table of the named fields of a section that it has
/// (`(label, key, decimals)`); numbers rounded, arrays on one line.
fn facts(h: &mut String, section: &Value, fields: &[(&str, &str, usize)]) {
    let mut rows = String::new();
    for (label, key, decimals) in fields {
        let v = &section[*key];
        let text = match v {
            Value::Null => continue,
            Value::Number(n) => fixed(n.as_f64(), *decimals),
            Value::Array(a) => a
                .iter()
                .map(|x| match x.as_f64() {
                    Some(f) => fixed(Some(f), *decimals),
                    None => cell(x),
                })
                .collect::<Vec<_>>()
                .join(", "),
            other => cell(other),
        };
        let _ = writeln!(
            rows,
            "<tr><th>{}</th><td>{}</td></tr>",
            esc(label),
            esc(&text)
        );
    }
    if !rows.is_empty() {
        let _ = write!(h, "<table>\n{rows}</table>\n");
    }
}

/// Figures whose caption starts with one of `prefixes` ("Fig. 8"), side
/// by side as the width allows.
fn figures_of(h: &mut String, figures: &[(&str, &str)], prefixes: &[&str]) {
    let with: Vec<_> = figures
        .iter()
        .filter(|(t, _)| {
            prefixes
                .iter()
                .any(|p| t.starts_with(p) && !t[p.len()..].starts_with(char::is_numeric))
        })
        .collect();
    if with.is_empty() {
        return;
    }
    h.push_str("<div class=\"figs\">\n");
    for (title, svg) in with {
        let _ = writeln!(
            h,
            "<figure>{}<figcaption>{}</figcaption></figure>",
            strip_prolog(svg),
            esc(title)
        );
    }
    h.push_str("</div>\n");
}

/// The verdict line and the phase timeline (`phases`): a bar per phase, its
/// width its share of the simulated time, and the phases' table, left in an
/// open `pair` for what goes beside it (true when it was opened).
fn verdict(h: &mut String, summary: &Value) -> bool {
    let ok = summary.get("success").and_then(Value::as_bool) == Some(true);
    let plan = summary.get("plan").and_then(Value::as_str).unwrap_or("?");
    let failed = summary["failed_phase"].as_str();
    let why = summary["failure"].as_str();
    let _ = writeln!(
        h,
        "<p class=\"verdict {}\">Plan <b>{}</b>: {}</p>",
        if ok { "ok" } else { "bad" },
        esc(plan),
        if ok {
            "every phase succeeded.".to_owned()
        } else {
            format!(
                "FAILED{}{}",
                failed
                    .map(|p| format!(" in {}", esc(p)))
                    .unwrap_or_default(),
                why.map(|w| format!(": {}", esc(w))).unwrap_or_default()
            )
        }
    );
    let Some(phases) = summary["phases"].as_array().filter(|p| !p.is_empty()) else {
        return false;
    };
    // The phases as the sequence names them (`calibration-index`, …),
    // grouped by their first word for the timeline.
    struct Major {
        name: String,
        start: u64,
        end: u64,
        duration_s: f64,
        steps: usize,
    }
    let mut majors: Vec<Major> = Vec::new();
    for p in phases {
        let name = p["phase"].as_str().unwrap_or("?");
        let major = name.split('-').next().unwrap_or(name);
        let start = p["start_cycle"].as_u64().unwrap_or(0);
        let end = p["end_cycle"].as_u64().unwrap_or(start);
        let d = p["duration_s"].as_f64().unwrap_or(0.0);
        match majors.last_mut() {
            Some(m) if m.name == major => {
                m.end = end;
                m.duration_s += d;
                m.steps += 1;
            }
            _ => majors.push(Major {
                name: major.to_owned(),
                start,
                end,
                duration_s: d,
                steps: 1,
            }),
        }
    }
    let total: f64 = majors.iter().map(|m| m.duration_s).sum();
    h.push_str("<div class=\"timeline\">");
    for (k, m) in majors.iter().enumerate() {
        let _ = write!(
            h,
            "<span style=\"flex:{:.4} 1 0;background:{}\" title=\"{} {:.1} s\">{}</span>",
            m.duration_s.max(total * 0.004),
            PHASE_COLOURS[k % PHASE_COLOURS.len()],
            esc(&m.name),
            m.duration_s,
            if m.duration_s > total * 0.06 {
                esc(&m.name)
            } else {
                String::new()
            }
        );
    }
    h.push_str("</div>\n<div class=\"pair\"><div>\n<table class=\"num\"><tr><th>phase</th><th>steps</th><th>SYNCs</th><th>from [s]</th><th>duration [s]</th></tr>\n");
    let dt = summary["run"]["cycle_period_s"].as_f64().unwrap_or(0.0);
    for (k, m) in majors.iter().enumerate() {
        let _ = writeln!(
            h,
            "<tr><td style=\"text-align:left\"><span class=\"key\" style=\"background:{}\"></span>{}</td><td>{}</td><td>{}–{}</td><td>{:.2}</td><td>{:.2}</td></tr>",
            PHASE_COLOURS[k % PHASE_COLOURS.len()],
            esc(&m.name),
            m.steps,
            m.start,
            m.end,
            m.start as f64 * dt,
            m.duration_s
        );
    }
    h.push_str("</table>\n<details><summary>Every step of the sequence</summary>\n<table class=\"num\"><tr><th>step</th><th>SYNCs</th><th>duration [s]</th></tr>\n");
    for p in phases {
        let _ = writeln!(
            h,
            "<tr><td style=\"text-align:left\">{}</td><td>{}–{}</td><td>{:.2}</td></tr>",
            esc(p["phase"].as_str().unwrap_or("?")),
            p["start_cycle"].as_u64().unwrap_or(0),
            p["end_cycle"].as_u64().unwrap_or(0),
            p["duration_s"].as_f64().unwrap_or(0.0)
        );
    }
    h.push_str("</table></details>\n</div>\n");
    true
}

/// The results at a glance: one line per phase of the paper that ran.
fn glance(h: &mut String, s: &Value) {
    let mut rows: Vec<(String, String)> = Vec::new();
    let max_abs = |v: &Value| {
        v.as_array().map(|a| {
            a.iter()
                .filter_map(Value::as_f64)
                .fold(0.0f64, |m, x| m.max(x.abs()))
        })
    };
    let hom = &s["homing"];
    if let Some(t) = hom["time_s"].as_f64() {
        rows.push(("homing".into(), format!("on the marks in {t:.2} s")));
    }
    let cal = &s["calibration"];
    if let (Some(o), Some(r)) = (
        max_abs(&cal["origin_error_counts"]),
        max_abs(&cal["reference_error_counts"]),
    ) {
        rows.push((
            "calibration".into(),
            match max_abs(&cal["origin_error_um"]) {
                Some(um) => format!(
                    "origin error at most {o:.1} counts = {um:.1} µm (the reference data's own: {r:.1} counts)"
                ),
                None => format!("origin error at most {o:.1} counts (the reference data's own: {r:.1})"),
            },
        ));
    } else if cal["success"] == Value::Bool(true) {
        rows.push(("calibration".into(), "done (no truth log: no error)".into()));
    }
    if let Some(e) = s["verification"]["return_error_mm"].as_f64() {
        rows.push(("verification".into(), format!("return error {e:.3} mm")));
    }
    let id = &s["identification"];
    if id["run"] == Value::Bool(true) {
        let text = match (
            id["anchor_error_rms_um"].as_f64(),
            id["nominal_anchor_error_rms_um"].as_f64(),
        ) {
            (Some(a), Some(n)) => format!("anchors {a:.0} µm RMS (nominal {n:.0} µm)"),
            _ => format!(
                "residual {:.2} µm RMS",
                id["residual_rms_um"].as_f64().unwrap_or(f64::NAN)
            ),
        };
        rows.push(("identification".into(), text));
    }
    let t = &s["tracking"];
    for r in t["rows"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(Value::as_str)
    {
        let v = &t[r];
        let (rms, contour, basis) = match v["rms_error_mm"].as_f64() {
            Some(x) => (x, v["contour_rms_error_mm"].as_f64(), "true"),
            None => (
                v["estimate"]["rms_error_mm"].as_f64().unwrap_or(f64::NAN),
                v["estimate"]["contour_rms_error_mm"].as_f64(),
                "estimate",
            ),
        };
        rows.push((
            format!("tracking {r}"),
            format!(
                "RMS {rms:.3} mm, contour {} mm ({basis})",
                fixed(contour, 3)
            ),
        ));
    }
    if rows.is_empty() {
        return;
    }
    h.push_str("<table><tr><th colspan=\"2\">at a glance</th></tr>\n");
    for (k, v) in rows {
        let _ = writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", esc(&k), esc(&v));
    }
    h.push_str("</table>\n");
}

const PHASE_COLOURS: [&str; 8] = [
    "#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948", "#b07aa1", "#9c755f",
];

/// Whether the work-around `w` ("OBJECT: what was done", as bring-up
/// records it) is about the table row `name`: the same object and
/// sub-index, or the same object where either names no sub-index (a
/// work-around on 0x1400:5 marks that row only, not 0x1400:1).
fn workaround_names(w: &str, name: &str) -> bool {
    let Some((object, _)) = w.split_once(": ") else {
        return false;
    };
    let index = |s: &str| s.split(':').next().unwrap_or(s).to_owned();
    object == name
        || (index(object) == index(name) && !(object.contains(':') && name.contains(':')))
}

/// The drives as one table: a row per object bring-up judged, a column per
/// node, the value found (what bring-up did with it on hover); a
/// work-around is marked ⚠ and listed below.
fn drives_table(h: &mut String, drives: &Value) {
    let Some(list) = drives.as_array().filter(|l| !l.is_empty()) else {
        return;
    };
    let mut objects: Vec<String> = Vec::new();
    for d in list {
        for o in d["bringup"]["objects"].as_array().into_iter().flatten() {
            if let Some(name) = o["object"].as_str()
                && !objects.iter().any(|x| x == name)
            {
                objects.push(name.to_owned());
            }
        }
    }
    h.push_str("<div class=\"wide\"><table><tr><th>object</th>");
    for d in list {
        let _ = write!(h, "<th>node {}</th>", cell(&d["node"]));
    }
    h.push_str("</tr>\n");
    for (label, key) in [("name", "name"), ("profile", "profile"), ("mode", "mode")] {
        let _ = write!(h, "<tr><th>{label}</th>");
        for d in list {
            let v = if d[key].is_null() {
                &d["bringup"][key]
            } else {
                &d[key]
            };
            let _ = write!(h, "<td>{}</td>", esc(&cell(v)));
        }
        h.push_str("</tr>\n");
    }
    for name in &objects {
        let _ = write!(h, "<tr><th>{}</th>", esc(name));
        for d in list {
            let o = d["bringup"]["objects"]
                .as_array()
                .and_then(|os| os.iter().find(|o| o["object"].as_str() == Some(name)));
            let worked_around = d["bringup"]["workarounds"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_str)
                .any(|w| workaround_names(w, name));
            match o {
                Some(o) => {
                    let _ = write!(
                        h,
                        "<td title=\"{}\"{}>{}{}</td>",
                        esc(o["handling"].as_str().unwrap_or("")),
                        if worked_around { " class=\"warn\"" } else { "" },
                        if worked_around { "⚠ " } else { "" },
                        esc(&cell(&o["found"]))
                    );
                }
                None => h.push_str("<td>—</td>"),
            }
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table></div>\n");
    let mut notes = String::new();
    for d in list {
        for w in d["bringup"]["workarounds"].as_array().into_iter().flatten() {
            let _ = writeln!(
                notes,
                "<li>node {}: {}</li>",
                cell(&d["node"]),
                esc(&cell(w))
            );
        }
    }
    if !notes.is_empty() {
        let _ = writeln!(h, "<p>Work-arounds (⚠):</p><ul>\n{notes}</ul>");
    }
    // The init lists (`[[drives]] sdo`) and --store, with the drives' answers.
    let mut init = String::new();
    for d in list {
        for w in d["bringup"]["init_list"].as_array().into_iter().flatten() {
            let _ = writeln!(
                init,
                "<li>node {}: {} {} {} = {}: {}</li>",
                cell(&d["node"]),
                esc(&cell(&w["field"])),
                esc(&cell(&w["object"])),
                esc(&cell(&w["name"])),
                esc(&cell(&w["value"])),
                esc(&cell(&w["answer"]))
            );
        }
        if let Some(s) = d["bringup"]["stored"].as_str() {
            let _ = writeln!(
                init,
                "<li>node {}: --store: {}</li>",
                cell(&d["node"]),
                esc(s)
            );
        }
    }
    if !init.is_empty() {
        let _ = writeln!(h, "<p>Init lists written at bring-up:</p><ul>\n{init}</ul>");
    }
}

/// The page for `summary` with `figures` (caption, SVG text): a document
/// read top to bottom. The verdict and the phase timeline; the paper's
/// results, each with its figure beside its numbers (homing with Fig. 6 and
/// 7, calibration per drive, verification, identification, the tracking
/// comparison with Fig. 8 and 9); the bus with Fig. 10; the drives as one
/// table; the run's facts; the raw summary collapsed.
pub fn page(summary: &Value, figures: &[(&str, &str)]) -> String {
    let mut h = String::with_capacity(64 * 1024);
    h.push_str(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>Moving Slide gateway report</title>\n<style>\
         body{font-family:sans-serif;max-width:1360px;margin:1.5em auto;padding:0 1em;color:#222;line-height:1.4}\
         h2{border-bottom:1px solid #ddd;padding-bottom:0.2em;margin-top:1.6em}\
         table{border-collapse:collapse;margin:0.5em 0 1em}\
         td,th{border:1px solid #ccc;padding:2px 8px;text-align:left;vertical-align:top;font-size:90%}\
         th{background:#f3f3f3;font-weight:600}\
         table.num td{text-align:right;font-variant-numeric:tabular-nums}table.num td.t{text-align:left}\
         .ok{color:#1a7f37}.bad{color:#b3261e}.warn{background:#fff4ce}\
         .verdict{font-size:120%}\
         .timeline{display:flex;height:20px;margin:0.3em 0;border:1px solid #ccc;font-size:80%;color:#fff;line-height:20px;overflow:hidden}\
         .timeline span{padding-left:4px;white-space:nowrap;overflow:hidden}\
         .key{display:inline-block;width:10px;height:10px;margin-right:6px}\
         .wide{overflow-x:auto}\
         .figs{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start;flex:1 1 640px;min-width:0}\
         .pair{display:flex;flex-wrap:wrap;gap:1.5em;align-items:flex-start}\
         .pair>div:first-child{flex:0 1 auto;min-width:0}\
         figure{margin:0.5em 0;flex:1 1 560px;min-width:0}\
         figure svg{max-width:100%;height:auto}\
         figcaption{font-size:90%;color:#555}\
         details{margin:0.5em 0 1em}\
         </style></head><body>\n",
    );
    h.push_str("<h1>Moving Slide gateway report</h1>\n");
    if verdict(&mut h, summary) {
        h.push_str("<div>\n");
        glance(&mut h, summary);
        h.push_str("</div></div>\n");
    } else {
        glance(&mut h, summary);
    }
    let _ = writeln!(
        h,
        "<p>gateway {} · numbers against the truth come from the simulator's truth log, \
         read only for this evaluation; those marked estimate come from the gateway's \
         own measurements.</p>",
        esc(env!("CARGO_PKG_VERSION"))
    );

    let homing = &summary["homing"];
    if homing["run"] != Value::Bool(false) && !homing.is_null() {
        h.push_str("<h2 id=\"homing\">Homing (paper §2)</h2>\n<div class=\"pair\"><div>\n");
        facts(
            &mut h,
            homing,
            &[
                ("succeeded", "success", 0),
                ("time [s]", "time_s", 2),
                ("latched by the touch probe", "latched_by_probe", 0),
                ("home position [counts]", "home_counts", 0),
                (
                    "integrator growth while holding [N·m]",
                    "integrator_growth",
                    4,
                ),
            ],
        );
        h.push_str("</div>\n");
        figures_of(&mut h, figures, &["Fig. 6", "Fig. 7"]);
        h.push_str("</div>\n");
    }
    let cal = &summary["calibration"];
    if cal["run"] != Value::Bool(false) && !cal.is_null() {
        h.push_str("<h2 id=\"calibration\">Calibration on the index pulses (paper §3)</h2>\n");
        per_drive(
            &mut h,
            cal,
            &[
                ("origin error [counts]", "origin_error_counts", 1.0, 2),
                ("reference error [counts]", "reference_error_counts", 1.0, 2),
                ("origin error [µm]", "origin_error_um", 1.0, 2),
                ("reference error [µm]", "reference_error_um", 1.0, 2),
                ("reference length [mm]", "reference_length_m", 1000.0, 3),
                ("offset [counts]", "offset_counts", 1.0, 1),
            ],
        );
        facts(
            &mut h,
            cal,
            &[
                ("succeeded", "success", 0),
                ("origin error against", "origin_error_basis", 0),
            ],
        );
    }
    let ver = &summary["verification"];
    if ver["run"] != Value::Bool(false) && !ver.is_null() {
        h.push_str("<h2 id=\"verification\">Backward verification (paper §3.1)</h2>\n");
        facts(
            &mut h,
            ver,
            &[
                ("succeeded", "success", 0),
                ("return error [mm]", "return_error_mm", 3),
                ("return error φ [mrad]", "return_error_phi_mrad", 3),
                (
                    "reconstructed start pose [m, m, rad]",
                    "reconstructed_start",
                    4,
                ),
                ("true start pose [m, m, rad]", "true_start", 4),
                ("start pose error [mm]", "start_pose_error_mm", 3),
                (
                    "start pose error, absolute DK [mm]",
                    "start_pose_error_absolute_dk_mm",
                    3,
                ),
                (
                    "inconsistency of the four legs [counts]",
                    "inconsistency_counts",
                    1,
                ),
                (
                    "largest tracking error of the replay [counts]",
                    "max_tracking_error_counts",
                    0,
                ),
                ("largest DK residual RMS [m]", "dk_max_residual_rms_m", 4),
                ("replay from SYNC", "replay_start_cycle", 0),
                ("done at SYNC", "done_cycle", 0),
            ],
        );
    }
    let id = &summary["identification"];
    if id["run"] == Value::Bool(true) {
        h.push_str("<h2 id=\"identification\">Geometric identification</h2>\n");
        facts(
            &mut h,
            id,
            &[
                ("succeeded", "success", 0),
                ("records", "records", 0),
                ("parameters", "parameters", 0),
                ("rank", "rank", 0),
                ("not observable (directions)", "unobservable_directions", 0),
                ("condition number", "condition_number", 1),
                ("residual RMS [µm]", "residual_rms_um", 3),
                ("nominal residual RMS [µm]", "nominal_residual_rms_um", 3),
                (
                    "anchor error RMS against the truth [µm]",
                    "anchor_error_rms_um",
                    2,
                ),
                ("anchor σ RMS [µm]", "anchor_sigma_rms_um", 2),
                ("leg length offsets [µm]", "length_offsets_um", 2),
                (
                    "workspace pose error RMS [mm]",
                    "workspace_pose_error_rms_mm",
                    3,
                ),
                (
                    "nominal workspace pose error RMS [mm]",
                    "nominal_workspace_pose_error_rms_mm",
                    3,
                ),
                ("start pose error [mm]", "start_pose_error_mm", 3),
                ("written to", "geometry_file", 0),
                ("error", "error", 0),
            ],
        );
        let o = &id["online"];
        if o.is_object() {
            h.push_str("<p>On line, from the run's own motion (records of this run and of earlier runs; rejected by the consistency test):</p>\n");
            facts(
                &mut h,
                o,
                &[
                    ("records of this run", "records_this_run", 0),
                    ("records of earlier runs", "records_earlier_runs", 0),
                    ("records used", "records_used", 0),
                    ("rejected", "rejected", 0),
                    (
                        "anchor move from the previous estimate [mm]",
                        "change_from_previous_mm",
                        3,
                    ),
                    ("held", "held", 0),
                    ("persisted to", "persisted", 0),
                ],
            );
            let mut t = String::from(
                "<table><tr><th>records</th><th>anchors from the final estimate, RMS [mm]</th><th>residual RMS [µm]</th></tr>\n",
            );
            for p in o["convergence"].as_array().into_iter().flatten() {
                let _ = writeln!(
                    t,
                    "<tr><td>{}</td><td>{:.4}</td><td>{:.2}</td></tr>",
                    cell(&p["records"]),
                    p["anchor_change_rms_mm"].as_f64().unwrap_or(f64::NAN),
                    p["residual_rms_um"].as_f64().unwrap_or(f64::NAN)
                );
            }
            t.push_str("</table>\n");
            h.push_str(&t);
        }
    }
    if summary["tracking"].get("rows").is_some() {
        h.push_str(
            "<h2 id=\"tracking\">Tracking: centralised MPC against projected decentralised PI (paper §4)</h2>\n",
        );
        rows_table(&mut h, summary);
        figures_of(&mut h, figures, &["Fig. 8", "Fig. 9"]);
    }
    h.push_str("<h2 id=\"bus\">Bus</h2>\n<div class=\"pair\"><div>\n");
    let bus = &summary["bus_load"];
    facts(
        &mut h,
        &serde_json::json!({
            "budget": bus["configured"]["worst_case_percent"],
            "unstuffed": bus["configured"]["unstuffed_percent"],
            "frames_per_sync": bus["configured"]["frames_per_sync"],
            "mean": bus["measured"]["mean_percent"],
            "peak": bus["measured"]["peak_percent"],
            "frames": bus["measured"]["frames"],
            "kbit": bus["bitrate_bps"].as_f64().map(|b| b / 1000.0),
        }),
        &[
            ("bit rate [kbit/s]", "kbit", 0),
            ("configured, worst case [%]", "budget", 1),
            ("configured, without stuff bits [%]", "unstuffed", 1),
            ("frames per SYNC (event PDOs apart)", "frames_per_sync", 0),
            ("measured mean [%]", "mean", 1),
            ("measured peak 100 ms window [%]", "peak", 1),
            ("frames", "frames", 0),
        ],
    );
    h.push_str("</div>\n");
    figures_of(&mut h, figures, &["Fig. 10"]);
    h.push_str("</div>\n");
    h.push_str("<h2 id=\"drives\">Drives</h2>\n");
    drives_table(&mut h, &summary["drives"]);
    h.push_str("<h2 id=\"run\">Run</h2>\n");
    facts(
        &mut h,
        &summary["run"],
        &[
            ("world", "world", 0),
            ("SYNCs", "cycles", 0),
            ("SYNC period [s]", "cycle_period_s", 3),
            ("simulated time [s]", "simulated_time_s", 2),
            ("wall time [s]", "wall_time_s", 2),
            ("frames sent", "frames_sent", 0),
            ("frames received", "frames_received", 0),
            ("truth log", "truth_error", 0),
        ],
    );
    facts(
        &mut h,
        &summary["safety"],
        &[("fault", "fault", 0), ("limit hit", "limit_hit", 0)],
    );
    h.push_str("<details><summary>The whole summary.json</summary>\n");
    if let Value::Object(map) = summary {
        for (section, v) in map {
            match v {
                Value::Object(_) => {
                    let _ = writeln!(h, "<h3>{}</h3>", esc(section));
                    table(&mut h, v);
                }
                Value::Array(items) if items.iter().all(|i| matches!(i, Value::Object(_))) => {
                    let _ = writeln!(h, "<h3>{}</h3>", esc(section));
                    for i in items {
                        table(&mut h, i);
                    }
                }
                _ => {}
            }
        }
    }
    h.push_str("</details>\n</body></html>\n");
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
    #[test]
    fn a_work_around_marks_its_own_row_only() {
        let w = "0x1400:5: RPDO event timer absent; the heartbeat watches the master";
        assert!(super::workaround_names(w, "0x1400:5"));
        assert!(!super::workaround_names(w, "0x1400:1"));
        assert!(super::workaround_names(w, "0x1400"));
        assert!(super::workaround_names(
            "0x607C: absent, written nowhere",
            "0x607C:0"
        ));
        assert!(!super::workaround_names("0x607C: absent", "0x6072:0"));
        assert!(!super::workaround_names("no colon here", "0x6072:0"));
    }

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
            "drives": [{"node": 1, "bringup": {"workarounds": ["0x607C: absent"]}}, {"node": 2,
                "bringup": {"init_list": [{"field": "drives[0].sdo[0]", "object": "0x60d0:1",
                "name": "Touch probe source", "value": "1", "answer": "written"}]}}],
        });
        let svg = "<?xml version=\"1.0\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\"><text>x</text></svg>";
        let p = page(&s, &[("Fig. 6 <homing>", svg)]);
        assert!(p.starts_with("<!DOCTYPE html>"));
        assert!(p.contains("drive 2: &lt;lost&gt; &amp; gone"));
        assert!(
            p.contains(
                "<li>node 2: drives[0].sdo[0] 0x60d0:1 Touch probe source = 1: written</li>"
            ),
            "{p}"
        );
        assert!(p.contains("Fig. 6 &lt;homing&gt;"));
        assert!(p.contains("<svg xmlns"));
        assert!(!p.contains("<?xml"));
        assert!(p.contains("3.01235"), "{p}");
        assert!(p.contains("1, 2, 3, 4"));
        assert!(p.contains("<h3>tracking</h3>"), "in the raw summary");
        assert!(p.contains("<h2 id=\"drives\">Drives</h2>"));
        assert!(p.contains("0x607C: absent"));
        assert!(p.contains("FAILED"));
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
