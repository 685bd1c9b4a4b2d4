//! EMCY: the emergency object (CiA 301 §7.2.7).
//!
//! What it is for: the emergency message (COB-ID 0x080 + node-ID, 8 bytes:
//! error code u16 little-endian, error register 0x1001, five
//! manufacturer-specific bytes; CiA 301 §7.2.7.3.1), the table of error codes
//! (CiA 301 Table 21, plus the drive codes of CiA 402 / IEC 61800-7-201
//! Annex) with a text for each, used by the decoder tool, and the EMCY
//! producer with the 0x1015 *Inhibit time EMCY* (in 100 µs units).
//!
//! What it guarantees: parsing never panics; a frame that is not exactly
//! 8 data bytes on 0x081..=0x0FF is refused with an [`EmcyError`]. Every
//! 16-bit code has a description, falling back to its class (high byte, then
//! high nibble).
//!
//! What it does not do: keep the error history 0x1003 or maintain the error
//! register 0x1001; the owner decides what to report and when.

use core::fmt;
use core::time::Duration;
use std::collections::VecDeque;

use crate::frame::{CanId, Frame};
use crate::ids::{CobId, NodeId};
use crate::time::Timestamp;

/// An emergency error code (CiA 301 §7.2.7.3.1, Table 21; CiA 402).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ErrorCode(pub u16);

impl ErrorCode {
    /// 0x0000 Error reset or no error: sent when every error has cleared.
    pub const NO_ERROR: ErrorCode = ErrorCode(0x0000);
    /// 0x1000 Generic error.
    pub const GENERIC: ErrorCode = ErrorCode(0x1000);
    /// 0x2000 Current, generic.
    pub const CURRENT: ErrorCode = ErrorCode(0x2000);
    /// 0x2310 Continuous over-current (device output side, CiA 402).
    pub const CONTINUOUS_OVER_CURRENT: ErrorCode = ErrorCode(0x2310);
    /// 0x2340 Short circuit (motor side, CiA 402).
    pub const SHORT_CIRCUIT_MOTOR: ErrorCode = ErrorCode(0x2340);
    /// 0x3000 Voltage, generic.
    pub const VOLTAGE: ErrorCode = ErrorCode(0x3000);
    /// 0x3210 DC link over-voltage (CiA 402).
    pub const DC_LINK_OVER_VOLTAGE: ErrorCode = ErrorCode(0x3210);
    /// 0x3220 DC link under-voltage (CiA 402).
    pub const DC_LINK_UNDER_VOLTAGE: ErrorCode = ErrorCode(0x3220);
    /// 0x4000 Temperature, generic.
    pub const TEMPERATURE: ErrorCode = ErrorCode(0x4000);
    /// 0x4210 Excess device temperature (CiA 402).
    pub const EXCESS_DEVICE_TEMPERATURE: ErrorCode = ErrorCode(0x4210);
    /// 0x4310 Excess drive (motor) temperature (CiA 402).
    pub const EXCESS_DRIVE_TEMPERATURE: ErrorCode = ErrorCode(0x4310);
    /// 0x5000 Device hardware, generic.
    pub const DEVICE_HARDWARE: ErrorCode = ErrorCode(0x5000);
    /// 0x6000 Device software, generic.
    pub const DEVICE_SOFTWARE: ErrorCode = ErrorCode(0x6000);
    /// 0x6320 Parameter error (CiA 402).
    pub const PARAMETER_ERROR: ErrorCode = ErrorCode(0x6320);
    /// 0x7000 Additional modules, generic.
    pub const ADDITIONAL_MODULES: ErrorCode = ErrorCode(0x7000);
    /// 0x7121 Motor blocked (CiA 402).
    pub const MOTOR_BLOCKED: ErrorCode = ErrorCode(0x7121);
    /// 0x7300 Sensor (CiA 402).
    pub const SENSOR: ErrorCode = ErrorCode(0x7300);
    /// 0x7305 Incremental sensor 1 fault (CiA 402).
    pub const INCREMENTAL_SENSOR_1: ErrorCode = ErrorCode(0x7305);
    /// 0x7320 Position sensor (CiA 402).
    pub const POSITION_SENSOR: ErrorCode = ErrorCode(0x7320);
    /// 0x8000 Monitoring, generic.
    pub const MONITORING: ErrorCode = ErrorCode(0x8000);
    /// 0x8100 Communication, generic.
    pub const COMMUNICATION: ErrorCode = ErrorCode(0x8100);
    /// 0x8110 CAN overrun (objects lost).
    pub const CAN_OVERRUN: ErrorCode = ErrorCode(0x8110);
    /// 0x8120 CAN in error passive mode.
    pub const CAN_ERROR_PASSIVE: ErrorCode = ErrorCode(0x8120);
    /// 0x8130 Life guard error or heartbeat error.
    pub const HEARTBEAT_ERROR: ErrorCode = ErrorCode(0x8130);
    /// 0x8140 Recovered from bus off.
    pub const RECOVERED_FROM_BUS_OFF: ErrorCode = ErrorCode(0x8140);
    /// 0x8150 CAN-ID collision.
    pub const CAN_ID_COLLISION: ErrorCode = ErrorCode(0x8150);
    /// 0x8200 Protocol error, generic.
    pub const PROTOCOL_ERROR: ErrorCode = ErrorCode(0x8200);
    /// 0x8210 PDO not processed due to length error.
    pub const PDO_LENGTH_ERROR: ErrorCode = ErrorCode(0x8210);
    /// 0x8220 PDO length exceeded.
    pub const PDO_LENGTH_EXCEEDED: ErrorCode = ErrorCode(0x8220);
    /// 0x8240 Unexpected SYNC data length.
    pub const UNEXPECTED_SYNC_LENGTH: ErrorCode = ErrorCode(0x8240);
    /// 0x8250 RPDO timeout.
    pub const RPDO_TIMEOUT: ErrorCode = ErrorCode(0x8250);
    /// 0x8311 Excess torque (CiA 402).
    pub const EXCESS_TORQUE: ErrorCode = ErrorCode(0x8311);
    /// 0x8611 Following error (CiA 402).
    pub const FOLLOWING_ERROR: ErrorCode = ErrorCode(0x8611);
    /// 0x8612 Reference limit (CiA 402): a limit switch or the stroke end.
    pub const REFERENCE_LIMIT: ErrorCode = ErrorCode(0x8612);
    /// 0x9000 External error, generic.
    pub const EXTERNAL: ErrorCode = ErrorCode(0x9000);
    /// 0xF000 Additional functions, generic.
    pub const ADDITIONAL_FUNCTIONS: ErrorCode = ErrorCode(0xF000);
    /// 0xFF00 Device specific, generic; 0xFF00..=0xFFFF are the manufacturer's.
    pub const DEVICE_SPECIFIC: ErrorCode = ErrorCode(0xFF00);

    /// True for 0xFF00..=0xFFFF, the manufacturer-specific range.
    pub const fn is_manufacturer_specific(self) -> bool {
        self.0 >= 0xFF00
    }

    /// A text for the code: the exact entry of the table when there is one,
    /// else the entry of its class (`0xHH00`, then `0xH000`), else
    /// "unknown error code".
    pub fn description(self) -> &'static str {
        let class = |mask: u16| {
            let c = self.0 & mask;
            // 0x0000 is "no error", not the class of 0x0001..=0x0FFF.
            if c == 0 { None } else { lookup(c) }
        };
        lookup(self.0)
            .or_else(|| class(0xFF00))
            .or_else(|| class(0xF000))
            .unwrap_or("unknown error code")
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:04X} ({})", self.0, self.description())
    }
}

/// The error codes with a text: CiA 301 Table 21, CiA 402's drive codes.
/// Sorted by code.
pub const ERROR_CODES: &[(u16, &str)] = &[
    (0x0000, "error reset or no error"),
    (0x1000, "generic error"),
    (0x2000, "current, generic"),
    (0x2100, "current, device input side"),
    (0x2110, "short circuit/earth leakage (input)"),
    (0x2120, "earth leakage (input)"),
    (0x2130, "short circuit (input)"),
    (0x2200, "current inside the device"),
    (0x2211, "internal current no. 1"),
    (0x2212, "internal current no. 2"),
    (0x2213, "over-current in ramp function"),
    (0x2214, "over-current in the sequence"),
    (0x2220, "continuous over-current (device internal)"),
    (0x2230, "short circuit/earth leakage (device internal)"),
    (0x2240, "earth leakage (device internal)"),
    (0x2250, "short circuit (device internal)"),
    (0x2300, "current, device output side"),
    (0x2310, "continuous over-current"),
    (0x2311, "continuous over-current no. 1"),
    (0x2312, "continuous over-current no. 2"),
    (0x2320, "short circuit/earth leakage (motor side)"),
    (0x2330, "earth leakage (motor side)"),
    (0x2340, "short circuit (motor side)"),
    (0x3000, "voltage, generic"),
    (0x3100, "mains voltage"),
    (0x3110, "mains over-voltage"),
    (0x3120, "mains under-voltage"),
    (0x3130, "phase failure"),
    (0x3200, "voltage inside the device"),
    (0x3210, "DC link over-voltage"),
    (0x3220, "DC link under-voltage"),
    (0x3230, "load error"),
    (0x3300, "output voltage"),
    (0x3310, "output over-voltage"),
    (0x4000, "temperature, generic"),
    (0x4100, "ambient temperature"),
    (0x4110, "excess ambient temperature"),
    (0x4120, "too low ambient temperature"),
    (0x4200, "device temperature"),
    (0x4210, "excess device temperature"),
    (0x4220, "too low device temperature"),
    (0x4300, "drive temperature"),
    (0x4310, "excess drive temperature"),
    (0x4320, "too low drive temperature"),
    (0x5000, "device hardware, generic"),
    (0x5100, "supply"),
    (0x5110, "supply low voltage"),
    (0x5200, "control"),
    (0x5210, "measurement circuit"),
    (0x5220, "computing circuit"),
    (0x5400, "power section"),
    (0x5410, "output stages"),
    (0x5420, "chopper"),
    (0x5500, "data storage"),
    (0x5530, "EEPROM"),
    (0x6000, "device software, generic"),
    (0x6010, "reset by watchdog"),
    (0x6100, "internal software"),
    (0x6200, "user software"),
    (0x6300, "data set"),
    (0x6310, "loss of parameters"),
    (0x6320, "parameter error"),
    (0x7000, "additional modules, generic"),
    (0x7100, "power"),
    (0x7110, "brake chopper"),
    (0x7120, "motor"),
    (0x7121, "motor blocked"),
    (0x7122, "motor error or commutation malfunction"),
    (0x7123, "motor tilted"),
    (0x7200, "measurement circuit"),
    (0x7300, "sensor"),
    (0x7301, "tacho fault"),
    (0x7302, "tacho wrong polarity"),
    (0x7303, "resolver 1 fault"),
    (0x7304, "resolver 2 fault"),
    (0x7305, "incremental sensor 1 fault"),
    (0x7306, "incremental sensor 2 fault"),
    (0x7307, "incremental sensor 3 fault"),
    (0x7310, "speed"),
    (0x7320, "position"),
    (0x7400, "computation circuit"),
    (0x7500, "communication"),
    (0x7600, "data storage"),
    (0x8000, "monitoring, generic"),
    (0x8100, "communication, generic"),
    (0x8110, "CAN overrun (objects lost)"),
    (0x8120, "CAN in error passive mode"),
    (0x8130, "life guard error or heartbeat error"),
    (0x8140, "recovered from bus off"),
    (0x8150, "CAN-ID collision"),
    (0x8200, "protocol error, generic"),
    (0x8210, "PDO not processed due to length error"),
    (0x8220, "PDO length exceeded"),
    (
        0x8230,
        "DAM MPDO not processed, destination object not available",
    ),
    (0x8240, "unexpected SYNC data length"),
    (0x8250, "RPDO timeout"),
    (0x8300, "torque control"),
    (0x8311, "excess torque"),
    (0x8312, "difficult start up"),
    (0x8313, "standstill torque"),
    (0x8321, "insufficient torque"),
    (0x8331, "torque fault"),
    (0x8400, "velocity speed controller"),
    (0x8500, "position controller"),
    (0x8600, "positioning controller"),
    (0x8611, "following error"),
    (0x8612, "reference limit"),
    (0x8700, "sync controller"),
    (0x8800, "winding controller"),
    (0x9000, "external error, generic"),
    (0xF000, "additional functions, generic"),
    (0xF001, "deceleration"),
    (0xF002, "sub-synchronous run"),
    (0xF003, "stroke operation"),
    (0xF004, "control"),
    (0xFF00, "device specific"),
];

fn lookup(code: u16) -> Option<&'static str> {
    ERROR_CODES
        .binary_search_by_key(&code, |&(c, _)| c)
        .ok()
        .map(|i| ERROR_CODES[i].1)
}

/// The error register, object 0x1001 (CiA 301 §7.5.2.2): one bit per error
/// class; bit 0 is set whenever any error is present.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ErrorRegister(pub u8);

impl ErrorRegister {
    /// Bit 0: generic error.
    pub const GENERIC: u8 = 0x01;
    /// Bit 1: current.
    pub const CURRENT: u8 = 0x02;
    /// Bit 2: voltage.
    pub const VOLTAGE: u8 = 0x04;
    /// Bit 3: temperature.
    pub const TEMPERATURE: u8 = 0x08;
    /// Bit 4: communication error (overrun, error state).
    pub const COMMUNICATION: u8 = 0x10;
    /// Bit 5: device profile specific.
    pub const DEVICE_PROFILE: u8 = 0x20;
    /// Bit 6: reserved (always 0).
    pub const RESERVED: u8 = 0x40;
    /// Bit 7: manufacturer specific.
    pub const MANUFACTURER: u8 = 0x80;

    const NAMES: [(u8, &'static str); 8] = [
        (Self::GENERIC, "generic"),
        (Self::CURRENT, "current"),
        (Self::VOLTAGE, "voltage"),
        (Self::TEMPERATURE, "temperature"),
        (Self::COMMUNICATION, "communication"),
        (Self::DEVICE_PROFILE, "device profile"),
        (Self::RESERVED, "reserved"),
        (Self::MANUFACTURER, "manufacturer"),
    ];

    /// True when every bit of `bits` is set.
    pub const fn contains(self, bits: u8) -> bool {
        self.0 & bits == bits
    }

    /// The names of the set bits, lowest first.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        Self::NAMES
            .into_iter()
            .filter(move |&(bit, _)| self.0 & bit != 0)
            .map(|(_, name)| name)
    }
}

impl fmt::Display for ErrorRegister {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:02X}", self.0)?;
        let mut names = self.names();
        if let Some(first) = names.next() {
            write!(f, " [{first}")?;
            for n in names {
                write!(f, ", {n}")?;
            }
            f.write_str("]")?;
        }
        Ok(())
    }
}

/// An emergency message (CiA 301 §7.2.7.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Emcy {
    /// The error code (bytes 0–1, little-endian).
    pub code: ErrorCode,
    /// The error register 0x1001 at the time of the error (byte 2).
    pub register: ErrorRegister,
    /// Manufacturer-specific error information (bytes 3–7).
    pub manufacturer: [u8; 5],
}

impl Emcy {
    /// An EMCY with no manufacturer-specific bytes.
    pub const fn new(code: ErrorCode, register: ErrorRegister) -> Emcy {
        Emcy {
            code,
            register,
            manufacturer: [0; 5],
        }
    }

    /// The "error reset or no error" EMCY, error register cleared.
    pub const fn reset() -> Emcy {
        Emcy::new(ErrorCode::NO_ERROR, ErrorRegister(0))
    }

    /// Read an EMCY from a frame on 0x081..=0x0FF; answers the producer too.
    pub fn parse(frame: &Frame) -> Result<(NodeId, Emcy), EmcyError> {
        let node = match frame.standard_id().and_then(CobId::new) {
            Some(cob) if cob.function_code() == CobId::EMCY_BASE => cob.node(),
            _ => None,
        }
        .ok_or(EmcyError::NotEmcy(frame.id()))?;
        if frame.is_remote() {
            return Err(EmcyError::Remote);
        }
        let &[c0, c1, register, m0, m1, m2, m3, m4] = frame.data() else {
            return Err(EmcyError::WrongLength(frame.data().len()));
        };
        Ok((
            node,
            Emcy {
                code: ErrorCode(u16::from_le_bytes([c0, c1])),
                register: ErrorRegister(register),
                manufacturer: [m0, m1, m2, m3, m4],
            },
        ))
    }

    /// The frame of this EMCY from `node`.
    pub fn emit(&self, node: NodeId) -> Frame {
        let [c0, c1] = self.code.0.to_le_bytes();
        let [m0, m1, m2, m3, m4] = self.manufacturer;
        Frame::from_array(
            CobId::emcy(node),
            [c0, c1, self.register.0, m0, m1, m2, m3, m4],
        )
    }
}

impl fmt::Display for Emcy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "EMCY {} register {}", self.code, self.register)?;
        if self.manufacturer != [0; 5] {
            f.write_str(" manufacturer")?;
            for b in self.manufacturer {
                write!(f, " {b:02X}")?;
            }
        }
        Ok(())
    }
}

/// Why a frame is not a valid EMCY.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmcyError {
    /// The identifier is not 0x081..=0x0FF.
    NotEmcy(CanId),
    /// A remote frame.
    Remote,
    /// Not exactly 8 data bytes.
    WrongLength(usize),
}

impl fmt::Display for EmcyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EmcyError::NotEmcy(id) => write!(f, "identifier {id} is not EMCY (0x081..=0x0FF)"),
            EmcyError::Remote => f.write_str("remote frame on an EMCY identifier"),
            EmcyError::WrongLength(n) => write!(f, "EMCY has {n} bytes, expected 8"),
        }
    }
}

impl std::error::Error for EmcyError {}

/// The EMCY producer of one node, with 0x1015 *Inhibit time EMCY* (CiA 301
/// §7.5.2.24, multiples of 100 µs, 0 = none): two EMCYs are never sent closer
/// together than the inhibit time.
///
/// EMCYs reported during the inhibit time wait in a queue of at most
/// [`EmcyProducer::QUEUE_LEN`]; beyond that, new ones are dropped and counted.
/// One frame is offered at a time: the next leaves the queue on the next
/// `report` or `handle_timeout` after the inhibit time, and the inhibit time
/// runs from that call's `now`.
#[derive(Debug, Clone)]
pub struct EmcyProducer {
    node: NodeId,
    inhibit: Duration,
    queue: VecDeque<Emcy>,
    ready: Option<Frame>,
    last_sent: Option<Timestamp>,
    dropped: u64,
}

impl EmcyProducer {
    /// How many EMCYs may wait for the inhibit time.
    pub const QUEUE_LEN: usize = 16;

    /// A producer for `node` with 0x1015 = `inhibit_100us`.
    pub fn new(node: NodeId, inhibit_100us: u16) -> EmcyProducer {
        EmcyProducer {
            node,
            inhibit: inhibit_duration(inhibit_100us),
            queue: VecDeque::new(),
            ready: None,
            last_sent: None,
            dropped: 0,
        }
    }

    /// Write 0x1015.
    pub fn set_inhibit_100us(&mut self, inhibit_100us: u16) {
        self.inhibit = inhibit_duration(inhibit_100us);
    }

    /// Report an error (or [`Emcy::reset`]) at `now`.
    pub fn report(&mut self, now: Timestamp, emcy: Emcy) {
        if self.queue.len() >= Self::QUEUE_LEN {
            self.dropped += 1;
        } else {
            self.queue.push_back(emcy);
        }
        self.pump(now);
    }

    /// EMCYs dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// When the next queued EMCY may be sent, if one waits.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        if self.ready.is_some() || self.queue.is_empty() {
            return None;
        }
        Some(self.last_sent.map_or(Timestamp::ZERO, |t| t + self.inhibit))
    }

    /// Let time pass: offer the next queued EMCY once the inhibit time is over.
    pub fn handle_timeout(&mut self, now: Timestamp) {
        self.pump(now);
    }

    /// The next frame to send.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.ready.take()
    }

    fn pump(&mut self, now: Timestamp) {
        if self.ready.is_some() {
            return;
        }
        if self.last_sent.is_some_and(|t| now < t + self.inhibit) {
            return;
        }
        if let Some(emcy) = self.queue.pop_front() {
            self.ready = Some(emcy.emit(self.node));
            self.last_sent = Some(now);
        }
    }
}

fn inhibit_duration(inhibit_100us: u16) -> Duration {
    Duration::from_micros(100 * u64::from(inhibit_100us))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    #[test]
    fn parse_over_current_emcy() {
        let f = Frame::from_array(
            CanId::Standard(0x082), // 0x080 + node-ID 2
            [
                0x10, // error code, low byte
                0x23, // error code, high byte: 0x2310 continuous over-current
                0x03, // error register: generic + current
                0x01, // manufacturer byte 0
                0x02, // manufacturer byte 1
                0x00, // manufacturer byte 2
                0x00, // manufacturer byte 3
                0xAB, // manufacturer byte 4
            ],
        );
        let (n, e) = Emcy::parse(&f).unwrap();
        assert_eq!(n, node(2));
        assert_eq!(e.code, ErrorCode::CONTINUOUS_OVER_CURRENT);
        assert!(
            e.register
                .contains(ErrorRegister::GENERIC | ErrorRegister::CURRENT)
        );
        assert_eq!(e.manufacturer, [0x01, 0x02, 0x00, 0x00, 0xAB]);
        assert_eq!(e.emit(n), f);
        assert_eq!(
            e.to_string(),
            "EMCY 0x2310 (continuous over-current) register 0x03 [generic, current] \
             manufacturer 01 02 00 00 AB"
        );
    }

    #[test]
    fn parse_error_reset() {
        let f = Frame::from_array(
            CanId::Standard(0x0FF), // 0x080 + node-ID 127
            [
                0x00, 0x00, // error code 0x0000: error reset
                0x00, // error register: clear
                0x00, 0x00, 0x00, 0x00, 0x00, // manufacturer bytes
            ],
        );
        assert_eq!(Emcy::parse(&f), Ok((node(127), Emcy::reset())));
    }

    #[test]
    fn malformed_emcys_are_refused() {
        let id = CanId::Standard(0x081);
        assert_eq!(
            Emcy::parse(&Frame::from_array(id, [0x00, 0x10, 0x01])),
            Err(EmcyError::WrongLength(3))
        );
        assert_eq!(
            Emcy::parse(&Frame::remote(id, 8).unwrap()),
            Err(EmcyError::Remote)
        );
        // 0x080 is SYNC, not EMCY of node 0.
        let sync = CanId::Standard(0x080);
        assert_eq!(
            Emcy::parse(&Frame::from_array(sync, [0; 8])),
            Err(EmcyError::NotEmcy(sync))
        );
        let tpdo = CanId::Standard(0x181);
        assert_eq!(
            Emcy::parse(&Frame::from_array(tpdo, [0; 8])),
            Err(EmcyError::NotEmcy(tpdo))
        );
    }

    #[test]
    fn descriptions_fall_back_to_the_class() {
        assert_eq!(ErrorCode(0x8611).description(), "following error");
        assert_eq!(ErrorCode(0x7121).description(), "motor blocked");
        assert_eq!(
            ErrorCode(0x8130).description(),
            "life guard error or heartbeat error"
        );
        assert_eq!(ErrorCode(0x8141).description(), "communication, generic");
        assert_eq!(ErrorCode(0xFF42).description(), "device specific");
        assert!(ErrorCode(0xFF42).is_manufacturer_specific());
        assert_eq!(ErrorCode(0x9876).description(), "external error, generic");
        assert_eq!(ErrorCode(0x0001).description(), "unknown error code");
        assert!(
            ERROR_CODES.windows(2).all(|w| w[0].0 < w[1].0),
            "table sorted"
        );
    }

    #[test]
    fn producer_respects_inhibit_time() {
        let t = |us| Timestamp::from_micros(us);
        // 0x1015 = 10: 1 ms.
        let mut p = EmcyProducer::new(node(3), 10);
        let a = Emcy::new(ErrorCode::FOLLOWING_ERROR, ErrorRegister(0x21));
        let b = Emcy::reset();
        p.report(t(0), a);
        assert_eq!(p.poll_transmit(), Some(a.emit(node(3))));
        p.report(t(200), b);
        assert_eq!(p.poll_transmit(), None, "inhibited");
        assert_eq!(p.poll_timeout(), Some(t(1_000)));
        p.handle_timeout(t(999));
        assert_eq!(p.poll_transmit(), None);
        p.handle_timeout(t(1_000));
        assert_eq!(p.poll_transmit(), Some(b.emit(node(3))));
        assert_eq!(p.poll_timeout(), None);
    }

    #[test]
    fn producer_queue_is_bounded() {
        let mut p = EmcyProducer::new(node(1), 0xFFFF);
        for _ in 0..(EmcyProducer::QUEUE_LEN + 3) {
            p.report(Timestamp::ZERO, Emcy::reset());
        }
        // One offered at once, QUEUE_LEN waiting, two dropped.
        assert_eq!(p.dropped(), 2);
        // Without inhibit every EMCY goes at once.
        p.set_inhibit_100us(0);
        let mut n = 0;
        loop {
            p.handle_timeout(Timestamp::ZERO);
            if p.poll_transmit().is_none() {
                break;
            }
            n += 1;
        }
        assert_eq!(n, EmcyProducer::QUEUE_LEN + 1);
    }

    fn any_emcy() -> impl Strategy<Value = Emcy> {
        (any::<u16>(), any::<u8>(), any::<[u8; 5]>()).prop_map(|(c, r, m)| Emcy {
            code: ErrorCode(c),
            register: ErrorRegister(r),
            manufacturer: m,
        })
    }

    proptest! {
        #[test]
        fn emit_parse_is_identity(n in 1u8..=127, e in any_emcy()) {
            let node = NodeId::new(n).unwrap();
            prop_assert_eq!(Emcy::parse(&e.emit(node)), Ok((node, e)));
        }

        #[test]
        fn parse_never_panics(id in 0u16..=0x7FF, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = Frame::new(CanId::Standard(id), &data).unwrap();
            if let Ok((n, e)) = Emcy::parse(&f) {
                prop_assert_eq!(e.emit(n), f);
                let _ = e.to_string();
            }
        }
    }
}
