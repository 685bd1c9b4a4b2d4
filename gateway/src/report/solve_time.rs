//! The solve-time part of the report: `fig9_solve_time.svg`, one
//! histogram per tracking controller of the time its step took per control
//! period (`tracking.csv`'s `solve_time_us`, measured on the gateway's
//! monotonic clock), in logarithmic bins (10 per decade) with p50, p99 and
//! the maximum marked, and the budget the MPC must keep to avoid the PI
//! fallback (`tracking.fallback_budget_share` × Ts).
//!
//! Guarantees: zero, negative and non-finite times are not binned (they are
//! counted in the panel's title); an empty run gives a panel saying so. Does
//! not do: time anything itself.

use control::metrics::percentile;

use super::svg::{self, COLOURS, Histogram};
use crate::sequence::tracking::TrackingRun;

/// p50, p99 and max of `values` (None when empty).
pub fn stats(values: &[f64]) -> Option<(f64, f64, f64)> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    let p50 = percentile(&mut v, 50.0)?;
    let p99 = percentile(&mut v, 99.0)?;
    let max = v.last().copied()?;
    Some((p50, p99, max))
}

/// `fig9_solve_time.svg` of `runs`, with each MPC row's time budget
/// (`budget_share` of its Ts) marked on its panel (None: not marked); None
/// without runs.
pub fn figure(runs: &[TrackingRun], budget_share: Option<f64>) -> Option<String> {
    if runs.is_empty() {
        return None;
    }
    let panels: Vec<Histogram> = runs
        .iter()
        .enumerate()
        .map(|(n, run)| {
            let name = run.controller.name();
            let t: Vec<f64> = run.periods.iter().map(|p| p.solve_time_us).collect();
            let unbinned = t.iter().filter(|x| !(x.is_finite() && **x > 0.0)).count();
            let edges = svg::log_edges(&t, 10).unwrap_or_default();
            let counts = svg::bin_counts(&t, &edges);
            let mut markers = Vec::new();
            let title = match stats(&t) {
                Some((p50, p99, max)) => {
                    markers.push(("p50".to_owned(), p50));
                    markers.push(("p99".to_owned(), p99));
                    markers.push(("max".to_owned(), max));
                    format!(
                        "{name}: {} steps, p50 {p50:.1} µs, p99 {p99:.1} µs, max {max:.1} µs{}",
                        t.len(),
                        if unbinned > 0 {
                            format!(" ({unbinned} at ≤ 0 µs not binned)")
                        } else {
                            String::new()
                        }
                    )
                }
                None => format!("{name}: no steps"),
            };
            if run.law == crate::config::Law::Mpc
                && let Some(share) = budget_share
            {
                markers.push(("budget".to_owned(), share * run.ts.as_secs_f64() * 1e6));
            }
            Histogram {
                title,
                x_label: "step time [µs] (log scale)".into(),
                edges,
                counts,
                log_x: true,
                unit: "µs".into(),
                markers,
                colour: COLOURS[n % COLOURS.len()],
            }
        })
        .collect();
    Some(svg::histograms(
        "Fig. 9 — controller step time per control period (MPC: model update, prediction, solve)",
        &panels,
        1000.0,
        240.0,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_are_the_ranked_percentiles() {
        let v: Vec<f64> = (1..=200).map(f64::from).collect();
        let (p50, p99, max) = stats(&v).unwrap();
        assert_eq!((p50, p99, max), (100.0, 198.0, 200.0));
        assert_eq!(stats(&[f64::NAN]), None);
        assert_eq!(stats(&[]), None);
    }

    fn run(controller: crate::sequence::Controller, times_us: &[f64]) -> TrackingRun {
        use crate::sequence::tracking::PeriodRecord;
        use nalgebra::{Vector3, Vector4};
        let cfg = crate::config::Config::load(None).expect("built-in default");
        let row = cfg
            .tracking
            .row(controller.name())
            .expect("a default row")
            .clone();
        TrackingRun {
            controller,
            law: row.law,
            syncs: Vec::new(),
            sync_period: std::time::Duration::from_millis(2),
            row,
            aborted: None,
            path: std::sync::Arc::new(
                control::Path::nine_segment(std::time::Duration::from_millis(2)).expect("path"),
            ),
            start_cycle: 0,
            end_cycle: times_us.len() as u64,
            periods: times_us
                .iter()
                .enumerate()
                .map(|(k, t)| PeriodRecord {
                    cycle: k as u64,
                    sample: k,
                    reference: Vector3::zeros(),
                    estimate: Vector3::zeros(),
                    torque_nm: Vector4::zeros(),
                    null_space_nm: Vector4::zeros(),
                    integrator_nm: None,
                    solve_time_us: *t,
                    fallback: false,
                    status: None,
                    mpc_torque_nm: None,
                })
                .collect(),
            fallback_cycles: 0,
            ts: std::time::Duration::from_millis(20),
        }
    }

    #[test]
    fn one_panel_per_controller_with_its_percentiles() {
        use crate::sequence::Controller;
        let mpc: Vec<f64> = (0..100).map(|k| 20.0 + f64::from(k)).collect();
        let runs = [
            run(Controller::Mpc, &mpc),
            run(Controller::PiRaw, &[0.0, 1.5, 2.5]),
        ];
        let s = figure(&runs, Some(0.5)).unwrap();
        assert!(
            s.contains("mpc: 100 steps, p50 69.0 µs, p99 118.0 µs, max 119.0 µs"),
            "{s}"
        );
        assert!(
            s.contains("budget = 10000 µs"),
            "the budget marker on the MPC panel"
        );
        assert!(s.contains("pi_raw: 3 steps") && s.contains("1 at ≤ 0 µs not binned"));
        assert_eq!(
            s.matches("budget =").count(),
            1,
            "no budget on the PI panel"
        );
        assert_eq!(s.matches("p99 =").count(), 2);
    }

    #[test]
    fn no_runs_no_figure() {
        assert!(figure(&[], Some(0.5)).is_none());
    }
}
