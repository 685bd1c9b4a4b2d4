//! How the kernel schedules a process of a lockstepped simulated world
//! (docs/ARCHITECTURE.md, "Time model"): with `--pace fast` the gateway, the
//! hub, the plant and the four drives hand each cycle's frames to each
//! other and wait for nothing else, so what counts is the work done per
//! second, not how soon a woken process runs.
//!
//! Under the default policy (`SCHED_OTHER`) a process woken by a frame may
//! preempt the one that sent it: the hub writing SYNC to four drives is
//! interrupted by the first drive, which answers, wakes the hub again, and so
//! on, a context switch for each frame. Under `SCHED_BATCH` (sched(7)) a
//! woken process does not preempt the running one; it runs when the running
//! one waits or its time slice ends, so the hub writes all four frames and
//! the drives then run one after the other. A run is the same either way
//! (lockstep orders its events, not the scheduler); BENCHMARKS.md has what
//! it saves.
//!
//! Not for `--pace realtime`: there a woken drive has a deadline (its TPDOs
//! within the SYNC period), and on a busy host a batch process waits for the
//! running one's slice. Linux only; elsewhere [`set_batch`] is an error.

/// Put every thread of this process under `SCHED_BATCH` (priority 0);
/// threads and processes started afterwards inherit it.
#[cfg(target_os = "linux")]
pub fn set_batch() -> std::io::Result<()> {
    let mut done = 0;
    for entry in std::fs::read_dir("/proc/self/task")? {
        let name = entry?.file_name();
        // a thread that ended meanwhile has no entry to set any more
        let Some(tid) = name.to_str().and_then(|t| t.parse::<libc::pid_t>().ok()) else {
            continue;
        };
        set_batch_of(tid)?;
        done += 1;
    }
    if done == 0 {
        return Err(std::io::Error::other("no thread in /proc/self/task"));
    }
    Ok(())
}

/// [`set_batch`] for `what` (a command line's option), said in the log: a
/// host that refuses the policy runs the same world, slower, so a refusal
/// is a warning, not a failure.
pub fn set_batch_or_warn(what: &str) {
    match set_batch() {
        Ok(()) => tracing::debug!("{what}: SCHED_BATCH"),
        Err(e) => {
            tracing::warn!("{what}: SCHED_BATCH not set ({e}); the run is the same, slower");
        }
    }
}

/// `sched_setscheduler(tid, SCHED_BATCH, {0})`.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
fn set_batch_of(tid: libc::pid_t) -> std::io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `param` is a valid, initialised sched_param that lives for the
    // call, which only reads it; sched_setscheduler has no other memory
    // effects, and an invalid or vanished tid is reported through errno.
    let r = unsafe { libc::sched_setscheduler(tid, libc::SCHED_BATCH, &param) };
    if r == 0 {
        Ok(())
    } else {
        let e = std::io::Error::last_os_error();
        // a thread that ended between the listing and the call
        if e.raw_os_error() == Some(libc::ESRCH) {
            Ok(())
        } else {
            Err(e)
        }
    }
}

/// Not Linux: there is no `SCHED_BATCH`.
#[cfg(not(target_os = "linux"))]
pub fn set_batch() -> std::io::Result<()> {
    Err(std::io::Error::new(
        std::io::ErrorKind::Unsupported,
        "SCHED_BATCH is Linux's",
    ))
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    #![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test
    use super::*;

    /// The scheduling policy in a /proc stat file (field 41, proc(5));
    /// SCHED_BATCH is 3.
    fn policy(stat: &str) -> u32 {
        let stat = std::fs::read_to_string(stat).unwrap();
        // the command name (field 2) may hold spaces: count after its ')'
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        rest.split(' ').nth(41 - 3).unwrap().parse().unwrap()
    }

    fn own_policy() -> u32 {
        policy("/proc/thread-self/stat")
    }

    fn own_tid() -> String {
        let link = std::fs::read_link("/proc/thread-self").unwrap();
        link.file_name().unwrap().to_str().unwrap().to_owned()
    }

    #[test]
    fn every_thread_and_the_ones_started_after_are_batch() {
        let batch = libc::SCHED_BATCH as u32;
        assert_ne!(own_policy(), batch, "the test starts under the default");
        // a thread that exists before, waiting
        let (tx, rx) = std::sync::mpsc::channel();
        let before = std::thread::spawn(move || {
            tx.send(own_tid()).unwrap();
            std::thread::park();
        });
        let before_tid = rx.recv().unwrap();
        set_batch().expect("SCHED_BATCH");
        assert_eq!(own_policy(), batch, "this thread");
        assert_eq!(
            policy(&format!("/proc/self/task/{before_tid}/stat")),
            batch,
            "a thread that was there"
        );
        let later = std::thread::spawn(own_policy).join().unwrap();
        assert_eq!(later, batch, "a thread started after");
        before.thread().unpark();
        before.join().unwrap();
    }
}
