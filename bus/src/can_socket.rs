//! Linux SocketCAN through the `socketcan` crate's tokio support.
//!
//! The socket receives CAN error frames (`CAN_RAW_ERR_FILTER` = all) and
//! kernel receive timestamps (`SO_TIMESTAMPNS`). Loopback stays as the kernel
//! sets it by default: other sockets on this host see our frames, this socket
//! does not see its own (`CAN_RAW_RECV_OWN_MSGS` off).

use std::io;
use std::time::SystemTime;

use protocol::{CanId, Frame};
use socketcan::{
    CanFrame, EmbeddedFrame, ExtendedId, Id, SocketOptions, StandardId, tokio::CanSocket,
};

use crate::{BusError, BusEvent, ErrorFrame, ReceiveFilter, Received};

/// linux/errno.h, for the hints below.
const ENODEV: i32 = 19;
const ENETDOWN: i32 = 100;
const EAFNOSUPPORT: i32 = 97;
const EPROTONOSUPPORT: i32 = 93;

#[derive(Debug)]
pub(crate) struct CanLink {
    socket: CanSocket,
    interface: String,
}

impl CanLink {
    pub(crate) fn open(interface: &str) -> Result<CanLink, BusError> {
        let open_err = |error: io::Error| BusError::SocketCanOpen {
            interface: interface.to_owned(),
            hint: hint(&error),
            error,
        };
        let socket = CanSocket::open(interface).map_err(open_err)?;
        socket.set_error_filter_accept_all().map_err(open_err)?;
        socket.set_recv_timestamp(true).map_err(open_err)?;
        Ok(CanLink {
            socket,
            interface: interface.to_owned(),
        })
    }

    pub(crate) async fn send(&self, frame: &Frame) -> Result<(), BusError> {
        let can = to_socketcan(frame).ok_or_else(|| BusError::SocketCanIo {
            interface: self.interface.clone(),
            error: io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("frame {frame} not representable"),
            ),
        })?;
        self.socket
            .write_frame(can)
            .await
            .map_err(|error| self.io_error(error))
    }

    pub(crate) async fn recv(&self) -> Result<BusEvent, BusError> {
        let (can, stamps) = self
            .socket
            .read_frame_with_timestamps()
            .await
            .map_err(|error| self.io_error(error))?;
        let timestamp = stamps.socket.unwrap_or_else(SystemTime::now);
        Ok(match can {
            CanFrame::Error(e) => {
                let mut data = [0u8; 8];
                let bytes = e.data();
                let n = bytes.len().min(8);
                data[..n].copy_from_slice(&bytes[..n]);
                BusEvent::ErrorFrame(ErrorFrame {
                    class: e.error_bits(),
                    data,
                    timestamp,
                    description: e.into_error().to_string(),
                })
            }
            other => BusEvent::Frame(Received {
                frame: from_socketcan(&other),
                timestamp,
            }),
        })
    }

    /// `CAN_RAW_FILTER`: one filter per identifier, matching the frame
    /// format too (an extended identifier never passes a standard one's
    /// filter); remote frames pass like data frames. No filter at all
    /// receives nothing, which is what an empty `Only` means.
    pub(crate) fn set_filter(&self, filter: &ReceiveFilter) -> Result<(), BusError> {
        const EFF_FLAG: u32 = 0x8000_0000;
        let result = match filter {
            ReceiveFilter::All => self.socket.set_filter_accept_all(),
            ReceiveFilter::Only(ids) => {
                let filters: Vec<(u32, u32)> = ids
                    .iter()
                    .map(|id| match *id {
                        CanId::Standard(raw) => (u32::from(raw), EFF_FLAG | 0x7FF),
                        CanId::Extended(raw) => (EFF_FLAG | raw, EFF_FLAG | 0x1FFF_FFFF),
                    })
                    .collect();
                self.socket.set_filters(&filters)
            }
        };
        result.map_err(|error| self.io_error(error))
    }

    fn io_error(&self, error: io::Error) -> BusError {
        BusError::SocketCanIo {
            interface: self.interface.clone(),
            error,
        }
    }
}

fn hint(error: &io::Error) -> &'static str {
    match error.raw_os_error() {
        Some(ENODEV) => {
            " (no such interface: create it, e.g. `ip link add dev vcan0 type vcan && \
             ip link set up vcan0`, which needs a kernel with CAN support; without one, \
             use a socketcand hub: `drive-sim hub` and --bus socketcand://127.0.0.1:29536/can0)"
        }
        Some(EAFNOSUPPORT) | Some(EPROTONOSUPPORT) => {
            " (this kernel has no CAN support; use a socketcand hub: `drive-sim hub` and \
             --bus socketcand://127.0.0.1:29536/can0)"
        }
        Some(ENETDOWN) => " (the interface is down: `ip link set up IFACE`)",
        _ => "",
    }
}

fn to_socketcan(frame: &Frame) -> Option<CanFrame> {
    let id: Id = match frame.id() {
        CanId::Standard(raw) => StandardId::new(raw)?.into(),
        CanId::Extended(raw) => ExtendedId::new(raw)?.into(),
    };
    if frame.is_remote() {
        CanFrame::new_remote(id, usize::from(frame.dlc()))
    } else {
        CanFrame::new(id, frame.data())
    }
}

/// A data or remote frame from the kernel. Its id and length were checked by
/// the kernel and the `socketcan` crate, so the conversion cannot fail; a
/// frame that did not fit would be reported as a zero-length frame rather
/// than a panic.
fn from_socketcan(can: &CanFrame) -> Frame {
    let id = match can.id() {
        Id::Standard(s) => CanId::Standard(s.as_raw()),
        Id::Extended(e) => CanId::Extended(e.as_raw()),
    };
    let dlc = u8::try_from(can.dlc().min(8)).unwrap_or(8);
    let built = if can.is_remote_frame() {
        Frame::remote(id, dlc)
    } else {
        Frame::new(id, can.data())
    };
    built.unwrap_or_else(|_| Frame::from_array(id, []))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_convert_both_ways() {
        for f in [
            Frame::from_array(CanId::Standard(0x123), [0xDE, 0xAD]),
            Frame::from_array(CanId::Standard(0x080), []),
            Frame::from_array(CanId::Extended(0x1ABC_DEF0), [1, 2, 3, 4, 5, 6, 7, 8]),
            Frame::remote(CanId::Standard(0x701), 1).unwrap(),
            Frame::remote(CanId::Extended(0x0000_0123), 0).unwrap(),
        ] {
            let can = to_socketcan(&f).unwrap();
            assert_eq!(from_socketcan(&can), f);
        }
    }

    #[test]
    fn missing_interface_gets_a_hint() {
        let e = io::Error::from_raw_os_error(ENODEV);
        assert!(hint(&e).contains("ip link add"));
        let e = io::Error::from_raw_os_error(EAFNOSUPPORT);
        assert!(hint(&e).contains("no CAN support"));
    }
}
