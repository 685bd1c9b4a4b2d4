//! Aggregation of many runs (the homing campaign): success, limit hits,
//! faults, origin errors against the calibration data's error, the RMS of
//! the return error, the largest start-pose error, and Fig. 6 with the
//! reconstructed homing paths of several start poses.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde_json::json;

use super::Summary;
use super::svg::{COLOURS, Series};

/// Aggregate the `summary.json` of each directory in `runs`; write
/// `campaign.json` and `fig6_homing_xy.svg` (up to `paths` runs) into `out`.
pub fn aggregate(runs: &[PathBuf], out: &Path, paths: usize) -> anyhow::Result<serde_json::Value> {
    let mut n = 0usize;
    let (mut ok, mut homed, mut limit_hits, mut faults, mut origin_ok) =
        (0usize, 0usize, 0usize, 0usize, 0usize);
    let (mut ret_sq, mut ret_n, mut ret_max) = (0.0, 0usize, 0.0f64);
    let (mut start_max, mut start_sq, mut start_within) = (0.0f64, 0.0, 0usize);
    let (mut abs_max, mut origin_excess_max) = (0.0f64, f64::NEG_INFINITY);
    let (mut id_max, mut id_sq, mut id_n, mut id_within) = (0.0f64, 0.0, 0usize, 0usize);
    let mut homing_times = Vec::new();
    let mut growth = Vec::new();
    let mut failures = Vec::new();
    let mut series = Vec::new();
    for dir in runs {
        let f = dir.join("summary.json");
        let Ok(text) = std::fs::read_to_string(&f) else {
            failures.push(json!({"run": dir.display().to_string(), "failure": "no summary.json"}));
            n += 1;
            faults += 1;
            continue;
        };
        n += 1;
        let s: Summary = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a summary.json", f.display()))?;
        if s.success {
            ok += 1;
        } else {
            faults += 1;
            failures.push(json!({"run": dir.display().to_string(), "failure": s.failure, "phase": s.failed_phase}));
        }
        if let Some(h) = s.homing.done() {
            homed += usize::from(h.success);
            homing_times.push(h.time_s);
            growth.push(h.integrator_growth);
        }
        if s.safety.limit_hit == Some(true) {
            limit_hits += 1;
        }
        if let Some(c) = s.calibration.done()
            && let (Some(o), Some(r)) = (&c.origin_error_counts, c.reference_error_counts)
        {
            let mut all = o.len() == r.len();
            for (o, r) in o.iter().zip(r) {
                let excess = o.abs() - r.abs();
                origin_excess_max = origin_excess_max.max(excess);
                all &= excess <= 1.0;
            }
            if all {
                origin_ok += 1;
            }
        }
        let v = s.verification.done();
        if let Some(e) = v.and_then(|v| v.return_error_mm) {
            ret_sq += e * e;
            ret_n += 1;
            ret_max = ret_max.max(e);
        }
        if let Some(e) = v.and_then(|v| v.start_pose_error_mm) {
            start_max = start_max.max(e);
            start_sq += e * e;
            if e <= 0.5 {
                start_within += 1;
            }
        }
        if let Some(e) = v.and_then(|v| v.start_pose_error_absolute_dk_mm) {
            abs_max = abs_max.max(e);
        }
        // Runs with --identify: the start pose over the identified geometry.
        if let Some(e) = s.identification["start_pose_error_mm"].as_f64() {
            id_max = id_max.max(e);
            id_sq += e * e;
            id_n += 1;
            if e <= 0.5 {
                id_within += 1;
            }
        }
        if series.len() < paths
            && let Ok(csv) = std::fs::read_to_string(dir.join("homing_path.csv"))
        {
            let pts: Vec<(f64, f64)> = csv
                .lines()
                .skip(1)
                .filter_map(|l| {
                    let mut it = l.split(',').skip(1);
                    let x = it.next()?.parse::<f64>().ok()?;
                    let y = it.next()?.parse::<f64>().ok()?;
                    Some((x * 1e3, y * 1e3))
                })
                .collect();
            let label = dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            series.push(Series {
                label,
                points: pts,
                colour: COLOURS[series.len() % COLOURS.len()],
            });
        }
    }
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let summary = json!({
        "runs": n,
        "success": ok,
        "homing_success": homed,
        "limit_hits": limit_hits,
        "faults": faults,
        "origin_within_reference_plus_1_count": origin_ok,
        "origin_excess_over_reference_max_counts": if origin_excess_max.is_finite() { Some(origin_excess_max) } else { None },
        "return_error_rms_mm": if ret_n > 0 { Some((ret_sq / ret_n as f64).sqrt()) } else { None },
        "return_error_max_mm": ret_max,
        "start_pose_error_max_mm": start_max,
        "start_pose_error_rms_mm": if ret_n > 0 { Some((start_sq / ret_n as f64).sqrt()) } else { None },
        "start_pose_within_0_5_mm": start_within,
        "start_pose_error_absolute_dk_max_mm": abs_max,
        "identified_runs": id_n,
        "identified_start_pose_error_max_mm": (id_n > 0).then_some(id_max),
        "identified_start_pose_error_rms_mm": (id_n > 0).then(|| (id_sq / id_n as f64).sqrt()),
        "identified_start_pose_within_0_5_mm": id_within,
        "homing_time_mean_s": mean(&homing_times),
        "integrator_growth_mean_nm": mean(&growth),
        "failures": failures,
    });
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    std::fs::write(
        out.join("campaign.json"),
        serde_json::to_string_pretty(&summary)?,
    )
    .with_context(|| format!("{}: cannot write campaign.json", out.display()))?;
    std::fs::write(
        out.join("fig6_homing_xy.svg"),
        super::homing_xy_svg(&[series]),
    )
    .with_context(|| format!("{}: cannot write fig6_homing_xy.svg", out.display()))?;
    let mut table = String::new();
    let _ = writeln!(table, "{}", serde_json::to_string_pretty(&summary)?);
    Ok(summary)
}
