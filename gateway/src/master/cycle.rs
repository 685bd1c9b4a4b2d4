//! The SYNC-paced cycle (docs/ARCHITECTURE.md, "Time model"): SYNC k → the TPDOs of SYNC k (until a
//! per-cycle deadline; one that does not come is held at its last value and
//! counted, more than `bus.max_missed_tpdo_cycles` in a row of one node stop
//! the run) → the sequence's step → RPDO1 to each drive; the torque computed
//! from the TPDOs of SYNC k acts from SYNC k+1. `--pace fast` sends the next
//! SYNC as soon as the cycle's work is done; `--pace realtime` waits for a
//! timer at the cycle period. Touch-probe values are read by SDO, without
//! blocking the cycle, when TPDO2's 0x60B9 shows a newly stored latch.
//! Any lost heartbeat, EMCY, fault or failed phase ends the loop; the caller
//! then stops every drive.

use protocol::cia402::Controlword;
use protocol::process_data::{Rpdo1, TouchProbeFunction};
use protocol::{Frame, NodeId};

use super::link::Link;
use super::machine::CycleSettings;
use super::{MasterError, Pace};
use crate::config::Config;
use crate::sequence::{DRIVES, Outputs, Sequencer, Status};

pub use crate::sequence::Row;

/// The rows of a run: kept for the report, and streamed to telemetry.csv
/// as they are recorded ([`crate::report::TelemetryStream`]).
#[derive(Debug)]
pub struct Recorder {
    rows: Vec<Row>,
    stream: Option<crate::report::TelemetryStream>,
}

impl Recorder {
    /// The most rows kept in memory (the stream gets every row).
    pub const MAX_ROWS: usize = 4_000_000;

    /// Room for `capacity` rows (at most 1 000 000 reserved up front).
    pub fn new(capacity: usize, stream: Option<crate::report::TelemetryStream>) -> Self {
        Recorder {
            rows: Vec::with_capacity(capacity.min(1_000_000)),
            stream,
        }
    }

    /// Record one row.
    pub fn push(&mut self, row: Row) {
        if let Some(s) = self.stream.as_mut() {
            s.write(&row);
        }
        if self.rows.len() < Self::MAX_ROWS {
            self.rows.push(row);
        }
    }

    /// The rows kept.
    pub fn rows(&self) -> &[Row] {
        &self.rows
    }

    /// Flush and close the stream; true when telemetry.csv holds every row
    /// (so the report need not write it again).
    pub fn close_stream(&mut self) -> bool {
        self.stream
            .take()
            .is_some_and(crate::report::TelemetryStream::finish)
    }
}

/// How the loop ended.
#[derive(Debug)]
pub enum LoopEnd {
    /// The plan finished.
    Done,
    /// The sequence failed (a status, with its reason).
    Failed(crate::sequence::Failure),
    /// The bus or a drive failed.
    Alarm(MasterError),
}

pub use super::machine::TpdoStats;

/// Run `seq` until it finishes or fails; every row goes to `rows`, the
/// missing TPDOs are added to `tpdo`. A row's cycle is its SYNC's number
/// on the link (a restart after a recovery goes on counting).
pub async fn run(
    link: &mut Link,
    cfg: &Config,
    nodes: &[NodeId; DRIVES],
    seq: &mut Sequencer,
    pace: Pace,
    rows: &mut Recorder,
    tpdo: &mut TpdoStats,
) -> LoopEnd {
    let mut held = Vec::with_capacity(DRIVES + 1);
    let end = cycles(link, cfg, nodes, seq, pace, rows, &mut held).await;
    *tpdo = link.master.tpdo_stats().clone();
    link.master.stop_cycling();
    // The last cycle's RPDOs, held for a SYNC that does not come.
    if !held.is_empty()
        && let Err(e) = link.send_all(&held).await
        && !matches!(end, LoopEnd::Alarm(_))
    {
        return LoopEnd::Alarm(e);
    }
    end
}

/// The exchange's settings of a run at `pace`. The deadline for the TPDOs of
/// a SYNC: realtime, three quarters of the SYNC period (at most
/// bus.tpdo_timeout_ms) from the SYNC, the rest is the cycle's work; fast
/// (lockstep), the world steps when the drives have the SYNC, then every
/// drive publishes at once, so up to bus.tpdo_timeout_ms for the first TPDO,
/// then bus.tpdo_grace_ms for the rest (the state machine's exchange,
/// master/machine.rs).
pub fn settings(cfg: &Config, pace: Pace) -> CycleSettings {
    let period = cfg.bus.sync_period();
    let tpdo_timeout = cfg.bus.tpdo_timeout();
    CycleSettings {
        lockstep: pace == Pace::Fast,
        first_wait: match pace {
            Pace::Realtime => (period * 3 / 4).min(tpdo_timeout),
            Pace::Fast => tpdo_timeout,
        },
        grace: cfg.bus.tpdo_grace(),
        max_missed_in_row: cfg.bus.max_missed_tpdo_cycles,
        tpdo2_every_sync: !cfg.bus.tpdo2_event_driven(),
        tpdo2_deadline_cycles: cfg.bus.tpdo2_deadline_cycles(),
    }
}

/// The cycle loop of [`run`]. In fast pace a cycle's RPDO1s wait in `held`
/// and go out in one write with the next SYNC, in the same order as before
/// (RPDOs, then SYNC): one wake-up of the hub and of every drive a cycle
/// instead of two (BENCHMARKS.md, "Where a cycle's time goes"). In realtime
/// pace they go out at once, in one write.
#[allow(clippy::too_many_arguments)]
async fn cycles(
    link: &mut Link,
    cfg: &Config,
    nodes: &[NodeId; DRIVES],
    seq: &mut Sequencer,
    pace: Pace,
    rows: &mut Recorder,
    held: &mut Vec<Frame>,
) -> LoopEnd {
    let period = cfg.bus.sync_period();
    link.master.start_cycling(settings(cfg, pace));
    let units: [crate::config::Units; DRIVES] = std::array::from_fn(|k| cfg.node_units(k));
    let mut out = Outputs::default();
    // Realtime: the SYNC clock thread (µs timer; tokio's is 1 ms).
    let mut pacer = match pace {
        Pace::Realtime => match super::pacer::Pacer::start(period) {
            Ok(p) => Some(p),
            Err(e) => return LoopEnd::Alarm(MasterError::Pacer(e.to_string())),
        },
        Pace::Fast => None,
    };
    // Progress: a spinner on a terminal, plain lines otherwise (crate::progress).
    let mut progress = crate::progress::Progress::new(period);
    loop {
        if let Some(p) = pacer.as_mut() {
            p.tick().await;
        }
        let (cycle, inputs, missing_now) = match link.exchange_cycle(held).await {
            Ok(c) => c,
            Err(e) => return LoopEnd::Alarm(e),
        };
        if let Some(e) = link.master.take_overrun() {
            return LoopEnd::Alarm(e);
        }
        let status = seq.step(&inputs, &mut out);
        progress.cycle(cycle, seq.phase_name());
        // RPDO1: controlword Enable operation (0x000F), torque, probe function.
        for k in 0..DRIVES {
            let torque = match status {
                Status::Failed(_) => 0,
                _ => units[k].torque_permille(out.torque_nm[k]),
            };
            let rpdo = Rpdo1 {
                controlword: Controlword(0x000F),
                target_torque: torque,
                touch_probe_function: TouchProbeFunction(out.probe_function[k]),
            };
            held.push(rpdo.frame(nodes[k]));
        }
        if pace == Pace::Realtime {
            let sent = link.send_all(held).await;
            held.clear();
            if let Err(e) = sent {
                return LoopEnd::Alarm(e);
            }
        }
        rows.push(Row {
            cycle,
            phase: seq.phase_name(),
            inputs,
            outputs: out,
            tpdo_missing: missing_now,
        });
        match status {
            Status::Running => {}
            Status::Done => return LoopEnd::Done,
            Status::Failed(f) => return LoopEnd::Failed(f),
        }
    }
}

/// Recovery after a fault (docs/RELIABILITY.md): the master's walk of
/// every drive from wherever it is (Fault, Quick stop active, …) to
/// Operation enabled by RPDO1 (zero torque), one SYNC of the cyclic
/// exchange per step, so that the RPDOs keep flowing (a drive's RPDO event
/// timer stays fed) ([`super::machine::Master::recovery_step`]). Fails
/// naming the first node not enabled within `bus.enable_timeout_ms`; a lost
/// heartbeat or an EMCY meanwhile fails it too.
pub async fn reenable(link: &mut Link, cfg: &Config, pace: Pace) -> Result<(), MasterError> {
    let now = link.now();
    let settings = CycleSettings {
        lockstep: pace == Pace::Fast,
        first_wait: cfg.bus.tpdo_timeout(),
        grace: cfg.bus.tpdo_grace(),
        max_missed_in_row: u32::MAX,
        tpdo2_every_sync: !cfg.bus.tpdo2_event_driven(),
        tpdo2_deadline_cycles: None,
    };
    link.master
        .start_recovery(now, settings, cfg.bus.enable_timeout());
    let mut none = Vec::new();
    loop {
        let step = match link.exchange_cycle(&mut none).await {
            Ok((_, inputs, missing)) => {
                let now = link.now();
                link.master.recovery_step(now, &inputs, missing)
            }
            Err(e) => Some(Err(e)),
        };
        match step {
            // The next controlwords, sent at once (not with the next SYNC).
            None => link.send_all(&[]).await?,
            Some(r) => {
                link.master.stop_cycling();
                return r;
            }
        }
    }
}
