//! The identification part of the report: what the excitation run
//! recorded, what `robot::identify` made of it, and — from the truth log's
//! metadata, for evaluation only — how close the identified anchors, the
//! identified record poses and the start pose reconstructed with the
//! identified geometry are to the truth, beside the same numbers for the
//! nominal geometry.
//!
//! Anchors are compared in the gauge both sides share (the base and platform
//! frames that best fit the nominal anchors, `robot::shape_part`): the
//! simulator's truth is expressed in it, and so is the identification.

use serde::Serialize;
use serde_json::{Value, json};

use super::truth::Truth;
use crate::sequence::Results;
use crate::sequence::identification::anchor_error_rms_m;
use crate::sequence::reconstruct::reconstruct;

/// The on-line identification's own part (`identification.online`): the
/// records of this run and of earlier runs, those rejected with their
/// residuals, how the estimate converged over the records, the move from the
/// previous estimate and whether it was held or persisted.
fn online_json(o: &crate::sequence::online::OnlineOutcome) -> Value {
    json!({
        "records_this_run": o.this_run,
        "records_earlier_runs": o.earlier,
        "records_used": o.used.len(),
        "rejected": o.rejected.len(),
        "rejected_records": o.rejected.iter().take(50).map(|(cycle, um)| json!({
            "cycle": (*cycle != crate::sequence::online::EARLIER_RUN).then_some(*cycle),
            "residual_um": um.is_finite().then_some(*um),
        })).collect::<Vec<_>>(),
        "convergence": o.history,
        "change_from_previous_mm": o.change_mm,
        "held": o.held,
        "persisted": o.persisted,
        "persist_error": o.persist_error,
    })
}

/// RMS planar error, mm, of the direct kinematics with `g` over a 5 × 5 × 3
/// grid of the true workspace, the lengths being those of the true geometry
/// `t` at each pose: what the geometry does for every pose, the same poses
/// for every method (excitation or on-line) and for the nominal model.
fn workspace_pose_error_rms_mm(g: &robot::Geometry, t: &robot::Geometry) -> Option<f64> {
    let mech = |geometry: &robot::Geometry| {
        robot::Mechanism::new(robot::RobotParams {
            geometry: geometry.clone(),
            dynamics: robot::Dynamics::default(),
        })
        .ok()
    };
    let (est, truth) = (mech(g)?, mech(t)?);
    let w = &t.workspace;
    let at = |r: [f64; 2], k: usize, n: usize| {
        r[0] + (r[1] - r[0]) * (0.05 + 0.9 * k as f64 / (n - 1) as f64)
    };
    let (mut sq, mut n) = (0.0, 0u32);
    for i in 0..5 {
        for j in 0..5 {
            for k in 0..3 {
                let q = nalgebra::Vector3::new(
                    at(w.x_range_m, i, 5),
                    at(w.y_range_m, j, 5),
                    at(w.phi_range_rad, k, 3),
                );
                let l = truth.leg_lengths(&q);
                let s = est.direct_kinematics(&l, &q, &robot::DkOptions::default());
                // a pose the geometry cannot solve is no better score: none
                if s.status != robot::DkStatus::Converged {
                    return None;
                }
                sq += (s.q.x - q.x).powi(2) + (s.q.y - q.y).powi(2);
                n += 1;
            }
        }
    }
    (n > 0).then(|| (sq / f64::from(n)).sqrt() * 1e3)
}

/// The `identification` object of summary.json and, when identified, the
/// geometry file's text (`[robot.geometry]`, which `--geometry` reads).
pub fn report(
    cfg: &crate::config::Config,
    r: &Results,
    truth: Option<&Truth>,
) -> (Value, Option<String>) {
    let records = &r.identification_records;
    if records.is_empty() && r.identification.is_none() && r.identification_error.is_none() {
        return (json!({"run": false}), None);
    }
    let spread_um = records.iter().map(|x| x.spread_m * 1e6).fold(0.0, f64::max);
    let base = json!({
        "run": true,
        "mode": if r.online.is_some() { "online" } else { "excitation" },
        "success": r.identification.is_some(),
        "error": r.identification_error,
        "records": records.len(),
        "record_max_spread_um": spread_um,
        "online": r.online.as_ref().map(online_json),
    });
    let Some(id) = &r.identification else {
        return (base, None);
    };
    let nominal = &cfg.robot.geometry;
    let true_geometry = truth.and_then(|t| t.robot.as_ref()).map(|p| &p.geometry);
    let anchor_rms_um = |g, t| anchor_error_rms_m(nominal, g, t) * 1e6;
    // Record poses: identified against the truth at the record's cycle (the
    // robot at rest there), and the nominal direct kinematics likewise.
    let (mut id_sq, mut id_max, mut nom_sq, mut nom_max, mut n) = (0.0, 0.0f64, 0.0, 0.0f64, 0);
    let nominal_mech = robot::Mechanism::new(cfg.robot.clone()).ok();
    if let Some(t) = truth {
        for (rec, pose) in records.iter().zip(&id.poses) {
            let Some(p) = usize::try_from(rec.cycle).ok().and_then(|k| t.pose.get(k)) else {
                continue;
            };
            let e = (pose.x_m - p[0]).hypot(pose.y_m - p[1]) * 1e3;
            id_sq += e * e;
            id_max = id_max.max(e);
            if let Some(m) = &nominal_mech {
                let q = m
                    .direct_kinematics(&rec.lengths_m, &rec.target, &robot::DkOptions::default())
                    .q;
                let e = (q.x - p[0]).hypot(q.y - p[1]) * 1e3;
                nom_sq += e * e;
                nom_max = nom_max.max(e);
            }
            n += 1;
        }
    }
    let rms = |sq: f64| (n > 0).then(|| (sq / f64::from(n)).sqrt());
    // The start pose reconstructed over the homing record with the identified
    // geometry (the nominal one is verification.start_pose_error_mm). With an
    // identified geometry the absolute direct kinematics is the estimate: the
    // home-anchored one assumes homing ended exactly at the home pose, which
    // the marks' mounting errors (σ 0.5 mm in the simulator) do not allow.
    let identified_params = robot::RobotParams {
        geometry: id.geometry.clone(),
        dynamics: cfg.robot.dynamics.clone(),
    };
    let start_err = match (
        robot::Mechanism::new(identified_params),
        &r.calibration,
        &r.homing,
        truth.and_then(|t| t.pose.first()),
    ) {
        (Ok(m), Some(c), Some(h), Some(s)) => {
            let rec = reconstruct(&m, c, &r.homing_path_counts, &h.home_counts);
            let err =
                |q: Option<nalgebra::Vector3<f64>>| q.map(|q| (q.x - s[0]).hypot(q.y - s[1]) * 1e3);
            (err(rec.absolute_start()), err(rec.start()))
        }
        _ => (None, None),
    };
    let ident = &id.identifiability;
    let mut v = base;
    if let Value::Object(map) = &mut v {
        let extra = json!({
            "parameters": ident.parameters,
            "rank": ident.rank,
            "condition_number": ident.condition_number,
            "unobservable_directions": ident.unobservable,
            "iterations": id.iterations,
            "status": format!("{:?}", id.status),
            "residual_rms_um": id.residual_rms_m * 1e6,
            "nominal_residual_rms_um": id.nominal_residual_rms_m * 1e6,
            "anchor_sigma_rms_um": id.anchor_sigma_rms_m() * 1e6,
            "length_offsets_um": id.length_offsets_m.map(|o| o * 1e6),
            "anchor_error_rms_um": true_geometry.map(|t| anchor_rms_um(&id.geometry, t)),
            "nominal_anchor_error_rms_um": true_geometry.map(|t| anchor_rms_um(nominal, t)),
            "record_pose_error_rms_mm": rms(id_sq),
            "record_pose_error_max_mm": (n > 0).then_some(id_max),
            "nominal_record_pose_error_rms_mm": rms(nom_sq),
            "nominal_record_pose_error_max_mm": (n > 0).then_some(nom_max),
            "workspace_pose_error_rms_mm": true_geometry.and_then(|t| workspace_pose_error_rms_mm(&id.geometry, t)),
            "nominal_workspace_pose_error_rms_mm": true_geometry.and_then(|t| workspace_pose_error_rms_mm(nominal, t)),
            "start_pose_error_mm": start_err.0,
            "start_pose_error_anchored_mm": start_err.1,
            "geometry_file": "identified_geometry.toml",
        });
        if let Value::Object(e) = extra {
            map.extend(e);
        }
    }
    #[derive(Serialize)]
    struct File<'a> {
        robot: FileRobot<'a>,
    }
    #[derive(Serialize)]
    struct FileRobot<'a> {
        geometry: &'a robot::Geometry,
    }
    let text = toml::to_string(&File {
        robot: FileRobot {
            geometry: &id.geometry,
        },
    })
    .ok()
    .map(|t| {
        format!(
            "{}# Geometry identified on line by the gateway from {} {} records\n\
             # (robot::identify; residual rms {:.2} µm, condition number {:.0},\n\
             # {} directions unobservable from leg lengths held at nominal).\n\
             # Use it with `gateway track|compare|run --geometry FILE`.\n{t}",
            match r.online.as_ref().and_then(|o| o.held.as_deref()) {
                Some(why) => format!("# HELD, NOT FOR USE as it is: {why}\n"),
                None => String::new(),
            },
            records.len(),
            if r.online.is_some() {
                "on-line (the run's own motion)"
            } else {
                "excitation"
            },
            id.residual_rms_m * 1e6,
            ident.condition_number,
            ident.unobservable,
        )
    });
    (v, text)
}
