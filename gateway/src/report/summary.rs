//! `summary.json`, typed: what the report writes ([`super::write`]), what
//! `gateway campaign-report` reads back ([`super::campaign`]), and where
//! each field is documented, once. Sections of phases that did not run are
//! `{"run": false}`, of phases that failed `{"success": false}` (their
//! measured fields absent); a summary of a failed bring-up or of a killed
//! gateway (`finished: false`) has only the top-level fields, so every
//! section reads back with its defaults.
//!
//! A number that is not finite (NaN: a quantity that could not be
//! computed) is written as JSON's null, so the numbers read back take null
//! as NaN.
//!
//! The tracking, identification, bus-load and reliability sections and the
//! drives' bring-up findings are kept as JSON values here: each is built by
//! its own part of the report (`tracking.rs`, `identification.rs`,
//! `bus_load.rs`, the master's reliability counters,
//! [`crate::identity::Identity`]), whose doc comments describe them.

use serde::{Deserialize, Serialize};

use crate::config::DRIVES;

/// The whole `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The report was written at the end of the run; `false` is what a
    /// killed gateway leaves (`write_unfinished`).
    pub finished: bool,
    /// `home`, `calibrate`, `run`, `track`, `identify`, …
    pub plan: String,
    /// The plan finished without failure.
    pub success: bool,
    /// Why it did not (the first failure), or null.
    #[serde(default)]
    pub failure: Option<String>,
    /// The phase that failed (`bring-up`, `homing`, …), or null.
    #[serde(default)]
    pub failed_phase: Option<String>,
    /// Homing on the marks (paper §2).
    #[serde(default)]
    pub homing: Section<Homing>,
    /// Calibration on the index pulses (paper §3).
    #[serde(default)]
    pub calibration: Section<Calibration>,
    /// The backward verification (paper §3.1).
    #[serde(default)]
    pub verification: Section<Verification>,
    /// The geometric identification (`identification.rs`).
    #[serde(default)]
    pub identification: serde_json::Value,
    /// For a tracking plan: it finished with every controller's row.
    #[serde(default)]
    pub tracking_success: Option<bool>,
    /// The controllers' rows (`tracking.rs`).
    #[serde(default)]
    pub tracking: serde_json::Value,
    /// Bus load, configured and measured (`bus_load.rs`).
    #[serde(default)]
    pub bus_load: serde_json::Value,
    /// Limits and faults.
    #[serde(default)]
    pub safety: Safety,
    /// Missing TPDOs, stale SDO answers, recoveries (docs/RELIABILITY.md).
    #[serde(default)]
    pub reliability: serde_json::Value,
    /// The run's facts.
    #[serde(default)]
    pub run: Run,
    /// Per drive, what bring-up found ([`crate::identity::Identity`]).
    #[serde(default)]
    pub drives: serde_json::Value,
    /// The phases in the order they ran, from the telemetry rows (the
    /// report's timeline); empty when no cycle ran.
    #[serde(default)]
    pub phases: Vec<PhaseSpan>,
}

/// One phase of the run: a run of consecutive SYNCs with the same phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseSpan {
    /// `homing`, `calibration`, `verification`, `identification`, a
    /// tracking row's phase, …
    pub phase: String,
    /// Its first SYNC.
    pub start_cycle: u64,
    /// Its last SYNC.
    pub end_cycle: u64,
    /// Simulated time from its first SYNC to the one after its last, s.
    pub duration_s: f64,
}

impl PhaseSpan {
    /// The spans of `(cycle, phase)` in order, with `dt_s` per SYNC.
    pub fn of<'a>(rows: impl IntoIterator<Item = (u64, &'a str)>, dt_s: f64) -> Vec<PhaseSpan> {
        let mut out: Vec<PhaseSpan> = Vec::new();
        for (cycle, phase) in rows {
            match out.last_mut() {
                Some(last) if last.phase == phase => last.end_cycle = cycle,
                _ => out.push(PhaseSpan {
                    phase: phase.to_owned(),
                    start_cycle: cycle,
                    end_cycle: cycle,
                    duration_s: 0.0,
                }),
            }
        }
        for p in &mut out {
            p.duration_s = (p.end_cycle + 1 - p.start_cycle) as f64 * dt_s;
        }
        out
    }
}

impl Summary {
    /// The summary of a run that recorded no cycle (a failed bring-up, a
    /// gateway killed before its report): the top-level fields, every
    /// section with its default.
    pub fn without_cycles(plan: &str, finished: bool, failure: String) -> Summary {
        Summary {
            finished,
            plan: plan.to_owned(),
            success: false,
            failure: Some(failure),
            failed_phase: None,
            homing: Section::default(),
            calibration: Section::default(),
            verification: Section::default(),
            identification: serde_json::Value::Null,
            tracking_success: None,
            tracking: serde_json::Value::Null,
            bus_load: serde_json::Value::Null,
            safety: Safety::default(),
            reliability: serde_json::Value::Null,
            run: Run::default(),
            drives: serde_json::Value::Null,
            phases: Vec::new(),
        }
    }
}

/// A phase's section: its results, or why there are none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Section<T> {
    /// The phase was not part of the plan: `{"run": false}`.
    NotRun {
        /// Always false.
        run: bool,
    },
    /// The phase ran; its results.
    Done(T),
    /// The phase did not finish: `{"success": false}`.
    Failed {
        /// Always false.
        success: bool,
    },
}

impl<T> Default for Section<T> {
    fn default() -> Self {
        Section::Failed { success: false }
    }
}

impl<T> Section<T> {
    /// The results, if the phase finished.
    pub fn done(&self) -> Option<&T> {
        match self {
            Section::Done(t) => Some(t),
            _ => None,
        }
    }

    /// The section of a phase that did not finish (`failed`) or was not
    /// part of the plan.
    pub fn missing(ran: bool) -> Self {
        if ran {
            Section::Failed { success: false }
        } else {
            Section::NotRun { run: false }
        }
    }
}

/// `homing`: how homing went (paper §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Homing {
    /// Every leg homed.
    pub success: bool,
    /// Simulated time homing took, s.
    #[serde(deserialize_with = "nan::f64")]
    pub time_s: f64,
    /// Largest |ΔI| of the four holding PIs over `observe_s`, N·m.
    #[serde(deserialize_with = "nan::f64")]
    pub integrator_growth: f64,
    /// The unit and meaning of `integrator_growth`.
    pub integrator_growth_unit: String,
    /// The holding PIs' integrators at home, N·m.
    #[serde(deserialize_with = "nan::array")]
    pub integrator_at_home_nm: [f64; DRIVES],
    /// The same after `observe_s`, N·m.
    #[serde(deserialize_with = "nan::array")]
    pub integrator_after_observe_nm: [f64; DRIVES],
    /// How long the hold at home was observed, s.
    #[serde(deserialize_with = "nan::f64")]
    pub observe_s: f64,
    /// Each leg's mark at the start.
    pub initial_marks: [bool; DRIVES],
    /// The counts latched at each leg's mark edge.
    #[serde(deserialize_with = "nan::array")]
    pub latched_counts: [f64; DRIVES],
    /// Whether the latch came from the touch probe (else from a sample).
    pub latched_by_probe: [bool; DRIVES],
    /// The counts at home.
    #[serde(deserialize_with = "nan::array")]
    pub home_counts: [f64; DRIVES],
}

/// `calibration`: the encoder origins found (paper §3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Every leg calibrated.
    pub success: bool,
    /// Per leg, the calibrated origin's error against the truth, counts
    /// (`origin_error_basis` says against what); null without a truth log.
    #[serde(deserialize_with = "nan::vec")]
    pub origin_error_counts: Option<Vec<f64>>,
    /// What `origin_error_counts` is measured against.
    pub origin_error_basis: Option<String>,
    /// The same against the true leg lengths, counts.
    #[serde(deserialize_with = "nan::vec")]
    pub origin_error_leg_counts: Option<Vec<f64>>,
    /// The mechanical calibration data's own error (truth log metadata),
    /// counts.
    #[serde(deserialize_with = "nan::option_array")]
    pub reference_error_counts: Option<[f64; DRIVES]>,
    /// `origin_error_counts` as leg length, µm (the counts times the
    /// drive's screw lead per count).
    #[serde(default, deserialize_with = "nan::vec")]
    pub origin_error_um: Option<Vec<f64>>,
    /// `reference_error_counts` as leg length, µm.
    #[serde(default, deserialize_with = "nan::vec")]
    pub reference_error_um: Option<Vec<f64>>,
    /// Per leg, the offset found, counts.
    #[serde(deserialize_with = "nan::array")]
    pub offset_counts: [f64; DRIVES],
    /// Per leg, the count of the reference index pulse.
    pub reference_index_counts: [i32; DRIVES],
    /// Per leg, the count of the mark's falling edge.
    pub mark_falling_counts: [i32; DRIVES],
    /// Per leg, the reference length of the calibration data, m.
    #[serde(deserialize_with = "nan::array")]
    pub reference_length_m: [f64; DRIVES],
}

/// `verification`: the backward run to the start (paper §3.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verification {
    /// The replay reached the start and its counts were consistent.
    pub success: bool,
    /// Distance between the true start and the true end pose, mm.
    pub return_error_mm: Option<f64>,
    /// |Δφ| between them, mrad.
    pub return_error_phi_mrad: Option<f64>,
    /// The reconstructed start pose against the true one, mm.
    pub start_pose_error_mm: Option<f64>,
    /// The same for the absolute direct kinematics, mm.
    pub start_pose_error_absolute_dk_mm: Option<f64>,
    /// The reconstructed start pose (x m, y m, φ rad).
    #[serde(deserialize_with = "nan::option_array")]
    pub reconstructed_start: Option<[f64; 3]>,
    /// The true start pose (truth log).
    #[serde(deserialize_with = "nan::option_array")]
    pub true_start: Option<[f64; 3]>,
    /// Largest tracking error of the replay, counts.
    #[serde(deserialize_with = "nan::f64")]
    pub max_tracking_error_counts: f64,
    /// The part of the legs' disagreement no rigid motion removes, counts.
    #[serde(deserialize_with = "nan::f64")]
    pub inconsistency_counts: f64,
    /// Largest residual of the direct kinematics along the path, m.
    pub dk_max_residual_rms_m: Option<f64>,
    /// Cycle the replay started.
    pub replay_start_cycle: u64,
    /// Cycle it finished.
    pub done_cycle: u64,
}

/// `safety`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Safety {
    /// A stroke limit switch was hit (truth log); null without one.
    #[serde(default)]
    pub limit_hit: Option<bool>,
    /// The fault that stopped the drives, or null.
    #[serde(default)]
    pub fault: Option<String>,
}

/// `run`: the run's facts.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Run {
    /// Cycles (SYNCs) recorded.
    #[serde(default)]
    pub cycles: u64,
    /// The SYNC period, s.
    #[serde(default, deserialize_with = "nan::f64")]
    pub cycle_period_s: f64,
    /// `cycles × cycle_period_s`.
    #[serde(default, deserialize_with = "nan::f64")]
    pub simulated_time_s: f64,
    /// Wall time of the gateway's run, s.
    #[serde(default, deserialize_with = "nan::f64")]
    pub wall_time_s: f64,
    /// Frames the gateway sent.
    #[serde(default)]
    pub frames_sent: u64,
    /// Frames it received.
    #[serde(default)]
    pub frames_received: u64,
    /// The simulated world of the truth log (`realistic` or `ideal`), null
    /// without one.
    #[serde(default)]
    pub world: Option<String>,
    /// Why the truth-based part is missing when a truth log was given.
    #[serde(default)]
    pub truth_error: Option<String>,
}

/// Readers that take JSON's null as NaN: serde_json writes a non-finite f64
/// as null.
mod nan {
    use serde::{Deserialize, Deserializer};

    pub fn f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    pub fn array<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
        let v = Vec::<Option<f64>>::deserialize(d)?;
        let n = v.len();
        let a: [Option<f64>; N] = v
            .try_into()
            .map_err(|_| serde::de::Error::invalid_length(n, &"one number per drive"))?;
        Ok(a.map(|x| x.unwrap_or(f64::NAN)))
    }

    pub fn vec<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<f64>>, D::Error> {
        let v = Option::<Vec<Option<f64>>>::deserialize(d)?;
        Ok(v.map(|v| v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect()))
    }

    pub fn option_array<'de, D: Deserializer<'de>, const N: usize>(
        d: D,
    ) -> Result<Option<[f64; N]>, D::Error> {
        let Some(v) = Option::<Vec<Option<f64>>>::deserialize(d)? else {
            return Ok(None);
        };
        let n = v.len();
        let a: [Option<f64>; N] = v
            .try_into()
            .map_err(|_| serde::de::Error::invalid_length(n, &"an array of numbers"))?;
        Ok(Some(a.map(|x| x.unwrap_or(f64::NAN))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn homing(time_s: f64) -> Homing {
        Homing {
            success: true,
            time_s,
            integrator_growth: 0.001,
            integrator_growth_unit: "N·m".into(),
            integrator_at_home_nm: [0.1; DRIVES],
            integrator_after_observe_nm: [0.1, f64::NAN, 0.1, 0.1],
            observe_s: 1.0,
            initial_marks: [true, false, true, false],
            latched_counts: [1.0, 2.0, 3.0, 4.0],
            latched_by_probe: [true; DRIVES],
            home_counts: [5.0; DRIVES],
        }
    }

    fn summary() -> Summary {
        Summary {
            finished: true,
            plan: "home".into(),
            success: true,
            failure: None,
            failed_phase: None,
            homing: Section::Done(homing(12.5)),
            calibration: Section::missing(false),
            verification: Section::missing(true),
            identification: serde_json::json!({"run": false}),
            tracking_success: None,
            tracking: serde_json::json!({"run": false}),
            bus_load: serde_json::json!({}),
            safety: Safety {
                limit_hit: Some(false),
                fault: None,
            },
            reliability: serde_json::json!({}),
            run: Run {
                cycles: 10,
                cycle_period_s: 0.002,
                ..Run::default()
            },
            drives: serde_json::json!([]),
            phases: Vec::new(),
        }
    }

    #[test]
    fn phase_spans_follow_the_rows() {
        let rows = [
            (10, "homing"),
            (11, "homing"),
            (12, "calibration"),
            (13, "calibration"),
            (14, "calibration"),
            (15, "mpc"),
        ];
        let p = PhaseSpan::of(rows, 0.002);
        let names: Vec<&str> = p.iter().map(|s| s.phase.as_str()).collect();
        assert_eq!(names, ["homing", "calibration", "mpc"]);
        assert_eq!((p[1].start_cycle, p[1].end_cycle), (12, 14));
        assert!((p[1].duration_s - 0.006).abs() < 1e-12);
        assert!((p[2].duration_s - 0.002).abs() < 1e-12);
        assert!(PhaseSpan::of([], 0.002).is_empty());
    }

    #[test]
    fn a_summary_reads_back_as_written_nan_as_null() {
        let s = summary();
        let text = serde_json::to_string_pretty(&s).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["calibration"], serde_json::json!({"run": false}));
        assert_eq!(v["verification"], serde_json::json!({"success": false}));
        assert_eq!(v["homing"]["time_s"], 12.5);
        assert!(v["homing"]["integrator_after_observe_nm"][1].is_null());
        let back: Summary = serde_json::from_str(&text).unwrap();
        let h = back.homing.done().expect("homing read back as done");
        assert_eq!(h.time_s, 12.5);
        assert!(h.integrator_after_observe_nm[1].is_nan());
        assert_eq!(back.calibration, Section::NotRun { run: false });
        assert_eq!(back.verification, Section::Failed { success: false });
        // a NaN in a required number does not turn the section into a failure
        let mut odd = summary();
        odd.homing = Section::Done(homing(f64::NAN));
        let text = serde_json::to_string(&odd).unwrap();
        let back: Summary = serde_json::from_str(&text).unwrap();
        assert!(back.homing.done().expect("done").time_s.is_nan());
    }

    #[test]
    fn the_summaries_of_a_failed_bring_up_and_of_a_killed_gateway_read_back() {
        let bringup = r#"{"finished": true, "plan": "run", "success": false,
            "failure": "bring-up failed: node 4 never answered", "failed_phase": "bring-up",
            "safety": {"fault": "bring-up failed"}, "reliability": {"sdo_stale_responses": 0},
            "run": {"cycles": 0, "wall_time_s": 1.5, "frames_sent": 8, "frames_received": 3}}"#;
        let s: Summary = serde_json::from_str(bringup).unwrap();
        assert_eq!(s.failed_phase.as_deref(), Some("bring-up"));
        assert!(s.homing.done().is_none());
        assert_eq!(s.run.frames_sent, 8);
        let killed = r#"{"finished": false, "success": false, "plan": "run", "failure": "the run did not finish"}"#;
        let s: Summary = serde_json::from_str(killed).unwrap();
        assert!(!s.finished && s.safety.limit_hit.is_none());
    }
}
