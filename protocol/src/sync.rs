//! SYNC: the synchronisation object (CiA 301 §7.2.5).
//!
//! What it is for: the SYNC message (COB-ID 0x080, no data, or one byte
//! counter 1..=240 when 0x1019 *Synchronous counter overflow value* is not 0,
//! CiA 301 §7.2.5.3.1) and the SYNC producer that sends it every
//! communication-cycle period (0x1006, CiA 301 §7.5.2.6). The SYNC is the
//! clock of the whole system (docs/ARCHITECTURE.md, "Time model").
//!
//! What it guarantees: parsing never panics; frames of any other length, and
//! counters outside 1..=240, are refused with a [`SyncError`]. The producer
//! takes time as a parameter.
//!
//! What it does not do: the SYNC consumer's window (0x1007) — checking that
//! synchronous PDOs arrive inside it is the PDO owner's job.

use core::fmt;
use core::time::Duration;

use crate::frame::{CanId, Frame};
use crate::ids::CobId;
use crate::time::Timestamp;

/// The largest SYNC counter value and largest 0x1019 overflow value.
pub const MAX_COUNTER: u8 = 240;

/// A SYNC message, with or without counter (CiA 301 §7.2.5.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SyncMessage {
    counter: Option<u8>,
}

impl SyncMessage {
    /// A SYNC without counter (0 data bytes).
    pub const fn without_counter() -> SyncMessage {
        SyncMessage { counter: None }
    }

    /// A SYNC with counter `counter` (1..=240).
    pub fn with_counter(counter: u8) -> Result<SyncMessage, SyncError> {
        if (1..=MAX_COUNTER).contains(&counter) {
            Ok(SyncMessage {
                counter: Some(counter),
            })
        } else {
            Err(SyncError::CounterOutOfRange(counter))
        }
    }

    /// The counter, if the message has one.
    pub const fn counter(&self) -> Option<u8> {
        self.counter
    }

    /// Read a SYNC from a frame.
    pub fn parse(frame: &Frame) -> Result<SyncMessage, SyncError> {
        if frame.id() != CanId::Standard(CobId::SYNC.raw()) {
            return Err(SyncError::NotSync(frame.id()));
        }
        if frame.is_remote() {
            return Err(SyncError::Remote);
        }
        match *frame.data() {
            [] => Ok(SyncMessage::without_counter()),
            [counter] => SyncMessage::with_counter(counter),
            ref other => Err(SyncError::WrongLength(other.len())),
        }
    }

    /// The frame of this message.
    pub fn emit(&self) -> Frame {
        match self.counter {
            None => Frame::from_array(CobId::SYNC, []),
            Some(c) => Frame::from_array(CobId::SYNC, [c]),
        }
    }
}

impl fmt::Display for SyncMessage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.counter {
            None => f.write_str("SYNC"),
            Some(c) => write!(f, "SYNC counter {c}"),
        }
    }
}

/// Why a frame is not a valid SYNC, or a SYNC configuration is invalid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SyncError {
    /// The identifier is not the standard identifier 0x080.
    NotSync(CanId),
    /// A remote frame on 0x080.
    Remote,
    /// More than one data byte.
    WrongLength(usize),
    /// A counter outside 1..=240.
    CounterOutOfRange(u8),
    /// A 0x1019 overflow value that is neither 0 nor 2..=240 (1 and
    /// 241..=255 are reserved, CiA 301 §7.5.2.22).
    InvalidOverflow(u8),
}

impl fmt::Display for SyncError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SyncError::NotSync(id) => write!(f, "identifier {id} is not SYNC (0x080)"),
            SyncError::Remote => f.write_str("remote frame on the SYNC identifier"),
            SyncError::WrongLength(n) => write!(f, "SYNC has {n} bytes, expected 0 or 1"),
            SyncError::CounterOutOfRange(c) => write!(f, "SYNC counter {c} is outside 1..=240"),
            SyncError::InvalidOverflow(v) => {
                write!(f, "0x1019 overflow value {v} is neither 0 nor 2..=240")
            }
        }
    }
}

impl std::error::Error for SyncError {}

/// The SYNC producer (CiA 301 §7.2.5): one SYNC every 0x1006 period, with a
/// counter running 1..=overflow when 0x1019 is not 0.
///
/// The first SYNC is due at the `now` the producer is created (or
/// reconfigured) with; the schedule advances by whole periods from there, so a
/// late `handle_timeout` does not drift it. When the caller falls a whole
/// period behind, the missed SYNCs are not sent in a burst: the schedule
/// restarts from `now`. A SYNC not taken by `poll_transmit` before the next
/// is produced is dropped and counted in [`SyncProducer::overruns`]; the
/// counter still advances, so a consumer can see the gap.
///
/// For `--pace fast` the owner calls [`SyncProducer::send_now`] instead of
/// waiting for the period.
#[derive(Debug, Clone)]
pub struct SyncProducer {
    period: Option<Duration>,
    overflow: u8,
    counter: u8,
    next: Option<Timestamp>,
    pending: Option<Frame>,
    overruns: u64,
}

impl SyncProducer {
    /// A producer with 0x1006 = `period` (zero: no periodic SYNC) and
    /// 0x1019 = `overflow` (0: no counter, else 2..=240).
    pub fn new(period: Duration, overflow: u8, now: Timestamp) -> Result<SyncProducer, SyncError> {
        let mut p = SyncProducer {
            period: None,
            overflow: 0,
            counter: 1,
            next: None,
            pending: None,
            overruns: 0,
        };
        p.set_overflow(overflow)?;
        p.set_period(now, period);
        Ok(p)
    }

    /// Write 0x1006: the first SYNC of the new schedule is due at `now`.
    pub fn set_period(&mut self, now: Timestamp, period: Duration) {
        self.period = (!period.is_zero()).then_some(period);
        self.next = self.period.map(|_| now);
    }

    /// Write 0x1019 (0, or 2..=240); resets the counter to 1.
    pub fn set_overflow(&mut self, overflow: u8) -> Result<(), SyncError> {
        if overflow == 1 || overflow > MAX_COUNTER {
            return Err(SyncError::InvalidOverflow(overflow));
        }
        self.overflow = overflow;
        self.counter = 1;
        Ok(())
    }

    /// The 0x1006 period, `None` when periodic SYNC is off.
    pub fn period(&self) -> Option<Duration> {
        self.period
    }

    /// The counter the next SYNC will carry, if counters are on.
    pub fn next_counter(&self) -> Option<u8> {
        (self.overflow != 0).then_some(self.counter)
    }

    /// Restart the counter at 1 (CiA 301: on entering pre-operational or
    /// operational).
    pub fn reset_counter(&mut self) {
        self.counter = 1;
    }

    /// SYNC messages dropped because the previous one was not yet taken.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Produce a SYNC now, outside the periodic schedule, and restart the
    /// schedule (if any) one period after `now`.
    pub fn send_now(&mut self, now: Timestamp) {
        self.produce();
        self.next = self.period.map(|p| now + p);
    }

    /// When the next periodic SYNC is due.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        self.next
    }

    /// Let time pass: produce a SYNC when one is due.
    pub fn handle_timeout(&mut self, now: Timestamp) {
        let (Some(next), Some(period)) = (self.next, self.period) else {
            return;
        };
        if now < next {
            return;
        }
        self.produce();
        let following = next + period;
        self.next = Some(if following <= now {
            now + period
        } else {
            following
        });
    }

    /// The next frame to send.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.pending.take()
    }

    fn produce(&mut self) {
        let sync = if self.overflow == 0 {
            SyncMessage::without_counter()
        } else {
            let c = self.counter;
            self.counter = if c >= self.overflow { 1 } else { c + 1 };
            // 1 <= c <= overflow <= 240 by construction.
            SyncMessage { counter: Some(c) }
        };
        if self.pending.replace(sync.emit()).is_some() {
            self.overruns += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ms(n: u64) -> Timestamp {
        Timestamp::from_micros(n * 1_000)
    }

    #[test]
    fn parse_sync_without_counter() {
        let f = Frame::new(CanId::Standard(0x080), &[]).unwrap(); // no data bytes
        let s = SyncMessage::parse(&f).unwrap();
        assert_eq!(s.counter(), None);
        assert_eq!(s.emit(), f);
        assert_eq!(s.to_string(), "SYNC");
    }

    #[test]
    fn parse_sync_with_counter() {
        let f = Frame::from_array(
            CanId::Standard(0x080),
            [0x0A], // counter 10
        );
        let s = SyncMessage::parse(&f).unwrap();
        assert_eq!(s.counter(), Some(10));
        assert_eq!(s.emit(), f);
    }

    #[test]
    fn malformed_syncs_are_refused() {
        let id = CanId::Standard(0x080);
        assert_eq!(
            SyncMessage::parse(&Frame::from_array(id, [0x00])),
            Err(SyncError::CounterOutOfRange(0))
        );
        assert_eq!(
            SyncMessage::parse(&Frame::from_array(id, [0xF1])),
            Err(SyncError::CounterOutOfRange(0xF1))
        );
        assert_eq!(
            SyncMessage::parse(&Frame::from_array(id, [0x01, 0x02])),
            Err(SyncError::WrongLength(2))
        );
        assert_eq!(
            SyncMessage::parse(&Frame::remote(id, 0).unwrap()),
            Err(SyncError::Remote)
        );
        let emcy = CanId::Standard(0x081);
        assert_eq!(
            SyncMessage::parse(&Frame::from_array(emcy, [])),
            Err(SyncError::NotSync(emcy))
        );
    }

    #[test]
    fn producer_keeps_its_period() {
        let mut p = SyncProducer::new(Duration::from_millis(20), 0, ms(0)).unwrap();
        assert_eq!(p.poll_timeout(), Some(ms(0)));
        p.handle_timeout(ms(0));
        assert_eq!(
            p.poll_transmit(),
            Some(SyncMessage::without_counter().emit())
        );
        assert_eq!(p.poll_transmit(), None);
        assert_eq!(p.poll_timeout(), Some(ms(20)));
        p.handle_timeout(ms(19));
        assert_eq!(p.poll_transmit(), None);
        p.handle_timeout(ms(23));
        assert!(p.poll_transmit().is_some());
        assert_eq!(
            p.poll_timeout(),
            Some(ms(40)),
            "late handling does not drift"
        );
        p.handle_timeout(ms(200));
        assert_eq!(p.poll_timeout(), Some(ms(220)), "no burst after a stall");
    }

    #[test]
    fn counter_wraps_at_overflow() {
        let mut p = SyncProducer::new(Duration::from_millis(1), 3, ms(0)).unwrap();
        let mut seen = Vec::new();
        for t in 0..7 {
            p.handle_timeout(ms(t));
            let f = p.poll_transmit().unwrap();
            seen.push(SyncMessage::parse(&f).unwrap().counter().unwrap());
        }
        assert_eq!(seen, [1, 2, 3, 1, 2, 3, 1]);
        assert_eq!(p.overruns(), 0);
        p.reset_counter();
        assert_eq!(p.next_counter(), Some(1));
    }

    #[test]
    fn overruns_are_counted() {
        let mut p = SyncProducer::new(Duration::from_millis(1), 240, ms(0)).unwrap();
        p.handle_timeout(ms(0));
        p.handle_timeout(ms(1));
        assert_eq!(p.overruns(), 1);
        assert_eq!(
            p.poll_transmit().map(|f| f.data().to_vec()),
            Some(vec![0x02])
        );
    }

    #[test]
    fn invalid_overflow_and_zero_period() {
        assert_eq!(
            SyncProducer::new(Duration::from_millis(1), 1, ms(0)).err(),
            Some(SyncError::InvalidOverflow(1))
        );
        assert_eq!(
            SyncProducer::new(Duration::from_millis(1), 241, ms(0)).err(),
            Some(SyncError::InvalidOverflow(241))
        );
        let mut p = SyncProducer::new(Duration::ZERO, 0, ms(0)).unwrap();
        assert_eq!(p.poll_timeout(), None);
        p.handle_timeout(ms(100));
        assert_eq!(p.poll_transmit(), None);
        // Fast pace: on demand.
        p.send_now(ms(100));
        assert_eq!(
            p.poll_transmit(),
            Some(SyncMessage::without_counter().emit())
        );
        assert_eq!(p.poll_timeout(), None);
    }

    proptest! {
        #[test]
        fn emit_parse_is_identity(c in proptest::option::of(1u8..=240)) {
            let s = match c { None => SyncMessage::without_counter(), Some(c) => SyncMessage::with_counter(c).unwrap() };
            prop_assert_eq!(SyncMessage::parse(&s.emit()), Ok(s));
        }

        #[test]
        fn parse_never_panics(id in 0u16..=0x7FF, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let f = Frame::new(CanId::Standard(id), &data).unwrap();
            if let Ok(s) = SyncMessage::parse(&f) {
                prop_assert_eq!(s.emit(), f);
            }
        }

        #[test]
        fn counters_stay_in_range(overflow in 2u8..=240, n in 0usize..600) {
            let mut p = SyncProducer::new(Duration::from_millis(1), overflow, ms(0)).unwrap();
            for t in 0..n as u64 {
                p.handle_timeout(ms(t));
                let s = SyncMessage::parse(&p.poll_transmit().unwrap()).unwrap();
                let c = s.counter().unwrap();
                prop_assert!(c >= 1 && c <= overflow);
                prop_assert_eq!(u64::from(c), t % u64::from(overflow) + 1);
            }
        }
    }
}
