//! The in-process bus: many endpoints in one process, every frame delivered
//! to every other endpoint (not back to its sender), in one global order.
//!
//! `mem:NAME` endpoints opened anywhere in the process share the bus `NAME`;
//! [`MemBus::new`] makes a private bus that no name reaches (for tests that
//! run in parallel). Queues are unbounded: this is a test bed whose nodes are
//! expected to keep up.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError, Weak};
use std::time::SystemTime;

use protocol::Frame;
use tokio::sync::mpsc;

use crate::{Bus, BusError, BusSpec, ReceiveFilter, Received, RxInner, TxInner};

/// An in-process bus. Clones are handles on the same bus; the bus lives as
/// long as any handle or endpoint does.
#[derive(Debug, Clone)]
pub struct MemBus {
    shared: Arc<Shared>,
}

impl MemBus {
    /// A new private bus.
    pub fn new() -> MemBus {
        MemBus::with_name("private")
    }

    /// The process-wide bus called `name` (what `mem:NAME` opens), created
    /// when it does not exist.
    pub fn named(name: &str) -> MemBus {
        static REGISTRY: OnceLock<Mutex<HashMap<String, Weak<Shared>>>> = OnceLock::new();
        let mut registry = REGISTRY
            .get_or_init(Default::default)
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if let Some(shared) = registry.get(name).and_then(Weak::upgrade) {
            return MemBus { shared };
        }
        registry.retain(|_, bus| bus.strong_count() > 0);
        let bus = MemBus::with_name(name);
        registry.insert(name.to_owned(), Arc::downgrade(&bus.shared));
        bus
    }

    fn with_name(name: &str) -> MemBus {
        MemBus {
            shared: Arc::new(Shared {
                name: name.to_owned(),
                endpoints: Mutex::new(Vec::new()),
                next_id: AtomicU64::new(0),
            }),
        }
    }

    /// A new endpoint on this bus.
    pub fn endpoint(&self) -> Bus {
        let (tx, rx) = self.join();
        let spec = BusSpec::Mem {
            name: self.shared.name.clone(),
        };
        Bus::from_parts(spec, TxInner::Mem(tx), RxInner::Mem(rx), Default::default())
    }

    /// How many endpoints are listening (those whose receiver is gone are
    /// removed at the next send).
    pub fn endpoints(&self) -> usize {
        self.shared.lock().len()
    }

    pub(crate) fn join(&self) -> (MemTx, MemRx) {
        let id = self.shared.next_id.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = mpsc::unbounded_channel();
        self.shared.lock().push(Endpoint {
            id,
            tx,
            filter: ReceiveFilter::All,
        });
        (
            MemTx {
                shared: self.shared.clone(),
                id,
            },
            MemRx { rx },
        )
    }
}

impl Default for MemBus {
    fn default() -> MemBus {
        MemBus::new()
    }
}

#[derive(Debug)]
struct Shared {
    name: String,
    endpoints: Mutex<Vec<Endpoint>>,
    next_id: AtomicU64,
}

/// One joined endpoint: its queue and what it wants.
#[derive(Debug)]
struct Endpoint {
    id: u64,
    tx: mpsc::UnboundedSender<Received>,
    filter: ReceiveFilter,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Endpoint>> {
        // A panic elsewhere while holding the lock leaves a valid Vec.
        self.endpoints
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }
}

/// Sending half of an in-process endpoint.
#[derive(Debug, Clone)]
pub(crate) struct MemTx {
    shared: Arc<Shared>,
    id: u64,
}

impl MemTx {
    /// Deliver to every other endpoint. Holding the lock over the whole
    /// delivery gives every receiver the same order of all senders' frames.
    pub(crate) fn send(&self, frame: Frame) -> Result<(), BusError> {
        let received = Received {
            frame,
            timestamp: SystemTime::now(),
        };
        self.shared.lock().retain(|e| {
            e.id == self.id || !e.filter.accepts(frame.id()) || e.tx.send(received).is_ok()
        });
        Ok(())
    }

    /// This endpoint's filter, for every frame sent after this call.
    pub(crate) fn set_filter(&self, filter: &ReceiveFilter) {
        if let Some(e) = self.shared.lock().iter_mut().find(|e| e.id == self.id) {
            e.filter = filter.clone();
        }
    }
}

/// Receiving half of an in-process endpoint.
#[derive(Debug)]
pub(crate) struct MemRx {
    rx: mpsc::UnboundedReceiver<Received>,
}

impl MemRx {
    pub(crate) async fn recv(&mut self) -> Result<Received, BusError> {
        self.rx.recv().await.ok_or(BusError::Closed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::CanId;
    use std::time::Duration;

    fn frame(id: u16, n: u8) -> Frame {
        Frame::from_array(CanId::Standard(id), [n])
    }

    #[tokio::test]
    async fn every_other_endpoint_gets_every_frame_in_order() {
        let bus = MemBus::new();
        let mut eps: Vec<Bus> = (0..4).map(|_| bus.endpoint()).collect();
        // Two senders interleaved: one global order.
        for n in 0..50u8 {
            eps[0].send(frame(0x100, n)).await.unwrap();
            eps[1].send(frame(0x200, n)).await.unwrap();
        }
        let mut orders = Vec::new();
        for (i, ep) in eps.iter_mut().enumerate() {
            let mut got = Vec::new();
            while let Some(r) = ep.recv_timeout(Duration::from_millis(5)).await.unwrap() {
                got.push(r.frame);
            }
            // Not back to the sender.
            let own = [0x100, 0x200].get(i).copied();
            assert!(got.iter().all(|f| Some(f.standard_id().unwrap()) != own));
            let expected = if i < 2 { 50 } else { 100 };
            assert_eq!(got.len(), expected, "endpoint {i}");
            orders.push(got);
        }
        // The listeners see the same interleaving, in the sending order.
        assert_eq!(orders[2], orders[3]);
        for (k, f) in orders[2].iter().enumerate() {
            assert_eq!(
                *f,
                frame(if k % 2 == 0 { 0x100 } else { 0x200 }, (k / 2) as u8)
            );
        }
    }

    #[tokio::test]
    async fn named_buses_meet_and_private_ones_do_not() {
        let a = MemBus::named("mem-test-meet").endpoint();
        let mut b = MemBus::named("mem-test-meet").endpoint();
        let mut private = MemBus::new().endpoint();
        a.send(frame(0x80, 1)).await.unwrap();
        assert_eq!(b.recv().await.unwrap().frame, frame(0x80, 1));
        assert_eq!(
            private
                .recv_timeout(Duration::from_millis(5))
                .await
                .unwrap(),
            None
        );
        assert_eq!(b.spec().to_string(), "mem:mem-test-meet");
    }

    #[tokio::test]
    async fn dropped_receivers_leave_the_bus() {
        let bus = MemBus::new();
        let a = bus.endpoint();
        let (_tx, rx) = bus.endpoint().split();
        assert_eq!(bus.endpoints(), 2);
        drop(rx);
        a.send(frame(0x80, 0)).await.unwrap();
        assert_eq!(bus.endpoints(), 1);
    }
}
