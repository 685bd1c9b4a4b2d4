//! The plant ↔ drive link: messages over a Unix stream socket, each one
//! postcard-encoded and prefixed by its length (u32, little endian).
//!
//! The conversation (docs/ARCHITECTURE.md, "Time model"):
//! 1. the drive connects and sends [`ToPlant::Hello`] with its node-ID;
//! 2. the plant answers [`ToDrive::Welcome`] with the cycle it is at and the
//!    sensors there, or [`ToDrive::Refused`];
//! 3. on every SYNC k the drive sends [`ToPlant::Report`] with the torque it
//!    applies over [k, k+1]; when every connected drive has reported k the
//!    plant integrates one period and answers each with
//!    [`ToDrive::Sensors`] for k+1.
//! 4. the drive says on which clock it can run ([`ToPlant::Clock`], after
//!    Welcome and whenever it changes). When no drive follows a master
//!    ([`OwnClock::Following`]), at least one is executing a stop
//!    ([`OwnClock::Stopping`]) and no SYNC has come for the plant's
//!    free-run delay, the plant clocks the world itself: it sends
//!    [`ToDrive::Tick`] for its cycle k every period, and each drive runs
//!    one cycle of its own (no PDOs) and reports k as in 3. So a stop ramp
//!    finishes in bounded simulated time after the master went silent
//!    (docs/ARCHITECTURE.md, "Time model").
//!
//! Guarantees: a frame longer than [`MAX_FRAME`] or one that does not decode
//! is an error value, never a panic. Does not do: any timing (see
//! [`crate::lockstep`]).

use crate::sensor::Edge;
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

/// Version of this message set; a Hello with another version is refused.
pub const LINK_VERSION: u16 = 2;

/// Largest encoded message accepted, bytes.
pub const MAX_FRAME: usize = 64 * 1024;

/// Drive → plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ToPlant {
    /// First message: who is speaking.
    Hello {
        /// CANopen node-ID = leg number (1..=4).
        node: u8,
        /// [`LINK_VERSION`] of the drive.
        version: u16,
    },
    /// SYNC `cycle` was received: this torque acts over [cycle, cycle+1].
    Report {
        /// The SYNC counter as the plant numbers it (from Welcome on).
        cycle: u64,
        /// Motor torque, N·m (after the drive's torque limit).
        torque_nm: f64,
        /// The drive's 0x1006 communication cycle period, µs (0 = unset).
        period_us: u32,
    },
    /// The clock this drive can run on now (sent after Welcome and on every
    /// change).
    Clock(OwnClock),
}

/// Whether a drive needs the master's SYNC, or can run on the world's own
/// clock when the master is silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum OwnClock {
    /// Operation enabled: the drive follows the master's set-points, and
    /// simulated time passes only with its SYNC (a stalled master stalls the
    /// world, it does not move the robot on stale set-points).
    Following,
    /// The drive function is off, or its stop has ended: nothing to do.
    Idle,
    /// Quick stop active or Fault reaction active with the motion not yet
    /// stopped: the drive's own stop ramp needs simulated time to finish.
    Stopping,
}

/// Plant → drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ToDrive {
    /// Accepted: the plant is at `sensors.cycle`.
    Welcome {
        /// Sensors at the plant's current cycle.
        sensors: Sensors,
        /// Screw lead of this leg, m (to convert angle to length in logs).
        lead_m: f64,
    },
    /// Refused, with the reason (duplicate node, unknown node, version).
    Refused {
        /// Human-readable reason.
        reason: String,
    },
    /// The sensors at `cycle` after integrating the interval before it.
    Sensors(Sensors),
    /// No master clocks the world: run one cycle on the drive's own clock
    /// and report `cycle` (the plant's cycle, the one the drive is at).
    Tick {
        /// The plant's cycle.
        cycle: u64,
    },
}

/// What a drive senses at one SYNC, plus what happened since the last one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sensors {
    /// The cycle these values belong to (state at SYNC `cycle`).
    pub cycle: u64,
    /// Screw angle θ = 2π·l/h, rad (see [`crate::sensor`]).
    pub motor_angle_rad: f64,
    /// dθ/dt, rad/s.
    pub motor_velocity_rad_s: f64,
    /// Homing mark, `true` above the edge.
    pub mark: bool,
    /// Negative (short-end) limit switch.
    pub limit_negative: bool,
    /// Positive (long-end) limit switch.
    pub limit_positive: bool,
    /// Mark edges and index pulses crossed during [cycle−1, cycle], in order.
    pub edges: Vec<Edge>,
}

/// Why a link message could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The socket failed or closed.
    #[error("link i/o: {0}")]
    Io(#[from] std::io::Error),
    /// The length prefix exceeds [`MAX_FRAME`].
    #[error("link frame of {0} bytes exceeds the {MAX_FRAME}-byte limit")]
    TooLong(usize),
    /// The payload is not a valid message.
    #[error("link message does not decode: {0}")]
    Decode(#[from] postcard::Error),
}

/// Encode one message with its length prefix.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, LinkError> {
    let body = postcard::to_stdvec(msg)?;
    if body.len() > MAX_FRAME {
        return Err(LinkError::TooLong(body.len()));
    }
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decode one message body (without its prefix).
pub fn decode<'a, T: Deserialize<'a>>(body: &'a [u8]) -> Result<T, LinkError> {
    Ok(postcard::from_bytes(body)?)
}

/// Write one message.
pub async fn write_msg<W: AsyncWrite + Unpin, T: Serialize>(
    w: &mut W,
    msg: &T,
) -> Result<(), LinkError> {
    let bytes = encode(msg)?;
    w.write_all(&bytes).await?;
    w.flush().await?;
    Ok(())
}

/// Read one message; `Ok(None)` on a clean end of stream before a prefix.
pub async fn read_msg<R: AsyncRead + Unpin, T: for<'a> Deserialize<'a>>(
    r: &mut R,
) -> Result<Option<T>, LinkError> {
    let mut len = [0u8; 4];
    match r.read_exact(&mut len).await {
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e.into()),
    }
    let n = u32::from_le_bytes(len) as usize;
    if n > MAX_FRAME {
        return Err(LinkError::TooLong(n));
    }
    let mut body = vec![0u8; n];
    r.read_exact(&mut body).await?;
    decode(&body).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::EdgeKind;

    #[test]
    fn hello_fixture() {
        let bytes = encode(&ToPlant::Hello {
            node: 3,
            version: 1,
        })
        .unwrap();
        assert_eq!(
            bytes,
            [
                0x03, 0x00, 0x00, 0x00, // length 3, little endian
                0x00, // variant 0 = Hello
                0x03, // node 3
                0x01, // version 1 (varint)
            ]
        );
    }

    #[test]
    fn sensors_round_trip() {
        let s = ToDrive::Sensors(Sensors {
            cycle: 42,
            motor_angle_rad: 123.5,
            motor_velocity_rad_s: -2.0,
            mark: true,
            limit_negative: false,
            limit_positive: true,
            edges: vec![Edge {
                kind: EdgeKind::IndexNegative,
                offset_ns: 1234,
                angle_rad: 120.0,
            }],
        });
        let bytes = encode(&s).unwrap();
        let back: ToDrive = decode(&bytes[4..]).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn clock_and_tick_fixtures() {
        assert_eq!(
            encode(&ToPlant::Clock(OwnClock::Stopping)).unwrap(),
            [
                0x02, 0x00, 0x00, 0x00, // length 2
                0x02, // variant 2 = Clock
                0x02, // OwnClock::Stopping
            ]
        );
        assert_eq!(
            encode(&ToDrive::Tick { cycle: 300 }).unwrap(),
            [
                0x03, 0x00, 0x00, 0x00, // length 3
                0x03, // variant 3 = Tick
                0xAC, 0x02, // 300 as a varint
            ]
        );
    }

    #[test]
    fn garbage_is_an_error() {
        assert!(decode::<ToDrive>(&[0xFF, 0xFF, 0xFF]).is_err());
        assert!(decode::<ToPlant>(&[]).is_err());
    }

    #[tokio::test]
    async fn stream_framing() {
        let (mut a, mut b) = tokio::io::duplex(1024);
        write_msg(
            &mut a,
            &ToPlant::Report {
                cycle: 7,
                torque_nm: 0.25,
                period_us: 2000,
            },
        )
        .await
        .unwrap();
        let m: Option<ToPlant> = read_msg(&mut b).await.unwrap();
        assert_eq!(
            m,
            Some(ToPlant::Report {
                cycle: 7,
                torque_nm: 0.25,
                period_us: 2000
            })
        );
        // an oversize prefix is refused before any allocation of that size
        a.write_all(&u32::MAX.to_le_bytes()).await.unwrap();
        assert!(matches!(
            read_msg::<_, ToPlant>(&mut b).await,
            Err(LinkError::TooLong(_))
        ));
        drop(a);
        let mut c = b;
        assert!(read_msg::<_, ToPlant>(&mut c).await.unwrap().is_none());
    }
}
