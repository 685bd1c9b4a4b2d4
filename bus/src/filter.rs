//! Receive filters: which frames an endpoint wants delivered.
//!
//! A CAN controller takes only the identifiers its acceptance filter lets
//! through; a node that is told "only these" is spared the rest of the bus's
//! traffic (on the simulated bus, a drive is not woken for the other drives'
//! TPDOs). Each transport applies it where it is cheapest: SocketCAN in the
//! kernel (`CAN_RAW_FILTER`), socketcand as BCM-mode subscriptions
//! (`< bcmmode >`, `< subscribe 0 0 ID >`, which the hub and the linux-can
//! socketcand daemon both serve), the in-process bus at the sender.
//!
//! Guarantees: a filter takes effect before anything the endpoint sends
//! after setting it (socketcand: the commands precede those frames on the
//! connection; SocketCAN and in-process: at once), so a node that sets its
//! filter before it answers a request receives whatever the requester sends
//! next. Frames already on their way may still arrive: a receiver must
//! tolerate identifiers it did not ask for. CAN error frames are not
//! identifiers: SocketCAN keeps delivering them, socketcand's BCM mode does
//! not.

use std::collections::BTreeSet;

use protocol::CanId;

/// Which frames an endpoint receives.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum ReceiveFilter {
    /// Every frame on the bus (the default; socketcand rawmode).
    #[default]
    All,
    /// Only data and remote frames with one of these identifiers.
    Only(BTreeSet<CanId>),
}

impl ReceiveFilter {
    /// Only the identifiers `ids`.
    pub fn only(ids: impl IntoIterator<Item = CanId>) -> ReceiveFilter {
        ReceiveFilter::Only(ids.into_iter().collect())
    }

    /// Whether a frame with identifier `id` passes.
    pub fn accepts(&self, id: CanId) -> bool {
        match self {
            ReceiveFilter::All => true,
            ReceiveFilter::Only(ids) => ids.contains(&id),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_accepts_everything_and_only_its_identifiers() {
        assert!(ReceiveFilter::All.accepts(CanId::Standard(0x181)));
        assert!(ReceiveFilter::All.accepts(CanId::Extended(0x181)));
        let f = ReceiveFilter::only([CanId::Standard(0x080), CanId::Standard(0x201)]);
        assert!(f.accepts(CanId::Standard(0x080)));
        assert!(f.accepts(CanId::Standard(0x201)));
        assert!(!f.accepts(CanId::Standard(0x181)));
        // an extended identifier with the same number is another identifier
        assert!(!f.accepts(CanId::Extended(0x080)));
        assert!(!ReceiveFilter::only([]).accepts(CanId::Standard(0)));
    }
}
