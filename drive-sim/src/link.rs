//! The plant ↔ drive link: messages over a Unix stream socket, each one
//! postcard-encoded and prefixed by its length (u32, little endian).
//!
//! The conversation (docs/ARCHITECTURE.md, "Time model"):
//! 1. the drive connects and sends [`ToPlant::Hello`] with its node-ID;
//! 2. the plant answers [`ToDrive::Welcome`] with the cycle it is at and the
//!    sensors there, or [`ToDrive::Refused`];
//! 3. on every SYNC k the drive sends [`ToPlant::Report`] with the torque it
//!    applies over [k, k+1]; when every connected drive has reported k the
//!    plant integrates one period and answers each with
//!    [`ToDrive::Sensors`] for k+1.
//! 4. the drive says on which clock it can run ([`ToPlant::Clock`], after
//!    Welcome and whenever it changes). When no drive follows a master
//!    ([`OwnClock::Following`]), at least one is executing a stop
//!    ([`OwnClock::Stopping`]) and no SYNC has come for the plant's
//!    free-run delay, the plant clocks the world itself: it sends
//!    [`ToDrive::Tick`] for its cycle k every period, and each drive runs
//!    one cycle of its own (no PDOs) and reports k as in 3. So a stop ramp
//!    finishes in bounded simulated time after the master went silent
//!    (docs/ARCHITECTURE.md, "Time model").
//!
//! Guarantees: a frame longer than [`MAX_FRAME`] or one that does not decode
//! is an error value, never a panic. Does not do: any timing (see
//! [`crate::lockstep`]).

use crate::sensor::Edge;
use serde::{Deserialize, Serialize};
use std::io::{Read as _, Write as _};
use std::os::unix::net::UnixStream;
use std::sync::Arc;
use tokio::io::Interest;
use tokio::io::unix::AsyncFd;

/// Version of this message set; a Hello with another version is refused.
pub const LINK_VERSION: u16 = 2;

/// Largest encoded message accepted, bytes.
pub const MAX_FRAME: usize = 64 * 1024;

/// Drive → plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ToPlant {
    /// First message: who is speaking.
    Hello {
        /// CANopen node-ID = leg number (1..=4).
        node: u8,
        /// [`LINK_VERSION`] of the drive.
        version: u16,
    },
    /// SYNC `cycle` was received: this torque acts over [cycle, cycle+1].
    Report {
        /// The SYNC counter as the plant numbers it (from Welcome on).
        cycle: u64,
        /// Motor torque, N·m (after the drive's torque limit).
        torque_nm: f64,
        /// The drive's 0x1006 communication cycle period, µs (0 = unset).
        period_us: u32,
    },
    /// The clock this drive can run on now (sent after Welcome and on every
    /// change).
    Clock(OwnClock),
}

/// Whether a drive needs the master's SYNC, or can run on the world's own
/// clock when the master is silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum OwnClock {
    /// Operation enabled: the drive follows the master's set-points, and
    /// simulated time passes only with its SYNC (a stalled master stalls the
    /// world, it does not move the robot on stale set-points).
    Following,
    /// The drive function is off, or its stop has ended: nothing to do.
    Idle,
    /// Quick stop active or Fault reaction active with the motion not yet
    /// stopped: the drive's own stop ramp needs simulated time to finish.
    Stopping,
}

/// Plant → drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ToDrive {
    /// Accepted: the plant is at `sensors.cycle`.
    Welcome {
        /// Sensors at the plant's current cycle.
        sensors: Sensors,
        /// Screw lead of this leg, m (to convert angle to length in logs).
        lead_m: f64,
    },
    /// Refused, with the reason (duplicate node, unknown node, version).
    Refused {
        /// Human-readable reason.
        reason: String,
    },
    /// The sensors at `cycle` after integrating the interval before it.
    Sensors(Sensors),
    /// No master clocks the world: run one cycle on the drive's own clock
    /// and report `cycle` (the plant's cycle, the one the drive is at).
    Tick {
        /// The plant's cycle.
        cycle: u64,
    },
}

/// What a drive senses at one SYNC, plus what happened since the last one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sensors {
    /// The cycle these values belong to (state at SYNC `cycle`).
    pub cycle: u64,
    /// Screw angle θ = 2π·l/h, rad (see [`crate::sensor`]).
    pub motor_angle_rad: f64,
    /// dθ/dt, rad/s.
    pub motor_velocity_rad_s: f64,
    /// Homing mark, `true` above the edge.
    pub mark: bool,
    /// Negative (short-end) limit switch.
    pub limit_negative: bool,
    /// Positive (long-end) limit switch.
    pub limit_positive: bool,
    /// Mark edges and index pulses crossed during [cycle−1, cycle], in order.
    pub edges: Vec<Edge>,
}

/// Why a link message could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The socket failed or closed.
    #[error("link i/o: {0}")]
    Io(#[from] std::io::Error),
    /// The length prefix exceeds [`MAX_FRAME`].
    #[error("link frame of {0} bytes exceeds the {MAX_FRAME}-byte limit")]
    TooLong(usize),
    /// The payload is not a valid message.
    #[error("link message does not decode: {0}")]
    Decode(#[from] postcard::Error),
    /// The peer has stopped reading: the socket's buffer is full (or took
    /// only part of a message).
    #[error("the peer does not read the link: its buffer is full")]
    Full,
}

/// Encode one message with its length prefix.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, LinkError> {
    let body = postcard::to_stdvec(msg)?;
    if body.len() > MAX_FRAME {
        return Err(LinkError::TooLong(body.len()));
    }
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decode one message body (without its prefix).
pub fn decode<'a, T: Deserialize<'a>>(body: &'a [u8]) -> Result<T, LinkError> {
    Ok(postcard::from_bytes(body)?)
}

/// One end of the link: a connected Unix stream socket, registered with the
/// runtime for readability only, and only while its owner listens.
///
/// A Unix stream socket signals write space to its writer each time the
/// peer reads from it (unlike TCP, which does so only after a full buffer),
/// so a socket also registered for writability wakes its process once for
/// every message it sent, with nothing to do. So sending is not awaited: a
/// message goes into the socket's buffer at once, whole, or the peer has
/// stopped reading ([`LinkError::Full`]: hundreds of kilobytes unread, which
/// no live peer leaves) and the link is given up.
///
/// [`Link::stop_listening`] takes the socket out of the runtime's poll set
/// until the next [`Link::recv`]: what the peer sends meanwhile waits in the
/// socket without waking this process, and [`Link::try_recv`] takes it when
/// the process is awake anyway (a drive, when the next frame comes:
/// docs/ARCHITECTURE.md, "Time model").
///
/// [`Link::recv`] is cancel-safe: what has been read stays in the link's
/// buffer, so it can be one branch of a `select!`.
#[derive(Debug)]
pub struct Link {
    sock: Arc<UnixStream>,
    /// The registration with the runtime, while listening.
    reg: Option<AsyncFd<Arc<UnixStream>>>,
    buf: Vec<u8>,
    /// Start of the bytes not yet consumed.
    start: usize,
    /// End of the bytes read.
    end: usize,
}

/// What [`Link::try_recv`] found.
#[derive(Debug, PartialEq)]
pub enum TryRecv<T> {
    /// A whole message.
    Message(T),
    /// Nothing yet.
    Empty,
    /// The peer closed the link (at a message boundary).
    Closed,
}

/// The sending side of a [`Link`] for another owner (the plant's main loop,
/// while a task of its own reads). Dropping it shuts the socket down both
/// ways: the peer reads the end of the stream, and so does the reader here.
#[derive(Debug)]
pub struct LinkWriter {
    sock: Arc<UnixStream>,
}

/// What one read from the socket gave (nothing there: the error
/// `WouldBlock`, which is what clears the runtime's readiness).
enum Filled {
    More,
    Eof,
}

impl Link {
    /// Take a connected socket (set non-blocking here), listening.
    pub fn new(stream: UnixStream) -> std::io::Result<Self> {
        stream.set_nonblocking(true)?;
        let sock = Arc::new(stream);
        Ok(Link {
            reg: Some(register(&sock)?),
            sock,
            buf: vec![0; 8 * 1024],
            start: 0,
            end: 0,
        })
    }

    /// Connect to the socket at `path`.
    pub async fn connect(path: &std::path::Path) -> std::io::Result<Self> {
        let stream = tokio::net::UnixStream::connect(path).await?;
        Link::new(stream.into_std()?)
    }

    /// Stop waking this process for what the peer sends, until the next
    /// [`Link::recv`] (which listens again; a message that came meanwhile is
    /// then found at once).
    pub fn stop_listening(&mut self) {
        self.reg = None;
    }

    /// Whether the runtime wakes this process for the link now.
    pub fn listening(&self) -> bool {
        self.reg.is_some()
    }

    /// Send one message (see the type's documentation: never waits).
    pub fn send<T: Serialize>(&self, msg: &T) -> Result<(), LinkError> {
        send_on(&self.sock, msg)
    }

    /// A sender for another owner.
    pub fn writer(&self) -> LinkWriter {
        LinkWriter {
            sock: Arc::clone(&self.sock),
        }
    }

    /// Receive one message, listening until it comes; `Ok(None)` on a clean
    /// end of stream before a length prefix. A length above [`MAX_FRAME`]
    /// is refused before anything of that size is allocated.
    pub async fn recv<T: for<'a> Deserialize<'a>>(&mut self) -> Result<Option<T>, LinkError> {
        loop {
            if let Some(m) = self.take()? {
                return Ok(Some(m));
            }
            self.make_room();
            let Link {
                sock,
                reg,
                buf,
                start,
                end,
            } = self;
            let fd = match reg {
                Some(fd) => fd,
                None => reg.insert(register(sock)?),
            };
            let mut guard = fd.readable().await?;
            match guard.try_io(|s| fill(s.get_ref(), buf, end)) {
                Ok(Ok(Filled::More)) => {}
                Ok(Ok(Filled::Eof)) => return eof(*start, *end).map(|()| None),
                Ok(Err(e)) => return Err(e.into()),
                // nothing there: the readiness is cleared, wait again
                Err(_would_block) => {}
            }
        }
    }

    /// A message if one is there now, without waiting (and without
    /// listening).
    pub fn try_recv<T: for<'a> Deserialize<'a>>(&mut self) -> Result<TryRecv<T>, LinkError> {
        loop {
            if let Some(m) = self.take()? {
                return Ok(TryRecv::Message(m));
            }
            self.make_room();
            match fill(&self.sock, &mut self.buf, &mut self.end) {
                Ok(Filled::More) => {}
                Ok(Filled::Eof) => return eof(self.start, self.end).map(|()| TryRecv::Closed),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(TryRecv::Empty),
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// Room to read into: the unread bytes to the front, and a larger buffer
    /// when a message does not fit (never beyond MAX_FRAME + 4: `take`
    /// refuses a longer prefix first).
    fn make_room(&mut self) {
        if self.start == self.end {
            (self.start, self.end) = (0, 0);
        } else if self.end == self.buf.len() {
            self.buf.copy_within(self.start..self.end, 0);
            (self.start, self.end) = (0, self.end - self.start);
            if self.end == self.buf.len() {
                self.buf.resize(2 * self.buf.len(), 0);
            }
        }
    }

    /// A whole message from the buffer, if one is there.
    fn take<T: for<'a> Deserialize<'a>>(&mut self) -> Result<Option<T>, LinkError> {
        let have = &self.buf[self.start..self.end];
        let Some(prefix) = have.first_chunk::<4>() else {
            return Ok(None);
        };
        let n = u32::from_le_bytes(*prefix) as usize;
        if n > MAX_FRAME {
            return Err(LinkError::TooLong(n));
        }
        let Some(body) = have.get(4..4 + n) else {
            return Ok(None);
        };
        let msg = decode(body)?;
        self.start += 4 + n;
        Ok(Some(msg))
    }
}

/// Register the socket with the runtime, for readability only.
#[allow(unsafe_code)]
fn register(sock: &Arc<UnixStream>) -> std::io::Result<AsyncFd<Arc<UnixStream>>> {
    // SAFETY: the AsyncFd holds a clone of the Arc that owns the socket, so
    // its file descriptor stays open, and `as_raw_fd` gives the same one,
    // until the AsyncFd is dropped.
    unsafe { AsyncFd::register_with_interest(Arc::clone(sock), Interest::READABLE) }
        .map_err(std::io::Error::from)
}

/// One read from the socket into `buf[*end..]`.
fn fill(sock: &UnixStream, buf: &mut [u8], end: &mut usize) -> std::io::Result<Filled> {
    loop {
        match (&*sock).read(&mut buf[*end..]) {
            Ok(0) => return Ok(Filled::Eof),
            Ok(n) => {
                *end += n;
                return Ok(Filled::More);
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
}

/// The end of the stream: clean between messages, an error inside one.
fn eof(start: usize, end: usize) -> Result<(), LinkError> {
    if start == end {
        Ok(())
    } else {
        Err(LinkError::Io(std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            "the link closed inside a message",
        )))
    }
}

impl LinkWriter {
    /// Send one message (as [`Link::send`]).
    pub fn send<T: Serialize>(&self, msg: &T) -> Result<(), LinkError> {
        send_on(&self.sock, msg)
    }
}

impl Drop for LinkWriter {
    fn drop(&mut self) {
        let _ = self.sock.shutdown(std::net::Shutdown::Both);
    }
}

fn send_on<T: Serialize>(sock: &UnixStream, msg: &T) -> Result<(), LinkError> {
    let bytes = encode(msg)?;
    loop {
        // Rust programs ignore SIGPIPE: a closed peer is an error here.
        match (&*sock).write(&bytes) {
            Ok(n) if n == bytes.len() => return Ok(()),
            // a part went: the stream is torn from here on
            Ok(_) => return Err(LinkError::Full),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Err(LinkError::Full),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::EdgeKind;

    #[test]
    fn hello_fixture() {
        let bytes = encode(&ToPlant::Hello {
            node: 3,
            version: 1,
        })
        .unwrap();
        assert_eq!(
            bytes,
            [
                0x03, 0x00, 0x00, 0x00, // length 3, little endian
                0x00, // variant 0 = Hello
                0x03, // node 3
                0x01, // version 1 (varint)
            ]
        );
    }

    #[test]
    fn sensors_round_trip() {
        let s = ToDrive::Sensors(Sensors {
            cycle: 42,
            motor_angle_rad: 123.5,
            motor_velocity_rad_s: -2.0,
            mark: true,
            limit_negative: false,
            limit_positive: true,
            edges: vec![Edge {
                kind: EdgeKind::IndexNegative,
                offset_ns: 1234,
                angle_rad: 120.0,
            }],
        });
        let bytes = encode(&s).unwrap();
        let back: ToDrive = decode(&bytes[4..]).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn clock_and_tick_fixtures() {
        assert_eq!(
            encode(&ToPlant::Clock(OwnClock::Stopping)).unwrap(),
            [
                0x02, 0x00, 0x00, 0x00, // length 2
                0x02, // variant 2 = Clock
                0x02, // OwnClock::Stopping
            ]
        );
        assert_eq!(
            encode(&ToDrive::Tick { cycle: 300 }).unwrap(),
            [
                0x03, 0x00, 0x00, 0x00, // length 3
                0x03, // variant 3 = Tick
                0xAC, 0x02, // 300 as a varint
            ]
        );
    }

    #[test]
    fn garbage_is_an_error() {
        assert!(decode::<ToDrive>(&[0xFF, 0xFF, 0xFF]).is_err());
        assert!(decode::<ToPlant>(&[]).is_err());
    }

    fn pair() -> (Link, Link) {
        let (a, b) = UnixStream::pair().unwrap();
        (Link::new(a).unwrap(), Link::new(b).unwrap())
    }

    #[tokio::test]
    async fn stream_framing() {
        let (a, mut b) = pair();
        let report = ToPlant::Report {
            cycle: 7,
            torque_nm: 0.25,
            period_us: 2000,
        };
        a.send(&report).unwrap();
        a.send(&ToPlant::Clock(OwnClock::Idle)).unwrap();
        // two messages in one read, taken one at a time
        assert_eq!(b.recv::<ToPlant>().await.unwrap(), Some(report));
        assert_eq!(
            b.recv::<ToPlant>().await.unwrap(),
            Some(ToPlant::Clock(OwnClock::Idle))
        );
        // an oversize prefix is refused before any allocation of that size
        (&*a.sock).write_all(&u32::MAX.to_le_bytes()).unwrap();
        assert!(matches!(
            b.recv::<ToPlant>().await,
            Err(LinkError::TooLong(_))
        ));
        let (a, mut b) = pair();
        drop(a);
        assert!(b.recv::<ToPlant>().await.unwrap().is_none());
    }

    #[tokio::test]
    async fn a_message_in_pieces_is_assembled_and_a_torn_one_is_an_error() {
        let (a, mut b) = pair();
        let bytes = encode(&ToDrive::Tick { cycle: 300 }).unwrap();
        let raw = Arc::clone(&a.sock);
        (&*raw).write_all(&bytes[..2]).unwrap();
        let recv = tokio::spawn(async move { (b.recv::<ToDrive>().await, b) });
        tokio::task::yield_now().await;
        (&*raw).write_all(&bytes[2..]).unwrap();
        let (got, mut b) = recv.await.unwrap();
        assert_eq!(got.unwrap(), Some(ToDrive::Tick { cycle: 300 }));
        // a message larger than the first buffer
        let big = ToDrive::Refused {
            reason: "x".repeat(20_000),
        };
        a.send(&big).unwrap();
        assert_eq!(b.recv::<ToDrive>().await.unwrap(), Some(big));
        // the end of the stream inside a message
        (&*raw).write_all(&bytes[..3]).unwrap();
        drop((a, raw));
        assert!(matches!(b.recv::<ToDrive>().await, Err(LinkError::Io(_))));
    }

    #[tokio::test]
    async fn a_peer_that_does_not_read_fills_the_link_and_sending_says_so() {
        let (a, b) = pair();
        let report = ToPlant::Report {
            cycle: 1,
            torque_nm: 0.5,
            period_us: 2000,
        };
        let mut sent = 0usize;
        let err = loop {
            match a.send(&report) {
                Ok(()) => sent += 1,
                Err(e) => break e,
            }
            assert!(sent < 10_000_000, "the link never filled");
        };
        assert!(matches!(err, LinkError::Full), "{err}");
        assert!(sent > 100, "full after {sent} messages");
        drop(b);
    }

    #[tokio::test]
    async fn dropping_the_writer_ends_the_stream_for_both_ends() {
        let (mut a, mut b) = pair();
        let w = a.writer();
        w.send(&ToDrive::Tick { cycle: 1 }).unwrap();
        drop(w);
        assert_eq!(
            b.recv::<ToDrive>().await.unwrap(),
            Some(ToDrive::Tick { cycle: 1 })
        );
        assert!(b.recv::<ToDrive>().await.unwrap().is_none());
        assert!(a.recv::<ToPlant>().await.unwrap().is_none());
    }

    #[tokio::test]
    async fn a_link_not_listening_keeps_what_comes_for_try_recv_and_recv() {
        let (a, mut b) = pair();
        assert_eq!(b.try_recv::<ToDrive>().unwrap(), TryRecv::Empty);
        b.stop_listening();
        assert!(!b.listening());
        a.send(&ToDrive::Tick { cycle: 1 }).unwrap();
        a.send(&ToDrive::Tick { cycle: 2 }).unwrap();
        assert_eq!(
            b.try_recv::<ToDrive>().unwrap(),
            TryRecv::Message(ToDrive::Tick { cycle: 1 })
        );
        // what try_recv read with it is there for recv
        assert_eq!(
            b.recv::<ToDrive>().await.unwrap(),
            Some(ToDrive::Tick { cycle: 2 })
        );
        // recv listens again and finds what came while it did not
        a.send(&ToDrive::Tick { cycle: 3 }).unwrap();
        let got = tokio::time::timeout(std::time::Duration::from_secs(5), b.recv::<ToDrive>())
            .await
            .expect("a message sent while not listening is received");
        assert_eq!(got.unwrap(), Some(ToDrive::Tick { cycle: 3 }));
        assert!(b.listening());
        // and waits for what has not come yet, without spinning
        let waiting =
            tokio::time::timeout(std::time::Duration::from_millis(50), b.recv::<ToDrive>());
        assert!(waiting.await.is_err(), "nothing was sent");
        a.send(&ToDrive::Tick { cycle: 4 }).unwrap();
        assert_eq!(
            b.recv::<ToDrive>().await.unwrap(),
            Some(ToDrive::Tick { cycle: 4 })
        );
        drop(a);
        assert_eq!(b.try_recv::<ToDrive>().unwrap(), TryRecv::Closed);
    }
}
