//! The run's report: `summary.json`, `telemetry.csv` (every cycle: counts,
//! velocities, marks, torques, integrators, references), `homing_path.csv`
//! (the reconstructed homing path), `fig6_homing_xy.svg`,
//! `fig7_homing_calibration.svg` and `fig10_bus_load.svg` with `bus_load` in
//! the summary ([`bus_load`]); for the tracking plans also `tracking.csv`, Fig. 8
//! ([`tracking`]) and `fig9_solve_time.svg` ([`solve_time`]); `report.html`
//! holds them all ([`html`]). Evaluation against the simulator's truth log
//! happens here and only here: the sequence never sees it.

pub mod bus_load;
pub mod campaign;
pub mod html;
pub mod identification;
pub mod solve_time;
pub mod summary;
pub mod svg;
pub mod tracking;
pub mod truth;

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context as _;
use serde_json::json;

use crate::config::Config;
use crate::identity::Identity;
use crate::sequence::Row;
use crate::sequence::reconstruct::{Reconstruction, reconstruct};
use crate::sequence::{DRIVES, Plan, Results};
pub use summary::Summary;
use svg::{COLOURS, Panel, Series};

/// Everything the report needs.
#[derive(Debug)]
pub struct Context<'a> {
    /// Configuration used.
    pub cfg: &'a Config,
    /// Plan run.
    pub plan: Plan,
    /// The sequence's results.
    pub results: &'a Results,
    /// Every cycle.
    pub rows: &'a [Row],
    /// Drive identities.
    pub identities: &'a [Identity],
    /// Why the run stopped early, if it did.
    pub failure: Option<String>,
    /// Truth log for evaluation.
    pub truth: Option<&'a Path>,
    /// Wall time, s.
    pub wall_s: f64,
    /// Frames sent, received.
    pub frames: (u64, u64),
    /// The master's reliability counters (missing TPDOs, stale SDO
    /// responses, faults and recoveries), as `summary.json`'s `reliability`.
    pub reliability: serde_json::Value,
    /// Every frame sent and received, per SYNC period.
    pub bus_meter: &'a protocol::busload::SyncMeter,
    /// The controllers' model and where it came from (tracking plans only).
    pub tracking_model: Option<(robot::RobotParams, String)>,
    /// telemetry.csv was streamed whole during the run
    /// ([`TelemetryStream::finish`]): not written again.
    pub telemetry_streamed: bool,
}

/// Write every file of the report into `dir`; returns the summary.
pub fn write(dir: &Path, ctx: &Context<'_>) -> anyhow::Result<Summary> {
    let cfg = ctx.cfg;
    let units = cfg.units();
    let mpc = units.m_per_count;
    let dt = cfg.cycle_period_s();
    let r = ctx.results;
    // A truth log that cannot be read loses the evaluation, not the report:
    // everything the gateway measured is still written, with the reason.
    // The simulator flushes the truth log when it goes idle: wait (briefly)
    // for the row of the run's last cycle before reading.
    if let (Some(csv), Some(last)) = (ctx.truth, ctx.rows.last()) {
        let limit = std::time::Duration::from_secs(2);
        if !truth::wait_for_cycle(csv, last.cycle, limit) {
            tracing::warn!(
                cycle = last.cycle,
                "the truth log has no row for the run's last cycle after {limit:?}; \
                 evaluating what it has"
            );
        }
    }
    let (truth, truth_error) = match ctx.truth.map(truth::read) {
        Some(Ok(t)) => (Some(t), None),
        Some(Err(e)) => {
            tracing::error!(
                "evaluation against the truth log failed: {e:#}; the report has no truth-based part"
            );
            (None, Some(format!("{e:#}")))
        }
        None => (None, None),
    };
    let mech = robot::Mechanism::new(cfg.robot.clone())?;
    let recon: Option<Reconstruction> = match (&r.calibration, &r.homing) {
        (Some(c), Some(h)) => Some(reconstruct(&mech, c, &r.homing_path_counts, &h.home_counts)),
        _ => None,
    };
    // Homing.
    let homing = r.homing.as_ref().map(|h| summary::Homing {
        success: h.success,
        time_s: h.time_s,
        integrator_growth: h.integrator_growth_nm(),
        integrator_growth_unit: "N·m (largest |ΔI| of the four holding PIs over observe_s)"
            .to_owned(),
        integrator_at_home_nm: h.integrator_at_home_nm,
        integrator_after_observe_nm: h.integrator_after_observe_nm,
        observe_s: h.observe_s,
        initial_marks: h.initial_marks,
        latched_counts: h.latched_counts,
        latched_by_probe: h.latched_by_probe,
        home_counts: h.home_counts,
    });
    // Calibration, against the truth's last row (the robot is at rest there).
    let last_counts = ctx
        .rows
        .last()
        .map(|row| row.inputs.drives.map(|d| f64::from(d.position_counts)));
    let calibration = r.calibration.as_ref().map(|c| {
        let against = |legs: &[[f64; 4]]| -> Option<Vec<f64>> {
            origin_errors(c, ctx.rows, legs, mpc).or_else(|| {
                let counts = last_counts?;
                legs.last().map(|l| {
                    (0..DRIVES)
                        .map(|i| (c.length_m(i, counts[i]) - l[i]) / mpc)
                        .collect()
                })
            })
        };
        // The origin error against the motor side (the screw-implied
        // lengths of the true motor angles, where the calibration data's
        // reference index lengths are defined), and against the legs
        // themselves, which adds the transmission's lost motion and
        // compliance (docs/ARCHITECTURE.md, "The simulated world"). Logs
        // without the motor side: the legs for both.
        let leg_error = truth.as_ref().and_then(|t| against(&t.legs));
        let origin_error = match &truth {
            Some(t) if !t.screw_legs.is_empty() => against(&t.screw_legs),
            _ => leg_error.clone(),
        };
        let um_per_count: [f64; DRIVES] =
            std::array::from_fn(|k| cfg.node_units(k).m_per_count * 1e6);
        let in_um = |counts: &[f64]| -> Vec<f64> {
            counts
                .iter()
                .zip(um_per_count)
                .map(|(c, u)| c * u)
                .collect()
        };
        let reference_error = truth.as_ref().and_then(|t| t.reference_error_counts);
        summary::Calibration {
            success: true,
            origin_error_um: origin_error.as_deref().map(in_um),
            reference_error_um: reference_error.as_ref().map(|r| in_um(r)),
            origin_error_counts: origin_error,
            origin_error_basis: truth.as_ref().map(|t| {
                if t.screw_legs.is_empty() {
                    "the true leg lengths (the truth log has no motor-side lengths)"
                } else {
                    "the screw-implied lengths of the true motor angles (the calibration data's side)"
                }
                .to_owned()
            }),
            origin_error_leg_counts: leg_error,
            reference_error_counts: reference_error,
            offset_counts: c.drives.map(|d| d.offset_counts),
            reference_index_counts: c.drives.map(|d| d.reference_index_counts),
            mark_falling_counts: c.drives.map(|d| d.mark_falling_counts),
            reference_length_m: c.drives.map(|d| d.reference_length_m),
        }
    });
    // Verification.
    let verification = r.verification.as_ref().map(|v| {
        let start_true = truth.as_ref().and_then(|t| t.pose.first().copied());
        // At the verification's end (the robot at rest there; tracking may
        // follow), or the last row if the log is shorter.
        let end_true = truth.as_ref().and_then(|t| {
            usize::try_from(v.done_cycle)
                .ok()
                .and_then(|k| t.pose.get(k))
                .or(t.pose.last())
                .copied()
        });
        let return_error_mm = match (start_true, end_true) {
            (Some(a), Some(b)) => Some((a[0] - b[0]).hypot(a[1] - b[1]) * 1e3),
            _ => None,
        };
        let err = |q: Option<nalgebra::Vector3<f64>>| match (q, start_true) {
            (Some(q), Some(s)) => Some((q.x - s[0]).hypot(q.y - s[1]) * 1e3),
            _ => None,
        };
        let rs = recon.as_ref().and_then(|x| x.start());
        summary::Verification {
            success: true,
            return_error_mm,
            return_error_phi_mrad: match (start_true, end_true) {
                (Some(a), Some(b)) => Some((a[2] - b[2]).abs() * 1e3),
                _ => None,
            },
            start_pose_error_mm: err(rs),
            start_pose_error_absolute_dk_mm: err(recon.as_ref().and_then(|x| x.absolute_start())),
            reconstructed_start: rs.map(|q| [q.x, q.y, q.z]),
            true_start: start_true,
            max_tracking_error_counts: v.max_tracking_error_counts,
            inconsistency_counts: v.inconsistency_counts,
            dk_max_residual_rms_m: recon.as_ref().map(|x| x.max_residual_rms_m),
            replay_start_cycle: v.replay_start_cycle,
            done_cycle: v.done_cycle,
        }
    });
    // Tracking.
    let tracking = match &ctx.tracking_model {
        Some((params, source)) if ctx.plan.tracks() => {
            let model = robot::Mechanism::new(params.clone())?;
            Some(tracking::report(
                &r.tracking,
                ctx.rows,
                truth.as_ref(),
                r.calibration.as_ref(),
                &model,
                source,
            ))
        }
        _ => None,
    };
    let (identification, geometry_toml) = identification::report(cfg, r, truth.as_ref());
    let bus_report = bus_load::report(cfg, ctx.bus_meter);
    let success = ctx.failure.is_none();

    let summary = Summary {
        // The report was written at the end of the run (a summary.json with
        // `finished: false` is what a killed gateway leaves).
        finished: true,
        plan: ctx.plan.name().to_owned(),
        success,
        failure: ctx.failure.clone(),
        failed_phase: r.failed_phase.map(str::to_owned),
        homing: homing.map_or_else(|| summary::Section::missing(true), summary::Section::Done),
        calibration: calibration.map_or_else(
            || summary::Section::missing(ctx.plan != Plan::Home),
            summary::Section::Done,
        ),
        verification: verification.map_or_else(
            || summary::Section::missing(ctx.plan == Plan::Run),
            summary::Section::Done,
        ),
        identification,
        tracking_success: ctx
            .plan
            .tracks()
            .then(|| ctx.failure.is_none() && !r.tracking.is_empty()),
        tracking: tracking
            .as_ref()
            .map_or(json!({"run": false}), |t| t.summary.clone()),
        bus_load: bus_report.summary,
        safety: summary::Safety {
            limit_hit: truth.as_ref().map(|t| t.limit_hit),
            fault: ctx.failure.clone(),
        },
        reliability: ctx.reliability.clone(),
        run: summary::Run {
            cycles: ctx.rows.len() as u64,
            cycle_period_s: dt,
            simulated_time_s: ctx.rows.len() as f64 * dt,
            wall_time_s: ctx.wall_s,
            frames_sent: ctx.frames.0,
            frames_received: ctx.frames.1,
            // The simulated world of the truth log (its metadata's `world`:
            // "realistic" or "ideal"; "ideal" for logs without the key, which
            // predate the realistic world); null without a truth log.
            world: truth.as_ref().map(|t| t.world_name().to_owned()),
            // Why the truth-based part is missing when a truth log was given.
            truth_error,
        },
        drives: serde_json::to_value(ctx.identities)?,
        phases: summary::PhaseSpan::of(ctx.rows.iter().map(|r| (r.cycle, r.phase)), dt),
    };
    let summary_json = serde_json::to_value(&summary)?;
    let write_file = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("{}: cannot write", p.display()))
    };
    write_file(
        "summary.json",
        &serde_json::to_string_pretty(&summary_json)?,
    )?;
    let mut figures: Vec<(String, String)> = Vec::new();
    if !ctx.telemetry_streamed {
        write_file("telemetry.csv", &telemetry_csv(ctx.rows))?;
    }
    if let Some(rec) = &recon {
        let mut s = String::from("cycle,x_m,y_m,phi_rad,abs_x_m,abs_y_m,abs_phi_rad\n");
        for (k, (q, a)) in rec.path.iter().zip(&rec.absolute_path).enumerate() {
            let _ = writeln!(s, "{k},{},{},{},{},{},{}", q.x, q.y, q.z, a.x, a.y, a.z);
        }
        write_file("homing_path.csv", &s)?;
        let mut series = vec![Series {
            label: "reconstructed".into(),
            points: rec.path.iter().map(|q| (q.x * 1e3, q.y * 1e3)).collect(),
            colour: COLOURS[0],
        }];
        if let Some(t) = &truth {
            let n = r.homing_path_counts.len().min(t.pose.len());
            series.push(Series {
                label: "true (truth log)".into(),
                points: t.pose[..n]
                    .iter()
                    .map(|p| (p[0] * 1e3, p[1] * 1e3))
                    .collect(),
                colour: COLOURS[1],
            });
        }
        let svg = homing_xy_svg(&[series]);
        write_file("fig6_homing_xy.svg", &svg)?;
        figures.push((caption("fig6_homing_xy.svg"), svg));
    }
    let svg = fig7(ctx.rows, dt, mpc);
    write_file("fig7_homing_calibration.svg", &svg)?;
    figures.push((caption("fig7_homing_calibration.svg"), svg));
    if let Some(text) = &geometry_toml {
        write_file("identified_geometry.toml", text)?;
    }
    if let Some(t) = &tracking {
        write_file("tracking.csv", &t.csv)?;
        for (name, svg) in &t.figures {
            write_file(name, svg)?;
            figures.push((caption(name), svg.clone()));
        }
    }
    let budget = Some(cfg.tracking.fallback_budget_share);
    if ctx.plan.tracks()
        && let Some(svg) = solve_time::figure(&r.tracking, budget)
    {
        write_file("fig9_solve_time.svg", &svg)?;
        figures.push((caption("fig9_solve_time.svg"), svg));
    }
    write_file("fig10_bus_load.svg", &bus_report.svg)?;
    figures.push((caption("fig10_bus_load.svg"), bus_report.svg.clone()));
    let refs: Vec<(&str, &str)> = figures
        .iter()
        .map(|(t, s)| (t.as_str(), s.as_str()))
        .collect();
    write_file("report.html", &html::page(&summary_json, &refs))?;
    Ok(summary)
}

/// The report's figures in page order, each with its caption, which names
/// the paper's figure it corresponds to.
pub const FIGURES: [(&str, &str); 7] = [
    (
        "fig6_homing_xy.svg",
        "Fig. 6 (the paper's Fig. 6): the homing path in XY",
    ),
    (
        "fig7_homing_calibration.svg",
        "Fig. 7 (the paper's Fig. 7): homing and calibration over time, the phases shaded",
    ),
    (
        "fig8a_path_xy.svg",
        "Fig. 8a (the paper's Fig. 8): the path in XY, desired and actual",
    ),
    (
        "fig8b_torques.svg",
        "Fig. 8b (the paper's Fig. 8): the drive torques",
    ),
    (
        "fig8c_tracking_error.svg",
        "Fig. 8c (the paper's Fig. 8): position and contour error at every SYNC",
    ),
    (
        "fig9_solve_time.svg",
        "Fig. 9 (the paper's Fig. 9, computation): the controller's step time per control period",
    ),
    (
        "fig10_bus_load.svg",
        "Fig. 10 (the bus, not in the paper): bus load over simulated time",
    ),
];

/// The caption of figure file `name` (its name for one not listed).
fn caption(name: &str) -> String {
    FIGURES
        .iter()
        .find(|(f, _)| *f == name)
        .map_or_else(|| name.to_owned(), |(f, c)| format!("{c} ({f})"))
}

/// `report.html` again from a report directory's `summary.json` and the
/// figures it holds (`cargo run --example report_page -- DIR`): the page of
/// the current gateway for an earlier run.
pub fn page_from_dir(dir: &Path) -> anyhow::Result<String> {
    let p = dir.join("summary.json");
    let text =
        std::fs::read_to_string(&p).with_context(|| format!("{}: cannot read", p.display()))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", p.display()))?;
    let mut figures = Vec::new();
    for (file, _) in FIGURES {
        if let Ok(svg) = std::fs::read_to_string(dir.join(file)) {
            figures.push((caption(file), svg));
        }
    }
    let refs: Vec<(&str, &str)> = figures
        .iter()
        .map(|(t, s)| (t.as_str(), s.as_str()))
        .collect();
    Ok(html::page(&summary, &refs))
}

/// The calibrated origin's error per drive, counts: the mean over the cycles
/// after calibration of (calibrated length − true length). Averaged while the
/// robot moves, the quantisation of the current count (its fraction) averages
/// out and what remains is the error of the count → length mapping itself:
/// the reference data's error plus where inside its count the index pulse
/// lay (±½ count). Truth rows are aligned to the gateway's cycles by the lag
/// (−3..=3) that makes the difference steadiest.
fn origin_errors(
    c: &crate::sequence::calibration::CalibrationResult,
    rows: &[Row],
    truth_legs: &[[f64; 4]],
    mpc: f64,
) -> Option<Vec<f64>> {
    let from = rows.iter().position(|r| r.cycle >= c.done_cycle)?;
    let rows = &rows[from..];
    let mut best: Option<(f64, Vec<f64>)> = None;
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
                let e = (c.length_m(i, f64::from(r.inputs.drives[i].position_counts)) - l[i]) / mpc;
                sum[i] += e;
                sq[i] += e * e;
            }
            n += 1.0;
        }
        if n < 100.0 {
            continue;
        }
        let var: f64 = (0..DRIVES).map(|i| sq[i] / n - (sum[i] / n).powi(2)).sum();
        if best.as_ref().is_none_or(|(v, _)| var < *v) {
            best = Some((var, (0..DRIVES).map(|i| sum[i] / n).collect()));
        }
    }
    best.map(|(_, e)| e)
}

/// Fig. 6: XY homing paths (one group of series per run), mm.
pub fn homing_xy_svg(runs: &[Vec<Series>]) -> String {
    let series: Vec<Series> = runs.iter().flatten().cloned().collect();
    let p = Panel {
        title: "Homing paths in XY, reconstructed by direct kinematics over the calibrated legs"
            .into(),
        x_label: "x [mm]".into(),
        y_label: "y [mm]".into(),
        series,
        equal_axes: true,
        bands: Vec::new(),
    };
    svg::figure(
        "Fig. 6 — XY homing paths from unknown start poses",
        &[p],
        820.0,
        700.0,
    )
}

fn fig7(rows: &[Row], dt: f64, mpc: f64) -> String {
    let t = |row: &Row| row.cycle as f64 * dt;
    let per_drive = |f: &dyn Fn(&Row, usize) -> f64| -> Vec<Series> {
        (0..DRIVES)
            .map(|i| Series {
                label: format!("drive {}", i + 1),
                points: rows.iter().map(|r| (t(r), f(r, i))).collect(),
                colour: COLOURS[i],
            })
            .collect()
    };
    // The phases as shaded bands on every panel.
    let bands: Vec<svg::Band> = summary::PhaseSpan::of(
        rows.iter()
            .map(|r| (r.cycle, r.phase.split('-').next().unwrap_or(r.phase))),
        dt,
    )
    .into_iter()
    .map(|p| svg::Band {
        from: p.start_cycle as f64 * dt,
        to: (p.end_cycle + 1) as f64 * dt,
        label: p.phase,
    })
    .collect();
    let origin: [f64; DRIVES] = rows
        .first()
        .map(|r| r.inputs.drives.map(|d| f64::from(d.position_counts)))
        .unwrap_or_default();
    let panels = [
        Panel {
            title: "Drive positions (raw counts since power-on, as leg travel)".into(),
            x_label: "t [s]".into(),
            y_label: "travel [mm]".into(),
            series: per_drive(&|r, i| {
                (f64::from(r.inputs.drives[i].position_counts) - origin[i]) * mpc * 1e3
            }),
            equal_axes: false,
            bands: bands.clone(),
        },
        Panel {
            title: "Homing marks (0/1, offset per drive)".into(),
            x_label: "t [s]".into(),
            y_label: "mark (0 or 1) + 1.5 × (drive − 1)".into(),
            series: per_drive(&|r, i| {
                f64::from(u8::from(r.inputs.drives[i].mark())) + 1.5 * i as f64
            }),
            equal_axes: false,
            bands: bands.clone(),
        },
        Panel {
            title: "Efforts (motor torques)".into(),
            x_label: "t [s]".into(),
            y_label: "torque [N·m]".into(),
            series: per_drive(&|r, i| r.outputs.torque_nm[i]),
            equal_axes: false,
            bands: bands.clone(),
        },
        Panel {
            title: "Integrators (I/S channels) of the active laws".into(),
            x_label: "t [s]".into(),
            y_label: "integrator [N·m]".into(),
            series: per_drive(&|r, i| r.outputs.integrator_nm[i]),
            equal_axes: false,
            bands: bands.clone(),
        },
    ];
    svg::figure(
        "Fig. 7 — Time history of homing and calibration (shaded: the phases)",
        &panels,
        1000.0,
        260.0,
    )
}

fn telemetry_csv(rows: &[Row]) -> String {
    let mut s = String::with_capacity(rows.len() * 200 + 256);
    s.push_str(&telemetry_header());
    for r in rows {
        telemetry_row(&mut s, r);
    }
    s
}

/// The header line of telemetry.csv (with its newline).
fn telemetry_header() -> String {
    let mut s = String::from("cycle,phase");
    for i in 1..=DRIVES {
        let _ = write!(
            s,
            ",pos{i}_counts,vel{i}_counts_per_s,mark{i},statusword{i},probe_status{i},torque{i}_nm,integrator{i}_nm,ref{i}_counts,probe_fn{i}"
        );
    }
    s.push_str(",tpdo_missing\n");
    s
}

/// One telemetry.csv line (with its newline) appended to `s`.
fn telemetry_row(s: &mut String, r: &Row) {
    let _ = write!(s, "{},{}", r.cycle, r.phase);
    for i in 0..DRIVES {
        let d = &r.inputs.drives[i];
        let _ = write!(
            s,
            ",{},{},{},{:#06x},{:#06x},{:.5},{:.5},{:.1},{:#06x}",
            d.position_counts,
            d.velocity_counts_per_s,
            u8::from(d.mark()),
            d.statusword,
            d.probe_status,
            r.outputs.torque_nm[i],
            r.outputs.integrator_nm[i],
            r.outputs.reference_counts[i],
            r.outputs.probe_function[i]
        );
    }
    let _ = writeln!(s, ",{}", r.tpdo_missing);
}

/// telemetry.csv written while the run goes on, so that a gateway killed
/// (or crashed, or out of memory) leaves every row up to its last flush:
/// a buffer of at most [`TelemetryStream::BUFFER`] bytes, flushed at least
/// once every `flush_cycles` rows (one simulated second). Only when the
/// stream failed does the report at the end write the file from the rows it
/// holds. A write error is logged once and ends the streaming, never the
/// run.
#[derive(Debug)]
pub struct TelemetryStream {
    out: Option<std::io::BufWriter<std::fs::File>>,
    line: String,
    flush_cycles: u64,
    since_flush: u64,
    path: std::path::PathBuf,
}

impl TelemetryStream {
    /// The most bytes held before they are written.
    pub const BUFFER: usize = 64 * 1024;

    /// Create `dir/telemetry.csv` with its header, flushing every
    /// `flush_cycles` rows (at least 1).
    pub fn create(dir: &Path, flush_cycles: u64) -> anyhow::Result<TelemetryStream> {
        use std::io::Write as _;
        let path = dir.join("telemetry.csv");
        let f = std::fs::File::create(&path)
            .with_context(|| format!("{}: cannot create", path.display()))?;
        let mut out = std::io::BufWriter::with_capacity(Self::BUFFER, f);
        out.write_all(telemetry_header().as_bytes())
            .and_then(|()| out.flush())
            .with_context(|| format!("{}: cannot write", path.display()))?;
        Ok(TelemetryStream {
            out: Some(out),
            line: String::with_capacity(256),
            flush_cycles: flush_cycles.max(1),
            since_flush: 0,
            path,
        })
    }

    /// Flush and close; true when every row written reached the file.
    pub fn finish(mut self) -> bool {
        use std::io::Write as _;
        match self.out.take().map(|mut out| out.flush()) {
            Some(Ok(())) => true,
            Some(Err(e)) => {
                tracing::warn!(path = %self.path.display(), "telemetry streaming stopped: {e}");
                false
            }
            None => false,
        }
    }

    /// Append one row.
    pub fn write(&mut self, row: &Row) {
        use std::io::Write as _;
        let Some(out) = self.out.as_mut() else {
            return;
        };
        self.line.clear();
        telemetry_row(&mut self.line, row);
        self.since_flush += 1;
        let mut r = out.write_all(self.line.as_bytes());
        if r.is_ok() && self.since_flush >= self.flush_cycles {
            self.since_flush = 0;
            r = out.flush();
        }
        if let Err(e) = r {
            tracing::warn!(path = %self.path.display(), "telemetry streaming stopped: {e}");
            self.out = None;
        }
    }
}

/// The summary.json a run leaves while it goes on: replaced by the report
/// at its end, it stays when the gateway is killed, crashes or runs out of
/// memory before, and says so (`finished: false`).
pub fn write_unfinished(dir: &Path, plan: Plan) -> anyhow::Result<()> {
    let summary = Summary::without_cycles(
        plan.name(),
        false,
        "the run did not finish: the gateway stopped before writing its report \
         (killed, crashed or out of memory); telemetry.csv holds the cycles \
         recorded up to its last flush (at most one simulated second before)"
            .to_owned(),
    );
    let p = dir.join("summary.json");
    std::fs::write(&p, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("{}: cannot write", p.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(cycle: u64) -> Row {
        Row {
            cycle,
            phase: "homing",
            inputs: Default::default(),
            outputs: Default::default(),
            tpdo_missing: 0,
        }
    }

    #[test]
    fn telemetry_streams_with_a_flush_every_period_and_matches_the_final_file() {
        let dir = std::env::temp_dir().join(format!("gw-stream-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("telemetry.csv");
        let lines = || std::fs::read_to_string(&path).unwrap().lines().count();
        let mut s = TelemetryStream::create(&dir, 3).unwrap();
        assert_eq!(lines(), 1, "the header at once");
        for k in 0..3 {
            s.write(&row(k));
        }
        assert_eq!(lines(), 4, "flushed after 3 rows");
        s.write(&row(3));
        assert_eq!(lines(), 4, "the fourth row is buffered");
        assert!(s.finish(), "every row reached the file");
        let streamed = std::fs::read_to_string(&path).unwrap();
        let rows: Vec<Row> = (0..4).map(row).collect();
        assert_eq!(
            streamed,
            telemetry_csv(&rows),
            "the same file as at the end"
        );
        write_unfinished(&dir, Plan::Home).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(v["finished"], false);
        assert_eq!(v["plan"], "home");
        assert!(!v["failure"].as_str().unwrap().contains("  "));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
