//! socketcand client (rawmode): a thin tokio driver around [`crate::codec`].
//!
//! Handshake: wait for `< hi >`, send `< open CH >`, wait for `< ok >`, send
//! `< rawmode >`, wait for `< ok >`; then send `< echo >` and wait for its
//! answer, so that `open` returns only once the server forwards frames to
//! this endpoint (the hub adds a client to its forwarding table when the
//! client first speaks). A server that does not answer `< echo >` within
//! [`ECHO_WAIT`] is accepted all the same. Frames that arrive meanwhile are
//! kept and delivered first.
//!
//! After the handshake, garbage and unexpected messages from the server are
//! skipped with a warning and counted ([`crate::BusStats::skipped_messages`]);
//! an `< ok >` (the server's answer to a mode switch) is taken silently.
//!
//! A [`crate::ReceiveFilter`] other than `All` is socketcand's BCM mode:
//! `< bcmmode >` and a `< subscribe 0 0 ID >` for each identifier, in one
//! write; later changes subscribe the new identifiers first, then
//! unsubscribe the dropped ones; `All` goes back with `< rawmode >`.

use std::collections::{BTreeSet, VecDeque};
use std::io;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, UNIX_EPOCH};

use protocol::{CanId, Frame};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::sync::Mutex;

use crate::codec::{DecodeError, Decoder, Message};
use crate::{BusError, BusEvent, Counters, ErrorFrame, ReceiveFilter, Received};

/// How long to wait for the TCP connection and for each handshake answer.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

/// How long to wait for the answer to the post-handshake `< echo >`.
pub const ECHO_WAIT: Duration = Duration::from_millis(500);

/// Sending half: the write side of the connection, shared by clones.
#[derive(Debug, Clone)]
pub(crate) struct SocketcandTx {
    writer: Arc<Mutex<Writer>>,
    addr: Arc<str>,
}

/// The socket and the buffer messages are spelled into (kept, so that a
/// send allocates nothing once the buffer has grown to a batch).
#[derive(Debug)]
struct Writer {
    half: OwnedWriteHalf,
    buf: Vec<u8>,
    /// BCM mode's subscriptions; `None` in rawmode.
    subscribed: Option<BTreeSet<CanId>>,
}

/// Receiving half: the read side and the decoder.
#[derive(Debug)]
pub(crate) struct SocketcandRx {
    reader: OwnedReadHalf,
    decoder: Decoder,
    pending: VecDeque<BusEvent>,
    addr: Arc<str>,
}

/// Connect to `host:port`, open `channel` in rawmode.
pub(crate) async fn connect(
    host: &str,
    port: u16,
    channel: &str,
    stats: &Counters,
) -> Result<(SocketcandTx, SocketcandRx), BusError> {
    let addr: Arc<str> = if host.contains(':') {
        format!("[{host}]:{port}").into()
    } else {
        format!("{host}:{port}").into()
    };
    let connect_err = |error| BusError::Connect {
        addr: addr.to_string(),
        error,
    };
    let stream = tokio::time::timeout(HANDSHAKE_TIMEOUT, TcpStream::connect((host, port)))
        .await
        .map_err(|_| connect_err(io::ErrorKind::TimedOut.into()))?
        .map_err(connect_err)?;
    // Frames are small and latency matters more than segment count.
    stream.set_nodelay(true).map_err(connect_err)?;
    let (reader, writer) = stream.into_split();
    let tx = SocketcandTx {
        writer: Arc::new(Mutex::new(Writer {
            half: writer,
            buf: Vec::with_capacity(512),
            subscribed: None,
        })),
        addr: addr.clone(),
    };
    let mut rx = SocketcandRx {
        reader,
        decoder: Decoder::new(),
        pending: VecDeque::new(),
        addr: addr.clone(),
    };
    rx.expect(Message::Hi, "the greeting < hi >").await?;
    tx.write(&Message::Open {
        channel: channel.to_owned(),
    })
    .await?;
    rx.expect(Message::Ok, "< ok > to < open >").await?;
    tx.write(&Message::RawMode).await?;
    rx.expect(Message::Ok, "< ok > to < rawmode >").await?;
    tx.write(&Message::Echo).await?;
    let synced = tokio::time::timeout(ECHO_WAIT, rx.await_echo(stats)).await;
    match synced {
        Ok(result) => result?,
        Err(_elapsed) => tracing::debug!(%addr, "no answer to < echo >; going on without it"),
    }
    tracing::debug!(%addr, channel, "socketcand rawmode open");
    Ok((tx, rx))
}

impl SocketcandTx {
    pub(crate) async fn send(&self, frame: &Frame) -> Result<(), BusError> {
        self.send_all(std::slice::from_ref(frame)).await
    }

    /// Every frame of `frames` in one write: several `< send … >` in one
    /// TCP segment, which the server reads in one go (the protocol has no
    /// message boundaries but the brackets).
    pub(crate) async fn send_all(&self, frames: &[Frame]) -> Result<(), BusError> {
        let mut w = self.writer.lock().await;
        let Writer { half, buf, .. } = &mut *w;
        buf.clear();
        for frame in frames {
            Message::Send { frame: *frame }.emit(buf);
        }
        half.write_all(buf).await.map_err(|e| self.io_error(e))
    }

    /// Switch between rawmode and BCM-mode subscriptions (module docs).
    pub(crate) async fn set_filter(&self, filter: &ReceiveFilter) -> Result<(), BusError> {
        let mut w = self.writer.lock().await;
        let Writer {
            half,
            buf,
            subscribed,
        } = &mut *w;
        buf.clear();
        let subscribe = |id: CanId, buf: &mut Vec<u8>| {
            Message::Subscribe {
                interval: Duration::ZERO,
                id,
            }
            .emit(buf)
        };
        let next = match (filter, subscribed.as_ref()) {
            (ReceiveFilter::All, None) => return Ok(()),
            (ReceiveFilter::All, Some(_)) => {
                Message::RawMode.emit(buf);
                None
            }
            (ReceiveFilter::Only(ids), None) => {
                Message::BcmMode.emit(buf);
                for id in ids {
                    subscribe(*id, buf);
                }
                Some(ids.clone())
            }
            (ReceiveFilter::Only(ids), Some(old)) => {
                for id in ids.difference(old) {
                    subscribe(*id, buf);
                }
                for id in old.difference(ids) {
                    Message::Unsubscribe { id: *id }.emit(buf);
                }
                Some(ids.clone())
            }
        };
        if !buf.is_empty() {
            half.write_all(buf).await.map_err(|e| self.io_error(e))?;
        }
        *subscribed = next;
        Ok(())
    }

    async fn write(&self, message: &Message) -> Result<(), BusError> {
        let mut w = self.writer.lock().await;
        let Writer { half, buf, .. } = &mut *w;
        buf.clear();
        message.emit(buf);
        half.write_all(buf).await.map_err(|e| self.io_error(e))
    }

    pub(crate) async fn close(&self) -> Result<(), BusError> {
        let mut w = self.writer.lock().await;
        match w.half.shutdown().await {
            Ok(()) => Ok(()),
            // Already gone: closing is done.
            Err(e) if e.kind() == io::ErrorKind::NotConnected => Ok(()),
            Err(e) => Err(self.io_error(e)),
        }
    }

    fn io_error(&self, error: io::Error) -> BusError {
        match error.kind() {
            io::ErrorKind::BrokenPipe | io::ErrorKind::ConnectionReset => BusError::Disconnected {
                peer: format!("socketcand server {}", self.addr),
            },
            _ => BusError::SocketcandIo {
                addr: self.addr.to_string(),
                error,
            },
        }
    }
}

impl SocketcandRx {
    /// The next frame or error frame; skips (and counts) anything else.
    pub(crate) async fn recv(&mut self, stats: &Counters) -> Result<BusEvent, BusError> {
        if let Some(event) = self.pending.pop_front() {
            return Ok(event);
        }
        loop {
            let decoded = read_message(&mut self.reader, &mut self.decoder)
                .await
                .map_err(|error| self.io_error(error))?
                .ok_or_else(|| self.disconnected())?;
            match decoded {
                Ok(message) => {
                    if let Some(event) = self.event(message, stats) {
                        return Ok(event);
                    }
                }
                Err(e) => skip(stats, &self.addr, &e),
            }
        }
    }

    /// Turn a message into an event, or count and log it as unexpected.
    fn event(&self, message: Message, stats: &Counters) -> Option<BusEvent> {
        match message {
            Message::Frame { frame, timestamp } => Some(BusEvent::Frame(Received {
                frame,
                timestamp: UNIX_EPOCH + timestamp,
            })),
            Message::ErrorFrame { class, timestamp } => Some(BusEvent::ErrorFrame(ErrorFrame {
                class,
                data: [0; 8],
                timestamp: UNIX_EPOCH + timestamp,
                description: format!("socketcand error frame, class 0x{class:08X}"),
            })),
            Message::Echo | Message::Ok => None,
            Message::Error { text } => {
                stats.skipped_messages.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(addr = %self.addr, "socketcand server reports an error: {text}");
                None
            }
            other => {
                stats.skipped_messages.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(addr = %self.addr, "unexpected socketcand message {other}, skipped");
                None
            }
        }
    }

    /// Wait for one handshake answer; anything else fails the handshake.
    async fn expect(&mut self, wanted: Message, what: &str) -> Result<(), BusError> {
        let got = tokio::time::timeout(
            HANDSHAKE_TIMEOUT,
            read_message(&mut self.reader, &mut self.decoder),
        )
        .await
        .map_err(|_| self.handshake(format!("no {what} within {HANDSHAKE_TIMEOUT:?}")))?
        .map_err(|error| self.io_error(error))?
        .ok_or_else(|| self.handshake(format!("connection closed while waiting for {what}")))?;
        match got {
            Ok(m) if m == wanted => Ok(()),
            Ok(Message::Error { text }) => Err(self.handshake(format!("server refused: {text}"))),
            Ok(other) => Err(self.handshake(format!("expected {what}, got {other}"))),
            Err(e) => Err(self.handshake(format!("expected {what}: {e}"))),
        }
    }

    /// After `< echo >`: keep frames until the echo (or an error: a server
    /// without echo) comes back.
    async fn await_echo(&mut self, stats: &Counters) -> Result<(), BusError> {
        loop {
            let decoded = read_message(&mut self.reader, &mut self.decoder)
                .await
                .map_err(|error| self.io_error(error))?
                .ok_or_else(|| self.disconnected())?;
            match decoded {
                Ok(Message::Echo) => return Ok(()),
                Ok(Message::Error { text }) => {
                    tracing::debug!(addr = %self.addr, "server does not echo: {text}");
                    return Ok(());
                }
                Ok(message) => {
                    if let Some(event) = self.event(message, stats) {
                        self.pending.push_back(event);
                    }
                }
                Err(e) => skip(stats, &self.addr, &e),
            }
        }
    }

    fn handshake(&self, reason: String) -> BusError {
        BusError::Handshake {
            addr: self.addr.to_string(),
            reason,
        }
    }

    fn disconnected(&self) -> BusError {
        BusError::Disconnected {
            peer: format!("socketcand server {}", self.addr),
        }
    }

    fn io_error(&self, error: io::Error) -> BusError {
        match error.kind() {
            io::ErrorKind::ConnectionReset | io::ErrorKind::ConnectionAborted => {
                self.disconnected()
            }
            _ => BusError::SocketcandIo {
                addr: self.addr.to_string(),
                error,
            },
        }
    }
}

/// Read until the decoder yields something: `Ok(None)` at end of stream.
/// Cancel safe: bytes read are kept in the decoder.
pub(crate) async fn read_message<R: AsyncRead + Unpin>(
    reader: &mut R,
    decoder: &mut Decoder,
) -> io::Result<Option<Result<Message, DecodeError>>> {
    loop {
        if let Some(decoded) = decoder.decode() {
            return Ok(Some(decoded));
        }
        let buf = decoder.buffer_mut();
        buf.reserve(4096);
        if reader.read_buf(buf).await? == 0 {
            return Ok(None);
        }
    }
}

fn skip(stats: &Counters, addr: &str, error: &DecodeError) {
    stats.skipped_messages.fetch_add(1, Ordering::Relaxed);
    tracing::warn!(
        addr,
        "skipped unreadable data from socketcand server: {error}"
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Bus;
    use protocol::CanId;
    use tokio::io::AsyncWriteExt;
    use tokio::net::TcpListener;

    /// A scripted server: writes each chunk of `script` (with a pause between,
    /// so that they arrive as separate reads) after reading something.
    async fn scripted_server(
        script: Vec<&'static [u8]>,
    ) -> (u16, tokio::task::JoinHandle<Vec<u8>>) {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = listener.local_addr().unwrap().port();
        let task = tokio::spawn(async move {
            let (mut s, _) = listener.accept().await.unwrap();
            let mut seen = Vec::new();
            for chunk in script {
                s.write_all(chunk).await.unwrap();
                tokio::time::sleep(Duration::from_millis(20)).await;
                let mut buf = [0u8; 256];
                if let Ok(Ok(n)) =
                    tokio::time::timeout(Duration::from_millis(50), s.read(&mut buf)).await
                {
                    seen.extend_from_slice(&buf[..n]);
                }
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
            seen
        });
        (port, task)
    }

    #[tokio::test]
    async fn tolerates_split_coalesced_and_garbage_server_output() {
        let (port, server) = scripted_server(vec![
            b"< h",
            b"i >",
            b"< ok >",
            // rawmode ok, no echo support, a frame split across reads, garbage.
            b"< ok >< error unknown command >< frame 123 1700000000.0000",
            b"01 0102 >junk< frame 080 1700000000.000002  >< bogus >< frame 1ABCDEF0 1.5 FF >",
        ])
        .await;
        let mut bus = Bus::open_str(&format!("socketcand://127.0.0.1:{port}/vcan0"))
            .await
            .unwrap();
        let a = bus.recv().await.unwrap();
        assert_eq!(a.frame, Frame::from_array(CanId::Standard(0x123), [1, 2]));
        assert_eq!(a.since_epoch(), Duration::new(1_700_000_000, 1_000));
        let sync = bus.recv().await.unwrap();
        assert!(sync.frame.data().is_empty());
        let x = bus.recv().await.unwrap();
        assert_eq!(x.frame.id(), CanId::Extended(0x1ABC_DEF0));
        assert_eq!(bus.stats().skipped_messages, 2, "junk and < bogus >");
        bus.send(Frame::from_array(CanId::Standard(0x60A), [0x0A]))
            .await
            .unwrap();
        let seen = String::from_utf8(server.await.unwrap()).unwrap();
        assert!(seen.contains("< open vcan0 >"), "{seen}");
        assert!(seen.contains("< rawmode >"), "{seen}");
        assert!(seen.contains("< send 60A 1 0A >"), "{seen}");
    }

    #[tokio::test]
    async fn refusal_and_garbage_in_handshake_are_errors() {
        let (port, _server) = scripted_server(vec![b"< hi >", b"< error no such channel >"]).await;
        let err = Bus::open_str(&format!("socketcand://127.0.0.1:{port}/nope"))
            .await
            .unwrap_err();
        assert!(
            matches!(&err, BusError::Handshake { reason, .. } if reason.contains("no such channel")),
            "{err:?}"
        );

        let (port, _server) = scripted_server(vec![b"HTTP/1.1 400 Bad Request\r\n"]).await;
        let err = Bus::open_str(&format!("socketcand://127.0.0.1:{port}/can0"))
            .await
            .unwrap_err();
        assert!(matches!(err, BusError::Handshake { .. }), "{err:?}");
    }

    #[tokio::test]
    async fn server_going_away_is_disconnected() {
        let (port, server) = scripted_server(vec![b"< hi >", b"< ok >", b"< ok >< echo >"]).await;
        let mut bus = Bus::open_str(&format!("socketcand://127.0.0.1:{port}/can0"))
            .await
            .unwrap();
        server.await.unwrap();
        let err = bus.recv().await.unwrap_err();
        assert!(matches!(err, BusError::Disconnected { .. }), "{err:?}");
    }
}
