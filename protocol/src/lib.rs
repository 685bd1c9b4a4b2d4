//! CANopen wire format and protocol state machines for the Moving Slide gateway.
//!
//! What it is for: everything the gateway and the simulated drives say to each
//! other on a CAN bus — the frame type, the CiA 301 communication services
//! (NMT, SYNC, EMCY, heartbeat, SDO, PDO), the object dictionary model and the
//! CiA 402 drive profile, the project's process data ([`process_data`]: the
//! typed RPDO1, TPDO1 and TPDO2 and their mappings) — plus the candump `-L`
//! log format and pcapng captures for Wireshark ([`pcapng`]).
//!
//! What it guarantees: no I/O and no clock. Every state machine takes the
//! current time as a [`Timestamp`] argument and answers with frames to send and
//! events to handle, so the same code runs over a real bus, over TCP, or in a
//! deterministic in-process test bed. Parsers never panic on any input; they
//! return a typed error instead.
//!
//! What it does not do: move frames (that is the `bus` crate), read clocks, or
//! decide anything about the robot.
//!
//! # Example: an SDO upload (CiA 301 §7.2.4) between a client and a server
//!
//! The two state machines exchange frames by hand here; over a bus, a driver
//! moves the frames of [`sdo::SdoClient::poll_transmit`] and
//! [`sdo::SdoServer::poll_transmit`] and the time.
//!
//! ```
//! use protocol::od::{Entry, ObjectDictionary};
//! use protocol::sdo::{ClientEvent, SdoClient, SdoServer, Transfer};
//! use protocol::{Index, NodeId, SubIndex, Timestamp};
//!
//! let node = NodeId::new(3).unwrap();
//! let od = ObjectDictionary::builder()
//!     .var(0x1008, "Manufacturer device name", Entry::string("a long drive name").constant())
//!     .var(0x6064, "Position actual value", Entry::i32(-123_456).ro())
//!     .build()
//!     .unwrap();
//! let mut server = SdoServer::new(node, od);
//! let mut client = SdoClient::new(node);
//!
//! let mut upload = |index: u16| {
//!     client.start_upload(Timestamp::ZERO, Index(index), SubIndex(0)).unwrap();
//!     loop {
//!         let mut moved = false;
//!         while let Some(request) = client.poll_transmit() {
//!             server.handle_frame(Timestamp::ZERO, &request);
//!             moved = true;
//!         }
//!         while let Some(response) = server.poll_transmit() {
//!             client.handle_frame(Timestamp::ZERO, &response);
//!             moved = true;
//!         }
//!         if !moved {
//!             break;
//!         }
//!     }
//!     match client.poll_event() {
//!         Some(ClientEvent::Completed(Ok(Transfer::Uploaded { data, .. }))) => data.into_vec(),
//!         other => panic!("no upload: {other:?}"),
//!     }
//! };
//! // 4 bytes: one expedited exchange
//! assert_eq!(upload(0x6064), (-123_456i32).to_le_bytes());
//! // 17 bytes: a segmented upload, three segments
//! assert_eq!(upload(0x1008), b"a long drive name");
//! ```

pub mod busload;
pub mod candump;
pub mod cia402;
pub mod dcf;
pub mod eds;
pub mod emcy;
pub mod frame;
pub mod heartbeat;
pub mod ids;
pub mod message;
pub mod nmt;
pub mod objects;
pub mod od;
pub mod pcapng;
pub mod pdo;
pub mod process_data;
pub mod sdo;
pub mod sync;
pub mod time;

pub use frame::{CanId, Frame, FrameError};
pub use ids::{CobId, Index, NodeId, SubIndex};
pub use time::Timestamp;
