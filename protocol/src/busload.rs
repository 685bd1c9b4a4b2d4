//! Bus load of classic CAN traffic: bits on the wire per frame, the load of a
//! configured CANopen cycle, and a meter of the frames seen per SYNC period.
//!
//! What it is for: the bus-load budget — before bring-up the gateway
//! computes from its configured PDO mappings, SYNC period, heartbeats and bit
//! rate how much of the bus one cycle takes ([`cycle_load`]); during a run it
//! counts what it sends and receives per SYNC period ([`SyncMeter`]) for the
//! report's bus-load figure.
//!
//! Frame length (CAN 2.0A, 11-bit identifier; ISO 11898-1): SOF 1, identifier
//! 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15 — the g = 34 + 8n bits
//! subject to bit stuffing — then CRC delimiter 1, ACK slot and delimiter 2,
//! EOF 7 and the intermission 3 (13 bits never stuffed). A stuff bit follows
//! every five equal bits; in the worst case the first stuff bit comes after
//! five bits and every further one after four (the stuff bit starts the next
//! run), so
//!
//! ```text
//! C(n) = 34 + 8n + 13 + ⌊(34 + 8n − 1) / 4⌋      bits   (CAN 2.0A)
//! C(n) = 54 + 8n + 13 + ⌊(54 + 8n − 1) / 4⌋      bits   (CAN 2.0B, 29-bit)
//! ```
//!
//! — R. I. Davis, A. Burns, R. J. Bril, J. J. Lukkien, "Controller Area
//! Network (CAN) schedulability analysis: Refuted, revisited and revised",
//! Real-Time Systems 35 (2007): their transmission time C_m, which corrects
//! the stuffing term of Tindell and Burns (1994).
//! Without stuff bits a frame is 47 + 8n bits (67 + 8n extended): SYNC plus
//! four 8-byte RPDOs and four 8-byte TPDOs is 935 bits unstuffed and 1135
//! bits in the worst case (BENCHMARKS.md).
//!
//! What it guarantees: no I/O, no clock, no panic on any input; data lengths
//! above 8 count as 8 (a classic CAN frame carries at most 8 bytes).
//!
//! What it does not do: error frames, overload frames and retransmissions
//! (a bus with errors carries more than this), CAN FD, or the exact stuff
//! bits of particular frame contents (worst case only).

use core::fmt;
use core::time::Duration;

use crate::frame::{CanId, Frame};
use crate::ids::CobId;
use crate::pdo::MappingEntry;

/// The identifier format of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum IdFormat {
    /// CAN 2.0A, 11-bit identifier (every CANopen COB-ID of CiA 301's
    /// pre-defined connection set).
    Standard,
    /// CAN 2.0B, 29-bit identifier.
    Extended,
}

impl IdFormat {
    /// Bits from SOF to the end of the CRC without data: g of Davis et al.
    const fn stuffed_overhead(self) -> u32 {
        match self {
            IdFormat::Standard => 34,
            IdFormat::Extended => 54,
        }
    }
}

/// Bits never stuffed: CRC delimiter 1, ACK 2, EOF 7, intermission 3.
const UNSTUFFED_TAIL_BITS: u32 = 13;

/// Bits of one data frame with `data_bytes` bytes (more than 8 count as 8)
/// without any stuff bit: the least the frame can take, including the 3-bit
/// intermission.
pub const fn frame_bits_unstuffed(format: IdFormat, data_bytes: u8) -> u32 {
    format.stuffed_overhead() + 8 * clamp8(data_bytes) + UNSTUFFED_TAIL_BITS
}

/// Bits of one data frame with `data_bytes` bytes (more than 8 count as 8) in
/// the worst case of bit stuffing, including the 3-bit intermission:
/// C(n) = g + 8n + 13 + ⌊(g + 8n − 1)/4⌋ (Davis et al. 2007, C_m).
pub const fn frame_bits_worst_case(format: IdFormat, data_bytes: u8) -> u32 {
    let stuffed = format.stuffed_overhead() + 8 * clamp8(data_bytes);
    stuffed + UNSTUFFED_TAIL_BITS + (stuffed - 1) / 4
}

/// [`frame_bits_worst_case`] of `frame` (a remote frame carries no data).
pub fn worst_case_bits_of(frame: &Frame) -> u32 {
    let format = match frame.id() {
        CanId::Standard(_) => IdFormat::Standard,
        CanId::Extended(_) => IdFormat::Extended,
    };
    // data() is at most 8 bytes (Frame's invariant); clamp8 holds either way.
    frame_bits_worst_case(format, u8::try_from(frame.data().len()).unwrap_or(8))
}

/// Data bytes of a PDO with `mapping`: the mapped bits rounded up to bytes.
pub fn mapped_bytes(mapping: &[MappingEntry]) -> Result<u8, BusLoadError> {
    let bits: u32 = mapping.iter().map(|e| u32::from(e.bits)).sum();
    if bits > 64 {
        return Err(BusLoadError::MappingTooLong { bits });
    }
    // bits <= 64, so bytes <= 8.
    Ok(bits.div_ceil(8) as u8)
}

/// The periodic traffic of a configured CANopen network, all with 11-bit
/// COB-IDs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleTraffic<'a> {
    /// The SYNC period = 0x1006 communication cycle period (CiA 301).
    pub sync_period: Duration,
    /// Data bytes of the SYNC: 0, or 1 with a counter (0x1019 ≠ 0).
    pub sync_data_bytes: u8,
    /// Data bytes of every frame sent once per SYNC period: the synchronous
    /// PDOs of transmission type 1 (CiA 301 §7.2.2), of every node, both ways.
    pub per_sync_data_bytes: &'a [u8],
    /// The producer heartbeat time (0x1017) of every heartbeat producer; each
    /// sends a 1-byte frame per period.
    pub heartbeat_periods: &'a [Duration],
    /// The event-driven PDOs (transmission type 254/255), each at its
    /// fastest: once per inhibit time (CiA 301 §7.2.2.2; the event timer
    /// only refreshes a value, never sooner than the inhibit time allows).
    pub event_pdos: &'a [EventPdo],
}

/// One event-driven PDO in a [`CycleTraffic`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventPdo {
    /// Its mapped data bytes.
    pub data_bytes: u8,
    /// Its inhibit time (sub-index 3): the least time between two frames.
    /// Zero leaves the rate unbounded, which [`cycle_load`] refuses.
    pub inhibit: Duration,
}

/// The load of a [`CycleTraffic`] at a bit rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleLoad {
    /// The bit rate it was computed for, bit/s.
    pub bitrate_bps: u32,
    /// Frames per SYNC period (SYNC and PDOs, heartbeats not included).
    pub frames_per_sync: u32,
    /// Bits per SYNC period of SYNC and PDOs without stuff bits.
    pub sync_cycle_bits_unstuffed: u32,
    /// Bits per SYNC period of SYNC and PDOs, worst-case stuffing.
    pub sync_cycle_bits_worst_case: u32,
    /// Event-driven PDO frames per second, at most.
    pub event_frames_per_s: f64,
    /// Bits per second of everything (heartbeats too), no stuff bits.
    pub bits_per_s_unstuffed: f64,
    /// Bits per second of everything, worst-case stuffing.
    pub bits_per_s_worst_case: f64,
}

impl CycleLoad {
    /// The worst-case share of the bus, 0..=∞ (1.0 = 100 %).
    pub fn worst_case(&self) -> f64 {
        self.bits_per_s_worst_case / f64::from(self.bitrate_bps)
    }

    /// The share of the bus without stuff bits (the least).
    pub fn unstuffed(&self) -> f64 {
        self.bits_per_s_unstuffed / f64::from(self.bitrate_bps)
    }
}

/// What makes a load incomputable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusLoadError {
    /// A bit rate of 0.
    ZeroBitrate,
    /// A SYNC period or a heartbeat period of 0.
    ZeroPeriod,
    /// A PDO mapping longer than 64 bits.
    MappingTooLong {
        /// Mapped bits.
        bits: u32,
    },
    /// An event-driven PDO without an inhibit time: its rate has no bound.
    UnboundedEvent,
}

impl fmt::Display for BusLoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusLoadError::ZeroBitrate => write!(f, "bit rate 0"),
            BusLoadError::ZeroPeriod => write!(f, "a SYNC or heartbeat period of 0"),
            BusLoadError::MappingTooLong { bits } => {
                write!(f, "PDO mapping of {bits} bits (at most 64)")
            }
            BusLoadError::UnboundedEvent => {
                write!(
                    f,
                    "an event-driven PDO with inhibit time 0 has no bounded rate"
                )
            }
        }
    }
}

impl std::error::Error for BusLoadError {}

/// The load of `traffic` at `bitrate_bps`: SYNC and the per-SYNC frames every
/// SYNC period, plus each heartbeat every its period.
pub fn cycle_load(traffic: &CycleTraffic<'_>, bitrate_bps: u32) -> Result<CycleLoad, BusLoadError> {
    if bitrate_bps == 0 {
        return Err(BusLoadError::ZeroBitrate);
    }
    if traffic.sync_period.is_zero() || traffic.heartbeat_periods.iter().any(|p| p.is_zero()) {
        return Err(BusLoadError::ZeroPeriod);
    }
    let sid = IdFormat::Standard;
    let frames = core::iter::once(traffic.sync_data_bytes)
        .chain(traffic.per_sync_data_bytes.iter().copied());
    let (mut min, mut max, mut n) = (0u32, 0u32, 0u32);
    for bytes in frames {
        min = min.saturating_add(frame_bits_unstuffed(sid, bytes));
        max = max.saturating_add(frame_bits_worst_case(sid, bytes));
        n = n.saturating_add(1);
    }
    if traffic.event_pdos.iter().any(|e| e.inhibit.is_zero()) {
        return Err(BusLoadError::UnboundedEvent);
    }
    let per_s = 1.0 / traffic.sync_period.as_secs_f64();
    let heartbeats_per_s: f64 = traffic
        .heartbeat_periods
        .iter()
        .map(|p| 1.0 / p.as_secs_f64())
        .sum();
    let (mut event_min, mut event_max, mut event_frames) = (0.0, 0.0, 0.0);
    for e in traffic.event_pdos {
        let rate = 1.0 / e.inhibit.as_secs_f64();
        event_frames += rate;
        event_min += rate * f64::from(frame_bits_unstuffed(sid, e.data_bytes));
        event_max += rate * f64::from(frame_bits_worst_case(sid, e.data_bytes));
    }
    Ok(CycleLoad {
        bitrate_bps,
        frames_per_sync: n,
        sync_cycle_bits_unstuffed: min,
        sync_cycle_bits_worst_case: max,
        event_frames_per_s: event_frames,
        bits_per_s_unstuffed: f64::from(min) * per_s
            + heartbeats_per_s * f64::from(frame_bits_unstuffed(sid, 1))
            + event_min,
        bits_per_s_worst_case: f64::from(max) * per_s
            + heartbeats_per_s * f64::from(frame_bits_worst_case(sid, 1))
            + event_max,
    })
}

/// Frames and worst-case bits counted over some span (saturating).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameCount {
    /// Frames.
    pub frames: u32,
    /// Their bits, worst-case stuffing ([`worst_case_bits_of`]).
    pub bits: u32,
}

impl FrameCount {
    fn add(&mut self, bits: u32) {
        self.frames = self.frames.saturating_add(1);
        self.bits = self.bits.saturating_add(bits);
    }
}

/// Frames and worst-case bits of a whole run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Totals {
    /// Frames.
    pub frames: u64,
    /// Their bits, worst-case stuffing.
    pub bits: u64,
}

/// Counts frames per SYNC period: every SYNC (COB-ID `sync`, a data frame)
/// opens a new period, which then holds the SYNC and every frame after it up
/// to the next SYNC. Frames before the first SYNC (bring-up) are counted
/// apart. At most `max_periods` periods are kept; later frames still count
/// in [`SyncMeter::total`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SyncMeter {
    sync: CobId,
    max_periods: usize,
    before_first_sync: FrameCount,
    periods: Vec<FrameCount>,
    total: Totals,
    dropped_periods: u64,
}

impl SyncMeter {
    /// A meter for SYNC COB-ID `sync` keeping at most `max_periods` periods.
    pub fn new(sync: CobId, max_periods: usize) -> SyncMeter {
        SyncMeter {
            sync,
            max_periods,
            before_first_sync: FrameCount::default(),
            periods: Vec::new(),
            total: Totals::default(),
            dropped_periods: 0,
        }
    }

    /// Count one frame sent or received.
    pub fn record(&mut self, frame: &Frame) {
        let bits = worst_case_bits_of(frame);
        self.total.frames += 1;
        self.total.bits += u64::from(bits);
        let is_sync = !frame.is_remote() && frame.standard_id() == Some(self.sync.raw());
        if is_sync || self.dropped_periods > 0 {
            if self.dropped_periods > 0 || self.periods.len() >= self.max_periods {
                self.dropped_periods += u64::from(is_sync);
                return;
            }
            self.periods.push(FrameCount::default());
        }
        match self.periods.last_mut() {
            Some(p) => p.add(bits),
            None => self.before_first_sync.add(bits),
        }
    }

    /// The SYNC periods counted, in order (period k starts with SYNC k).
    pub fn periods(&self) -> &[FrameCount] {
        &self.periods
    }

    /// Frames before the first SYNC.
    pub fn before_first_sync(&self) -> FrameCount {
        self.before_first_sync
    }

    /// Every frame recorded.
    pub fn total(&self) -> Totals {
        self.total
    }

    /// SYNC periods not kept (beyond `max_periods`).
    pub fn dropped_periods(&self) -> u64 {
        self.dropped_periods
    }
}

const fn clamp8(n: u8) -> u32 {
    if n > 8 { 8 } else { n as u32 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::NodeId;

    const STD: IdFormat = IdFormat::Standard;

    #[test]
    fn frame_lengths_by_the_formula() {
        // SYNC without counter: 34 + 0 + 13 = 47 bits; stuffed ⌊33/4⌋ = 8 more.
        assert_eq!(frame_bits_unstuffed(STD, 0), 47);
        assert_eq!(frame_bits_worst_case(STD, 0), 55);
        // Heartbeat (1 byte): 55 unstuffed, + ⌊41/4⌋ = 10.
        assert_eq!(frame_bits_unstuffed(STD, 1), 55);
        assert_eq!(frame_bits_worst_case(STD, 1), 65);
        // RPDO1 of 6 bytes: 95, + ⌊81/4⌋ = 20.
        assert_eq!(frame_bits_unstuffed(STD, 6), 95);
        assert_eq!(frame_bits_worst_case(STD, 6), 115);
        // 8 bytes: 111, + ⌊97/4⌋ = 24: the 135 bits of Davis et al.
        assert_eq!(frame_bits_unstuffed(STD, 8), 111);
        assert_eq!(frame_bits_worst_case(STD, 8), 135);
        // Extended 8 bytes: 131 + ⌊117/4⌋ = 29 → 160 (Davis et al.).
        assert_eq!(frame_bits_unstuffed(IdFormat::Extended, 8), 131);
        assert_eq!(frame_bits_worst_case(IdFormat::Extended, 8), 160);
        // More than 8 bytes counts as 8 (DLC 9..15 of classic CAN).
        assert_eq!(frame_bits_worst_case(STD, 15), 135);
    }

    #[test]
    fn agrees_with_the_frame_type() {
        for n in 0..=8u8 {
            let data = [0x55u8; 8];
            let f = Frame::new(CobId::SYNC, &data[..usize::from(n)]).unwrap();
            assert_eq!(worst_case_bits_of(&f), f.worst_case_bits(), "{n} bytes");
        }
        let r = Frame::remote(CobId::SYNC, 8).unwrap();
        assert_eq!(
            worst_case_bits_of(&r),
            55,
            "a remote frame has no data field"
        );
    }

    #[test]
    fn the_issue_9_cycle_is_935_to_1135_bits() {
        let eight = [8u8; 8];
        let t = CycleTraffic {
            sync_period: Duration::from_millis(2),
            sync_data_bytes: 0,
            per_sync_data_bytes: &eight,
            heartbeat_periods: &[],
            event_pdos: &[],
        };
        let l = cycle_load(&t, 1_000_000).unwrap();
        assert_eq!(l.frames_per_sync, 9);
        assert_eq!(l.sync_cycle_bits_unstuffed, 935);
        assert_eq!(l.sync_cycle_bits_worst_case, 1135);
        // 1135 bits per 2 ms at 1 Mbit/s: 56.75 %.
        assert!(
            (l.worst_case() - 0.5675).abs() < 1e-12,
            "{}",
            l.worst_case()
        );
        assert!((l.unstuffed() - 0.4675).abs() < 1e-12);
    }

    #[test]
    fn heartbeats_add_their_rate() {
        let hb = [Duration::from_millis(100); 4];
        let t = CycleTraffic {
            sync_period: Duration::from_millis(10),
            sync_data_bytes: 1,
            per_sync_data_bytes: &[],
            heartbeat_periods: &hb,
            event_pdos: &[],
        };
        let l = cycle_load(&t, 125_000).unwrap();
        // SYNC with counter 65 bits × 100/s + 4 × 10/s × 65 bits = 9100 bit/s.
        assert!((l.bits_per_s_worst_case - 9100.0).abs() < 1e-9);
        assert!((l.bits_per_s_unstuffed - (55.0 * 100.0 + 40.0 * 55.0)).abs() < 1e-9);
        assert!((l.worst_case() - 9100.0 / 125_000.0).abs() < 1e-12);
    }

    #[test]
    fn event_pdos_count_once_per_inhibit_time() {
        let ev = [EventPdo {
            data_bytes: 8,
            inhibit: Duration::from_millis(10),
        }; 4];
        let t = CycleTraffic {
            sync_period: Duration::from_millis(2),
            sync_data_bytes: 0,
            per_sync_data_bytes: &[],
            heartbeat_periods: &[],
            event_pdos: &ev,
        };
        let l = cycle_load(&t, 1_000_000).unwrap();
        assert_eq!(l.frames_per_sync, 1, "the SYNC only");
        assert!((l.event_frames_per_s - 400.0).abs() < 1e-9);
        // SYNC 55 bits × 500/s + 4 × 100/s × 135 bits.
        assert!((l.bits_per_s_worst_case - (55.0 * 500.0 + 400.0 * 135.0)).abs() < 1e-6);
        assert!((l.bits_per_s_unstuffed - (47.0 * 500.0 + 400.0 * 111.0)).abs() < 1e-6);
        let unbounded = [EventPdo {
            data_bytes: 8,
            inhibit: Duration::ZERO,
        }];
        let t = CycleTraffic {
            event_pdos: &unbounded,
            ..t
        };
        assert_eq!(cycle_load(&t, 1_000_000), Err(BusLoadError::UnboundedEvent));
    }

    #[test]
    fn incomputable_loads_are_errors() {
        let mut t = CycleTraffic {
            sync_period: Duration::ZERO,
            sync_data_bytes: 0,
            per_sync_data_bytes: &[],
            heartbeat_periods: &[],
            event_pdos: &[],
        };
        assert_eq!(cycle_load(&t, 1_000_000), Err(BusLoadError::ZeroPeriod));
        t.sync_period = Duration::from_millis(1);
        assert_eq!(cycle_load(&t, 0), Err(BusLoadError::ZeroBitrate));
        let zero = [Duration::ZERO];
        t.heartbeat_periods = &zero;
        assert_eq!(cycle_load(&t, 1_000_000), Err(BusLoadError::ZeroPeriod));
    }

    #[test]
    fn mapped_bytes_round_up_and_refuse_more_than_64_bits() {
        let m = [
            MappingEntry::new(0x6041, 0, 16),
            MappingEntry::new(0x60FD, 0, 32),
        ];
        assert_eq!(mapped_bytes(&m), Ok(6));
        assert_eq!(mapped_bytes(&[MappingEntry::new(0x2000, 1, 1)]), Ok(1));
        assert_eq!(mapped_bytes(&[]), Ok(0));
        let long = [MappingEntry::new(0x6064, 0, 32); 3];
        assert_eq!(
            mapped_bytes(&long),
            Err(BusLoadError::MappingTooLong { bits: 96 })
        );
    }

    #[test]
    fn the_meter_counts_per_sync_period() {
        let node = NodeId::new(1).unwrap();
        let mut m = SyncMeter::new(CobId::SYNC, 2);
        let hb = Frame::new(CobId::heartbeat(node), &[0x05]).unwrap();
        let sync = Frame::new(CobId::SYNC, &[]).unwrap();
        let tpdo = Frame::new(CobId::tpdo(1, node), &[0x00; 8]).unwrap();
        m.record(&hb); // bring-up
        m.record(&sync); // period 0
        m.record(&tpdo);
        m.record(&sync); // period 1
        m.record(&Frame::remote(CobId::SYNC, 0).unwrap()); // an RTR is no SYNC
        m.record(&sync); // period 2: beyond max_periods
        m.record(&tpdo);
        assert_eq!(
            m.before_first_sync(),
            FrameCount {
                frames: 1,
                bits: 65
            }
        );
        assert_eq!(
            m.periods(),
            &[
                FrameCount {
                    frames: 2,
                    bits: 55 + 135
                },
                FrameCount {
                    frames: 2,
                    bits: 55 + 55
                },
            ]
        );
        assert_eq!(m.dropped_periods(), 1);
        assert_eq!(m.total().frames, 7);
        assert_eq!(m.total().bits, 65 + 55 + 135 + 55 + 55 + 55 + 135);
    }
}
