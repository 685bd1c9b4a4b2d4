//! The inspection tools' end of the bus: a thin tokio driver around the
//! master's sans-I/O SDO driver ([`SdoPool`]: one client per node, CiA 301
//! §7.2.4), so that `scan` can ask many nodes at once (each on its own
//! 0x600 + node-ID / 0x580 + node-ID pair) and `sdo read|write` can ask one.
//! Heartbeats and boot-ups seen meanwhile (0x700 + node-ID) are recorded.
//!
//! Guarantees: every transfer ends (the client's own response timeout, plus
//! an outer bound); a server's abort is returned as data
//! ([`SdoError::Aborted`]), apart from bus failures ([`BusError`]); nothing
//! read off the bus panics. Time comes from one monotonic clock, converted
//! to [`Timestamp`] here and nowhere else.
//!
//! What it does not do: send anything but the SDO requests (and the aborts a
//! client sends when a server stops answering) it was asked for; NMT, SYNC
//! and PDOs are the callers' business.

use std::collections::{BTreeMap, VecDeque};
use std::time::Duration;

use bus::{Bus, BusError, BusSpec};
use protocol::message::Message;
use protocol::nmt::NodeState;
use protocol::sdo::{SdoError, Transfer};

use crate::master::sdo_pool::SdoPool;
use protocol::{Frame, Index, NodeId, SubIndex, Timestamp};
use tokio::time::Instant;

/// One SDO transfer to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Job {
    /// Upload (read) `index:sub`.
    Read(Index, SubIndex),
    /// Download (write) the bytes to `index:sub`.
    Write(Index, SubIndex, Vec<u8>),
}

/// The outcome of a job.
pub type Outcome = (Job, Result<Transfer, SdoError>);

/// A bus endpoint with SDO clients and a heartbeat record.
#[derive(Debug)]
pub struct ToolLink {
    bus: Bus,
    epoch: Instant,
    timeout: Duration,
    /// The last NMT state each node's heartbeat (or boot-up) showed.
    pub states: BTreeMap<NodeId, NodeState>,
    /// Boot-ups seen, in order.
    pub boot_ups: Vec<NodeId>,
}

impl ToolLink {
    /// Open `spec`; every SDO response is awaited at most `timeout`.
    pub async fn open(spec: &BusSpec, timeout: Duration) -> Result<ToolLink, BusError> {
        Ok(ToolLink {
            bus: Bus::open(spec).await?,
            epoch: Instant::now(),
            timeout,
            states: BTreeMap::new(),
            boot_ups: Vec::new(),
        })
    }

    /// Send one frame.
    pub async fn send(&mut self, frame: Frame) -> Result<(), BusError> {
        self.bus.send(frame).await
    }

    /// Receive (and record heartbeats) for `period`.
    pub async fn listen(&mut self, period: Duration) -> Result<(), BusError> {
        let deadline = Instant::now() + period;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(());
            }
            if let Some(rx) = self.bus.recv_timeout(left).await? {
                let _ = self.note(&rx.frame);
            }
        }
    }

    /// Read `index:sub` of `node`.
    pub async fn read(
        &mut self,
        node: NodeId,
        index: Index,
        sub: SubIndex,
    ) -> Result<Result<Transfer, SdoError>, BusError> {
        self.single(node, Job::Read(index, sub)).await
    }

    /// Write `bytes` to `index:sub` of `node`.
    pub async fn write(
        &mut self,
        node: NodeId,
        index: Index,
        sub: SubIndex,
        bytes: Vec<u8>,
    ) -> Result<Result<Transfer, SdoError>, BusError> {
        self.single(node, Job::Write(index, sub, bytes)).await
    }

    /// Run each node's jobs in order, all nodes at once, one attempt each
    /// (the master's SDO driver, [`SdoPool`]); returns every job's outcome
    /// per node.
    pub async fn run(
        &mut self,
        jobs: BTreeMap<NodeId, VecDeque<Job>>,
    ) -> Result<BTreeMap<NodeId, Vec<Outcome>>, BusError> {
        let nodes: Vec<NodeId> = jobs.keys().copied().collect();
        let mut pool = SdoPool::new(&nodes, self.timeout);
        let mut queues = jobs;
        let mut current: BTreeMap<NodeId, Job> = BTreeMap::new();
        let mut results: BTreeMap<NodeId, Vec<Outcome>> = BTreeMap::new();
        let total_jobs: usize = queues.values().map(VecDeque::len).sum();
        let now = self.now();
        for (node, queue) in queues.iter_mut() {
            start_next(&mut pool, now, *node, queue, &mut current);
        }
        // Outer bound: only stops a runaway (every transfer ends by its
        // client's response timeout).
        let guard = Instant::now()
            + (self.timeout + Duration::from_millis(50)) * (total_jobs as u32).saturating_add(4)
            + Duration::from_secs(5);
        loop {
            while let Some(f) = pool.poll_transmit() {
                self.bus.send(f).await?;
            }
            if current.is_empty() {
                break;
            }
            let next = pool
                .poll_timeout()
                .map(|t| self.epoch + t.since_epoch())
                .unwrap_or(guard)
                .min(guard);
            let now_i = Instant::now();
            if now_i >= guard {
                break;
            }
            let limit = next.saturating_duration_since(now_i) + Duration::from_micros(200);
            let got = self.bus.recv_timeout(limit).await?;
            let now = self.now();
            if let Some(rx) = got
                && let Ok(Message::SdoResponse { node, .. }) = self.note(&rx.frame)
            {
                pool.handle_response(now, node, &rx.frame);
            }
            pool.handle_timeout(now);
            for (node, queue) in queues.iter_mut() {
                if let Some(done) = pool.take(*node)
                    && let Some(job) = current.remove(node)
                {
                    results.entry(*node).or_default().push((job, done.result));
                    start_next(&mut pool, now, *node, queue, &mut current);
                }
            }
        }
        Ok(results)
    }

    /// Close the endpoint.
    pub async fn close(self) {
        let _ = self.bus.close().await;
    }

    fn now(&self) -> Timestamp {
        Timestamp::from_duration(self.epoch.elapsed())
    }

    /// Record heartbeats and boot-ups; answers the classification.
    fn note(&mut self, frame: &Frame) -> Result<Message, protocol::message::MessageError> {
        let m = Message::parse(frame)?;
        if let Message::Heartbeat { node, state } = m {
            if state == NodeState::Initialising {
                self.boot_ups.push(node);
            }
            self.states.insert(node, state);
        }
        Ok(m)
    }

    async fn single(
        &mut self,
        node: NodeId,
        job: Job,
    ) -> Result<Result<Transfer, SdoError>, BusError> {
        let mut jobs = BTreeMap::new();
        jobs.insert(node, VecDeque::from([job]));
        let mut r = self.run(jobs).await?;
        Ok(r.remove(&node)
            .and_then(|mut v| v.pop())
            .map(|(_, r)| r)
            .unwrap_or(Err(SdoError::Transport(
                protocol::sdo::TransportError::Timeout,
            ))))
    }
}

/// Start `node`'s next job that its client accepts, as its current one.
fn start_next(
    pool: &mut SdoPool,
    now: Timestamp,
    node: NodeId,
    queue: &mut VecDeque<Job>,
    current: &mut BTreeMap<NodeId, Job>,
) {
    while let Some(job) = queue.pop_front() {
        let started = match &job {
            Job::Read(i, s) => pool.start(now, node, (*i, *s), None, 1),
            Job::Write(i, s, b) => pool.start(now, node, (*i, *s), Some(b), 1),
        };
        if started.is_ok() {
            current.insert(node, job);
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::od::{Entry, ObjectDictionary};
    use protocol::sdo::{SdoAbort, SdoServer};

    /// An SDO server for `node` on the in-process bus `name`, answering until
    /// the test ends.
    async fn server(name: &str, node: u8) -> tokio::task::JoinHandle<()> {
        let spec: BusSpec = format!("mem:{name}").parse().unwrap();
        let mut bus = Bus::open(&spec).await.unwrap();
        let node = NodeId::new(node).unwrap();
        let od = ObjectDictionary::builder()
            .var(0x1000, "Device type", Entry::u32(0x0002_0192).constant())
            .var(0x1017, "Producer heartbeat time", Entry::u16(0))
            .var(
                0x1008,
                "Manufacturer device name",
                Entry::string("a simulated drive with a long name").constant(),
            )
            .build()
            .unwrap();
        let mut s = SdoServer::new(node, od);
        tokio::spawn(async move {
            let epoch = Instant::now();
            while let Ok(rx) = bus.recv().await {
                s.handle_frame(Timestamp::from_duration(epoch.elapsed()), &rx.frame);
                while let Some(f) = s.poll_transmit() {
                    let _ = bus.send(f).await;
                }
            }
        })
    }

    #[tokio::test]
    async fn reads_writes_aborts_and_timeouts() {
        let _s = server("tools-link", 3).await;
        let spec: BusSpec = "mem:tools-link".parse().unwrap();
        let mut link = ToolLink::open(&spec, Duration::from_millis(100))
            .await
            .unwrap();
        let n3 = NodeId::new(3).unwrap();
        let r = link.read(n3, Index(0x1000), SubIndex(0)).await.unwrap();
        let Ok(Transfer::Uploaded { data, .. }) = r else {
            panic!("{r:?}")
        };
        assert_eq!(data.as_bytes(), &[0x92, 0x01, 0x02, 0x00]);
        // Segmented upload.
        let r = link.read(n3, Index(0x1008), SubIndex(0)).await.unwrap();
        let Ok(Transfer::Uploaded { data, .. }) = r else {
            panic!("{r:?}")
        };
        assert_eq!(data.as_bytes(), b"a simulated drive with a long name");
        let w = link
            .write(n3, Index(0x1017), SubIndex(0), vec![100, 0])
            .await
            .unwrap();
        assert!(matches!(w, Ok(Transfer::Downloaded { .. })), "{w:?}");
        let a = link.read(n3, Index(0x2000), SubIndex(0)).await.unwrap();
        assert_eq!(a, Err(SdoError::Aborted(SdoAbort::ObjectDoesNotExist)));
        // Several nodes at once: node 3 answers, 4 and 5 do not.
        let mut jobs = BTreeMap::new();
        for n in 3..=5 {
            jobs.insert(
                NodeId::new(n).unwrap(),
                VecDeque::from([
                    Job::Read(Index(0x1000), SubIndex(0)),
                    Job::Read(Index(0x1017), SubIndex(0)),
                ]),
            );
        }
        let t0 = Instant::now();
        let res = link.run(jobs).await.unwrap();
        assert!(t0.elapsed() < Duration::from_secs(2));
        assert_eq!(res[&n3].len(), 2);
        assert!(res[&n3].iter().all(|(_, r)| r.is_ok()));
        for n in 4..=5 {
            let v = &res[&NodeId::new(n).unwrap()];
            assert_eq!(v.len(), 2);
            assert!(
                v.iter()
                    .all(|(_, r)| matches!(r, Err(SdoError::Transport(_))))
            );
        }
    }
}
