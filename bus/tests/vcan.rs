//! SocketCAN tests against a real (v)can interface: send, receive, kernel
//! timestamps, error frames.
//!
//! Not part of the host run: compiled only with `--features vcan-tests`, on
//! Linux, by the script that provides a kernel with vcan (docs/ARCHITECTURE.md, "Processes"):
//!
//! ```sh
//! ip link add dev vcan0 type vcan && ip link set up vcan0
//! BUS_TEST_SOCKETCAN=vcan0 cargo test -p bus --features vcan-tests --test vcan
//! ```
//!
//! They fail, never skip, when `BUS_TEST_SOCKETCAN` is unset or names an
//! interface that cannot be used.
#![cfg(all(feature = "vcan-tests", target_os = "linux"))]
#![allow(clippy::unwrap_used)] // test helpers outside #[test] functions

use std::time::{Duration, SystemTime};

use bus::{Bus, BusEvent, BusSpec};
use protocol::{CanId, Frame};
use socketcan::{CanErrorFrame, CanFrame, EmbeddedFrame, Socket};

const WAIT: Duration = Duration::from_secs(5);

fn interface() -> String {
    match std::env::var("BUS_TEST_SOCKETCAN") {
        Ok(name) if !name.is_empty() => name,
        _ => panic!(
            "BUS_TEST_SOCKETCAN must name a SocketCAN interface (e.g. vcan0) for the vcan \
             tests; they fail rather than skip without one"
        ),
    }
}

async fn open() -> Bus {
    let spec = BusSpec::SocketCan {
        interface: interface(),
    };
    match Bus::open(&spec).await {
        Ok(bus) => bus,
        Err(e) => panic!("BUS_TEST_SOCKETCAN is set but unusable: {e}"),
    }
}

fn frames() -> Vec<Frame> {
    vec![
        Frame::from_array(CanId::Standard(0x080), []),
        Frame::from_array(CanId::Standard(0x181), [0x10, 0x27, 0, 0, 0xE8, 0x03, 0, 0]),
        Frame::from_array(CanId::Extended(0x1ABC_DEF0), [0x01]),
        Frame::from_array(CanId::Extended(0x0000_0123), [0xFF, 0x0A]),
        Frame::remote(CanId::Standard(0x701), 1).unwrap(),
    ]
}

#[tokio::test]
async fn frames_reach_the_other_endpoints_in_order_and_not_the_sender() {
    let a = open().await;
    let mut b = open().await;
    let mut c = open().await;
    // Another test may share the interface: look only at our ids' sequence.
    for f in frames() {
        a.send(f).await.unwrap();
    }
    for rx in [&mut b, &mut c] {
        let mut got = Vec::new();
        while got.len() < frames().len() {
            let r = rx
                .recv_timeout(WAIT)
                .await
                .unwrap()
                .expect("frame within 5 s");
            if frames().contains(&r.frame) {
                got.push(r.frame);
            }
        }
        assert_eq!(got, frames());
    }
    let mut a = a;
    while let Some(r) = a.recv_timeout(Duration::from_millis(100)).await.unwrap() {
        assert!(!frames().contains(&r.frame), "own frame looped back: {r:?}");
    }
    assert_eq!(a.stats().frames_sent, frames().len() as u64);
}

#[tokio::test]
async fn receive_timestamps_are_kernel_wall_clock() {
    let a = open().await;
    let mut b = open().await;
    let marker = Frame::from_array(CanId::Standard(0x5A5), [0x5A, 0xA5]);
    let before = SystemTime::now();
    a.send(marker).await.unwrap();
    loop {
        let r = b
            .recv_timeout(WAIT)
            .await
            .unwrap()
            .expect("frame within 5 s");
        if r.frame == marker {
            let after = SystemTime::now();
            assert!(
                r.timestamp >= before && r.timestamp <= after,
                "{r:?} not in [{before:?}, {after:?}]"
            );
            break;
        }
    }
}

#[tokio::test]
async fn error_frames_are_a_distinct_event_and_counted() {
    let mut b = open().await;
    // Inject an error frame as a controller would report one:
    // CAN_ERR_CTRL (0x004), data[1] = CAN_ERR_CRTL_RX_WARNING (0x04).
    let raw = socketcan::CanSocket::open(&interface()).unwrap();
    let err = CanErrorFrame::new_error(0x004, &[0x00, 0x04]).unwrap();
    raw.write_frame(&CanFrame::Error(err)).unwrap();
    let marker = Frame::from_array(CanId::Standard(0x5A6), [1]);
    raw.write_frame(&CanFrame::Data(
        socketcan::CanDataFrame::new(socketcan::StandardId::new(0x5A6).unwrap(), &[1]).unwrap(),
    ))
    .unwrap();
    let event = tokio::time::timeout(WAIT, async {
        loop {
            match b.recv_event().await.unwrap() {
                BusEvent::ErrorFrame(e) => return e,
                BusEvent::Frame(_) => {}
            }
        }
    })
    .await
    .expect("an error frame within 5 s");
    assert_eq!(event.class & 0x004, 0x004, "{event:?}");
    assert_eq!(event.data[1], 0x04, "{event:?}");
    assert!(!event.description.is_empty());
    assert_eq!(b.stats().error_frames, 1);
    // recv() skips error frames: the next thing it returns is the marker.
    let raw_err = CanErrorFrame::new_error(0x004, &[0x00, 0x04]).unwrap();
    raw.write_frame(&CanFrame::Error(raw_err)).unwrap();
    raw.write_frame(&CanFrame::Data(
        socketcan::CanDataFrame::new(socketcan::StandardId::new(0x5A6).unwrap(), &[1]).unwrap(),
    ))
    .unwrap();
    let mut seen_marker = 0;
    while seen_marker < 2 {
        let r = b
            .recv_timeout(WAIT)
            .await
            .unwrap()
            .expect("frame within 5 s");
        if r.frame == marker {
            seen_marker += 1;
        }
    }
    assert_eq!(b.stats().error_frames, 2);
}

#[tokio::test]
async fn a_receive_filter_is_the_sockets_can_raw_filter() {
    let a = open().await;
    let mut b = open().await;
    // Identifiers no other test of this file sends.
    let only = bus::ReceiveFilter::only([CanId::Standard(0x5A1), CanId::Extended(0x05A2)]);
    b.set_receive_filter(&only).await.unwrap();
    let sent = [
        Frame::from_array(CanId::Standard(0x5A0), [1]),
        Frame::from_array(CanId::Standard(0x5A1), [2]),
        // the same number as an extended identifier is another identifier
        Frame::from_array(CanId::Extended(0x05A1), [3]),
        Frame::from_array(CanId::Extended(0x05A2), [4]),
        Frame::remote(CanId::Standard(0x5A1), 2).unwrap(),
    ];
    for f in sent {
        a.send(f).await.unwrap();
    }
    let mut got = Vec::new();
    while let Some(r) = b.recv_timeout(Duration::from_millis(200)).await.unwrap() {
        got.push(r.frame);
    }
    assert_eq!(got, [sent[1], sent[3], sent[4]]);
    b.set_receive_filter(&bus::ReceiveFilter::All)
        .await
        .unwrap();
    a.send(sent[0]).await.unwrap();
    let r = b
        .recv_timeout(WAIT)
        .await
        .unwrap()
        .expect("frame within 5 s");
    assert_eq!(r.frame, sent[0]);
}
