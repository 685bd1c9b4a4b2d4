//! Progress of the long phases: on a terminal an indicatif spinner
//! line (phase, SYNC cycle, simulated and wall time, speed against real
//! time); elsewhere (a pipe, a log file, CI) plain `tracing` lines — one when
//! the phase (its name up to the first '-') changes and one every 10 s of
//! simulated time within a phase. Phase changes are logged in both modes.
//!
//! Logs stay `tracing` with `RUST_LOG` control: [`log_writer`] is the
//! subscriber's writer; while a spinner is shown it hides the spinner for the
//! time of each log line, so lines and spinner do not garble each other.
//!
//! Guarantees: at most one spinner redraw per 100 ms of wall time (one clock
//! read per cycle otherwise, no allocation in between); the spinner is
//! removed when the [`Progress`] is dropped. Does not do: estimate the time
//! left (a phase's length depends on the robot).

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Plain progress lines come every this much simulated time within a phase.
pub const PLAIN_EVERY: Duration = Duration::from_secs(10);

/// The spinner is redrawn at most this often.
const REDRAW: Duration = Duration::from_millis(100);

/// The spinner being shown, for [`log_writer`].
static ACTIVE: Mutex<Option<ProgressBar>> = Mutex::new(None);

/// What one cycle asks to be logged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Line {
    /// A new phase began.
    Phase,
    /// Still in the phase (plain mode only).
    Still,
}

/// Progress of the SYNC-paced loop.
pub struct Progress {
    bar: Option<ProgressBar>,
    started: Instant,
    last_draw: Instant,
    period_s: f64,
    every: u64,
    last_group: &'static str,
    phase_since: u64,
    first: bool,
}

impl Progress {
    /// A spinner when stderr is a terminal, plain lines otherwise; one cycle
    /// lasts `period` of simulated time.
    pub fn new(period: Duration) -> Progress {
        if std::io::stderr().is_terminal() {
            Progress::with_bar(period, ProgressDrawTarget::stderr())
        } else {
            Progress::plain(period)
        }
    }

    /// Plain `tracing` lines only.
    pub fn plain(period: Duration) -> Progress {
        let now = Instant::now();
        let period_s = period.as_secs_f64();
        Progress {
            bar: None,
            started: now,
            last_draw: now,
            period_s,
            every: if period_s > 0.0 {
                (PLAIN_EVERY.as_secs_f64() / period_s).ceil().max(1.0) as u64
            } else {
                u64::MAX
            },
            last_group: "",
            phase_since: 0,
            first: true,
        }
    }

    /// A spinner drawn to `target` (and the phase lines).
    pub fn with_bar(period: Duration, target: ProgressDrawTarget) -> Progress {
        let bar = ProgressBar::with_draw_target(None, target);
        // The template is a literal; it parses.
        if let Ok(style) = ProgressStyle::with_template("{spinner} {msg}") {
            bar.set_style(style);
        }
        if let Ok(mut a) = ACTIVE.lock() {
            *a = Some(bar.clone());
        }
        let mut p = Progress::plain(period);
        p.bar = Some(bar);
        p
    }

    /// Cycle `cycle` ran in `phase`: log or draw what is due; returns what
    /// was logged.
    pub fn cycle(&mut self, cycle: u64, phase: &'static str) -> Option<Line> {
        let line = if self.first || group(phase) != group(self.last_group) {
            self.first = false;
            self.last_group = phase;
            self.phase_since = cycle;
            Some(Line::Phase)
        } else if self.bar.is_none()
            && cycle > self.phase_since
            && (cycle - self.phase_since).is_multiple_of(self.every)
        {
            Some(Line::Still)
        } else {
            None
        };
        let simulated_s = cycle as f64 * self.period_s;
        let wall_s = self.started.elapsed().as_secs_f64();
        match line {
            Some(Line::Phase) => tracing::info!(phase, cycle, simulated_s, wall_s, "phase"),
            Some(Line::Still) => {
                tracing::info!(phase, cycle, simulated_s, wall_s, "still in phase")
            }
            None => {}
        }
        if let Some(bar) = &self.bar
            && (line.is_some() || self.last_draw.elapsed() >= REDRAW)
        {
            self.last_draw = Instant::now();
            bar.set_message(message(phase, cycle, simulated_s, wall_s));
            bar.tick();
        }
        line
    }

    /// The spinner's current text (empty in plain mode).
    pub fn message(&self) -> String {
        self.bar.as_ref().map(|b| b.message()).unwrap_or_default()
    }
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Progress")
            .field("spinner", &self.bar.is_some())
            .field("phase", &self.last_group)
            .field("phase_since", &self.phase_since)
            .finish_non_exhaustive()
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(bar) = self.bar.take() {
            if let Ok(mut a) = ACTIVE.lock() {
                *a = None;
            }
            bar.finish_and_clear();
        }
    }
}

/// The spinner's text.
pub fn message(phase: &str, cycle: u64, simulated_s: f64, wall_s: f64) -> String {
    let speed = if wall_s > 0.0 {
        format!("{:.1}× real time", simulated_s / wall_s)
    } else {
        "—".to_owned()
    };
    format!("{phase}  SYNC {cycle}  simulated {simulated_s:.1} s  wall {wall_s:.1} s  ({speed})")
}

/// The `tracing` subscriber's writer: stderr, with the spinner (if any)
/// hidden while a line is written.
pub fn log_writer() -> LogWriter {
    LogWriter
}

/// See [`log_writer`].
#[derive(Debug, Clone, Copy, Default)]
pub struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        // Clone the bar out: the lock is not held while writing.
        let bar = ACTIVE.lock().ok().and_then(|a| a.clone());
        match bar {
            Some(b) => b.suspend(|| std::io::stderr().write(buf)),
            None => std::io::stderr().write(buf),
        }
    }

    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        let bar = ACTIVE.lock().ok().and_then(|a| a.clone());
        match bar {
            Some(b) => b.suspend(|| std::io::stderr().write_all(buf)),
            None => std::io::stderr().write_all(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

/// A phase's group: its name up to the first '-' (calibration-2-index →
/// calibration).
fn group(phase: &str) -> &str {
    phase.split('-').next().unwrap_or(phase)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_lines_at_phase_changes_and_every_10_s() {
        // 2 ms cycles: 5000 cycles are 10 s.
        let mut p = Progress::plain(Duration::from_millis(2));
        assert_eq!(p.cycle(0, "homing"), Some(Line::Phase));
        assert_eq!(p.cycle(1, "homing-hold"), None, "same group");
        assert_eq!(p.cycle(4999, "homing"), None);
        assert_eq!(p.cycle(5000, "homing"), Some(Line::Still));
        assert_eq!(p.cycle(5001, "calibration-1"), Some(Line::Phase));
        assert_eq!(p.cycle(10_001, "calibration-2"), Some(Line::Still));
        assert_eq!(p.message(), "");
    }

    #[test]
    fn the_bar_shows_phase_and_times_and_no_still_lines() {
        let mut p = Progress::with_bar(Duration::from_millis(2), ProgressDrawTarget::hidden());
        assert_eq!(p.cycle(0, "bring-up"), Some(Line::Phase));
        assert_eq!(p.cycle(5000, "bring-up"), None, "the spinner replaces them");
        assert_eq!(p.cycle(5001, "tracking-mpc"), Some(Line::Phase));
        let m = p.message();
        assert!(
            m.starts_with("tracking-mpc  SYNC 5001  simulated 10.0 s"),
            "{m}"
        );
        drop(p);
        assert!(
            ACTIVE.lock().unwrap().is_none(),
            "dropping removes the spinner"
        );
    }

    #[test]
    fn message_states_the_speed() {
        assert_eq!(
            message("homing", 500, 1.0, 0.5),
            "homing  SYNC 500  simulated 1.0 s  wall 0.5 s  (2.0× real time)"
        );
        assert!(message("homing", 0, 0.0, 0.0).ends_with("(—)"));
    }
}
