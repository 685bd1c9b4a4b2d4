//! The SYNC-paced cycle (design §4): SYNC k → all TPDOs of SYNC k (with a
//! timeout) → the sequence's step → RPDO1 to each drive; the torque computed
//! from the TPDOs of SYNC k acts from SYNC k+1. `--pace fast` sends the next
//! SYNC as soon as the cycle's work is done; `--pace realtime` waits for a
//! timer at the cycle period. Touch-probe values are read by SDO, without
//! blocking the cycle, when TPDO2's 0x60B9 shows a newly stored latch.
//! Any lost heartbeat, EMCY, fault or failed phase ends the loop; the caller
//! then stops every drive.

use std::time::Duration;

use protocol::message::Message;
use protocol::sdo::Transfer;
use protocol::sync::SyncMessage;
use protocol::{CobId, Frame, NodeId};
use tokio::time::Instant;

use super::link::{Alarm, Link};
use super::{MasterError, Pace};
use crate::config::Config;
use crate::sequence::probe::Latch;
use crate::sequence::{DRIVES, DriveSample, Inputs, Outputs, Sequencer, Status};

/// One telemetry row: what came in and what went out in one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// SYNC number.
    pub cycle: u64,
    /// Phase name.
    pub phase: &'static str,
    /// Measurements.
    pub inputs: Inputs,
    /// Commands.
    pub outputs: Outputs,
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

/// Run `seq` until it finishes or fails; every row goes to `rows`.
pub async fn run(
    link: &mut Link,
    cfg: &Config,
    nodes: &[NodeId; DRIVES],
    seq: &mut Sequencer,
    pace: Pace,
    rows: &mut Vec<Row>,
) -> LoopEnd {
    let period = Duration::from_micros(u64::from(cfg.bus.sync_period_us));
    let tpdo_timeout = Duration::from_millis(cfg.bus.tpdo_timeout_ms);
    let units: [crate::config::Units; DRIVES] = std::array::from_fn(|k| cfg.node_units(k));
    let mut samples = [DriveSample::default(); DRIVES];
    let mut values: [[Option<i32>; 4]; DRIVES] = [[None; 4]; DRIVES];
    let mut prev_status = [0u16; DRIVES];
    let mut pending_read: [Option<Latch>; DRIVES] = [None; DRIVES];
    let mut out = Outputs::default();
    let mut next_tick = Instant::now();
    let mut cycle: u64 = 0;
    // Progress: a line when the phase (its name up to the first '-') changes
    // and every 10 s of simulated time within one.
    let started = Instant::now();
    let dt = period.as_secs_f64();
    let progress_every = (10.0 / dt).ceil().max(1.0) as u64;
    let mut last_phase = "";
    let mut phase_since: u64 = 0;
    loop {
        if pace == Pace::Realtime {
            tokio::time::sleep_until(next_tick).await;
            next_tick += period;
        }
        if let Err(e) = link.send(SyncMessage::without_counter().emit()).await {
            return LoopEnd::Alarm(e);
        }
        // Collect TPDO1 and TPDO2 of every node.
        let mut got = [[false; 2]; DRIVES];
        let deadline = Instant::now() + tpdo_timeout;
        while got.iter().any(|g| !g[0] || !g[1]) {
            if Instant::now() >= deadline {
                let missing = got.iter().position(|g| !g[0] || !g[1]).unwrap_or(0);
                return LoopEnd::Alarm(MasterError::TpdoTimeout {
                    node: nodes[missing].get(),
                    cycle,
                });
            }
            let msg = match link.recv_until(deadline).await {
                Ok(m) => m,
                Err(e) => return LoopEnd::Alarm(e),
            };
            if let Some(a) = link.alarms.first().copied() {
                return LoopEnd::Alarm(alarm_error(a));
            }
            let Some(Message::Tpdo { n, node, data }) = msg else {
                continue;
            };
            let Some(k) = nodes.iter().position(|x| *x == node) else {
                continue;
            };
            let d = data.as_slice();
            match (n, d.len()) {
                (1, 8) => {
                    samples[k].position_counts = i32::from_le_bytes([d[0], d[1], d[2], d[3]]);
                    samples[k].velocity_counts_per_s = i32::from_le_bytes([d[4], d[5], d[6], d[7]]);
                    got[k][0] = true;
                }
                (2, 8) => {
                    samples[k].statusword = u16::from_le_bytes([d[0], d[1]]);
                    samples[k].digital_inputs = u32::from_le_bytes([d[2], d[3], d[4], d[5]]);
                    samples[k].probe_status = u16::from_le_bytes([d[6], d[7]]);
                    got[k][1] = true;
                }
                _ => {}
            }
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
        let phase = seq.phase_name();
        let group = phase.split('-').next().unwrap_or(phase);
        if group != last_phase.split('-').next().unwrap_or(last_phase) {
            tracing::info!(
                phase,
                cycle,
                simulated_s = cycle as f64 * dt,
                wall_s = started.elapsed().as_secs_f64(),
                "phase"
            );
            last_phase = phase;
            phase_since = cycle;
        } else if cycle > phase_since && (cycle - phase_since).is_multiple_of(progress_every) {
            tracing::info!(
                phase,
                cycle,
                simulated_s = cycle as f64 * dt,
                wall_s = started.elapsed().as_secs_f64(),
                "still in phase"
            );
        }
        // RPDO1: controlword Enable operation (0x000F), torque, probe function.
        for k in 0..DRIVES {
            let torque = match status {
                Status::Failed(_) => 0,
                _ => units[k].torque_permille(out.torque_nm[k]),
            };
            let mut b = [0u8; 6];
            b[0..2].copy_from_slice(&0x000Fu16.to_le_bytes());
            b[2..4].copy_from_slice(&torque.to_le_bytes());
            b[4..6].copy_from_slice(&out.probe_function[k].to_le_bytes());
            let Ok(f) = Frame::new(CobId::rpdo(1, nodes[k]), &b) else {
                continue;
            };
            if let Err(e) = link.send(f).await {
                return LoopEnd::Alarm(e);
            }
        }
        if rows.len() < rows.capacity() || rows.len() < 4_000_000 {
            rows.push(Row {
                cycle,
                phase: seq.phase_name(),
                inputs,
                outputs: out,
            });
        }
        match status {
            Status::Running => {}
            Status::Done => return LoopEnd::Done,
            Status::Failed(f) => return LoopEnd::Failed(f),
        }
        cycle += 1;
    }
}

fn alarm_error(a: Alarm) -> MasterError {
    match a {
        Alarm::HeartbeatLost(n) => MasterError::HeartbeatLost { node: n.get() },
        Alarm::Emcy(n, code) => MasterError::Emcy {
            node: n.get(),
            code,
        },
        Alarm::BootUp(n) => MasterError::UnexpectedBootUp { node: n.get() },
    }
}
