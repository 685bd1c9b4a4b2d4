//! `gateway tune --controller ROW`: the reproducible tuning of a tracking
//! row on the simulated world, against the truth: a PI row's gains (kp, ki,
//! kd) or an MPC row's weights (Qy, Qv and the disturbance estimate's gain),
//! with the same seeds, the same sessions and the same criteria, so that
//! neither controller of the comparison is tuned harder than the other.
//!
//! What it does: for each tuning seed (default 101–104, never an evaluation
//! seed: those are 1–10) it starts the simulated world (`drive-sim up
//! --seed S --initial-pose random` on a socketcand hub on a free loopback
//! port, plus any `--world-arg`), and runs ONE gateway session (`gateway
//! compare --identify --pace fast --rows ...`): bring-up, homing,
//! calibration and the on-line geometric identification once (as the demo
//! tracks: with the nominal geometry a ~1 mm anchor error would dominate
//! every candidate's error and hide the gains' effect), then every
//! candidate as its own tracking row, one after the other, re-settling at
//! the path start between them (the tracking stage's rows,
//! [`crate::sequence::tracking`]). A candidate that goes unstable is ended
//! early by `tracking.row_abort_error_m` (set to 5 mm here) so that the
//! session goes on. Each candidate is judged from the session's
//! `summary.json`, i.e. from the truth log at every SYNC
//! ([`crate::report::tracking`]).
//!
//! The search: stage 1 a coarse grid, stage 2 a refinement grid around
//! stage 1's best, each stage on every tuning seed. PI rows: kp × kd ×
//! ki/kp, log-spaced, then each gain × {0.7, 1, 1.4} (ki × {0.5, 1, 2}).
//! MPC rows (paper eq. 11–12; Qu stays, so Qy/Qu sets how hard the MPC
//! pulls, Qv damps, the disturbance gain sets how fast the estimate
//! follows what the model lacks): the row's Qy × {0.25, 1, 4}, Qv × {0.1,
//! 1, 10}, disturbance gain × {0.5, 1, 2.5}, then each × {0.5, 1, 2}. The
//! choice: the smallest mean true RMS position error over the seeds among
//! the candidates that on every seed (a) finished the path (not aborted),
//! (b) show no sustained oscillation at rest (`rest_ripple_um` ≤
//! `--max-ripple-um` and `rest_torque_ripple_nm` ≤ `--max-torque-ripple-nm`)
//! and (c) kept their peak torque below 95 % of `limits.torque_limit_nm`
//! (never saturated).
//!
//! Output in `--out`: `tune.json` (every candidate, every seed, its
//! metrics, feasibility and the reason when not), `tuned.toml` (the chosen
//! row table with the command that produced it in a comment, to paste into
//! `gateway/config/default.toml`), each session's report directory; the
//! chosen values and the command on stdout.
//!
//! What it does not do: change an MPC row's Ts or horizon (they are the
//! row: the paper's Ts = 20 ms, N = 10, or the faster rate's), run in
//! parallel (one world at a time: the machine has two cores), or look at
//! the truth during a run (only the report does).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde_json::{Value, json};

use crate::config::{Config, DEFAULT_TOML, FeedforwardSetting, Law, RowConfig};

/// One candidate gain set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// N·m per m.
    pub kp: f64,
    /// N·m per m·s.
    pub ki: f64,
    /// N·m per m/s.
    pub kd: f64,
}

/// An MPC candidate: the weights of paper eq. 11–12 that are tuned (Qu
/// stays fixed: only the ratios matter) and the disturbance estimate's gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcKnobs {
    /// Qy: x, y in 1/m², φ in 1/rad².
    pub qy: [f64; 3],
    /// Qv: ẋ, ẏ in s²/m², φ̇ in s²/rad².
    pub qv: [f64; 3],
    /// Disturbance estimate gain per period, (0, 1].
    pub disturbance_gain: f64,
}

/// One candidate of a tuning stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Candidate {
    /// A PI row's gains.
    Pi(Gains),
    /// An MPC row's weights.
    Mpc(MpcKnobs),
}

impl Candidate {
    /// The row table the candidate runs as: the template with its values.
    pub fn row(&self, template: &RowConfig) -> RowConfig {
        match *self {
            Candidate::Pi(g) => RowConfig {
                kp_nm_per_m: Some(g.kp),
                ki_nm_per_m_s: Some(g.ki),
                kd_nm_s_per_m: Some(g.kd),
                ..template.clone()
            },
            Candidate::Mpc(k) => RowConfig {
                qy: Some(k.qy),
                qv: Some(k.qv),
                disturbance_gain: Some(k.disturbance_gain),
                ..template.clone()
            },
        }
    }

    /// The candidate's values for tune.json.
    fn values(&self) -> Value {
        match *self {
            Candidate::Pi(g) => {
                json!({"kp_nm_per_m": g.kp, "ki_nm_per_m_s": g.ki, "kd_nm_s_per_m": g.kd})
            }
            Candidate::Mpc(k) => {
                json!({"qy": k.qy, "qv": k.qv, "disturbance_gain": k.disturbance_gain})
            }
        }
    }

    /// One line for the console.
    fn describe(&self) -> String {
        match *self {
            Candidate::Pi(g) => format!("kp {} ki {} kd {}", g.kp, g.ki, g.kd),
            Candidate::Mpc(k) => format!(
                "qy {:?} qv {:?} disturbance gain {}",
                k.qy, k.qv, k.disturbance_gain
            ),
        }
    }
}

/// What `gateway tune` was asked to do.
#[derive(Debug, Clone)]
pub struct TuneOptions {
    /// The row whose law and template are tuned (a PI or an MPC row).
    pub row: String,
    /// Tuning seeds.
    pub seeds: Vec<u64>,
    /// Base configuration (the built-in default when absent).
    pub config: Option<PathBuf>,
    /// Output directory.
    pub out: PathBuf,
    /// The drive-sim binary.
    pub drive_sim: PathBuf,
    /// Extra arguments of `drive-sim up` (e.g. `--ideal`).
    pub world_args: Vec<String>,
    /// Largest position ripple at rest, µm.
    pub max_ripple_um: f64,
    /// Largest torque ripple at rest, N·m.
    pub max_torque_ripple_nm: f64,
    /// The command line, for the record.
    pub command: String,
}

/// The coarse grid of stage 1: kp log-spaced over 20–320 N·m/m, kd 1–9
/// N·m·s/m, ki = kp × {1, 4} /s (30 sets).
pub fn coarse_grid() -> Vec<Gains> {
    let mut v = Vec::new();
    for kp in [20.0, 40.0, 80.0, 160.0, 320.0] {
        for kd in [1.0, 3.0, 9.0] {
            for r in [1.0, 4.0] {
                v.push(Gains { kp, ki: kp * r, kd });
            }
        }
    }
    v
}

/// The refinement grid of stage 2 around `g`: kp, kd × {0.7, 1, 1.4},
/// ki × {0.5, 1, 2} (27 sets, `g` among them).
pub fn refine_grid(g: Gains) -> Vec<Gains> {
    let mut v = Vec::new();
    for fp in [0.7, 1.0, 1.4] {
        for fd in [0.7, 1.0, 1.4] {
            for fi in [0.5, 1.0, 2.0] {
                v.push(Gains {
                    kp: round3(g.kp * fp),
                    ki: round3(g.ki * fi),
                    kd: round3(g.kd * fd),
                });
            }
        }
    }
    v
}

/// The coarse grid of stage 1 of an MPC row whose weights are `k`: Qy ×
/// {0.25, 1, 4}, Qv × {0.1, 1, 10}, disturbance gain × {0.5, 1, 2.5} (27
/// sets, `k` among them).
pub fn mpc_coarse_grid(k: MpcKnobs) -> Vec<MpcKnobs> {
    mpc_grid(k, [0.25, 1.0, 4.0], [0.1, 1.0, 10.0], [0.5, 1.0, 2.5])
}

/// The refinement grid of stage 2 around `k`: each × {0.5, 1, 2} (27 sets).
pub fn mpc_refine_grid(k: MpcKnobs) -> Vec<MpcKnobs> {
    mpc_grid(k, [0.5, 1.0, 2.0], [0.5, 1.0, 2.0], [0.5, 1.0, 2.0])
}

fn mpc_grid(k: MpcKnobs, fy: [f64; 3], fv: [f64; 3], fg: [f64; 3]) -> Vec<MpcKnobs> {
    let scale = |w: [f64; 3], f: f64| w.map(|x| round3(x * f));
    let mut v = Vec::new();
    for y in fy {
        for vv in fv {
            for g in fg {
                v.push(MpcKnobs {
                    qy: scale(k.qy, y),
                    qv: scale(k.qv, vv),
                    // The estimate's gain is a share per period: at most 1.
                    disturbance_gain: round3((k.disturbance_gain * g).min(1.0)),
                });
            }
        }
    }
    v
}

/// Three significant digits (so that the gains in the files read cleanly).
fn round3(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let e = v.abs().log10().floor() as i32 - 2;
    if e < 0 {
        let s = 10f64.powi(-e);
        (v * s).round() / s
    } else {
        let s = 10f64.powi(e);
        (v / s).round() * s
    }
}

/// Parses `101-104` or `101,102,105` (or a mix).
pub fn parse_seeds(s: &str) -> Result<Vec<u64>, String> {
    let mut v = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (u64, u64) = (
                    a.trim()
                        .parse()
                        .map_err(|_| format!("`{part}`: not a seed range"))?,
                    b.trim()
                        .parse()
                        .map_err(|_| format!("`{part}`: not a seed range"))?,
                );
                if b < a || b - a > 1000 {
                    return Err(format!(
                        "`{part}`: expected A-B with A ≤ B, at most 1000 seeds"
                    ));
                }
                v.extend(a..=b);
            }
            None => v.push(part.parse().map_err(|_| format!("`{part}`: not a seed"))?),
        }
    }
    if v.is_empty() {
        return Err("no seeds".into());
    }
    Ok(v)
}

/// The evaluation seeds, which tuning must not use.
pub const EVALUATION_SEEDS: std::ops::RangeInclusive<u64> = 1..=10;

/// The candidate's judgement on one seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// True RMS position error (every SYNC), mm.
    pub rms_mm: f64,
    /// Why it is not acceptable, if it is not.
    pub reject: Option<String>,
}

/// Judges one row entry of `summary.json`'s `tracking`.
pub fn judge(
    row: &Value,
    torque_limit_nm: f64,
    max_ripple_um: f64,
    max_torque_ripple_nm: f64,
) -> Verdict {
    let f = |k: &str| row.get(k).and_then(Value::as_f64);
    let rms = f("rms_error_mm").unwrap_or(f64::NAN);
    let reject = if row.is_null() {
        Some("not run (the session stopped before it)".to_owned())
    } else if let Some(why) = row.get("aborted").and_then(Value::as_str) {
        Some(format!("aborted: {why}"))
    } else if !rms.is_finite() {
        Some("no true error (no truth log?)".to_owned())
    } else if f("peak_torque_nm").is_none_or(|p| p > 0.95 * torque_limit_nm) {
        Some(format!(
            "peak torque {:.3} N·m above 95 % of the limit {torque_limit_nm} N·m",
            f("peak_torque_nm").unwrap_or(f64::NAN)
        ))
    } else if f("rest_ripple_um").is_none_or(|r| r > max_ripple_um) {
        Some(format!(
            "oscillation at rest: position ripple {:.2} µm > {max_ripple_um} µm",
            f("rest_ripple_um").unwrap_or(f64::NAN)
        ))
    } else if f("rest_torque_ripple_nm").is_none_or(|r| r > max_torque_ripple_nm) {
        Some(format!(
            "oscillation at rest: torque ripple {:.4} N·m > {max_torque_ripple_nm} N·m",
            f("rest_torque_ripple_nm").unwrap_or(f64::NAN)
        ))
    } else {
        None
    };
    Verdict {
        rms_mm: rms,
        reject,
    }
}

/// The session's configuration: the base with the candidates as rows and the
/// row abort on.
fn session_config(
    base: &str,
    template: &RowConfig,
    names: &[String],
    candidates: &[Candidate],
) -> anyhow::Result<String> {
    let mut v: toml::Table = toml::from_str(base).context("the base configuration is not TOML")?;
    let tracking = v
        .get_mut("tracking")
        .and_then(toml::Value::as_table_mut)
        .context("the base configuration has no [tracking]")?;
    tracking.insert("row_abort_error_m".into(), toml::Value::Float(0.005));
    // A loaded machine (tuning takes minutes on both cores) can delay the
    // simulated drives' TPDOs past the default watchdogs, which would end
    // the session and lose the candidates after it. In fast pace the cycle
    // waits for the TPDOs, so longer timeouts change no control decision:
    // the timeouts scripts/vcan-guest.sh uses under emulation.
    let bus = v
        .get_mut("bus")
        .and_then(toml::Value::as_table_mut)
        .context("the base configuration has no [bus]")?;
    for (k, val) in [
        ("heartbeat_timeout_ms", 2000),
        ("tpdo_timeout_ms", 3000),
        ("tpdo_grace_ms", 1000),
        ("rpdo_event_timer_ms", 5000),
        ("max_missed_tpdo_cycles", 10),
    ] {
        bus.insert(k.into(), toml::Value::Integer(val));
    }
    let tracking = v
        .get_mut("tracking")
        .and_then(toml::Value::as_table_mut)
        .context("the base configuration has no [tracking]")?;
    let rows = tracking
        .get_mut("rows")
        .and_then(toml::Value::as_table_mut)
        .context("the base configuration has no [tracking.rows]")?;
    for (n, c) in names.iter().zip(candidates) {
        let row = toml::Value::try_from(c.row(template))?;
        rows.insert(n.clone(), row);
    }
    Ok(toml::to_string(&v)?)
}

/// A free TCP port on loopback.
fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

/// Stops a child this process started: SIGTERM (drive-sim up stops its
/// processes on it), then waits up to 10 s, then kills.
fn stop(child: &mut Child) {
    let pid = child.id().to_string();
    let _ = Command::new("kill").args(["-TERM", &pid]).status();
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(10) {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// One session: the world for `seed`, the gateway comparing `rows`; returns
/// the summary.
fn session(
    opts: &TuneOptions,
    dir: &Path,
    seed: u64,
    config: &str,
    rows: &[String],
) -> anyhow::Result<Value> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let cfg_path = dir.join("gateway.toml");
    std::fs::write(&cfg_path, config)?;
    let port = free_port()?;
    let bus = format!("socketcand://127.0.0.1:{port}/can0");
    let cal = dir.join("calibration.toml");
    let truth = dir.join("truth.csv");
    let _ = std::fs::remove_file(&cal);
    let log = std::fs::File::create(dir.join("drive-sim.log"))?;
    let mut sim = Command::new(&opts.drive_sim)
        .arg("up")
        // a fast-pace world (docs/ARCHITECTURE.md, bus::sched)
        .arg("--sched-batch")
        .args([
            "--bus",
            &bus,
            "--seed",
            &seed.to_string(),
            "--initial-pose",
            "random",
        ])
        .arg("--truth")
        .arg(&truth)
        .arg("--calibration")
        .arg(&cal)
        .args(&opts.world_args)
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("{}: cannot start drive-sim", opts.drive_sim.display()))?;
    let t = Instant::now();
    while !cal.exists() {
        if t.elapsed() > Duration::from_secs(30) || matches!(sim.try_wait(), Ok(Some(_))) {
            stop(&mut sim);
            bail!(
                "seed {seed}: the simulator did not start; see {}",
                dir.join("drive-sim.log").display()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let exe = std::env::current_exe().context("the gateway's own path")?;
    let out = std::fs::File::create(dir.join("gateway.out"))?;
    let err = std::fs::File::create(dir.join("gateway.log"))?;
    let status = Command::new(exe)
        .args(["compare", "--identify", "--bus", &bus, "--pace", "fast"])
        .arg("--config")
        .arg(&cfg_path)
        .arg("--calibration-data")
        .arg(&cal)
        .arg("--truth")
        .arg(&truth)
        .arg("--report-dir")
        .arg(dir)
        .arg("--rows")
        .arg(rows.join(","))
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .status();
    stop(&mut sim);
    let status = status.context("cannot run the gateway")?;
    let summary = dir.join("summary.json");
    let text = std::fs::read_to_string(&summary).with_context(|| {
        format!(
            "seed {seed}: no {} (gateway exit {status})",
            summary.display()
        )
    })?;
    let v: Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", summary.display()))?;
    if !status.success() {
        tracing::warn!(seed, %status, failure = %v["failure"], "the session did not finish every row");
    }
    Ok(v)
}

/// A stage: every candidate on every seed. Returns per candidate the
/// verdicts per seed.
fn stage(
    opts: &TuneOptions,
    base: &str,
    template: &RowConfig,
    limit: f64,
    tag: &str,
    candidates: &[Candidate],
    log: &mut Vec<Value>,
) -> anyhow::Result<Vec<Vec<Verdict>>> {
    let names: Vec<String> = (0..candidates.len())
        .map(|i| format!("tune_{tag}_{i:03}"))
        .collect();
    let config = session_config(base, template, &names, candidates)?;
    let mut out = vec![Vec::new(); candidates.len()];
    for &seed in &opts.seeds {
        let dir = opts.out.join(format!("{tag}-seed-{seed}"));
        let started = Instant::now();
        eprintln!(
            "tune: stage {tag}, seed {seed}: {} candidates in one session ({})",
            candidates.len(),
            dir.display()
        );
        let s = session(opts, &dir, seed, &config, &names)?;
        let world = s["run"]["world"].clone();
        for (i, (n, c)) in names.iter().zip(candidates).enumerate() {
            let row = &s["tracking"][n.as_str()];
            let v = judge(row, limit, opts.max_ripple_um, opts.max_torque_ripple_nm);
            log.push(json!({
                "stage": tag, "seed": seed, "world": world, "row": n,
                "values": c.values(),
                "rms_error_mm": row.get("rms_error_mm"), "max_error_mm": row.get("max_error_mm"),
                "contour_rms_error_mm": row.get("contour_rms_error_mm"),
                "peak_torque_nm": row.get("peak_torque_nm"), "energy_nm2s": row.get("energy_nm2s"),
                "rest_ripple_um": row.get("rest_ripple_um"),
                "rest_torque_ripple_nm": row.get("rest_torque_ripple_nm"),
                "reject": v.reject,
            }));
            out[i].push(v);
        }
        eprintln!(
            "tune: stage {tag}, seed {seed}: done in {:.0} s",
            started.elapsed().as_secs_f64()
        );
    }
    Ok(out)
}

/// The best candidate: smallest mean true RMS among those acceptable on
/// every seed.
fn best<C: Copy>(candidates: &[C], verdicts: &[Vec<Verdict>]) -> Option<(C, f64)> {
    candidates
        .iter()
        .zip(verdicts)
        .filter(|(_, v)| !v.is_empty() && v.iter().all(|x| x.reject.is_none()))
        .map(|(c, v)| (*c, v.iter().map(|x| x.rms_mm).sum::<f64>() / v.len() as f64))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// `gateway tune`.
pub fn run(opts: &TuneOptions) -> anyhow::Result<()> {
    if let Some(s) = opts.seeds.iter().find(|s| EVALUATION_SEEDS.contains(s)) {
        bail!("seed {s} is an evaluation seed (1-10): tune on others (default 101-104)");
    }
    let base = match &opts.config {
        Some(p) => {
            std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?
        }
        None => DEFAULT_TOML.to_owned(),
    };
    let cfg = Config::parse(
        &base,
        opts.config.as_deref().unwrap_or(Path::new("<default>")),
    )?;
    let template = cfg
        .tracking
        .row(&opts.row)
        .with_context(|| format!("tracking.rows.{}: no such row", opts.row))?
        .clone();
    let coarse: Vec<Candidate> = match template.law {
        Law::Mpc => {
            let m = cfg
                .tracking
                .mpc_config(&template, cfg.limits.torque_limit_nm);
            mpc_coarse_grid(MpcKnobs {
                qy: m.qy,
                qv: m.qv,
                disturbance_gain: m.disturbance_gain,
            })
            .into_iter()
            .map(Candidate::Mpc)
            .collect()
        }
        Law::PiProjected | Law::PiRaw => coarse_grid().into_iter().map(Candidate::Pi).collect(),
    };
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create", opts.out.display()))?;
    let limit = cfg.limits.torque_limit_nm;
    let mut log = Vec::new();
    let started = Instant::now();
    let v1 = stage(opts, &base, &template, limit, "s1", &coarse, &mut log)?;
    let Some((b1, r1)) = best(&coarse, &v1) else {
        write_log(opts, &log, None)?;
        bail!(
            "no candidate of the coarse grid is acceptable on every seed; see {}",
            opts.out.join("tune.json").display()
        );
    };
    eprintln!(
        "tune: stage 1 best {}: mean true rms {r1:.4} mm",
        b1.describe()
    );
    let refine: Vec<Candidate> = match b1 {
        Candidate::Pi(g) => refine_grid(g).into_iter().map(Candidate::Pi).collect(),
        Candidate::Mpc(k) => mpc_refine_grid(k).into_iter().map(Candidate::Mpc).collect(),
    };
    let v2 = stage(opts, &base, &template, limit, "s2", &refine, &mut log)?;
    let (chosen, rms) = match best(&refine, &v2) {
        Some((b2, r2)) if r2 < r1 => (b2, r2),
        _ => (b1, r1),
    };
    let result = json!({
        "row": opts.row,
        "law": template.law,
        "values": chosen.values(),
        "mean_true_rms_error_mm": rms,
        "seeds": opts.seeds,
        "command": opts.command,
        "wall_time_s": started.elapsed().as_secs_f64(),
        "criteria": {
            "objective": "smallest mean true RMS position error over the seeds (truth log, every SYNC)",
            "max_rest_ripple_um": opts.max_ripple_um,
            "max_rest_torque_ripple_nm": opts.max_torque_ripple_nm,
            "max_peak_torque_share_of_limit": 0.95,
            "not_aborted": true,
        },
    });
    write_log(opts, &log, Some(&result))?;
    let row = chosen.row(&template);
    let toml_text = tuned_toml(&opts.command, rms, &opts.seeds, &opts.row, &row)?;
    std::fs::write(opts.out.join("tuned.toml"), &toml_text)?;
    println!("{toml_text}");
    let feedforward = match (template.law, template.feedforward) {
        (Law::Mpc, _) => "",
        (_, FeedforwardSetting::Model) => " (feed-forward model)",
        (_, FeedforwardSetting::None) => " (feed-forward none)",
    };
    println!(
        "tune: {} {}{feedforward}, mean true rms {rms:.4} mm over seeds {:?}, in {:.0} s",
        opts.row,
        chosen.describe(),
        opts.seeds,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `tuned.toml`: the chosen row as `[tracking.rows.NAME]`, with the command
/// and the result in comments.
fn tuned_toml(
    command: &str,
    rms: f64,
    seeds: &[u64],
    name: &str,
    row: &RowConfig,
) -> anyhow::Result<String> {
    let mut rows = toml::Table::new();
    rows.insert(name.to_owned(), toml::Value::try_from(row)?);
    let mut tracking = toml::Table::new();
    tracking.insert("rows".into(), toml::Value::Table(rows));
    let mut top = toml::Table::new();
    top.insert("tracking".into(), toml::Value::Table(tracking));
    Ok(format!(
        "# Tuned by: {command}\n# mean true RMS {rms:.4} mm over seeds {seeds:?} (truth log, every SYNC); see tune.json\n{}",
        toml::to_string(&top)?
    ))
}

fn write_log(opts: &TuneOptions, log: &[Value], result: Option<&Value>) -> anyhow::Result<()> {
    let v = json!({ "result": result, "command": opts.command, "candidates": log });
    std::fs::write(
        opts.out.join("tune.json"),
        serde_json::to_string_pretty(&v)?,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_parse_and_evaluation_seeds_are_refused() {
        assert_eq!(parse_seeds("101-104").unwrap(), vec![101, 102, 103, 104]);
        assert_eq!(parse_seeds("101, 103-104").unwrap(), vec![101, 103, 104]);
        assert!(parse_seeds("4-2").is_err());
        assert!(parse_seeds("x").is_err());
        assert!(parse_seeds("").is_err());
        let opts = TuneOptions {
            row: "pi_projected".into(),
            seeds: vec![101, 5],
            config: None,
            out: std::env::temp_dir().join("gw-tune-never"),
            drive_sim: "drive-sim".into(),
            world_args: vec![],
            max_ripple_um: 5.0,
            max_torque_ripple_nm: 0.02,
            command: String::new(),
        };
        let e = run(&opts).unwrap_err().to_string();
        assert!(e.contains("seed 5 is an evaluation seed"), "{e}");
    }

    #[test]
    fn grids_cover_the_ranges_and_refine_around_the_best() {
        let g = coarse_grid();
        assert_eq!(g.len(), 30);
        assert!(g.iter().any(|x| x.kp == 20.0) && g.iter().any(|x| x.kp == 320.0));
        let b = Gains {
            kp: 80.0,
            ki: 320.0,
            kd: 4.0,
        };
        let r = refine_grid(b);
        assert_eq!(r.len(), 27);
        assert!(r.contains(&b));
        assert!(r.contains(&Gains {
            kp: 56.0,
            ki: 160.0,
            kd: 5.6
        }));
    }

    #[test]
    fn the_mpc_grids_scale_the_rows_weights_and_load() {
        let cfg = Config::load(None).unwrap();
        let t = cfg.tracking.row("mpc_fast").unwrap().clone();
        let m = cfg.tracking.mpc_config(&t, 1.0);
        let k = MpcKnobs {
            qy: m.qy,
            qv: m.qv,
            disturbance_gain: m.disturbance_gain,
        };
        let g = mpc_coarse_grid(k);
        assert_eq!(g.len(), 27);
        assert!(g.contains(&k));
        assert!(g.iter().any(|c| c.qy[0] == 4.0 * k.qy[0]
            && c.qv[2] == 0.1 * k.qv[2]
            && c.disturbance_gain == 2.5 * k.disturbance_gain));
        let r = mpc_refine_grid(k);
        assert_eq!(r.len(), 27);
        assert!(r.iter().all(|c| c.disturbance_gain <= 1.0));
        // Every candidate is a valid row of the session's configuration and
        // runs with its own weights.
        let names: Vec<String> = (0..g.len()).map(|i| format!("tune_s1_{i:03}")).collect();
        let cands: Vec<Candidate> = g.iter().copied().map(Candidate::Mpc).collect();
        let text = session_config(DEFAULT_TOML, &t, &names, &cands).unwrap();
        let c = Config::parse(&text, Path::new("tune.toml")).unwrap();
        for (n, k) in names.iter().zip(&g) {
            let row = c.tracking.row(n).unwrap();
            assert_eq!(
                (row.sample_period_us, row.horizon),
                (t.sample_period_us, t.horizon)
            );
            let m = c.tracking.mpc_config(row, 1.0);
            assert_eq!(
                (m.qy, m.qv, m.disturbance_gain),
                (k.qy, k.qv, k.disturbance_gain)
            );
        }
    }

    #[test]
    fn judging_rejects_aborted_saturated_and_oscillating_rows() {
        let ok = json!({"rms_error_mm": 0.1, "peak_torque_nm": 0.2, "rest_ripple_um": 1.0, "rest_torque_ripple_nm": 0.001, "aborted": null});
        assert_eq!(
            judge(&ok, 1.0, 5.0, 0.02),
            Verdict {
                rms_mm: 0.1,
                reject: None
            }
        );
        let mut v = ok.clone();
        v["aborted"] = json!("estimated error above tracking.row_abort_error_m");
        assert!(
            judge(&v, 1.0, 5.0, 0.02)
                .reject
                .unwrap()
                .starts_with("aborted")
        );
        let mut v = ok.clone();
        v["peak_torque_nm"] = json!(1.0);
        assert!(
            judge(&v, 1.0, 5.0, 0.02)
                .reject
                .unwrap()
                .contains("peak torque")
        );
        let mut v = ok.clone();
        v["rest_ripple_um"] = json!(9.0);
        assert!(
            judge(&v, 1.0, 5.0, 0.02)
                .reject
                .unwrap()
                .contains("position ripple")
        );
        let mut v = ok.clone();
        v["rest_torque_ripple_nm"] = json!(0.05);
        assert!(
            judge(&v, 1.0, 5.0, 0.02)
                .reject
                .unwrap()
                .contains("torque ripple")
        );
        assert!(judge(&Value::Null, 1.0, 5.0, 0.02).reject.is_some());
        let gains = [
            Gains {
                kp: 1.0,
                ki: 1.0,
                kd: 1.0,
            },
            Gains {
                kp: 2.0,
                ki: 2.0,
                kd: 2.0,
            },
        ];
        let good = |r: f64| Verdict {
            rms_mm: r,
            reject: None,
        };
        let bad = Verdict {
            rms_mm: 0.01,
            reject: Some("x".into()),
        };
        // The second has the smaller error but fails one seed: the first wins.
        let v = vec![vec![good(0.3), good(0.5)], vec![good(0.1), bad]];
        assert_eq!(best(&gains, &v), Some((gains[0], 0.4)));
    }

    #[test]
    fn the_session_configuration_adds_the_candidates_and_loads() {
        let cfg = Config::load(None).unwrap();
        let t = cfg.tracking.row("pi_projected").unwrap().clone();
        let names = vec!["tune_s1_000".to_owned(), "tune_s1_001".to_owned()];
        let gains = [
            Gains {
                kp: 10.0,
                ki: 20.0,
                kd: 1.0,
            },
            Gains {
                kp: 30.0,
                ki: 40.0,
                kd: 2.0,
            },
        ];
        let cands = gains.map(Candidate::Pi);
        let text = session_config(DEFAULT_TOML, &t, &names, &cands).unwrap();
        let c = Config::parse(&text, Path::new("tune.toml")).unwrap();
        assert_eq!(c.tracking.row_abort_error_m, 0.005);
        assert_eq!(c.bus.tpdo_timeout_ms, 3000);
        let r = c.tracking.row("tune_s1_001").unwrap();
        assert_eq!(
            (r.kp_nm_per_m, r.ki_nm_per_m_s, r.kd_nm_s_per_m),
            (Some(30.0), Some(40.0), Some(2.0))
        );
        assert_eq!(r.law, t.law);
        assert_eq!(r.feedforward, t.feedforward);
        assert_eq!(c.tracking.row("mpc"), cfg.tracking.row("mpc"));
        // tuned.toml names the row's table in full.
        let text = tuned_toml("gateway tune", 0.1, &[101], "pi_projected", &t).unwrap();
        assert!(text.starts_with("# Tuned by: gateway tune\n"), "{text}");
        let v: toml::Table = toml::from_str(&text).unwrap();
        let back: RowConfig = v["tracking"]["rows"]["pi_projected"]
            .clone()
            .try_into()
            .unwrap();
        assert_eq!(back, t);
    }
}
