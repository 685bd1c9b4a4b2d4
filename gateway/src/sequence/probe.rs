//! Touch-probe commands (0x60B8) and reading their latches (0x60B9–0x60BD),
//! CiA 402-2, as the simulated drive implements them (drive-sim `sensor.rs`).
//! The bits are [`protocol::process_data::TouchProbeFunction`] and
//! [`TouchProbeStatus`]: probe 1 (source 00, the touch-probe input)
//! samples the homing mark, probe 2 with source 01 the encoder's zero impulse.
//!
//! Re-arming: a first-event probe is re-armed by switching it off and on. The
//! [`ProbeCtl`] switches off for a few cycles before every new function, so the
//! stored bits are seen cleared in a TPDO and the master drops stale values.

use protocol::process_data::{Probe, TouchProbeStatus};

use super::DriveSample;

/// Which latch: the offset of 0x60BA..=0x60BD.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Latch {
    /// 0x60BA probe 1 positive edge (mark rising).
    P1Pos = 0,
    /// 0x60BB probe 1 negative edge (mark falling).
    P1Neg = 1,
    /// 0x60BC probe 2 positive edge (index pulse).
    P2Pos = 2,
    /// 0x60BD probe 2 negative edge.
    P2Neg = 3,
}

impl Latch {
    /// The four latches, in the order of their objects.
    pub const ALL: [Latch; 4] = [Latch::P1Pos, Latch::P1Neg, Latch::P2Pos, Latch::P2Neg];

    /// The probe that latches it.
    pub const fn probe(self) -> Probe {
        match self {
            Latch::P1Pos | Latch::P1Neg => Probe::One,
            Latch::P2Pos | Latch::P2Neg => Probe::Two,
        }
    }

    /// True for a positive-edge latch.
    pub const fn positive(self) -> bool {
        matches!(self, Latch::P1Pos | Latch::P2Pos)
    }

    /// 0x60B9 status bit that says this latch holds a value.
    pub const fn status_bit(self) -> u16 {
        TouchProbeStatus::stored_bit(self.probe(), self.positive())
    }

    /// Object index of the value.
    pub const fn index(self) -> u16 {
        self.probe().value_index(self.positive())
    }
}

/// Cycles a probe stays switched off before a new function is applied.
const DISARM_CYCLES: u8 = 4;

/// One drive's probe commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ProbeCtl {
    target: u16,
    off_cycles_left: u8,
}

impl ProbeCtl {
    /// Switch off, then apply `function`.
    pub fn arm(&mut self, function: u16) {
        self.target = function;
        self.off_cycles_left = DISARM_CYCLES;
    }

    /// The 0x60B8 value for this cycle.
    pub fn output(&mut self) -> u16 {
        if self.off_cycles_left > 0 {
            self.off_cycles_left -= 1;
            0
        } else {
            self.target
        }
    }

    /// True once the function is applied (latches seen from now on belong to it).
    pub fn armed(&self) -> bool {
        self.off_cycles_left == 0 && self.target != 0
    }

    /// The latched value of `which`, if the probe is armed, the status says it
    /// is stored and the master has read it.
    pub fn value(&self, d: &DriveSample, which: Latch) -> Option<i32> {
        if self.armed() && d.probe_status & which.status_bit() != 0 {
            d.probe_values[which as usize]
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latches_name_their_status_bits_and_objects() {
        let bits: Vec<u16> = Latch::ALL.iter().map(|l| l.status_bit()).collect();
        assert_eq!(bits, [0x0002, 0x0004, 0x0200, 0x0400]);
        let objects: Vec<u16> = Latch::ALL.iter().map(|l| l.index()).collect();
        assert_eq!(objects, [0x60BA, 0x60BB, 0x60BC, 0x60BD]);
        assert!(Latch::ALL.iter().enumerate().all(|(k, l)| *l as usize == k));
    }
}
