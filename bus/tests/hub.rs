//! The hub with several clients over loopback: our own socketcand client and
//! raw TCP clients that behave like python-can or like garbage.
#![allow(clippy::unwrap_used)] // test helpers outside #[test] functions

use std::net::SocketAddr;
use std::time::Duration;

use bus::hub::{Hub, HubConfig, HubHandle};
use bus::{Bus, BusError};
use protocol::candump::LogLine;
use protocol::{CanId, Frame};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const WAIT: Duration = Duration::from_secs(5);

async fn start_hub(config: HubConfig) -> HubHandle {
    let config = HubConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        ..config
    };
    Hub::bind(config).await.unwrap().spawn()
}

async fn client(addr: SocketAddr, channel: &str) -> Bus {
    Bus::open_str(&format!("socketcand://{addr}/{channel}"))
        .await
        .unwrap()
}

async fn recv(bus: &mut Bus) -> Frame {
    bus.recv_timeout(WAIT)
        .await
        .unwrap()
        .expect("a frame within 5 s")
        .frame
}

fn frames() -> Vec<Frame> {
    vec![
        // SYNC: no data.
        Frame::from_array(CanId::Standard(0x080), []),
        Frame::from_array(
            CanId::Standard(0x181),
            [0x10, 0x27, 0x00, 0x00, 0xE8, 0x03, 0x00, 0x00],
        ),
        Frame::from_array(CanId::Standard(0x60A), [0x40, 0x08, 0x10, 0x00]),
        Frame::from_array(CanId::Extended(0x1ABC_DEF0), [0x01]),
        Frame::from_array(CanId::Extended(0x0000_0123), [0xFF, 0x0A]),
        Frame::remote(CanId::Standard(0x701), 1).unwrap(),
        Frame::remote(CanId::Extended(0x1FFF_FFFF), 0).unwrap(),
        Frame::from_array(CanId::Standard(0x7FF), [0; 8]),
    ]
}

#[tokio::test]
async fn three_clients_exchange_every_kind_of_frame() {
    let hub = start_hub(HubConfig::default()).await;
    let mut a = client(hub.local_addr(), "can0").await;
    let mut b = client(hub.local_addr(), "can1").await;
    let mut c = client(hub.local_addr(), "vcan0").await;

    for f in frames() {
        a.send(f).await.unwrap();
    }
    for f in frames() {
        assert_eq!(recv(&mut b).await, f);
        assert_eq!(recv(&mut c).await, f);
    }
    // The other way, from a second task through a cloned sender.
    let tx = b.sender();
    tokio::spawn(async move {
        for f in frames().into_iter().rev() {
            tx.send(f).await.unwrap();
        }
    });
    for f in frames().into_iter().rev() {
        assert_eq!(recv(&mut a).await, f);
        assert_eq!(recv(&mut c).await, f);
    }
    // Nothing comes back to a sender.
    assert_eq!(
        a.recv_timeout(Duration::from_millis(50)).await.unwrap(),
        None
    );
    assert_eq!(
        b.recv_timeout(Duration::from_millis(50)).await.unwrap(),
        None
    );

    let stats = hub.shutdown().await.unwrap();
    assert_eq!(stats.frames_forwarded, 2 * frames().len() as u64);
    assert_eq!(stats.frames_delivered, 4 * frames().len() as u64);
    assert_eq!(stats.frames_dropped, 0);
    // The hub is gone: the clients see the connection close.
    let err = c.recv().await.unwrap_err();
    assert!(matches!(err, BusError::Disconnected { .. }), "{err:?}");
}

#[tokio::test]
async fn timestamps_come_from_the_hub_clock() {
    let hub = start_hub(HubConfig::default()).await;
    let a = client(hub.local_addr(), "can0").await;
    let mut b = client(hub.local_addr(), "can0").await;
    let before = std::time::SystemTime::now();
    a.send(Frame::from_array(CanId::Standard(0x080), []))
        .await
        .unwrap();
    let r = b.recv_timeout(WAIT).await.unwrap().unwrap();
    let after = std::time::SystemTime::now();
    // Microsecond resolution on the wire.
    assert!(
        r.timestamp + Duration::from_micros(1) >= before && r.timestamp <= after,
        "{r:?}"
    );
    hub.shutdown().await.unwrap();
}

/// Handshake the way python-can does: each answer compared byte for byte,
/// each from a single read of at most 256 bytes.
async fn python_like(addr: SocketAddr, channel: &str) -> TcpStream {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let mut buf = [0u8; 256];
    let mut expect = async |s: &mut TcpStream, want: &[u8]| {
        let n = tokio::time::timeout(WAIT, s.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(&buf[..n], want, "{:?}", String::from_utf8_lossy(&buf[..n]));
    };
    expect(&mut s, b"< hi >").await;
    s.write_all(format!("< open {channel} >").as_bytes())
        .await
        .unwrap();
    expect(&mut s, b"< ok >").await;
    s.write_all(b"< rawmode >").await.unwrap();
    expect(&mut s, b"< ok >").await;
    s
}

/// Read from a raw client until `n` messages have arrived.
async fn read_messages(s: &mut TcpStream, n: usize) -> Vec<String> {
    let mut text = String::new();
    let mut buf = [0u8; 1024];
    while text.matches('>').count() < n {
        let got = tokio::time::timeout(WAIT, s.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert!(got > 0, "hub closed the connection; so far {text:?}");
        text.push_str(std::str::from_utf8(&buf[..got]).unwrap());
    }
    text.split_inclusive('>').map(str::to_owned).collect()
}

#[tokio::test]
async fn a_batch_sent_in_one_write_arrives_in_order_as_separate_frames() {
    let hub = start_hub(HubConfig::default()).await;
    let a = client(hub.local_addr(), "can0").await;
    let mut b = client(hub.local_addr(), "can1").await;
    let mut py = python_like(hub.local_addr(), "vcan0").await;
    // the raw client has spoken: it is in the forwarding table now
    py.write_all(b"< echo >").await.unwrap();
    assert_eq!(read_messages(&mut py, 1).await, vec!["< echo >".to_owned()]);
    a.send_all(&frames()).await.unwrap();
    assert_eq!(a.stats().frames_sent, frames().len() as u64);
    for f in frames() {
        assert_eq!(recv(&mut b).await, f);
    }
    let text = read_messages(&mut py, frames().len()).await;
    assert_eq!(text.len(), frames().len(), "{text:?}");
    for (m, f) in text.iter().zip(frames()) {
        let id = match f.id() {
            CanId::Standard(id) => format!("{id:03X}"),
            CanId::Extended(id) => format!("{id:08X}"),
        };
        let kind = if f.is_remote() { "rtr" } else { "frame" };
        assert!(m.starts_with(&format!("< {kind} {id} ")), "{m} for {f}");
    }
    a.send_all(&[]).await.unwrap();
    assert_eq!(
        b.recv_timeout(Duration::from_millis(50)).await.unwrap(),
        None,
        "an empty batch sends nothing"
    );
    let stats = hub.shutdown().await.unwrap();
    assert_eq!(stats.frames_forwarded, frames().len() as u64);
}

#[tokio::test]
async fn python_can_spelling_both_ways() {
    let hub = start_hub(HubConfig::default()).await;
    let mut ours = client(hub.local_addr(), "can0").await;
    let mut py = python_like(hub.local_addr(), "vcan0").await;
    // python-can's own spelling of < send >: lower-case hex without zero
    // padding, DLC in hex, and two spaces for no data.
    py.write_all(b"< send 080 0  >< send 18FF0102 2 a ff >< send 60A 8 2b 17 10 0 e8 3 0 0 >")
        .await
        .unwrap();
    assert_eq!(
        recv(&mut ours).await,
        Frame::from_array(CanId::Standard(0x080), [])
    );
    assert_eq!(
        recv(&mut ours).await,
        Frame::from_array(CanId::Extended(0x18FF_0102), [0x0A, 0xFF])
    );
    assert_eq!(
        recv(&mut ours).await,
        Frame::from_array(
            CanId::Standard(0x60A),
            [0x2B, 0x17, 0x10, 0x00, 0xE8, 0x03, 0x00, 0x00]
        )
    );
    // What python-can reads: 3 or 8 id digits, contiguous data, empty field kept.
    ours.send(Frame::from_array(
        CanId::Standard(0x123),
        [0xDE, 0xAD, 0xBE, 0xEF],
    ))
    .await
    .unwrap();
    ours.send(Frame::from_array(CanId::Standard(0x080), []))
        .await
        .unwrap();
    ours.send(Frame::from_array(CanId::Extended(0x0000_0123), [0x01]))
        .await
        .unwrap();
    let got = read_messages(&mut py, 3).await;
    let shape = |m: &str, prefix: &str, suffix: &str| {
        let rest = m.strip_prefix(prefix).and_then(|r| r.strip_suffix(suffix));
        let ts = rest.unwrap_or_else(|| panic!("{m:?} is not {prefix}SECS.USECS{suffix}"));
        let (secs, micros) = ts.split_once('.').unwrap();
        assert!(
            secs.parse::<u64>().unwrap() > 1_600_000_000 && micros.len() == 6,
            "{m:?}"
        );
    };
    shape(&got[0], "< frame 123 ", " DEADBEEF >");
    shape(&got[1], "< frame 080 ", "  >");
    shape(&got[2], "< frame 00000123 ", " 01 >");
    hub.shutdown().await.unwrap();
}

#[tokio::test]
async fn rawmode_ok_is_alone_even_on_a_busy_bus() {
    // A generous grace so that a loaded test machine does not make it flaky.
    let hub = start_hub(HubConfig {
        join_grace: Duration::from_secs(1),
        ..HubConfig::default()
    })
    .await;
    let talker = client(hub.local_addr(), "can0").await;
    let flood = tokio::spawn(async move {
        let mut n = 0u32;
        loop {
            let f = Frame::from_array(CanId::Standard(0x181), n.to_le_bytes());
            if talker.send(f).await.is_err() {
                return;
            }
            n = n.wrapping_add(1);
            tokio::task::yield_now().await;
        }
    });
    for _ in 0..3 {
        // python_like asserts each handshake answer came alone.
        let mut py = python_like(hub.local_addr(), "vcan0").await;
        let got = read_messages(&mut py, 1).await;
        assert!(got[0].starts_with("< frame 181 "), "{got:?}");
    }
    flood.abort();
    hub.shutdown().await.unwrap();
}

#[tokio::test]
async fn garbage_clients_are_dropped_and_the_others_go_on() {
    let hub = start_hub(HubConfig::default()).await;
    let a = client(hub.local_addr(), "can0").await;
    let mut b = client(hub.local_addr(), "can1").await;

    // Garbage before the handshake.
    let mut http = TcpStream::connect(hub.local_addr()).await.unwrap();
    http.write_all(b"GET / HTTP/1.1\r\n\r\n").await.unwrap();
    // Garbage after the handshake.
    let mut bad = python_like(hub.local_addr(), "vcan0").await;
    bad.write_all(b"< send 123 2 01 >\x00\xff< frame >")
        .await
        .unwrap();
    // A well-formed but unexpected message in rawmode.
    let mut odd = python_like(hub.local_addr(), "vcan0").await;
    odd.write_all(b"< open can0 >").await.unwrap();
    // One that goes away mid-message.
    let mut gone = python_like(hub.local_addr(), "vcan0").await;
    gone.write_all(b"< send 12").await.unwrap();
    drop(gone);

    for s in [&mut http, &mut bad, &mut odd] {
        let mut buf = Vec::new();
        // The hub closes the connection (maybe after a greeting or a refusal).
        tokio::time::timeout(WAIT, s.read_to_end(&mut buf))
            .await
            .unwrap()
            .ok();
    }
    for n in 0..10u8 {
        a.send(Frame::from_array(CanId::Standard(0x200), [n]))
            .await
            .unwrap();
    }
    for n in 0..10u8 {
        assert_eq!(
            recv(&mut b).await,
            Frame::from_array(CanId::Standard(0x200), [n])
        );
    }
    let stats = hub.shutdown().await.unwrap();
    assert_eq!(stats.clients_refused, 3, "{stats:?}");
    assert_eq!(stats.clients_accepted, 6);
}

#[tokio::test]
async fn a_client_that_does_not_read_does_not_stall_the_others() {
    let hub = start_hub(HubConfig {
        client_queue: 64,
        ..HubConfig::default()
    })
    .await;
    let a = client(hub.local_addr(), "can0").await;
    let mut b = client(hub.local_addr(), "can1").await;
    // Joins at once (it speaks), then never reads.
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    let mut sleeper = socket.connect(hub.local_addr()).await.unwrap();
    let mut buf = [0u8; 256];
    let n = sleeper.read(&mut buf).await.unwrap();
    assert_eq!(&buf[..n], b"< hi >");
    sleeper.write_all(b"< open can2 >").await.unwrap();
    let n = sleeper.read(&mut buf).await.unwrap();
    assert_eq!(&buf[..n], b"< ok >");
    sleeper.write_all(b"< rawmode >").await.unwrap();
    let n = sleeper.read(&mut buf).await.unwrap();
    assert_eq!(&buf[..n], b"< ok >");
    sleeper.write_all(b"< echo >").await.unwrap();

    let mut sent = 0u32;
    let started = std::time::Instant::now();
    while hub.stats().frames_dropped == 0 {
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "no drop after {sent} frames"
        );
        // Bursts of 32, then wait for b: b's queue never overflows.
        for _ in 0..32 {
            a.send(Frame::from_array(
                CanId::Standard(0x181),
                sent.to_le_bytes(),
            ))
            .await
            .unwrap();
            sent += 1;
        }
        for k in sent - 32..sent {
            assert_eq!(
                recv(&mut b).await,
                Frame::from_array(CanId::Standard(0x181), k.to_le_bytes())
            );
        }
    }
    let stats = hub.shutdown().await.unwrap();
    assert!(
        stats.frames_dropped > 0 && stats.frames_forwarded == u64::from(sent),
        "{stats:?}"
    );
}

#[tokio::test]
async fn candump_log_has_every_forwarded_frame() {
    let dir = std::env::temp_dir().join(format!("bus-hub-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("hub.log");
    let hub = start_hub(HubConfig {
        candump: Some(path.clone()),
        ..HubConfig::default()
    })
    .await;
    let a = client(hub.local_addr(), "can0").await;
    let mut b = client(hub.local_addr(), "vcan1").await;
    for f in frames() {
        a.send(f).await.unwrap();
    }
    b.send(Frame::from_array(CanId::Standard(0x701), [0x05]))
        .await
        .unwrap();
    for _ in frames() {
        recv(&mut b).await;
    }
    // Flushed as it goes: the lines are there before shutdown.
    let started = std::time::Instant::now();
    let expected = frames().len() + 1;
    loop {
        let text = std::fs::read_to_string(&path).unwrap();
        if text.lines().count() == expected {
            break;
        }
        assert!(started.elapsed() < WAIT, "log has {text:?}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let stats = hub.shutdown().await.unwrap();
    assert_eq!(stats.frames_logged, expected as u64);
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<LogLine> = text.lines().map(|l| LogLine::parse(l).unwrap()).collect();
    let from_a: Vec<Frame> = lines
        .iter()
        .filter(|l| l.interface == "can0")
        .map(|l| l.frame)
        .collect();
    assert_eq!(from_a, frames());
    let from_b: Vec<&LogLine> = lines.iter().filter(|l| l.interface == "vcan1").collect();
    assert_eq!(from_b.len(), 1);
    assert_eq!(
        from_b[0].frame,
        Frame::from_array(CanId::Standard(0x701), [0x05])
    );
    // The SYNC line keeps its empty data field as candump writes it.
    assert!(
        text.lines().next().unwrap().ends_with(" can0 080#"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[tokio::test]
async fn bad_listen_address_and_log_path_are_errors() {
    let hub = start_hub(HubConfig::default()).await;
    let taken = HubConfig {
        listen: hub.local_addr(),
        ..HubConfig::default()
    };
    assert!(matches!(
        Hub::bind(taken).await,
        Err(bus::hub::HubError::Bind { .. })
    ));
    let bad_log = HubConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        candump: Some("/nonexistent-dir/x/hub.log".into()),
        ..HubConfig::default()
    };
    assert!(matches!(
        Hub::bind(bad_log).await,
        Err(bus::hub::HubError::Log { .. })
    ));
    hub.shutdown().await.unwrap();
}

/// `recv_timeout(0)` and `try_recv` take only what has arrived: `None` on a
/// quiet bus, every frame in order once they are there, none lost by the
/// polls in between (the receive future is cancel safe).
#[tokio::test]
async fn a_zero_limit_receive_takes_what_has_arrived_and_loses_nothing() {
    let hub = start_hub(HubConfig::default()).await;
    let a = client(hub.local_addr(), "can0").await;
    let mut b = client(hub.local_addr(), "can0").await;
    assert!(b.recv_timeout(Duration::ZERO).await.unwrap().is_none());
    assert!(b.try_recv().unwrap().is_none());
    let sent = frames();
    for f in &sent {
        a.send(*f).await.unwrap();
    }
    let mut got = Vec::new();
    let t0 = std::time::Instant::now();
    while got.len() < sent.len() {
        assert!(t0.elapsed() < WAIT, "only {} frames came", got.len());
        match b.recv_timeout(Duration::ZERO).await.unwrap() {
            Some(r) => got.push(r.frame),
            None => tokio::task::yield_now().await,
        }
    }
    assert_eq!(got, sent);
    assert!(b.try_recv().unwrap().is_none());
}

/// socketcand's BCM mode as a raw TCP client speaks it: after `< open >`,
/// subscriptions instead of `< rawmode >`.
#[tokio::test]
async fn a_bcm_mode_client_receives_only_what_it_subscribed_to() {
    let hub = start_hub(HubConfig::default()).await;
    let a = client(hub.local_addr(), "can0").await;
    let mut s = TcpStream::connect(hub.local_addr()).await.unwrap();
    assert_eq!(read_messages(&mut s, 1).await, ["< hi >"]);
    s.write_all(b"< open can1 >").await.unwrap();
    assert_eq!(read_messages(&mut s, 1).await, ["< ok >"]);
    // One digit is an identifier too (socketcand reads it with %x); a
    // throttled subscription is refused, not half done.
    s.write_all(b"< subscribe 0 0 181 >< subscribe 0 0 0 >< subscribe 1 0 080 >< echo >")
        .await
        .unwrap();
    let answers = read_messages(&mut s, 2).await;
    assert!(answers[0].starts_with("< error throttled"), "{answers:?}");
    assert_eq!(answers[1], "< echo >");
    let send = |id: u16, n: u8| a.send(Frame::from_array(CanId::Standard(id), [n]));
    for (id, n) in [(0x080, 1), (0x181, 2), (0x182, 3), (0x000, 4)] {
        send(id, n).await.unwrap();
    }
    let got = read_messages(&mut s, 2).await;
    assert!(
        got[0].starts_with("< frame 181 ") && got[0].ends_with(" 02 >"),
        "{got:?}"
    );
    assert!(
        got[1].starts_with("< frame 000 ") && got[1].ends_with(" 04 >"),
        "{got:?}"
    );
    // Changes in order with the frames; rawmode answers < ok > and then
    // everything comes.
    s.write_all(b"< unsubscribe 181 >< subscribe 0 0 182 >< echo >")
        .await
        .unwrap();
    assert_eq!(read_messages(&mut s, 1).await, ["< echo >"]);
    for (id, n) in [(0x181, 5), (0x182, 6)] {
        send(id, n).await.unwrap();
    }
    let got = read_messages(&mut s, 1).await;
    assert!(got[0].starts_with("< frame 182 "), "{got:?}");
    s.write_all(b"< rawmode >").await.unwrap();
    assert_eq!(read_messages(&mut s, 1).await, ["< ok >"]);
    for (id, n) in [(0x181, 7), (0x700, 8)] {
        send(id, n).await.unwrap();
    }
    let got = read_messages(&mut s, 2).await;
    assert!(
        got[0].starts_with("< frame 181 ") && got[1].starts_with("< frame 700 "),
        "{got:?}"
    );
    // ... where subscriptions are not understood.
    s.write_all(b"< subscribe 0 0 181 >").await.unwrap();
    let mut rest = Vec::new();
    tokio::time::timeout(WAIT, s.read_to_end(&mut rest))
        .await
        .unwrap()
        .ok();
    let stats = hub.shutdown().await.unwrap();
    assert_eq!(stats.clients_refused, 1, "{stats:?}");
}

/// The client API: a filter set on one endpoint, over the hub and over the
/// in-process bus; frames outside it never arrive, `All` brings them back.
#[tokio::test]
async fn a_receive_filter_spares_an_endpoint_the_other_identifiers() {
    let hub = start_hub(HubConfig::default()).await;
    let mem = bus::mem::MemBus::new();
    let pairs = [
        (
            client(hub.local_addr(), "can0").await,
            client(hub.local_addr(), "can0").await,
        ),
        (mem.endpoint(), mem.endpoint()),
    ];
    for (mut a, mut b) in pairs {
        let only = bus::ReceiveFilter::only([CanId::Standard(0x080), CanId::Standard(0x201)]);
        b.set_receive_filter(&only).await.unwrap();
        // Setting the same filter again changes nothing on the wire.
        b.set_receive_filter(&only).await.unwrap();
        let f = |id: u16, n: u8| Frame::from_array(CanId::Standard(id), [n]);
        let batch = [
            f(0x181, 1),
            f(0x080, 2),
            f(0x281, 3),
            f(0x201, 4),
            f(0x182, 5),
        ];
        a.send_all(&batch).await.unwrap();
        assert_eq!(recv(&mut b).await, f(0x080, 2));
        assert_eq!(recv(&mut b).await, f(0x201, 4));
        b.set_receive_filter(&bus::ReceiveFilter::only([CanId::Standard(0x182)]))
            .await
            .unwrap();
        // b's change reaches the hub before anything b sends after it.
        b.send(f(0x581, 0)).await.unwrap();
        assert_eq!(recv(&mut a).await, f(0x581, 0));
        a.send_all(&[f(0x201, 6), f(0x182, 7)]).await.unwrap();
        assert_eq!(recv(&mut b).await, f(0x182, 7));
        b.set_receive_filter(&bus::ReceiveFilter::All)
            .await
            .unwrap();
        b.send(f(0x582, 0)).await.unwrap();
        a.send_all(&[f(0x181, 8)]).await.unwrap();
        assert_eq!(recv(&mut b).await, f(0x181, 8));
        assert!(
            b.recv_timeout(Duration::from_millis(50))
                .await
                .unwrap()
                .is_none()
        );
        assert_eq!(
            b.stats().skipped_messages,
            0,
            "the < ok > is taken silently"
        );
    }
    hub.shutdown().await.unwrap();
}
