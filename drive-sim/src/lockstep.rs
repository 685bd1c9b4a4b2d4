//! The plant's lockstep bookkeeping (docs/ARCHITECTURE.md, "Time model"), sans-IO: which drives are
//! connected, which have reported the current SYNC, and when to integrate.
//!
//! Rules:
//! - The plant is at cycle k. A drive's report for cycle k says which torque it
//!   applies over [k, k+1]. When every *connected* drive has reported k, one
//!   step is due ([`Lockstep::poll_step`]); the plant integrates one period and
//!   answers the reporters with the sensors at k+1.
//! - Before the first step the plant waits until all expected drives have
//!   connected (or `startup_timeout` passed since the first report), so that a
//!   late-starting drive does not change the world's history.
//! - A drive that disconnects is unpowered (zero torque) from then on. A drive
//!   that has not reported k `stall_timeout` after the first report of k is
//!   declared stalled: it is dropped ([`Lockstep::poll_dropped`]) and counts as
//!   unpowered, the others go on.
//!
//! - Own clock (docs/ARCHITECTURE.md, "Time model"): each drive says whether
//!   it follows a master, is idle or is stopping ([`Lockstep::set_clock`]; a
//!   drive counts as following until it says otherwise). When none follows,
//!   one is stopping, nobody has reported the current cycle and no step came
//!   for `free_run_after` (after a ticked step: one period), a tick is due
//!   ([`Lockstep::poll_tick`]): the plant asks every drive to run a cycle of
//!   its own. A report of a cycle that was not ticked (a SYNC) ends the
//!   ticking.
//!
//! Guarantees: deterministic for a given order of calls; time is an argument.
//! Does not do: sockets, integration, the wire format.

use crate::link::OwnClock;
use protocol::Timestamp;
use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

/// The plant's lockstep state.
#[derive(Debug)]
pub struct Lockstep {
    expected: BTreeSet<u8>,
    slots: BTreeMap<u8, Option<Report>>,
    cycle: u64,
    started: bool,
    first_report_at: Option<Timestamp>,
    stall_timeout: Duration,
    startup_timeout: Duration,
    dropped: Vec<u8>,
    clocks: BTreeMap<u8, OwnClock>,
    free_run_after: Duration,
    /// When the last step was taken.
    last_step_at: Option<Timestamp>,
    /// The cycle the last tick was sent for.
    ticked: Option<u64>,
    /// The last step was a ticked one (no SYNC report in it).
    ticking: bool,
    /// A report of the current cycle came without a tick (from a SYNC).
    synced: bool,
}

/// One drive's report for the current cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Report {
    /// Torque over [k, k+1], N·m.
    pub torque_nm: f64,
    /// The drive's 0x1006, µs (0 = unset).
    pub period_us: u32,
}

/// A step that is due: integrate from `cycle` to `cycle + 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The cycle the step starts at.
    pub cycle: u64,
    /// Reports by node; nodes missing here are unpowered.
    pub reports: BTreeMap<u8, Report>,
}

/// A message that breaks the protocol (the plant drops that drive).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Violation {
    /// The node is already connected.
    #[error("node {0} is already connected")]
    Duplicate(u8),
    /// The node is not one the plant has a leg for.
    #[error("node {0} is not one of the plant's drives")]
    Unknown(u8),
    /// A report from a node that is not connected.
    #[error("node {0} reported without being connected")]
    NotConnected(u8),
    /// A report for another cycle than the plant's.
    #[error("node {node} reported cycle {got}, the plant is at {at}")]
    WrongCycle {
        /// Reporting node.
        node: u8,
        /// Cycle it reported.
        got: u64,
        /// Cycle the plant is at.
        at: u64,
    },
    /// Two reports for one cycle.
    #[error("node {0} reported cycle twice")]
    Twice(u8),
}

impl Lockstep {
    /// A lockstep for the `expected` nodes, starting at cycle 0.
    pub fn new(
        expected: impl IntoIterator<Item = u8>,
        stall_timeout: Duration,
        startup_timeout: Duration,
    ) -> Self {
        Lockstep {
            expected: expected.into_iter().collect(),
            slots: BTreeMap::new(),
            cycle: 0,
            started: false,
            first_report_at: None,
            stall_timeout,
            startup_timeout,
            dropped: Vec::new(),
            clocks: BTreeMap::new(),
            free_run_after: Duration::from_millis(300),
            last_step_at: None,
            ticked: None,
            ticking: false,
            synced: false,
        }
    }

    /// How long no cycle must complete before the plant clocks the world
    /// (default 300 ms).
    pub fn with_free_run_after(mut self, d: Duration) -> Self {
        self.free_run_after = d;
        self
    }

    /// A drive says which clock it can run on.
    pub fn set_clock(&mut self, node: u8, clock: OwnClock) {
        if self.slots.contains_key(&node) {
            self.clocks.insert(node, clock);
        }
    }

    /// True while the world runs on ticks (the last step was ticked).
    pub fn ticking(&self) -> bool {
        self.ticking
    }

    /// When a tick would be due, if the drives' clocks allow one now.
    fn tick_due(&self, period: Duration) -> Option<Timestamp> {
        if !self.started || self.slots.is_empty() || self.ticked == Some(self.cycle) {
            return None;
        }
        if self.slots.values().any(Option::is_some) {
            return None;
        }
        let clock = |n: &u8| self.clocks.get(n).copied().unwrap_or(OwnClock::Following);
        if self.slots.keys().any(|n| clock(n) == OwnClock::Following)
            || !self.slots.keys().any(|n| clock(n) == OwnClock::Stopping)
        {
            return None;
        }
        let wait = if self.ticking {
            period
        } else {
            self.free_run_after
        };
        Some(self.last_step_at? + wait)
    }

    /// The cycle to tick now, if a tick is due (see the module's rules);
    /// `period` is the world's cycle period. Each cycle is ticked once.
    pub fn poll_tick(&mut self, now: Timestamp, period: Duration) -> Option<u64> {
        let due = self.tick_due(period)?;
        if now < due {
            return None;
        }
        self.ticked = Some(self.cycle);
        Some(self.cycle)
    }

    /// The cycle the plant is at.
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    /// Nodes connected now.
    pub fn connected(&self) -> impl Iterator<Item = u8> + '_ {
        self.slots.keys().copied()
    }

    /// A drive connected.
    pub fn connect(&mut self, node: u8) -> Result<(), Violation> {
        if !self.expected.contains(&node) {
            return Err(Violation::Unknown(node));
        }
        if self.slots.contains_key(&node) {
            return Err(Violation::Duplicate(node));
        }
        self.slots.insert(node, None);
        Ok(())
    }

    /// A drive disconnected (or was dropped by the plant).
    pub fn disconnect(&mut self, node: u8) {
        self.slots.remove(&node);
        self.clocks.remove(&node);
    }

    /// A drive reported SYNC `cycle`.
    pub fn report(
        &mut self,
        now: Timestamp,
        node: u8,
        cycle: u64,
        report: Report,
    ) -> Result<(), Violation> {
        let at = self.cycle;
        let slot = self
            .slots
            .get_mut(&node)
            .ok_or(Violation::NotConnected(node))?;
        if cycle != at {
            return Err(Violation::WrongCycle {
                node,
                got: cycle,
                at,
            });
        }
        if slot.is_some() {
            return Err(Violation::Twice(node));
        }
        *slot = Some(report);
        if self.ticked != Some(at) {
            self.synced = true;
        }
        self.first_report_at.get_or_insert(now);
        Ok(())
    }

    /// The step that is due now, if any; advances the cycle when it returns one.
    pub fn poll_step(&mut self, now: Timestamp) -> Option<Step> {
        let first = self.first_report_at?;
        let waited = now.saturating_duration_since(first);
        if !self.started {
            let all_here = self.expected.iter().all(|n| self.slots.contains_key(n));
            if !all_here && waited < self.startup_timeout {
                return None;
            }
        }
        let all_reported = self.slots.values().all(Option::is_some);
        if !all_reported {
            let limit = if self.started {
                self.stall_timeout
            } else {
                self.startup_timeout.max(self.stall_timeout)
            };
            if waited < limit {
                return None;
            }
            let stalled: Vec<u8> = self
                .slots
                .iter()
                .filter(|(_, r)| r.is_none())
                .map(|(n, _)| *n)
                .collect();
            for n in stalled {
                self.slots.remove(&n);
                self.clocks.remove(&n);
                self.dropped.push(n);
            }
        }
        let reports: BTreeMap<u8, Report> = self
            .slots
            .iter_mut()
            .filter_map(|(n, r)| r.take().map(|r| (*n, r)))
            .collect();
        if reports.is_empty() {
            self.first_report_at = None;
            return None;
        }
        let step = Step {
            cycle: self.cycle,
            reports,
        };
        self.ticking = self.ticked == Some(self.cycle) && !self.synced;
        self.synced = false;
        self.cycle += 1;
        self.started = true;
        self.first_report_at = None;
        self.last_step_at = Some(now);
        Some(step)
    }

    /// A node dropped for stalling since the last call.
    pub fn poll_dropped(&mut self) -> Option<u8> {
        if self.dropped.is_empty() {
            None
        } else {
            Some(self.dropped.remove(0))
        }
    }

    /// When [`Lockstep::poll_step`] (or, with the world's cycle `period`,
    /// [`Lockstep::poll_tick`]) should be called again at the latest.
    pub fn poll_timeout(&self, period: Duration) -> Option<Timestamp> {
        let stall = self.first_report_at.map(|first| {
            let limit = if self.started {
                self.stall_timeout
            } else {
                self.startup_timeout.max(self.stall_timeout)
            };
            first + limit
        });
        [stall, self.tick_due(period)].into_iter().flatten().min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: Report = Report {
        torque_nm: 0.1,
        period_us: 1000,
    };

    fn ls() -> Lockstep {
        Lockstep::new(
            [1, 2, 3, 4],
            Duration::from_millis(500),
            Duration::from_secs(5),
        )
    }

    fn t(ms: u64) -> Timestamp {
        Timestamp::from_micros(ms * 1000)
    }

    const P: Duration = Duration::from_millis(2);

    /// Four drives connected and one step taken at `t(0)`.
    fn started() -> Lockstep {
        let mut l = ls();
        for n in 1..=4 {
            l.connect(n).unwrap();
            l.report(t(0), n, 0, R).unwrap();
        }
        l.poll_step(t(0)).unwrap();
        l
    }

    #[test]
    fn no_tick_while_a_drive_follows_a_master_or_nothing_stops() {
        let mut l = started();
        // nobody said anything: every drive counts as following
        assert_eq!(l.poll_tick(t(10_000), P), None);
        for n in 1..=3 {
            l.set_clock(n, OwnClock::Stopping);
        }
        // node 4 follows a master: a stalled master stalls the world
        assert_eq!(l.poll_tick(t(10_000), P), None);
        assert_eq!(l.poll_timeout(P), None);
        l.set_clock(4, OwnClock::Idle);
        for n in 1..=3 {
            l.set_clock(n, OwnClock::Idle);
        }
        // all idle: nothing needs time, the world rests
        assert_eq!(l.poll_tick(t(10_000), P), None);
    }

    #[test]
    fn ticks_after_the_free_run_delay_then_every_period_until_a_sync() {
        let mut l = started().with_free_run_after(Duration::from_millis(300));
        for n in 1..=4 {
            l.set_clock(
                n,
                if n == 2 {
                    OwnClock::Stopping
                } else {
                    OwnClock::Idle
                },
            );
        }
        assert_eq!(l.poll_timeout(P), Some(t(300)));
        assert_eq!(l.poll_tick(t(299), P), None);
        assert_eq!(l.poll_tick(t(300), P), Some(1));
        assert_eq!(l.poll_tick(t(301), P), None, "each cycle is ticked once");
        for n in 1..=4 {
            l.report(t(301), n, 1, R).unwrap();
        }
        assert_eq!(l.poll_step(t(301)).unwrap().cycle, 1);
        assert!(l.ticking());
        // the next tick one period after the ticked step
        assert_eq!(l.poll_timeout(P), Some(t(303)));
        // a SYNC comes before the tick: cycle 2 is reported without a
        // tick, and the ticking ends
        for n in 1..=4 {
            l.report(t(302), n, 2, R).unwrap();
        }
        assert_eq!(l.poll_tick(t(302), P), None);
        l.poll_step(t(302)).unwrap();
        assert!(!l.ticking());
        assert_eq!(l.poll_timeout(P), Some(t(602)));
        // a drive enabled again stops the ticks
        l.set_clock(3, OwnClock::Following);
        assert_eq!(l.poll_tick(t(10_000), P), None);
    }

    #[test]
    fn no_tick_before_the_first_step_or_while_a_cycle_is_being_reported() {
        let mut l = ls();
        for n in 1..=4 {
            l.connect(n).unwrap();
            l.set_clock(n, OwnClock::Stopping);
        }
        assert_eq!(l.poll_tick(t(10_000), P), None, "not started");
        let mut l = started();
        for n in 1..=4 {
            l.set_clock(n, OwnClock::Stopping);
        }
        l.report(t(1), 1, 1, R).unwrap();
        assert_eq!(l.poll_tick(t(10_000), P), None, "a SYNC is under way");
    }

    #[test]
    fn steps_when_all_connected_reported() {
        let mut l = ls();
        for n in 1..=4 {
            l.connect(n).unwrap();
        }
        for n in 1..=3 {
            l.report(t(0), n, 0, R).unwrap();
            assert_eq!(l.poll_step(t(0)), None);
        }
        l.report(t(1), 4, 0, R).unwrap();
        let s = l.poll_step(t(1)).unwrap();
        assert_eq!(s.cycle, 0);
        assert_eq!(s.reports.len(), 4);
        assert_eq!(l.cycle(), 1);
        assert_eq!(l.poll_step(t(1)), None);
    }

    #[test]
    fn waits_for_late_drives_at_startup() {
        let mut l = ls();
        l.connect(1).unwrap();
        l.report(t(0), 1, 0, R).unwrap();
        assert_eq!(l.poll_step(t(100)), None, "drives 2..4 not yet connected");
        for n in 2..=4 {
            l.connect(n).unwrap();
            l.report(t(200), n, 0, R).unwrap();
        }
        assert!(l.poll_step(t(200)).is_some());
    }

    #[test]
    fn startup_timeout_goes_on_without_missing_drives() {
        let mut l = ls();
        l.connect(1).unwrap();
        l.report(t(0), 1, 0, R).unwrap();
        assert_eq!(l.poll_timeout(P), Some(t(5000)));
        let s = l.poll_step(t(5000)).unwrap();
        assert_eq!(s.reports.keys().copied().collect::<Vec<_>>(), vec![1]);
    }

    #[test]
    fn disconnected_drive_is_not_waited_for() {
        let mut l = ls();
        for n in 1..=4 {
            l.connect(n).unwrap();
        }
        for n in 1..=4 {
            l.report(t(0), n, 0, R).unwrap();
        }
        l.poll_step(t(0)).unwrap();
        l.disconnect(2);
        for n in [1, 3, 4] {
            l.report(t(1), n, 1, R).unwrap();
        }
        let s = l.poll_step(t(1)).unwrap();
        assert!(!s.reports.contains_key(&2));
    }

    #[test]
    fn stalled_drive_is_dropped_after_timeout() {
        let mut l = ls();
        for n in 1..=4 {
            l.connect(n).unwrap();
            l.report(t(0), n, 0, R).unwrap();
        }
        l.poll_step(t(0)).unwrap();
        for n in [1, 2, 4] {
            l.report(t(10), n, 1, R).unwrap();
        }
        assert_eq!(l.poll_step(t(400)), None);
        assert_eq!(l.poll_timeout(P), Some(t(510)));
        let s = l.poll_step(t(510)).unwrap();
        assert_eq!(s.reports.len(), 3);
        assert_eq!(l.poll_dropped(), Some(3));
        assert_eq!(l.poll_dropped(), None);
        assert_eq!(l.connected().collect::<Vec<_>>(), vec![1, 2, 4]);
    }

    #[test]
    fn violations_are_values() {
        let mut l = ls();
        assert_eq!(l.connect(9), Err(Violation::Unknown(9)));
        l.connect(1).unwrap();
        assert_eq!(l.connect(1), Err(Violation::Duplicate(1)));
        assert_eq!(l.report(t(0), 2, 0, R), Err(Violation::NotConnected(2)));
        assert_eq!(
            l.report(t(0), 1, 5, R),
            Err(Violation::WrongCycle {
                node: 1,
                got: 5,
                at: 0
            })
        );
        l.report(t(0), 1, 0, R).unwrap();
        assert_eq!(l.report(t(0), 1, 0, R), Err(Violation::Twice(1)));
    }
}
