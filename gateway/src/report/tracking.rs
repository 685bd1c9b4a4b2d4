//! The tracking part of the report (paper Fig. 8): per controller row the
//! metrics in `summary.json` (`tracking.mpc`, `tracking.mpc_fast`,
//! `tracking.pi_projected`, `tracking.pi_raw`, `tracking.pi_projected_ts20`,
//! and any other row run), `tracking.csv` (every cycle of the tracking
//! stage) and the figures `fig8a_path_xy.svg` (desired and actual XY),
//! `fig8b_torques.svg` (drive torques over time) and
//! `fig8c_tracking_error.svg` (position and contour error at every SYNC).
//!
//! Basis (`error_basis` in each row): every SYNC of the run, not only the
//! control instants — the true pose from the truth log at each SYNC against
//! the path evaluated at that SYNC's time from the run's start (position
//! error |(x, y) − (x, y)_ref(t)|, φ error), and the contour error, the
//! distance from the true (x, y) to the path's curve
//! ([`control::Path::contour_distance_m`]), which a lag along the path does
//! not count. Energy ∫Σu²dt, peak torque and the antagonism share are over
//! the torques sent at every SYNC once the row's own first move is out (a
//! row with Ts > SYNC holds its move; over its first period the settle's
//! torque is still held, which belongs to the hold, not to the row).
//!
//! Guarantees: the true numbers come from the truth log only — time-aligned
//! to the gateway's cycles by the lag (−3..=3 cycles) at which the
//! calibrated leg lengths follow the true ones most steadily — never from
//! the estimate; the estimate-based numbers (what the controller sees, on
//! the same per-SYNC basis) are reported beside them under `estimate`. The
//! antagonism share of the true numbers uses the true redistribution matrix
//! at the true pose when the truth's metadata carries the true parameters,
//! else the model's at the estimate (said in the field `antagonism_basis`).
//! Oscillation at rest (`rest_ripple_um`, `rest_torque_ripple_nm`): over
//! the second half of every rest of the path of at least 0.1 s (the
//! reference at rest), the RMS deviation of the (true) position and of the
//! torques from their means over that half — a sustained oscillation shows
//! there, a settled loop does not (`gateway tune` rejects candidates on it).
//!
//! Does not do: judge the acceptance bounds (the system test and the note do).

use std::collections::HashMap;
use std::fmt::Write as _;

use control::metrics::{TrackingMetrics, TrackingSample, null_space_part, percentile};
use nalgebra::{Vector3, Vector4};
use serde_json::{Value, json};

use super::svg::{COLOURS, Panel, Series};
use super::truth::Truth;
use crate::config::Law;
use crate::sequence::DRIVES;
use crate::sequence::Row;
use crate::sequence::calibration::CalibrationResult;
use crate::sequence::tracking::TrackingRun;

/// The text of every row's `error_basis`.
pub const ERROR_BASIS: &str = "every SYNC of the run: the truth log's pose against the path at that SYNC's time (position), and against the path's curve (contour)";

/// The tracking report's pieces.
#[derive(Debug)]
pub struct TrackingReport {
    /// `summary.json`'s `tracking` object.
    pub summary: Value,
    /// `tracking.csv`.
    pub csv: String,
    /// (file name, SVG text) of the figures.
    pub figures: Vec<(&'static str, String)>,
}

/// The lag L (truth row = gateway cycle + L) at which the calibrated leg
/// lengths of `rows` follow the truth's most steadily; `None` with fewer than
/// 100 comparable rows.
pub fn truth_lag(rows: &[Row], cal: &CalibrationResult, truth_legs: &[[f64; 4]]) -> Option<i64> {
    let mut best: Option<(f64, i64)> = None;
    for lag in -3i64..=3 {
        let mut sum = [0.0; DRIVES];
        let mut sq = [0.0; DRIVES];
        let mut n = 0.0;
        for r in rows {
            let k = r.cycle as i64 + lag;
            let Some(l) = usize::try_from(k).ok().and_then(|k| truth_legs.get(k)) else {
                continue;
            };
            for i in 0..DRIVES {
                let e = cal.length_m(i, f64::from(r.inputs.drives[i].position_counts)) - l[i];
                sum[i] += e;
                sq[i] += e * e;
            }
            n += 1.0;
        }
        if n < 100.0 {
            continue;
        }
        let var: f64 = (0..DRIVES).map(|i| sq[i] / n - (sum[i] / n).powi(2)).sum();
        if best.is_none_or(|(v, _)| var < v) {
            best = Some((var, lag));
        }
    }
    best.map(|(_, l)| l)
}

/// A JSON number, or null when not finite.
fn num(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

fn metrics_json(m: &TrackingMetrics) -> Value {
    json!({
        "rms_error_mm": num(m.rms_error_mm),
        "max_error_mm": num(m.max_error_mm),
        "contour_rms_error_mm": num(m.contour_rms_error_mm),
        "contour_max_error_mm": num(m.contour_max_error_mm),
        "phi_rms_error_mrad": num(m.rms_phi_error_mrad),
        "antagonism_share": num(m.antagonism_share),
    })
}

/// Oscillation at rest of per-SYNC samples: (position ripple µm, torque
/// ripple N·m), the RMS deviations from their means over the second half of
/// every rest of the reference of at least `min_len` SYNCs; `None` if the
/// path has no such rest.
pub fn rest_ripple(
    samples: &[TrackingSample],
    at_rest: &[bool],
    min_len: usize,
) -> Option<(f64, f64)> {
    let mut windows = Vec::new();
    let mut k = 0;
    while k < samples.len() {
        if !at_rest.get(k).copied().unwrap_or(false) {
            k += 1;
            continue;
        }
        let from = k;
        while k < samples.len() && at_rest.get(k).copied().unwrap_or(false) {
            k += 1;
        }
        if k - from >= min_len {
            windows.push((from + (k - from) / 2, k));
        }
    }
    if windows.is_empty() {
        return None;
    }
    let (mut sp, mut su, mut n) = (0.0, 0.0, 0.0);
    for (a, b) in windows {
        let w = &samples[a..b];
        let m = w.len() as f64;
        let mean_q = w.iter().map(|s| s.actual).sum::<Vector3<f64>>() / m;
        let mean_u = w.iter().map(|s| s.torque_nm).sum::<Vector4<f64>>() / m;
        for s in w {
            sp += (s.actual - mean_q).xy().norm_squared();
            su += (s.torque_nm - mean_u).norm_squared() / DRIVES as f64;
            n += 1.0;
        }
    }
    Some(((sp / n).sqrt() * 1e6, (su / n).sqrt()))
}

/// The samples of every SYNC of `run`: against the estimate (antagonism
/// with the model's A at the estimate), and against the truth when
/// `true_pose` knows every SYNC of the run (antagonism with the true A at
/// the true pose when `true_mech` is given, else the model's). Each carries
/// its contour error; time from the run's start.
pub fn per_sync_samples(
    run: &TrackingRun,
    true_pose: &dyn Fn(u64) -> Option<Vector3<f64>>,
    true_mech: Option<&robot::Mechanism>,
    model: &robot::Mechanism,
) -> (Vec<TrackingSample>, Option<Vec<TrackingSample>>) {
    let dt = run.sync_period.as_secs_f64();
    let t0 = run.start_cycle;
    let contour = |q: &Vector3<f64>| Some(run.path.contour_distance_m([q.x, q.y]));
    let believed: Vec<TrackingSample> = run
        .syncs
        .iter()
        .map(|s| TrackingSample {
            t_s: s.cycle.saturating_sub(t0) as f64 * dt,
            reference: s.reference.q,
            actual: s.estimate,
            torque_nm: s.torque_nm,
            null_space_nm: null_space_part(&model.redistribution_matrix(&s.estimate), &s.torque_nm),
            integrator_nm: None,
            contour_m: contour(&s.estimate),
        })
        .collect();
    let truth: Option<Vec<TrackingSample>> = run
        .syncs
        .iter()
        .zip(&believed)
        .map(|(s, b)| {
            let q = true_pose(s.cycle)?;
            let null = match true_mech {
                Some(m) => null_space_part(&m.redistribution_matrix(&q), &s.torque_nm),
                None => b.null_space_nm,
            };
            Some(TrackingSample {
                actual: q,
                null_space_nm: null,
                contour_m: contour(&q),
                ..*b
            })
        })
        .collect::<Option<Vec<_>>>()
        .filter(|v| !v.is_empty());
    (believed, truth)
}

/// Builds the tracking report of `runs`.
pub fn report(
    runs: &[TrackingRun],
    rows: &[Row],
    truth: Option<&Truth>,
    cal: Option<&CalibrationResult>,
    model: &robot::Mechanism,
    model_source: &str,
) -> TrackingReport {
    let tracking_rows: Vec<&Row> = rows
        .iter()
        .filter(|r| r.outputs.tracking.is_some())
        .collect();
    let lag = match (truth, cal) {
        (Some(t), Some(c)) => {
            let owned: Vec<Row> = tracking_rows.iter().map(|r| **r).collect();
            truth_lag(&owned, c, &t.legs)
        }
        _ => None,
    };
    let true_mech = truth
        .and_then(|t| t.robot.clone())
        .and_then(|p| robot::Mechanism::new(p).ok());
    let true_pose = |cycle: u64| -> Option<Vector3<f64>> {
        let t = truth?;
        let k = usize::try_from(cycle as i64 + lag?).ok()?;
        t.pose.get(k).map(|p| Vector3::new(p[0], p[1], p[2]))
    };
    let mut summary = serde_json::Map::new();
    summary.insert("model".into(), json!(model_source));
    summary.insert("truth_lag_cycles".into(), json!(lag));
    summary.insert("error_basis".into(), json!(ERROR_BASIS));
    summary.insert(
        "rows".into(),
        json!(runs.iter().map(|r| r.controller.name()).collect::<Vec<_>>()),
    );
    summary.insert(
        "antagonism_basis".into(),
        json!(if true_mech.is_some() {
            "true redistribution matrix at the true pose (truth metadata)"
        } else {
            "model redistribution matrix at the estimate"
        }),
    );
    let mut xy = Vec::new();
    let mut torque_panels = Vec::new();
    let mut error_series = Vec::new();
    let mut contour_series = Vec::new();
    for (n, run) in runs.iter().enumerate() {
        let name = run.controller.name();
        let dt = run.sync_period.as_secs_f64();
        let (believed, true_samples) = per_sync_samples(run, &true_pose, true_mech.as_ref(), model);
        let own: Vec<bool> = run.syncs.iter().map(|s| s.own_move).collect();
        let bm = TrackingMetrics::from_samples(&believed, run.sync_period);
        let tm = true_samples
            .as_ref()
            .map(|s| TrackingMetrics::from_samples(s, run.sync_period));
        // The torque figures over the row's own moves.
        let owned = |v: &[TrackingSample]| -> Vec<TrackingSample> {
            v.iter()
                .zip(&own)
                .filter(|(_, o)| **o)
                .map(|(s, _)| *s)
                .collect()
        };
        let bu = TrackingMetrics::from_samples(&owned(&believed), run.sync_period);
        let tu = true_samples
            .as_ref()
            .map(|s| TrackingMetrics::from_samples(&owned(s), run.sync_period));
        // Integrators, at the control instants.
        let periods: Vec<TrackingSample> = run
            .periods
            .iter()
            .map(|p| TrackingSample {
                t_s: p.sample as f64 * run.ts.as_secs_f64(),
                reference: p.reference,
                actual: p.estimate,
                torque_nm: p.torque_nm,
                null_space_nm: p.null_space_nm,
                integrator_nm: p.integrator_nm,
                contour_m: None,
            })
            .collect();
        let pm = TrackingMetrics::from_samples(&periods, run.ts);
        let at_rest: Vec<bool> = run
            .syncs
            .iter()
            .map(|s| s.reference.speed_m_per_s == 0.0)
            .collect();
        let min_rest = (0.1 / dt).ceil() as usize;
        let ripple = rest_ripple(
            true_samples.as_deref().unwrap_or(&believed),
            &at_rest,
            min_rest,
        );
        let mut solve: Vec<f64> = run.periods.iter().map(|p| p.solve_time_us).collect();
        let p50 = percentile(&mut solve, 50.0);
        let p99 = percentile(&mut solve, 99.0);
        // percentile sorted `solve`.
        let max = solve.last().copied();
        let mut statuses: HashMap<&'static str, usize> = HashMap::new();
        for p in &run.periods {
            if let Some(s) = p.status {
                let k = match s {
                    control::SolveStatus::Solved => "solved",
                    control::SolveStatus::Limited => "limited",
                    control::SolveStatus::IterationLimit => "iteration_limit",
                    control::SolveStatus::Failed => "failed",
                };
                *statuses.entry(k).or_default() += 1;
            }
        }
        let row = &run.row;
        let t = |f: fn(&TrackingMetrics) -> f64| tm.as_ref().map(|m| num(f(m)));
        summary.insert(
            name.into(),
            json!({
                "law": match run.law { Law::Mpc => "mpc", Law::PiProjected => "pi_projected", Law::PiRaw => "pi_raw" },
                "ts_s": run.ts.as_secs_f64(),
                "horizon": row.horizon,
                "kp_nm_per_m": row.kp_nm_per_m,
                "ki_nm_per_m_s": row.ki_nm_per_m_s,
                "kd_nm_s_per_m": row.kd_nm_s_per_m,
                "feedforward": match row.feedforward { crate::config::FeedforwardSetting::None => "none", crate::config::FeedforwardSetting::Model => "model" },
                "error_basis": if tm.is_some() { ERROR_BASIS } else { "estimate only (no truth log): every SYNC of the run" },
                "rms_error_mm": t(|m| m.rms_error_mm),
                "max_error_mm": t(|m| m.max_error_mm),
                "contour_rms_error_mm": t(|m| m.contour_rms_error_mm),
                "contour_max_error_mm": t(|m| m.contour_max_error_mm),
                "phi_rms_error_mrad": t(|m| m.rms_phi_error_mrad),
                "rms_phi_error_mrad": t(|m| m.rms_phi_error_mrad),
                "energy_nm2s": bu.energy_nm2s,
                "antagonism_share": tu.as_ref().map_or(bu.antagonism_share, |m| m.antagonism_share),
                "peak_torque_nm": bu.peak_torque_nm,
                "rest_ripple_um": ripple.map(|r| num(r.0)),
                "rest_torque_ripple_nm": ripple.map(|r| num(r.1)),
                "aborted": run.aborted,
                "fallback_cycles": run.fallback_cycles,
                "solve_time_us_p50": p50,
                "solve_time_us_p99": p99,
                "solve_time_us_max": max,
                "estimate": metrics_json(&bm),
                "integrator_peak_nm": pm.integrator_peak_nm,
                "integrator_growth_nm": pm.integrator_growth_nm,
                "periods": run.periods.len(),
                "syncs": run.syncs.len(),
                "start_cycle": run.start_cycle,
                "end_cycle": run.end_cycle,
                "mpc_status": if statuses.is_empty() { Value::Null } else { json!(statuses) },
            }),
        );
        // Figures.
        if n == 0 {
            xy.push(Series {
                label: "desired".into(),
                points: run
                    .path
                    .samples()
                    .iter()
                    .map(|p| (p.q.x * 1e3, p.q.y * 1e3))
                    .collect(),
                colour: "#000000",
            });
        }
        let colour = COLOURS[n % COLOURS.len()];
        let shown = true_samples.as_deref().unwrap_or(&believed);
        let basis = if true_samples.is_some() {
            "true"
        } else {
            "estimate"
        };
        xy.push(Series {
            label: format!("{name} ({basis})"),
            points: shown
                .iter()
                .map(|s| (s.actual.x * 1e3, s.actual.y * 1e3))
                .collect(),
            colour,
        });
        torque_panels.push(Panel {
            title: format!("{name}: drive torques sent at every SYNC"),
            x_label: "t [s]".into(),
            y_label: "torque [N·m]".into(),
            series: (0..DRIVES)
                .map(|i| Series {
                    label: format!("drive {}", i + 1),
                    points: believed.iter().map(|s| (s.t_s, s.torque_nm[i])).collect(),
                    colour: COLOURS[i],
                })
                .collect(),
            equal_axes: false,
            bands: Vec::new(),
        });
        let err = |s: &TrackingSample| {
            (s.actual.x - s.reference.x).hypot(s.actual.y - s.reference.y) * 1e3
        };
        error_series.push(Series {
            label: format!("{name} ({basis})"),
            points: shown.iter().map(|s| (s.t_s, err(s))).collect(),
            colour,
        });
        contour_series.push(Series {
            label: format!("{name} ({basis})"),
            points: shown
                .iter()
                .map(|s| (s.t_s, s.contour_m.unwrap_or(f64::NAN) * 1e3))
                .collect(),
            colour,
        });
    }
    let mut figures = Vec::new();
    if !runs.is_empty() {
        figures.push((
            "fig8a_path_xy.svg",
            super::svg::figure(
                "Fig. 8a — the path: desired and actual XY per controller row (every SYNC)",
                &[Panel {
                    title: "XY".into(),
                    x_label: "x [mm]".into(),
                    y_label: "y [mm]".into(),
                    series: xy,
                    equal_axes: true,
                    bands: Vec::new(),
                }],
                820.0,
                700.0,
            ),
        ));
        figures.push((
            "fig8b_torques.svg",
            super::svg::figure(
                "Fig. 8b — drive torques over time per controller row",
                &torque_panels,
                1000.0,
                260.0,
            ),
        ));
        figures.push((
            "fig8c_tracking_error.svg",
            super::svg::figure(
                "Fig. 8c — tracking errors at every SYNC (2 ms) of the truth log",
                &[
                    Panel {
                        title: "position error |(x, y) − (x, y)_ref(t)|".into(),
                        x_label: "t [s]".into(),
                        y_label: "error [mm]".into(),
                        series: error_series,
                        equal_axes: false,
                        bands: Vec::new(),
                    },
                    Panel {
                        title: "contour error: distance from (x, y) to the path's curve".into(),
                        x_label: "t [s]".into(),
                        y_label: "error [mm]".into(),
                        series: contour_series,
                        equal_axes: false,
                        bands: Vec::new(),
                    },
                ],
                1000.0,
                400.0,
            ),
        ));
    }
    TrackingReport {
        summary: Value::Object(summary),
        csv: csv(&tracking_rows, &true_pose),
        figures,
    }
}

fn csv(rows: &[&Row], true_pose: &dyn Fn(u64) -> Option<Vector3<f64>>) -> String {
    let mut s = String::with_capacity(rows.len() * 220 + 256);
    s.push_str(
        "cycle,phase,controller,sample,computed,ref_x_m,ref_y_m,ref_phi_rad,\
         est_x_m,est_y_m,est_phi_rad,tau1_nm,tau2_nm,tau3_nm,tau4_nm,\
         solve_time_us,fallback,true_x_m,true_y_m,true_phi_rad\n",
    );
    for r in rows {
        let Some(t) = r.outputs.tracking else {
            continue;
        };
        let _ = write!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{}",
            r.cycle,
            r.phase,
            t.controller,
            t.sample,
            u8::from(t.computed),
            t.reference[0],
            t.reference[1],
            t.reference[2],
            t.estimate[0],
            t.estimate[1],
            t.estimate[2]
        );
        for v in r.outputs.torque_nm {
            let _ = write!(s, ",{v:.6}");
        }
        let _ = write!(s, ",{:.1},{}", t.solve_time_us, u8::from(t.fallback));
        match true_pose(r.cycle) {
            Some(q) => {
                let _ = writeln!(s, ",{},{},{}", q.x, q.y, q.z);
            }
            None => s.push_str(",,,\n"),
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::tracking::{Controller, SyncRecord};
    use std::sync::Arc;
    use std::time::Duration;

    /// A hand-made truth on a 50 mm line, a row at Ts = 20 ms (10 SYNCs):
    /// the true pose 1 mm beside the line and lagging along it, and one
    /// 5 mm excursion at a SYNC between two control instants. The metrics
    /// see every SYNC: the excursion is the max, the contour error is the
    /// 1 mm beside the line (the lag along it does not count) except there.
    #[test]
    fn metrics_are_on_every_sync_and_contour_ignores_the_lag() {
        let sync = Duration::from_millis(2);
        let path = control::Path::from_gcode(
            "G21 G90 F3000\nG1 X50 Y0\n",
            &control::ProfileLimits::default(),
            sync,
        )
        .expect("line");
        let cfg = crate::config::Config::load(None).expect("default");
        let model = robot::Mechanism::new(cfg.robot.clone()).expect("model");
        let n = path.samples().len();
        let start = 1000;
        let spike = start + 505; // not a multiple of 10 from the start
        let syncs: Vec<SyncRecord> = path
            .samples()
            .iter()
            .enumerate()
            .map(|(k, r)| SyncRecord {
                cycle: start + k as u64,
                reference: *r,
                estimate: r.q,
                torque_nm: Vector4::new(0.1, -0.1, 0.1, -0.1),
                own_move: true,
            })
            .collect();
        let run = TrackingRun {
            controller: Controller::Mpc,
            law: Law::Mpc,
            start_cycle: start,
            end_cycle: start + n as u64,
            periods: Vec::new(),
            syncs,
            fallback_cycles: 0,
            ts: Duration::from_millis(20),
            sync_period: sync,
            row: cfg.tracking.row("mpc").expect("row").clone(),
            aborted: None,
            path: Arc::new(path.clone()),
        };
        let truth_of = |cycle: u64| -> Option<Vector3<f64>> {
            let k = usize::try_from(cycle.checked_sub(start)?).ok()?;
            let r = path.samples().get(k)?.q;
            let y = if cycle == spike { 0.005 } else { 0.001 };
            Some(Vector3::new(0.9 * r.x + 0.001, y, 0.0))
        };
        let (believed, truth) = per_sync_samples(&run, &truth_of, None, &model);
        let truth = truth.expect("every SYNC known");
        assert_eq!(truth.len(), n);
        assert_eq!(believed.len(), n);
        let m = TrackingMetrics::from_samples(&truth, sync);
        // Expected, by hand: every SYNC.
        let (mut se, mut max, mut sc) = (0.0, 0.0_f64, 0.0);
        for (k, r) in path.samples().iter().enumerate() {
            let y = if start + k as u64 == spike {
                0.005
            } else {
                0.001
            };
            let e = (0.9 * r.q.x + 0.001 - r.q.x).hypot(y);
            se += e * e;
            max = max.max(e);
            sc += y * y;
        }
        let nf = n as f64;
        assert!(
            (m.rms_error_mm - (se / nf).sqrt() * 1e3).abs() < 1e-9,
            "{}",
            m.rms_error_mm
        );
        assert!((m.max_error_mm - max * 1e3).abs() < 1e-9);
        assert!(
            m.max_error_mm > 5.0,
            "the excursion between control instants is seen"
        );
        assert!((m.contour_rms_error_mm - (sc / nf).sqrt() * 1e3).abs() < 1e-9);
        assert!((m.contour_max_error_mm - 5.0).abs() < 1e-9);
        // The lag along the line makes the position error larger than the
        // contour error.
        assert!(m.rms_error_mm > m.contour_rms_error_mm);
        // Against the estimate (on the reference): zero.
        let b = TrackingMetrics::from_samples(&believed, sync);
        assert!(b.rms_error_mm < 1e-12 && b.contour_max_error_mm < 1e-9);
        // A truth that misses a SYNC gives no true numbers.
        let (_, none) = per_sync_samples(
            &run,
            &|c| if c == spike { None } else { truth_of(c) },
            None,
            &model,
        );
        assert!(none.is_none());
    }

    #[test]
    fn rest_ripple_is_zero_when_settled_and_seen_when_oscillating() {
        let s = |y: f64, u: f64| TrackingSample {
            t_s: 0.0,
            reference: Vector3::zeros(),
            actual: Vector3::new(0.0, y, 0.0),
            torque_nm: Vector4::new(u, 0.0, 0.0, 0.0),
            null_space_nm: Vector4::zeros(),
            integrator_nm: None,
            contour_m: None,
        };
        let still: Vec<TrackingSample> = (0..200).map(|_| s(1e-6, 0.2)).collect();
        let rest = vec![true; 200];
        let (p, u) = rest_ripple(&still, &rest, 50).expect("a rest");
        assert!(p < 1e-9 && u < 1e-12);
        // ±2 µm and ±0.01 N·m alternating: RMS 2 µm, 0.01/2 N·m over 4 drives.
        let osc: Vec<TrackingSample> = (0..200)
            .map(|k| {
                if k % 2 == 0 {
                    s(2e-6, 0.01)
                } else {
                    s(-2e-6, -0.01)
                }
            })
            .collect();
        let (p, u) = rest_ripple(&osc, &rest, 50).expect("a rest");
        assert!((p - 2.0).abs() < 1e-9, "{p}");
        assert!((u - 0.005).abs() < 1e-12, "{u}");
        // Rests shorter than the minimum do not count.
        assert!(rest_ripple(&osc, &[true; 40], 50).is_none());
    }
}
