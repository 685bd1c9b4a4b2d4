//! The SDO driver shared by the master and the inspection tools: one
//! sans-I/O [`SdoClient`] (CiA 301 §7.2.4) per node, each running one
//! exchange at a time with a bounded number of attempts, free of I/O and
//! clocks (docs/ARCHITECTURE.md, "The master"). Its owner gives it the
//! responses and the time, sends what [`SdoPool::poll_transmit`] hands out
//! and takes each result with [`SdoPool::take`].
//!
//! Errors have two levels, as in the tools: a transfer's own outcome is
//! data (`Result<Transfer, SdoError>`: a server's abort, a timeout or a
//! protocol violation), kept apart from the owner's errors (a bus failure,
//! a node not in the pool, a busy client). A timeout or a protocol
//! violation is retried up to the exchange's attempts; an abort is the
//! server's answer and is final.

use std::time::Duration;

use protocol::sdo::{ClientEvent, SdoAbort, SdoClient, SdoError, Transfer};
use protocol::{Frame, Index, NodeId, SubIndex, Timestamp};

/// Why an exchange could not be started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartError {
    /// The node has no client in this pool.
    UnknownNode,
    /// An exchange with the node is in flight.
    Busy,
}

/// A finished exchange: what was asked, and the transfer's outcome.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Finished {
    /// The object.
    pub index: Index,
    /// Its sub-index.
    pub sub: SubIndex,
    /// The attempts made (1 = no retry).
    pub attempts: u32,
    /// The transfer, or why it failed.
    pub result: Result<Transfer, SdoError>,
}

/// One exchange in flight.
#[derive(Debug, Clone)]
struct Job {
    index: Index,
    sub: SubIndex,
    /// `None`: an upload; the bytes of a download.
    data: Option<Vec<u8>>,
    attempt: u32,
    attempts: u32,
    /// Each attempt's wait for the answer.
    timeout: Duration,
}

/// SDO clients for a set of nodes.
#[derive(Debug)]
pub struct SdoPool {
    nodes: Vec<NodeId>,
    clients: Vec<SdoClient>,
    jobs: Vec<Option<Job>>,
    done: Vec<Option<Finished>>,
    /// The wait for an answer of an exchange started with [`SdoPool::start`].
    timeout: Duration,
}

impl SdoPool {
    /// A client for each of `nodes`, every response awaited `timeout`.
    pub fn new(nodes: &[NodeId], timeout: Duration) -> SdoPool {
        SdoPool {
            nodes: nodes.to_vec(),
            clients: nodes
                .iter()
                .map(|n| {
                    let mut c = SdoClient::new(*n);
                    c.set_timeout(timeout);
                    c
                })
                .collect(),
            jobs: vec![None; nodes.len()],
            done: vec![None; nodes.len()],
            timeout,
        }
    }

    /// Start an exchange with `node`: an upload of `index:sub`, or a
    /// download of `data`, with up to `attempts` attempts (at least one).
    /// An untaken result of the node's last exchange is dropped.
    pub fn start(
        &mut self,
        now: Timestamp,
        node: NodeId,
        object: (Index, SubIndex),
        data: Option<&[u8]>,
        attempts: u32,
    ) -> Result<(), StartError> {
        self.start_waiting(now, node, object, data, attempts, self.timeout)
    }

    /// As [`SdoPool::start`], each attempt waiting `timeout` for the answer
    /// instead of the pool's (a drive that writes its flash before it
    /// confirms a save); the exchanges after it wait the pool's again.
    pub fn start_waiting(
        &mut self,
        now: Timestamp,
        node: NodeId,
        (index, sub): (Index, SubIndex),
        data: Option<&[u8]>,
        attempts: u32,
        timeout: Duration,
    ) -> Result<(), StartError> {
        let k = self.index_of(node).ok_or(StartError::UnknownNode)?;
        if self.jobs[k].is_some() || self.clients[k].is_busy() {
            return Err(StartError::Busy);
        }
        self.done[k] = None;
        let job = Job {
            index,
            sub,
            data: data.map(<[u8]>::to_vec),
            attempt: 1,
            attempts: attempts.max(1),
            timeout,
        };
        self.begin(now, k, &job)?;
        self.jobs[k] = Some(job);
        Ok(())
    }

    /// Whether an exchange with `node` is in flight.
    pub fn busy(&self, node: NodeId) -> bool {
        self.index_of(node)
            .is_some_and(|k| self.jobs[k].is_some() || self.clients[k].is_busy())
    }

    /// Take the finished exchange of `node`, if any.
    pub fn take(&mut self, node: NodeId) -> Option<Finished> {
        let k = self.index_of(node)?;
        self.done[k].take()
    }

    /// Cancel `node`'s exchange, if any (an abort frame goes out, CiA 301
    /// §7.2.4.3.17); nothing is left to take.
    pub fn cancel(&mut self, node: NodeId, abort: SdoAbort) {
        if let Some(k) = self.index_of(node) {
            if self.clients[k].is_busy() {
                self.clients[k].cancel(abort);
            }
            while self.clients[k].poll_event().is_some() {}
            self.jobs[k] = None;
            self.done[k] = None;
        }
    }

    /// An SDO response (0x580 + node-ID) of `node` received at `now`;
    /// responses of nodes not in the pool are ignored.
    pub fn handle_response(&mut self, now: Timestamp, node: NodeId, frame: &Frame) {
        if let Some(k) = self.index_of(node) {
            self.clients[k].handle_frame(now, frame);
            self.collect(now, k);
        }
    }

    /// Run the response timeouts due at `now`.
    pub fn handle_timeout(&mut self, now: Timestamp) {
        for k in 0..self.clients.len() {
            if self.clients[k].poll_timeout().is_some_and(|t| t <= now) {
                self.clients[k].handle_timeout(now);
                self.collect(now, k);
            }
        }
    }

    /// The earliest response deadline.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        self.clients
            .iter()
            .filter_map(SdoClient::poll_timeout)
            .min()
    }

    /// The next request (or abort) to send.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.clients.iter_mut().find_map(SdoClient::poll_transmit)
    }

    /// Responses ignored because their multiplexer did not match the
    /// request in progress (late answers of timed-out requests, duplicated
    /// frames), summed over the nodes.
    pub fn stale_responses(&self) -> u64 {
        self.clients.iter().map(SdoClient::stale_responses).sum()
    }

    fn index_of(&self, node: NodeId) -> Option<usize> {
        self.nodes.iter().position(|n| *n == node)
    }

    fn begin(&mut self, now: Timestamp, k: usize, job: &Job) -> Result<(), StartError> {
        self.clients[k].set_timeout(job.timeout);
        let started = match &job.data {
            None => self.clients[k].start_upload(now, job.index, job.sub),
            Some(b) => self.clients[k].start_download(now, job.index, job.sub, b),
        };
        started.map_err(|_| StartError::Busy)
    }

    fn collect(&mut self, now: Timestamp, k: usize) {
        while let Some(ClientEvent::Completed(result)) = self.clients[k].poll_event() {
            let Some(mut job) = self.jobs[k].take() else {
                continue;
            };
            if let Err(e @ SdoError::Transport(_)) = &result
                && job.attempt < job.attempts
            {
                tracing::warn!(
                    node = self.nodes[k].get(),
                    index = format_args!("{:#06x}", job.index.0),
                    sub = job.sub.0,
                    attempt = job.attempt,
                    "{e}; trying again"
                );
                job.attempt += 1;
                if self.begin(now, k, &job).is_ok() {
                    self.jobs[k] = Some(job);
                    continue;
                }
            }
            self.done[k] = Some(Finished {
                index: job.index,
                sub: job.sub,
                attempts: job.attempt,
                result,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::sdo::TransportError;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    fn t(ms: u64) -> Timestamp {
        Timestamp::from_micros(ms * 1_000)
    }

    /// A server's expedited upload response for 0x1000:0 with `value`.
    fn upload_response(n: u8, value: u32) -> Frame {
        let mut d = [0x43, 0x00, 0x10, 0x00, 0, 0, 0, 0];
        d[4..].copy_from_slice(&value.to_le_bytes());
        Frame::from_array(protocol::CanId::Standard(0x580 + u16::from(n)), d)
    }

    #[test]
    fn a_timeout_is_retried_up_to_the_attempts_and_an_abort_is_final() {
        let mut p = SdoPool::new(&[node(1), node(2)], Duration::from_millis(10));
        let obj = (Index(0x1000), SubIndex(0));
        p.start(t(0), node(1), obj, None, 2).unwrap();
        assert_eq!(p.start(t(0), node(1), obj, None, 1), Err(StartError::Busy));
        assert_eq!(
            p.start(t(0), node(9), obj, None, 1),
            Err(StartError::UnknownNode)
        );
        assert!(p.poll_transmit().is_some());
        // The first attempt times out; the second is sent and answered.
        p.handle_timeout(t(11));
        assert!(p.busy(node(1)), "retried");
        assert!(p.take(node(1)).is_none());
        while p.poll_transmit().is_some() {}
        p.handle_response(t(12), node(1), &upload_response(1, 0x0002_0192));
        let f = p.take(node(1)).unwrap();
        assert_eq!(f.attempts, 2);
        let Ok(Transfer::Uploaded { data, .. }) = f.result else {
            panic!("{f:?}")
        };
        assert_eq!(data.as_bytes(), &[0x92, 0x01, 0x02, 0x00]);
        // An abort is not retried.
        p.start(t(20), node(2), obj, None, 3).unwrap();
        while p.poll_transmit().is_some() {}
        let abort = Frame::from_array(
            protocol::CanId::Standard(0x582),
            [0x80, 0x00, 0x10, 0x00, 0x00, 0x00, 0x02, 0x06],
        );
        p.handle_response(t(21), node(2), &abort);
        let f = p.take(node(2)).unwrap();
        assert_eq!(f.attempts, 1);
        assert_eq!(
            f.result,
            Err(SdoError::Aborted(SdoAbort::ObjectDoesNotExist))
        );
        // The last attempt's timeout is the result.
        p.start(t(30), node(2), obj, None, 1).unwrap();
        p.handle_timeout(t(41));
        let f = p.take(node(2)).unwrap();
        assert_eq!(f.result, Err(SdoError::Transport(TransportError::Timeout)));
        assert!(!p.busy(node(2)));
    }

    #[test]
    fn an_exchange_may_wait_longer_than_the_pool_and_the_next_waits_the_pools() {
        let mut p = SdoPool::new(&[node(1)], Duration::from_millis(10));
        let save = (Index(0x1010), SubIndex(1));
        p.start_waiting(
            t(0),
            node(1),
            save,
            Some(b"save"),
            1,
            Duration::from_millis(500),
        )
        .unwrap();
        while p.poll_transmit().is_some() {}
        assert_eq!(p.poll_timeout(), Some(t(500)));
        p.handle_timeout(t(11));
        assert!(p.busy(node(1)), "not timed out at the pool's 10 ms");
        let done = [0x60, 0x10, 0x10, 0x01, 0, 0, 0, 0];
        let done = Frame::from_array(protocol::CanId::Standard(0x581), done);
        p.handle_response(t(400), node(1), &done);
        let f = p.take(node(1)).unwrap();
        assert!(f.result.is_ok(), "{f:?}");
        // the next exchange waits the pool's 10 ms again
        p.start(t(400), node(1), (Index(0x1000), SubIndex(0)), None, 1)
            .unwrap();
        while p.poll_transmit().is_some() {}
        assert_eq!(p.poll_timeout(), Some(t(410)));
        // and a long wait that runs out is a timeout, after its own time
        p.handle_timeout(t(410));
        let _ = p.take(node(1));
        p.start_waiting(
            t(500),
            node(1),
            save,
            Some(b"save"),
            1,
            Duration::from_millis(500),
        )
        .unwrap();
        while p.poll_transmit().is_some() {}
        p.handle_timeout(t(999));
        assert!(p.take(node(1)).is_none());
        p.handle_timeout(t(1000));
        let f = p.take(node(1)).unwrap();
        assert_eq!(f.result, Err(SdoError::Transport(TransportError::Timeout)));
    }

    #[test]
    fn a_cancelled_exchange_leaves_nothing_to_take() {
        let mut p = SdoPool::new(&[node(3)], Duration::from_millis(10));
        p.start(t(0), node(3), (Index(0x6041), SubIndex(0)), None, 1)
            .unwrap();
        while p.poll_transmit().is_some() {}
        p.cancel(node(3), SdoAbort::GeneralError);
        let abort = p.poll_transmit().expect("the abort goes out");
        assert_eq!(abort.data()[0], 0x80);
        p.handle_timeout(t(100));
        assert!(p.take(node(3)).is_none());
        assert!(!p.busy(node(3)));
        assert_eq!(p.poll_timeout(), None);
    }
}
