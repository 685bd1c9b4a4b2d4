//! Property: whatever the configuration check accepts (`Config::parse`, what
//! `gateway config --check` runs) every command can set up: the bus-load
//! budget, the path profile, and the sequencer of every plan with its
//! tracking set-up (path, controllers, models) build without a panic. The
//! configurations are the default one with up to three numeric values
//! replaced: by extremes (0, −1, 1e300, 1e-300, 2^32, 2^63, inf, nan) or by
//! the original scaled by 10^k.

use std::path::Path;

use gateway::config::Config;
use gateway::sequence::{Plan, Sequencer};
use proptest::prelude::*;

const DEFAULT: &str = include_str!("../config/default.toml");

/// Lines of the default file of the form `key = NUMBER`: (line, key, value).
fn numeric_lines() -> Vec<(usize, String, f64)> {
    DEFAULT
        .lines()
        .enumerate()
        .filter_map(|(i, l)| {
            let (k, v) = l.split_once(" = ")?;
            let v = v.split('#').next()?.trim();
            let x = v.parse::<f64>().ok()?;
            (!k.starts_with('#') && !k.contains(' ')).then(|| (i, k.to_owned(), x))
        })
        .collect()
}

/// How one value is replaced.
#[derive(Debug, Clone)]
enum Mutation {
    Extreme(&'static str),
    Scale(i32),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        prop::sample::select(vec![
            "0",
            "-1",
            "1",
            "1e300",
            "-1e300",
            "1e-300",
            "4294967296",
            "9223372036854775807",
            "inf",
            "nan",
            "0.5",
        ])
        .prop_map(Mutation::Extreme),
        (-12i32..=12).prop_map(Mutation::Scale),
    ]
}

fn mutate(lines: &[(usize, String, f64)], picks: &[(usize, Mutation)]) -> String {
    let mut text: Vec<String> = DEFAULT.lines().map(str::to_owned).collect();
    for (pick, m) in picks {
        let (i, key, x) = &lines[pick % lines.len()];
        let value = match m {
            Mutation::Extreme(v) => (*v).to_owned(),
            Mutation::Scale(k) => {
                let y = x * 10f64.powi(*k);
                if x.fract() == 0.0 && y.fract() == 0.0 && y.abs() < 9.0e18 {
                    format!("{}", y as i64)
                } else {
                    format!("{y:e}")
                }
            }
        };
        text[*i] = format!("{key} = {value}");
    }
    text.join("\n")
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn every_accepted_configuration_sets_up_every_command(
        picks in prop::collection::vec((0usize..10_000, mutation()), 1..=3)
    ) {
        let lines = numeric_lines();
        prop_assume!(!lines.is_empty());
        let text = mutate(&lines, &picks);
        if let Ok(cfg) = Config::parse(&text, Path::new("prop.toml")) {
            let _ = cfg.bus_load();
            let _ = cfg.tracking.profile_limits();
            for plan in [
                Plan::Home,
                Plan::Calibrate,
                Plan::Run,
                Plan::Track,
                Plan::Compare,
                Plan::Identify,
            ] {
                let _ = Sequencer::new(plan, cfg.clone());
            }
        }
    }
}

#[test]
fn the_default_file_has_numeric_lines_to_mutate() {
    let lines = numeric_lines();
    assert!(lines.len() > 40, "{} numeric lines", lines.len());
    assert!(lines.iter().any(|(_, k, _)| k == "sync_period_us"));
    // the unmutated default is accepted and sets up
    let cfg = Config::parse(DEFAULT, Path::new("default.toml")).expect("default accepted");
    assert!(Sequencer::new(Plan::Run, cfg).is_ok());
}

#[test]
fn every_single_value_changed_alone_that_is_accepted_sets_up() {
    let lines = numeric_lines();
    let mut accepted = 0;
    let mut tried = 0;
    for pick in 0..lines.len() {
        for m in [
            Mutation::Scale(-1),
            Mutation::Scale(1),
            Mutation::Scale(3),
            Mutation::Extreme("0"),
            Mutation::Extreme("1e300"),
        ] {
            tried += 1;
            let text = mutate(&lines, &[(pick, m)]);
            if let Ok(cfg) = Config::parse(&text, Path::new("sweep.toml")) {
                accepted += 1;
                let _ = cfg.bus_load();
                for plan in [Plan::Home, Plan::Run, Plan::Identify] {
                    let _ = Sequencer::new(plan, cfg.clone());
                }
            }
        }
    }
    println!("{accepted} of {tried} single changes accepted, every one set up");
    // the sweep exercises the set-up, not only the refusals
    assert!(accepted * 5 > tried, "{accepted} of {tried} accepted");
}
