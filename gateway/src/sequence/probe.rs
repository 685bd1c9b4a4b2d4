//! Touch-probe commands (0x60B8) and reading their latches (0x60B9–0x60BD),
//! CiA 402, as the simulated drive implements them (drive-sim `sensor.rs`).
//!
//! Re-arming: a first-event probe is re-armed by switching it off and on. The
//! [`ProbeCtl`] switches off for a few cycles before every new function, so the
//! stored bits are seen cleared in a TPDO and the master drops stale values.

use super::DriveSample;

/// 0x60B8 probe 1 switched on, trigger source: touch-probe input (the homing mark).
pub const P1_ON: u16 = 0x0001;
/// 0x60B8 probe 1 samples on the positive (rising) edge.
pub const P1_POS: u16 = 0x0010;
/// 0x60B8 probe 1 samples on the negative (falling) edge.
pub const P1_NEG: u16 = 0x0020;
/// 0x60B8 probe 2 switched on.
pub const P2_ON: u16 = 0x0100;
/// 0x60B8 probe 2 trigger source = the encoder's zero impulse (bits 10–11 = 01).
pub const P2_INDEX: u16 = 0x0400;
/// 0x60B8 probe 2 samples on the positive edge.
pub const P2_POS: u16 = 0x1000;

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
    /// 0x60B9 status bit that says this latch holds a value.
    pub fn status_bit(self) -> u16 {
        match self {
            Latch::P1Pos => 0x0002,
            Latch::P1Neg => 0x0004,
            Latch::P2Pos => 0x0200,
            Latch::P2Neg => 0x0400,
        }
    }

    /// Object index of the value.
    pub fn index(self) -> u16 {
        0x60BA + self as u16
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
