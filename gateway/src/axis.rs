//! Commissioning one axis: `gateway axis jog` and `gateway axis home`
//! (README, "Commissioning one axis").
//!
//! Bring-up configures every node as for a run (docs/ARCHITECTURE.md, "The
//! master"), but walks only the chosen node to Operation enabled; the other
//! three stay in Switch on disabled (their RPDO1 controlword is Disable
//! voltage, 0x0000, CiA 402-2 §6.3.2), so their legs are free to follow: on
//! the redundant 4×RPR robot three holding legs would fix the pose, and the
//! moving one would push against them.
//!
//! - **jog**: the leg moves at `--velocity` for `--for`, then stops. Where
//!   the drive offers profile velocity (0x6502 bit 2; `--mode auto`, or
//!   `--mode pv`) it runs mode 3 (CiA 402-2 §6.5): 0x6083/0x6084 from
//!   `homing.acceleration_m_per_s2`, 0x60FF written by SDO at the start and
//!   set to zero after the time. Else (or `--mode cst`) cyclic synchronous
//!   torque with the gateway's velocity loop (the slow-crossing PI of
//!   `calibration.approach_velocity`, plus the seekers' Coulomb feed-forward
//!   `homing.friction_feedforward_nm`), the reference ramped at
//!   `homing.acceleration_m_per_s2`.
//! - **home**: the drive's own homing (mode 6, a method of its 0x60E3, CiA
//!   402-2 §6.6): 0x6098 method, 0x6099:1/2 speeds (`homing.speed_m_per_s`,
//!   `calibration.approach_speed_m_per_s`), 0x609A acceleration, then
//!   controlword bit 4 until the statusword shows homing attained (bit 12)
//!   and target reached (bit 10), or homing error (bit 13).
//!
//! Limits, checked before anything moves: the velocity within
//! `limits.speed_limit_m_per_s`; the travel |velocity| × duration within the
//! leg's stroke (`robot.geometry.stroke_max_m − stroke_min_m`); the node one
//! of `bus.node_ids`; a real bus needs `--enable-motion`. While moving, every
//! cycle: any drive's fault bit, any limit switch, any leg faster than the
//! speed limit, the jogged leg further than the commanded travel plus
//! [`TRAVEL_MARGIN_M`], or the chosen drive leaving Operation enabled stops
//! all drives (quick stop, as every run ends). Before homing the gateway
//! knows no leg's absolute length (incremental encoders), so the stroke is
//! guarded by the travel bound and the drives' limit switches, not by a
//! position; the workspace likewise (the free legs follow the platform).
//!
//! The per-cycle decisions ([`Jog`], [`DriveHoming`]) are pure; [`run`]
//! is the driver over the master's cyclic exchange.

use std::time::Duration;

use protocol::NodeId;
use protocol::cia402::{Controlword, PowerState, Statusword};
use protocol::process_data::{Rpdo1, TouchProbeFunction};

use crate::config::{Config, DRIVES, Units};
use crate::control::VelocityPi;
use crate::exit::BadInput;
use crate::master::{Pace, bringup, cycle, link};
use crate::sequence::{Inputs, Settle};

/// How far past the commanded travel the jogged leg may get before
/// everything stops, m.
pub const TRAVEL_MARGIN_M: f64 = 0.002;
/// After the reference is back at zero, how long the leg may take to come
/// to rest, s.
const STOP_TIMEOUT_S: f64 = 2.0;
/// Controlword Enable operation (CiA 402-2 §6.3.2), and with bit 4 set
/// (homing operation start, mode 6).
const ENABLE_OPERATION: u16 = 0x000F;
const HOMING_START: u16 = 0x001F;
/// Controlword Disable voltage: the other drives stay in Switch on disabled.
const DISABLE_VOLTAGE: u16 = 0x0000;

/// `gateway axis`.
#[derive(Debug, clap::Subcommand)]
pub enum AxisCommand {
    /// Move one leg at a velocity for a time, the other drives disabled and
    /// free to follow.
    ///
    /// Example: gateway axis jog --node 2 --velocity 5 --for 1s --bus vcan0
    Jog {
        /// The node (one of bus.node_ids).
        #[arg(long)]
        node: u8,
        /// Leg velocity, mm/s (positive lengthens the leg); at most
        /// limits.speed_limit_m_per_s.
        #[arg(long, allow_hyphen_values = true)]
        velocity: f64,
        /// How long, e.g. 1s, 500ms.
        #[arg(long = "for", value_parser = bus::hub_faults::parse_duration)]
        duration: Duration,
        /// `auto`: profile velocity where the drive offers it (0x6502 bit 2),
        /// else `cst` (the gateway's velocity loop); or either, forced.
        #[arg(long, value_enum, default_value_t = JogMode::Auto)]
        mode: JogMode,
        #[command(flatten)]
        common: AxisArgs,
    },
    /// Run one drive's own homing (mode 6, a method of its 0x60E3), the
    /// other drives disabled and free to follow.
    ///
    /// Example: gateway axis home --node 3 --method 20 --bus vcan0
    Home {
        /// The node (one of bus.node_ids).
        #[arg(long)]
        node: u8,
        /// The homing method (CiA 402-2 0x6098), one the drive offers.
        #[arg(long, allow_hyphen_values = true)]
        method: i8,
        #[command(flatten)]
        common: AxisArgs,
    },
}

/// What `jog` and `home` share.
#[derive(Debug, clap::Args)]
pub struct AxisArgs {
    /// The bus, as for `gateway run` (`-i`; `GATEWAY_BUS` when absent).
    #[arg(short = 'i', long, env = "GATEWAY_BUS")]
    pub bus: String,
    /// Configuration file (TOML); the built-in default when absent.
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// SYNC pacing: `realtime` or `fast` (a simulated world only).
    #[arg(long, value_enum, default_value_t = Pace::Realtime)]
    pub pace: Pace,
    /// Allow enabling the drive on a bus that is not virtual (see
    /// docs/REAL-DRIVES.md's safety checklist first).
    #[arg(long)]
    pub enable_motion: bool,
}

/// How a jog commands the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum JogMode {
    /// Profile velocity where the drive offers it, else CST.
    Auto,
    /// Profile velocity (mode 3), 0x60FF by SDO.
    Pv,
    /// Cyclic synchronous torque with the gateway's velocity loop.
    Cst,
}

/// What one cycle asks of the drives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisOutputs {
    /// 0x6040 per drive.
    pub controlword: [u16; DRIVES],
    /// Torque per drive, N·m.
    pub torque_nm: [f64; DRIVES],
    /// Profile velocity: write this 0x60FF (counts/s) to the moving drive now.
    pub velocity_setpoint: Option<i32>,
}

/// How a commissioning move stands after a cycle.
#[derive(Debug, Clone, PartialEq)]
pub enum AxisStatus {
    /// Still moving.
    Running,
    /// Finished: what it did.
    Done(String),
    /// Stopped by a check: why.
    Failed(String),
}

/// The checks of every cycle (module docs): a fault, a limit switch, a leg
/// over the speed limit, as the sequence makes them.
fn guard(inputs: &Inputs, limit_counts_per_s: f64) -> Option<String> {
    crate::sequence::safety(inputs, limit_counts_per_s).map(|f| f.to_string())
}

fn outputs_for(leg: usize, cw: u16, torque_nm: f64) -> AxisOutputs {
    let mut o = AxisOutputs {
        controlword: [DISABLE_VOLTAGE; DRIVES],
        torque_nm: [0.0; DRIVES],
        velocity_setpoint: None,
    };
    o.controlword[leg] = cw;
    o.torque_nm[leg] = torque_nm;
    o
}

/// A jog of one leg (module docs): pure, one call per SYNC.
#[derive(Debug, Clone)]
pub struct Jog {
    leg: usize,
    /// Profile velocity (the drive ramps; 0x60FF set at start and stop).
    pv: bool,
    pv_sent: u8,
    v_target: f64,
    run_s: f64,
    accel: f64,
    dt: f64,
    pi: VelocityPi,
    friction_nm: f64,
    /// limits.speed_limit_m_per_s in counts/s.
    limit_cps: f64,
    settle_cps: f64,
    settle_cycles: u64,
    units: Units,
    max_travel_m: f64,
    start_counts: Option<i32>,
    k: u64,
    v_ref: f64,
    stopping_since: Option<u64>,
    /// Every leg at rest, from positions (the free ones too).
    settle: Settle,
}

impl Jog {
    /// Checks the request against the limits (module docs); errors name the
    /// setting they break.
    pub fn new(
        cfg: &Config,
        leg: usize,
        v_m_per_s: f64,
        duration: Duration,
        pv: bool,
    ) -> Result<Jog, String> {
        let speed_limit = cfg.limits.speed_limit_m_per_s;
        if !v_m_per_s.is_finite() || v_m_per_s == 0.0 {
            return Err("--velocity: a non-zero number of mm/s".into());
        }
        if v_m_per_s.abs() > speed_limit {
            return Err(format!(
                "--velocity {:.1} mm/s is above limits.speed_limit_m_per_s ({:.1} mm/s)",
                v_m_per_s * 1e3,
                speed_limit * 1e3
            ));
        }
        let run_s = duration.as_secs_f64();
        if run_s <= 0.0 {
            return Err("--for: a duration above zero".into());
        }
        let g = &cfg.robot.geometry;
        let stroke = g.stroke_max_m[leg] - g.stroke_min_m[leg];
        let travel = v_m_per_s.abs() * run_s;
        if travel > stroke {
            return Err(format!(
                "--velocity × --for = {:.1} mm of travel is more than leg {}'s whole stroke \
                 (robot.geometry.stroke_max_m − stroke_min_m = {:.1} mm)",
                travel * 1e3,
                leg + 1,
                stroke * 1e3
            ));
        }
        let dt = cfg.cycle_period_s();
        let accel = cfg.homing.acceleration_m_per_s2.max(1e-6);
        let units = cfg.node_units(leg);
        Ok(Jog {
            leg,
            pv,
            pv_sent: 0,
            v_target: v_m_per_s,
            run_s,
            accel,
            dt,
            pi: VelocityPi::new(cfg.calibration.approach_velocity),
            friction_nm: cfg.homing.friction_feedforward_nm,
            limit_cps: speed_limit / units.m_per_count,
            settle_cps: cfg.homing.settle_speed_m_per_s / units.m_per_count,
            settle_cycles: (cfg.homing.settle_time_s / dt).ceil().max(1.0) as u64,
            units,
            // the ramps add at most v²/a of travel
            max_travel_m: travel + v_m_per_s * v_m_per_s / accel + TRAVEL_MARGIN_M,
            start_counts: None,
            k: 0,
            v_ref: 0.0,
            stopping_since: None,
            settle: Settle::default(),
        })
    }

    /// One cycle.
    pub fn step(&mut self, inputs: &Inputs) -> (AxisOutputs, AxisStatus) {
        let zero = outputs_for(self.leg, ENABLE_OPERATION, 0.0);
        if let Some(why) = guard(inputs, self.limit_cps) {
            return (zero, AxisStatus::Failed(why));
        }
        let d = &inputs.drives[self.leg];
        let u = self.units;
        let start = *self.start_counts.get_or_insert(d.position_counts);
        let travel = f64::from(d.position_counts.wrapping_sub(start)) * u.m_per_count;
        if travel.abs() > self.max_travel_m {
            return (
                zero,
                AxisStatus::Failed(format!(
                    "drive {}: {:.1} mm of travel, more than the {:.1} mm commanded (+ ramps \
                     and {:.0} mm margin)",
                    self.leg + 1,
                    travel * 1e3,
                    (self.max_travel_m - TRAVEL_MARGIN_M) * 1e3,
                    TRAVEL_MARGIN_M * 1e3
                )),
            );
        }
        // A few cycles for the enabled statusword to come (TPDO2 is event-driven).
        if self.k > 10
            && Statusword(d.statusword).power_state() != Some(PowerState::OperationEnabled)
        {
            return (
                zero,
                AxisStatus::Failed(format!(
                    "drive {}: left Operation enabled (statusword {:#06x})",
                    self.leg + 1,
                    d.statusword
                )),
            );
        }
        let t = self.k as f64 * self.dt;
        let target = if t < self.run_s { self.v_target } else { 0.0 };
        let step = self.accel * self.dt;
        self.v_ref += (target - self.v_ref).clamp(-step, step);
        let v = f64::from(d.velocity_counts_per_s) * u.m_per_count;
        self.k += 1;
        if target == 0.0 && self.v_ref == 0.0 {
            let since = *self.stopping_since.get_or_insert(self.k);
            if self
                .settle
                .update(inputs, self.settle_cps, self.settle_cycles, self.dt)
            {
                return (
                    zero,
                    AxisStatus::Done(format!(
                        "drive {}: jogged {:+.3} mm in {:.3} s simulated ({} cycles), at rest \
                         (commanded {:+.1} mm/s for {:.3} s: {:+.3} mm)",
                        self.leg + 1,
                        travel * 1e3,
                        t,
                        self.k,
                        self.v_target * 1e3,
                        self.run_s,
                        self.v_target * self.run_s * 1e3
                    )),
                );
            }
            if (self.k - since) as f64 * self.dt > STOP_TIMEOUT_S {
                return (
                    zero,
                    AxisStatus::Failed(format!(
                        "drive {}: still moving at {:.2} mm/s {STOP_TIMEOUT_S} s after the jog",
                        self.leg + 1,
                        v * 1e3
                    )),
                );
            }
        }
        if self.pv {
            // The drive ramps itself; v_ref mirrors its demand (the same
            // acceleration) for the stop and the travel bound.
            let mut o = zero;
            let want = match self.pv_sent {
                0 => Some(self.v_target),
                1 if target == 0.0 => Some(0.0),
                _ => None,
            };
            if let Some(w) = want {
                o.velocity_setpoint = Some((w / u.m_per_count).round() as i32);
                self.pv_sent += 1;
            }
            return (o, AxisStatus::Running);
        }
        let ff = if self.v_ref == 0.0 {
            0.0
        } else {
            self.friction_nm * self.v_ref.signum()
        };
        let tau = self.pi.update(self.v_ref, v, self.dt) + ff;
        (
            outputs_for(self.leg, ENABLE_OPERATION, tau),
            AxisStatus::Running,
        )
    }
}

/// A drive's own homing (mode 6) seen from the master: pure, one call per
/// SYNC.
#[derive(Debug, Clone)]
pub struct DriveHoming {
    leg: usize,
    method: i8,
    /// limits.speed_limit_m_per_s in counts/s.
    limit_cps: f64,
    dt: f64,
    timeout_cycles: u64,
    /// An unchanged TPDO2 comes at least once per event timer: after this
    /// many cycles the statusword held is one sent after the start.
    fresh_after: u64,
    seen_in_progress: bool,
    k: u64,
}

impl DriveHoming {
    /// The homing of `leg` by `method`, within `homing.timeout_s`.
    pub fn new(cfg: &Config, leg: usize, method: i8) -> DriveHoming {
        let dt = cfg.cycle_period_s();
        let ms =
            f64::from(cfg.bus.tpdo2_event_timer_ms) + f64::from(cfg.bus.tpdo2_inhibit_us) * 1e-3;
        DriveHoming {
            leg,
            method,
            limit_cps: cfg.limits.speed_limit_m_per_s / cfg.node_units(leg).m_per_count,
            dt,
            timeout_cycles: (cfg.homing.timeout_s / dt).ceil() as u64,
            fresh_after: (ms * 1e-3 / dt).ceil() as u64 + 2,
            seen_in_progress: false,
            k: 0,
        }
    }

    /// One cycle.
    pub fn step(&mut self, inputs: &Inputs) -> (AxisOutputs, AxisStatus) {
        let run = outputs_for(self.leg, HOMING_START, 0.0);
        if let Some(why) = guard(inputs, self.limit_cps) {
            return (run, AxisStatus::Failed(why));
        }
        let d = &inputs.drives[self.leg];
        let sw = d.statusword;
        self.k += 1;
        let (attained, reached, error) = (sw & 0x1000 != 0, sw & 0x0400 != 0, sw & 0x2000 != 0);
        if !attained {
            self.seen_in_progress = true;
        }
        let fresh = self.seen_in_progress || self.k > self.fresh_after;
        let t = self.k as f64 * self.dt;
        if fresh && error {
            return (
                run,
                AxisStatus::Failed(format!(
                    "drive {}: homing error (statusword {sw:#06x}) after {t:.3} s, method {}",
                    self.leg + 1,
                    self.method
                )),
            );
        }
        if fresh && attained && reached {
            return (
                run,
                AxisStatus::Done(format!(
                    "drive {}: homed by method {} in {t:.3} s simulated ({} cycles); position \
                     {} counts",
                    self.leg + 1,
                    self.method,
                    self.k,
                    d.position_counts
                )),
            );
        }
        if self.k > self.timeout_cycles {
            return (
                run,
                AxisStatus::Failed(format!(
                    "drive {}: not homed within homing.timeout_s ({t:.0} s; statusword {sw:#06x})",
                    self.leg + 1
                )),
            );
        }
        (run, AxisStatus::Running)
    }
}

/// Which move.
#[derive(Debug)]
enum Move {
    Jog(Jog),
    Home(DriveHoming),
}

impl Move {
    fn leg(&self) -> usize {
        match self {
            Move::Jog(j) => j.leg,
            Move::Home(h) => h.leg,
        }
    }

    fn step(&mut self, inputs: &Inputs) -> (AxisOutputs, AxisStatus) {
        match self {
            Move::Jog(j) => j.step(inputs),
            Move::Home(h) => h.step(inputs),
        }
    }
}

/// Run `gateway axis …`; the line it prints on success.
pub async fn run(cmd: AxisCommand) -> anyhow::Result<String> {
    let (node, common) = match &cmd {
        AxisCommand::Jog { node, common, .. } | AxisCommand::Home { node, common, .. } => {
            (*node, common)
        }
    };
    let cfg = Config::load(common.config.as_deref())?;
    let nodes = cfg.bus.node_ids;
    let Some(leg) = nodes.iter().position(|n| n.get() == node) else {
        return Err(BadInput(format!(
            "--node {node}: not one of bus.node_ids {:?}",
            nodes.map(NodeId::get)
        ))
        .into());
    };
    // Checked before the bus is opened (the mode is chosen after bring-up).
    let mut mv = match &cmd {
        AxisCommand::Jog {
            velocity, duration, ..
        } => Move::Jog(Jog::new(&cfg, leg, velocity * 1e-3, *duration, false).map_err(BadInput)?),
        AxisCommand::Home { method, .. } => Move::Home(DriveHoming::new(&cfg, leg, *method)),
    };
    let jog_mode = match &cmd {
        AxisCommand::Jog { mode, .. } => *mode,
        AxisCommand::Home { .. } => JogMode::Cst,
    };
    let spec: bus::BusSpec = common.bus.parse()?;
    let real_bus = crate::profile::motion_needs_consent(&spec);
    let the_node = nodes[leg];
    let bus = bus::Bus::open_str(&common.bus).await?;
    let mut link = link::Link::new(bus, &nodes, cfg.bus.sdo_timeout());
    link.set_shutdown(crate::master::catch_signals());
    link.master
        .set_lockstep_supervision(common.pace == Pace::Fast);
    if cfg.bus.master_heartbeat_ms > 0
        && let Ok(me) = NodeId::new(cfg.bus.master_node_id)
    {
        let now = link.now();
        link.master
            .start_heartbeat(me, cfg.bus.master_heartbeat_ms, now);
    }
    let bopts = bringup::BringupOptions {
        dry_run: false,
        real_bus,
        simulator_only: !real_bus && !common.enable_motion,
        enable_only: Some(the_node),
        store: false,
    };
    let result = async {
        let ids = link.bring_up(&cfg, bopts).await?;
        if let (Move::Home(h), Some(id)) = (&mv, ids.get(leg)) {
            if !id.homing_methods.contains(&h.method) {
                return Err(crate::exit::Refused(format!(
                    "node {node}: homing method {} is not in its 0x60E3 {:?}",
                    h.method, id.homing_methods
                ))
                .into());
            }
            prepare_homing(&mut link, &cfg, the_node, leg, h.method).await?;
        }
        if let (Move::Jog(j), Some(id)) = (&mut mv, ids.get(leg)) {
            let offered = id.supported_modes & (1 << 2) != 0;
            j.pv = match jog_mode {
                JogMode::Auto => offered,
                JogMode::Cst => false,
                JogMode::Pv if offered => true,
                JogMode::Pv => {
                    return Err(crate::exit::Refused(format!(
                        "node {node}: --mode pv, but its 0x6502 ({:#x}) has no profile velocity \
                         (bit 2)",
                        id.supported_modes
                    ))
                    .into());
                }
            };
            if j.pv {
                prepare_profile_velocity(&mut link, &cfg, the_node, leg).await?;
            }
            let mode = if j.pv { "profile velocity" } else { "CST" };
            tracing::info!(node, mode, "jog");
        }
        drive(&mut link, &cfg, &nodes, common.pace, &mut mv).await
    }
    .await;
    crate::master::stop_all(&mut link, &nodes).await;
    link.close().await;
    result
}

/// Mode 3 with its ramps and a zero target velocity (CiA 402-2 §6.5).
async fn prepare_profile_velocity(
    link: &mut link::Link,
    cfg: &Config,
    node: NodeId,
    leg: usize,
) -> anyhow::Result<()> {
    let accel = counts(cfg, leg, cfg.homing.acceleration_m_per_s2);
    let writes: [(u16, u8, Vec<u8>); 4] = [
        (0x6083, 0, accel.to_le_bytes().to_vec()),
        (0x6084, 0, accel.to_le_bytes().to_vec()),
        (0x60FF, 0, 0i32.to_le_bytes().to_vec()),
        (0x6060, 0, 3i8.to_le_bytes().to_vec()),
    ];
    write_all(link, node, &writes).await
}

/// Mode 6 with the method, the speeds and the acceleration (CiA 402-2 §6.6).
async fn prepare_homing(
    link: &mut link::Link,
    cfg: &Config,
    node: NodeId,
    leg: usize,
    method: i8,
) -> anyhow::Result<()> {
    let cps = |m: f64| counts(cfg, leg, m);
    let writes: [(u16, u8, Vec<u8>); 5] = [
        (0x6098, 0, method.to_le_bytes().to_vec()),
        (
            0x6099,
            1,
            cps(cfg.homing.speed_m_per_s).to_le_bytes().to_vec(),
        ),
        (
            0x6099,
            2,
            cps(cfg.calibration.approach_speed_m_per_s)
                .to_le_bytes()
                .to_vec(),
        ),
        (
            0x609A,
            0,
            cps(cfg.homing.acceleration_m_per_s2).to_le_bytes().to_vec(),
        ),
        (0x6060, 0, 6i8.to_le_bytes().to_vec()),
    ];
    write_all(link, node, &writes).await
}

/// `m` (per s or per s²) of leg `leg` in counts, at least 1.
fn counts(cfg: &Config, leg: usize, m: f64) -> u32 {
    let u = cfg.node_units(leg);
    (m / u.m_per_count).round().clamp(1.0, f64::from(u32::MAX)) as u32
}

/// Expedited downloads to `node`, in order; the first failure is the error.
async fn write_all(
    link: &mut link::Link,
    node: NodeId,
    writes: &[(u16, u8, Vec<u8>)],
) -> anyhow::Result<()> {
    for (index, sub, bytes) in writes {
        let batch = link.start_sdo_writes(&[node], *index, *sub, bytes).await;
        for (_, r) in link.finish_sdo_writes(batch).await {
            r.map_err(|e| anyhow::anyhow!("node {node}: writing {index:#06x}:{sub}: {e}"))?;
        }
    }
    Ok(())
}

/// The cyclic exchange of the move: RPDO1 of every drive each SYNC (the
/// chosen one enabled, the others Disable voltage), until it ends.
async fn drive(
    link: &mut link::Link,
    cfg: &Config,
    nodes: &[NodeId; DRIVES],
    pace: Pace,
    mv: &mut Move,
) -> anyhow::Result<String> {
    let period = cfg.bus.sync_period();
    link.master.start_cycling(cycle::settings(cfg, pace));
    let units: [Units; DRIVES] = std::array::from_fn(|k| cfg.node_units(k));
    let mut pacer = match pace {
        Pace::Realtime => Some(crate::master::pacer::Pacer::start(period)?),
        Pace::Fast => None,
    };
    let mut held = Vec::with_capacity(DRIVES);
    let end = loop {
        if let Some(p) = pacer.as_mut() {
            p.tick().await;
        }
        let (_, inputs, _) = match link.exchange_cycle(&mut held).await {
            Ok(c) => c,
            Err(e) => break Err(anyhow::Error::new(e)),
        };
        let (out, mut status) = mv.step(&inputs);
        // Profile velocity: 0x60FF by SDO, without blocking the cycle; a
        // refused or unanswered write ends the move (and the travel bound
        // stops a leg whose stop did not arrive).
        let node = nodes[mv.leg()];
        if let Some(v) = out.velocity_setpoint {
            let now = link.now();
            let bytes = v.to_le_bytes();
            let attempts = cfg.bus.sdo_attempts;
            if let Err(e) = link
                .master
                .start_sdo(now, node, 0x60FF, 0, Some(&bytes), attempts)
            {
                status = AxisStatus::Failed(format!("node {node}: writing 0x60FF: {e}"));
            }
        }
        if let Some(Err(e)) = link.take_sdo(node) {
            status = AxisStatus::Failed(format!("node {node}: writing 0x60FF: {e}"));
        }
        let stop = !matches!(status, AxisStatus::Running);
        for k in 0..DRIVES {
            let torque = if stop {
                0
            } else {
                units[k].torque_permille(out.torque_nm[k])
            };
            held.push(
                Rpdo1 {
                    controlword: Controlword(out.controlword[k]),
                    target_torque: torque,
                    touch_probe_function: TouchProbeFunction(0),
                }
                .frame(nodes[k]),
            );
        }
        if pace == Pace::Realtime || stop {
            let sent = link.send_all(&held).await;
            held.clear();
            if let Err(e) = sent {
                break Err(anyhow::Error::new(e));
            }
        }
        match status {
            AxisStatus::Running => {}
            AxisStatus::Done(line) => break Ok(line),
            AxisStatus::Failed(why) => break Err(anyhow::anyhow!("{why}: all drives stopped")),
        }
    };
    link.master.stop_cycling();
    end
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::DriveSample;

    const ENABLED: u16 = 0x0237;

    fn cfg() -> Config {
        Config::load(None).unwrap()
    }

    fn inputs(leg: usize, counts: i32, cps: i32, sw: u16) -> Inputs {
        let mut i = Inputs::default();
        for d in &mut i.drives {
            d.statusword = 0x0240;
        }
        i.drives[leg] = DriveSample {
            position_counts: counts,
            velocity_counts_per_s: cps,
            statusword: sw,
            ..DriveSample::default()
        };
        i
    }

    #[test]
    fn a_jog_beyond_the_limits_is_refused_naming_the_setting() {
        let c = cfg();
        let e = Jog::new(&c, 1, 0.1, Duration::from_secs(1), false).unwrap_err();
        assert!(e.contains("limits.speed_limit_m_per_s"), "{e}");
        let e = Jog::new(&c, 1, 0.05, Duration::from_secs(20), false).unwrap_err();
        assert!(e.contains("stroke"), "{e}");
        assert!(Jog::new(&c, 1, 0.0, Duration::from_secs(1), false).is_err());
        assert!(Jog::new(&c, 1, 0.005, Duration::ZERO, false).is_err());
    }

    /// The reference ramps up, holds, ramps down; only the jogged drive is
    /// enabled; a leg at rest afterwards ends it.
    #[test]
    fn a_jog_enables_one_drive_ramps_and_ends_at_rest() {
        let c = cfg();
        let u = c.node_units(1);
        let v = 0.005;
        let mut j = Jog::new(&c, 1, v, Duration::from_millis(500), false).unwrap();
        let cps = (v / u.m_per_count) as i32;
        let mut counts = 0i32;
        let mut torques = Vec::new();
        let mut k = 0;
        let done = loop {
            // an ideal leg that follows the reference
            let i = inputs(1, counts, if j.v_ref != 0.0 { cps } else { 0 }, ENABLED);
            let (o, s) = j.step(&i);
            assert_eq!(o.controlword, [0, 0x000F, 0, 0]);
            assert_eq!(
                (o.torque_nm[0], o.torque_nm[2], o.torque_nm[3]),
                (0.0, 0.0, 0.0)
            );
            torques.push(o.torque_nm[1]);
            if j.v_ref != 0.0 {
                counts += cps / 500;
            }
            match s {
                AxisStatus::Running => {}
                other => break other,
            }
            k += 1;
            assert!(k < 5000, "no end");
        };
        assert!(
            matches!(&done, AxisStatus::Done(l) if l.contains("at rest")),
            "{done:?}"
        );
        assert!(torques.iter().any(|t| *t > 0.0));
    }

    /// Profile velocity: 0x60FF once at the start and once (zero) after the
    /// time; no torque.
    #[test]
    fn a_profile_velocity_jog_writes_the_target_velocity_twice() {
        let c = cfg();
        let u = c.node_units(3);
        let mut j = Jog::new(&c, 3, -0.004, Duration::from_millis(100), true).unwrap();
        let mut setpoints = Vec::new();
        for k in 0..200u64 {
            let (o, s) = j.step(&inputs(3, 0, 0, ENABLED));
            assert_eq!(o.torque_nm, [0.0; 4]);
            assert_eq!(o.controlword, [0, 0, 0, 0x000F]);
            if let Some(v) = o.velocity_setpoint {
                setpoints.push((k, v));
            }
            if s != AxisStatus::Running {
                break;
            }
        }
        let v = (-0.004 / u.m_per_count).round() as i32;
        assert_eq!(setpoints, [(0, v), (50, 0)], "at the start, at 0.1 s");
    }

    #[test]
    fn a_fault_a_limit_switch_or_too_much_travel_stops_the_jog() {
        let c = cfg();
        let mut j = Jog::new(&c, 0, 0.005, Duration::from_millis(500), false).unwrap();
        let mut i = inputs(0, 0, 0, ENABLED);
        i.drives[2].statusword = 0x0218; // Fault
        assert!(matches!(j.step(&i).1, AxisStatus::Failed(w) if w.contains("drive 3")));
        let mut j = Jog::new(&c, 0, 0.005, Duration::from_millis(500), false).unwrap();
        let mut i = inputs(0, 0, 0, ENABLED);
        i.drives[3].digital_inputs = 0b10;
        assert!(matches!(j.step(&i).1, AxisStatus::Failed(w) if w.contains("limit switch")));
        let mut j = Jog::new(&c, 0, 0.005, Duration::from_millis(500), false).unwrap();
        assert_eq!(j.step(&inputs(0, 0, 0, ENABLED)).1, AxisStatus::Running);
        // 10 mm away after one cycle: more than 2.5 mm + ramps + margin
        let far = (0.01 / c.node_units(0).m_per_count) as i32;
        assert!(
            matches!(j.step(&inputs(0, far, 0, ENABLED)).1, AxisStatus::Failed(w) if w.contains("travel"))
        );
    }

    #[test]
    fn drive_homing_waits_for_a_fresh_attained_and_reports_errors() {
        let c = cfg();
        let mut h = DriveHoming::new(&c, 2, 20);
        // a stale "attained" from before the start is not taken
        let stale = inputs(2, 0, 0, ENABLED | 0x1400);
        for _ in 0..h.fresh_after {
            let (o, s) = h.step(&stale);
            assert_eq!(o.controlword, [0, 0, 0x001F, 0]);
            assert_eq!(s, AxisStatus::Running);
        }
        // in progress, then attained and target reached
        assert_eq!(h.step(&inputs(2, 0, 100, ENABLED)).1, AxisStatus::Running);
        let mut h2 = DriveHoming::new(&c, 2, 20);
        assert_eq!(h2.step(&inputs(2, 0, 0, ENABLED)).1, AxisStatus::Running);
        assert!(
            matches!(h2.step(&inputs(2, 7, 0, ENABLED | 0x1400)).1, AxisStatus::Done(l) if l.contains("position 7"))
        );
        let mut h3 = DriveHoming::new(&c, 2, 20);
        assert_eq!(h3.step(&inputs(2, 0, 0, ENABLED)).1, AxisStatus::Running);
        assert!(
            matches!(h3.step(&inputs(2, 0, 0, ENABLED | 0x2000)).1, AxisStatus::Failed(w) if w.contains("homing error"))
        );
    }
}
