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

use std::time::Duration;

use protocol::cia402::{Controlword, PowerState, Statusword, Target, next_controlword};
use protocol::message::Message;
use protocol::process_data::{Rpdo1, TouchProbeFunction, Tpdo1, Tpdo2};
use protocol::sdo::Transfer;
use protocol::sync::SyncMessage;
use protocol::{Frame, NodeId};
use tokio::time::Instant;

use super::link::Link;
use super::{MasterError, Pace};
use crate::config::Config;
use crate::sequence::probe::Latch;
use crate::sequence::{DRIVES, DriveSample, Inputs, Outputs, Sequencer, Status};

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

const ALL_LATCHES: [Latch; 4] = [Latch::P1Pos, Latch::P1Neg, Latch::P2Pos, Latch::P2Neg];

/// TPDOs that did not come by their cycle's deadline: held, counted, a stop
/// only after more than `max_missed_in_row` cycles in a row.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct TpdoStats {
    /// TPDO frames missing, per leg.
    pub missing_frames: [u64; DRIVES],
    /// Of those, frames that came later, before the next SYNC, per leg. In
    /// fast pace such a node is not missing: the lockstep world waits for
    /// it, so a late TPDO is the host being slow, not a lost drive.
    pub late_frames: [u64; DRIVES],
    /// Cycles in which at least one TPDO was missing.
    pub cycles_with_missing: u64,
    /// The longest run of cycles in a row with a TPDO of one node missing.
    pub longest_run_cycles: u32,
    /// `bus.max_missed_tpdo_cycles`: more in a row stop the run.
    pub max_missed_in_row: u32,
}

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
    let end = cycles(link, cfg, nodes, seq, pace, rows, tpdo, &mut held).await;
    // The last cycle's RPDOs, held for a SYNC that does not come.
    if !held.is_empty()
        && let Err(e) = link.send_all(&held).await
        && !matches!(end, LoopEnd::Alarm(_))
    {
        return LoopEnd::Alarm(e);
    }
    end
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
    tpdo: &mut TpdoStats,
    held: &mut Vec<Frame>,
) -> LoopEnd {
    let period = Duration::from_micros(u64::from(cfg.bus.sync_period_us));
    // The deadline for the TPDOs of a SYNC. Realtime: three quarters of the
    // SYNC period (at most bus.tpdo_timeout_ms) from the SYNC, the rest is
    // the cycle's work. Fast (lockstep): the
    // world steps when the drives have the SYNC, then every drive publishes
    // at once; so up to bus.tpdo_timeout_ms for the first TPDO, then
    // bus.tpdo_grace_ms for the rest.
    let tpdo_timeout = Duration::from_millis(cfg.bus.tpdo_timeout_ms);
    let first_wait = match pace {
        Pace::Realtime => (period * 3 / 4).min(tpdo_timeout),
        Pace::Fast => tpdo_timeout,
    };
    let grace = Duration::from_millis(cfg.bus.tpdo_grace_ms);
    let mut in_row = [0u32; DRIVES];
    tpdo.max_missed_in_row = cfg.bus.max_missed_tpdo_cycles;
    let units: [crate::config::Units; DRIVES] = std::array::from_fn(|k| cfg.node_units(k));
    let mut samples = [DriveSample::default(); DRIVES];
    let mut values: [[Option<i32>; 4]; DRIVES] = [[None; 4]; DRIVES];
    let mut prev_status = [0u16; DRIVES];
    let mut pending_read: [Option<Latch>; DRIVES] = [None; DRIVES];
    let mut out = Outputs::default();
    // Realtime: the SYNC clock thread (µs timer; tokio's is 1 ms).
    let mut pacer = match pace {
        Pace::Realtime => match super::pacer::Pacer::start(period) {
            Ok(p) => Some(p),
            Err(e) => return LoopEnd::Alarm(MasterError::Pacer(e.to_string())),
        },
        Pace::Fast => None,
    };
    let mut cycle: u64;
    // Progress: a spinner on a terminal, plain lines otherwise (crate::progress).
    let mut progress = crate::progress::Progress::new(period);
    loop {
        if let Some(p) = pacer.as_mut() {
            p.tick().await;
        }
        // Frames that came after the last cycle's deadline (late TPDOs)
        // update the held values before this SYNC; they do not count for it.
        loop {
            match link.recv_until(Instant::now()).await {
                Ok(Some(msg)) => {
                    if let Some((k, _)) = take_tpdo(&msg, nodes, &mut samples) {
                        tpdo.late_frames[k] += 1;
                        // Fast pace (lockstep): the drive is alive and the
                        // world waited for it (docs/ARCHITECTURE.md, "Time
                        // model"), so its run of missing cycles ends here;
                        // one that never comes (crashed, its frames lost)
                        // still stops the run after max_missed_in_row.
                        // Realtime: a late value is as good as none.
                        if pace == Pace::Fast {
                            in_row[k] = 0;
                        }
                    }
                }
                Ok(None) => break,
                Err(e) => return LoopEnd::Alarm(e),
            }
        }
        if let Some(a) = link.alarms().first().copied() {
            return LoopEnd::Alarm(a.error());
        }
        // The cycle number is the SYNC's: every SYNC steps the lockstep world
        // (also those of a quick stop and a recovery), so the numbers stay
        // those of the truth log's rows.
        cycle = link.syncs_sent();
        held.push(SyncMessage::without_counter().emit());
        let sent = link.send_all(held).await;
        held.clear();
        if let Err(e) = sent {
            return LoopEnd::Alarm(e);
        }
        // Collect TPDO1 and TPDO2 of every node until the cycle's deadline;
        // a TPDO that does not come is held (the last value) and counted.
        let mut got = [[false; 2]; DRIVES];
        let sent = Instant::now();
        let mut deadline = sent + first_wait;
        while got.iter().any(|g| !g[0] || !g[1]) && Instant::now() < deadline {
            let msg = match link.recv_until(deadline).await {
                Ok(m) => m,
                Err(e) => return LoopEnd::Alarm(e),
            };
            if let Some(a) = link.alarms().first().copied() {
                return LoopEnd::Alarm(a.error());
            }
            let Some(msg) = msg else { continue };
            if let Some((k, n)) = take_tpdo(&msg, nodes, &mut samples) {
                if pace == Pace::Fast && got.iter().all(|g| !g[0] && !g[1]) {
                    // The world has stepped: every drive publishes now.
                    deadline = deadline.min(Instant::now() + grace);
                }
                got[k][n] = true;
            }
        }
        let mut missing_now = 0u8;
        for k in 0..DRIVES {
            let missed = got[k].iter().filter(|g| !**g).count();
            if missed == 0 {
                in_row[k] = 0;
                continue;
            }
            missing_now += missed as u8;
            tpdo.missing_frames[k] += missed as u64;
            in_row[k] += 1;
            tpdo.longest_run_cycles = tpdo.longest_run_cycles.max(in_row[k]);
        }
        if missing_now > 0 {
            tpdo.cycles_with_missing += 1;
            tracing::debug!(
                cycle,
                missing = missing_now,
                "TPDOs missing, last values held"
            );
        }
        if let Some(k) = (0..DRIVES).find(|k| in_row[*k] > tpdo.max_missed_in_row) {
            return LoopEnd::Alarm(MasterError::TpdosMissing {
                node: nodes[k].get(),
                cycles: in_row[k],
                cycle,
            });
        }
        // Touch-probe values: drop cleared ones, take finished reads, start new ones.
        for k in 0..DRIVES {
            let st = samples[k].probe_status;
            for l in ALL_LATCHES {
                let bit = l.status_bit();
                if st & bit == 0 || prev_status[k] & bit == 0 && values[k][l as usize].is_some() {
                    values[k][l as usize] = None;
                }
            }
            if let Some(r) = link.take_sdo(nodes[k])
                && let Some(l) = pending_read[k].take()
                && let Ok(Transfer::Uploaded { data, .. }) = r
                && data.len() >= 4
                && st & l.status_bit() != 0
            {
                values[k][l as usize] =
                    Some(i32::from_le_bytes([data[0], data[1], data[2], data[3]]));
            }
            if pending_read[k].is_none() && !link.sdo_busy(nodes[k]) {
                let want = ALL_LATCHES
                    .into_iter()
                    .find(|l| st & l.status_bit() != 0 && values[k][*l as usize].is_none());
                if let Some(l) = want
                    && link.start_upload(nodes[k], l.index(), 0).is_ok()
                {
                    pending_read[k] = Some(l);
                }
            }
            prev_status[k] = st;
            samples[k].probe_values = values[k];
        }
        let inputs = Inputs {
            cycle,
            drives: samples,
        };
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

/// Recovery after a fault (docs/RELIABILITY.md): walk every drive from wherever it is
/// (Fault, Quick stop active, …) to Operation enabled by RPDO1 (zero
/// torque), one SYNC per step, so that the RPDOs keep flowing (a drive's
/// RPDO event timer stays fed). Fault reset is the rising edge of
/// controlword bit 7 (CiA 402 transition 15). Fails naming the first node
/// not enabled within `bus.enable_timeout_ms`; a lost heartbeat or an EMCY
/// meanwhile fails it too.
pub async fn reenable(
    link: &mut Link,
    cfg: &Config,
    nodes: &[NodeId; DRIVES],
) -> Result<(), MasterError> {
    let deadline = Instant::now() + Duration::from_millis(cfg.bus.enable_timeout_ms);
    let wait = Duration::from_millis(cfg.bus.tpdo_timeout_ms);
    let mut samples = [DriveSample::default(); DRIVES];
    let mut cw = [Controlword(0); DRIVES];
    loop {
        link.send(SyncMessage::without_counter().emit()).await?;
        let mut got = [false; DRIVES];
        let until = Instant::now() + wait;
        while got.iter().any(|g| !g) && Instant::now() < until {
            let msg = link.recv_until(until).await?;
            if let Some(a) = link.alarms().first().copied() {
                return Err(a.error());
            }
            if let Some(m) = msg
                && let Some((k, 1)) = take_tpdo(&m, nodes, &mut samples)
            {
                got[k] = true;
            }
        }
        let states = samples.map(|d| Statusword(d.statusword).power_state());
        if got.iter().all(|g| *g)
            && states
                .iter()
                .all(|s| *s == Some(PowerState::OperationEnabled))
        {
            return Ok(());
        }
        if Instant::now() > deadline {
            let k = (0..DRIVES)
                .find(|k| states[*k] != Some(PowerState::OperationEnabled))
                .unwrap_or(0);
            return Err(MasterError::NotEnabled {
                node: nodes[k].get(),
                statusword: samples[k].statusword,
                timeout_ms: cfg.bus.enable_timeout_ms,
                error_code: None,
            });
        }
        for k in 0..DRIVES {
            if let Some(state) = states[k] {
                cw[k] = next_controlword(state, Target::OperationEnabled, cw[k]);
            }
            let rpdo = Rpdo1 {
                controlword: cw[k],
                ..Rpdo1::default()
            };
            link.send(rpdo.frame(nodes[k])).await?;
        }
    }
}

/// A TPDO1 (position, velocity) or TPDO2 (statusword, digital inputs,
/// touch-probe status) of a configured node into its sample: which node
/// (leg index) and which TPDO (0, 1). Other frames, and TPDOs of the wrong
/// length, change nothing.
fn take_tpdo(
    msg: &Message,
    nodes: &[NodeId; DRIVES],
    samples: &mut [DriveSample; DRIVES],
) -> Option<(usize, usize)> {
    let Message::Tpdo { n, node, data } = msg else {
        return None;
    };
    let k = nodes.iter().position(|x| x == node)?;
    let d = data.as_slice();
    match n {
        1 => {
            let t = Tpdo1::parse(d).ok()?;
            samples[k].position_counts = t.position;
            samples[k].velocity_counts_per_s = t.velocity;
            Some((k, 0))
        }
        2 => {
            let t = Tpdo2::parse(d).ok()?;
            samples[k].statusword = t.statusword.0;
            samples[k].digital_inputs = t.digital_inputs;
            samples[k].probe_status = t.touch_probe_status.0;
            Some((k, 1))
        }
        _ => None,
    }
}
