//! The gateway's exit statuses: one per kind of ending, so that a script can
//! tell a refused command from a lost bus or a drive's refusal (README,
//! "Exit statuses"). Errors carry their kind as a type in the error's chain
//! ([`Refused`], [`BadInput`], the bus's, the master's); [`Exit::of_error`]
//! reads it.

use protocol::sdo::{SdoError, TransportError, TransportError::Timeout};
use std::process::ExitCode;

/// How a command ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// 0: done.
    Done = 0,
    /// 1: the job failed (a phase, a check, a drive's fault).
    Failed = 1,
    /// 2: usage: bad arguments, or an input file that does not read (a
    /// configuration, an EDS, a path).
    Usage = 2,
    /// 3: the bus could not be opened, or was lost.
    BusUnreachable = 3,
    /// 4: a drive refused an SDO transfer (its abort code is printed).
    SdoAbort = 4,
    /// 5: a drive did not answer in time.
    Timeout = 5,
    /// 6: refused by a safety check before anything was sent (a real bus
    /// without `--enable-motion` or `--yes`).
    Refused = 6,
}

impl Exit {
    /// The status of a failed command, from the kinds in its error chain
    /// (the first that has one).
    pub fn of_error(e: &anyhow::Error) -> Exit {
        for cause in e.chain() {
            if cause.is::<Refused>() {
                return Exit::Refused;
            }
            if cause.is::<BadInput>()
                || cause.is::<crate::config::ConfigError>()
                || cause.is::<bus::SpecError>()
            {
                return Exit::Usage;
            }
            if let Some(b) = cause.downcast_ref::<bus::BusError>() {
                return match b {
                    bus::BusError::Spec(_) => Exit::Usage,
                    _ => Exit::BusUnreachable,
                };
            }
            if let Some(m) = cause.downcast_ref::<crate::master::MasterError>() {
                use crate::master::MasterError as M;
                match m {
                    M::Bus(_) => return Exit::BusUnreachable,
                    M::SdoAbort { abort, .. } => return Exit::from(&SdoError::Aborted(*abort)),
                    M::SdoTimeout { .. } => return Exit::from(&SdoError::Transport(Timeout)),
                    M::SdoTransport { error, .. } => {
                        return Exit::from(&SdoError::Transport(*error));
                    }
                    M::NoBootUp { .. } => return Exit::Timeout,
                    _ => {}
                }
            }
        }
        Exit::Failed
    }
}

/// One SDO transfer's failure: the drive's refusal (4), no answer in time
/// (5), or a broken protocol (1: the job failed, the drive answered).
impl From<&SdoError> for Exit {
    fn from(e: &SdoError) -> Exit {
        match e {
            SdoError::Aborted(_) => Exit::SdoAbort,
            SdoError::Transport(Timeout) => Exit::Timeout,
            SdoError::Transport(TransportError::Protocol(_)) => Exit::Failed,
        }
    }
}

impl From<Exit> for ExitCode {
    fn from(e: Exit) -> ExitCode {
        ExitCode::from(e as u8)
    }
}

/// A command refused by a safety check; nothing was sent.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Refused(pub String);

/// An input that does not read: the command's usage.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_of_error_has_its_status() {
        let refused = anyhow::Error::new(Refused("no".into())).context("sdo write");
        assert_eq!(Exit::of_error(&refused), Exit::Refused);
        let bad = anyhow::Error::new(BadInput("x.eds: line 1".into()));
        assert_eq!(Exit::of_error(&bad), Exit::Usage);
        let spec = "nonsense://x".parse::<bus::BusSpec>().unwrap_err();
        let e = anyhow::Error::new(bus::BusError::from(spec));
        assert_eq!(Exit::of_error(&e), Exit::Usage);
        let abort = crate::master::MasterError::SdoAbort {
            node: 1,
            index: 0x1000,
            sub: 0,
            abort: protocol::sdo::SdoAbort::ObjectDoesNotExist,
        };
        let e = anyhow::Error::new(abort).context("bring-up failed");
        assert_eq!(Exit::of_error(&e), Exit::SdoAbort);
        let t = crate::master::MasterError::SdoTimeout {
            node: 1,
            index: 0x1000,
            sub: 0,
        };
        assert_eq!(Exit::of_error(&anyhow::Error::new(t)), Exit::Timeout);
        assert_eq!(
            Exit::of_error(&anyhow::anyhow!("homing failed")),
            Exit::Failed
        );
        assert_eq!(Exit::Refused as u8, 6);
    }
}
