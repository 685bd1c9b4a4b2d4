//! Service data objects, CiA 301 §7.2.4: confirmed access to a remote
//! object dictionary.
//!
//! What it is for: the gateway reads identities and configures PDOs,
//! heartbeat and SYNC through [`SdoClient`]; every drive answers through
//! [`SdoServer`], bound to its [`crate::od::ObjectDictionary`].
//!
//! What it guarantees: sans-IO state machines (`handle_frame(now, frame)`,
//! `handle_timeout(now)`, `poll_timeout()`, `poll_transmit()`,
//! `poll_event()`); the wire codec ([`SdoRequest`], [`SdoResponse`]) parses
//! any bytes without panicking; the abort codes of CiA 301 §7.2.4.3.17 as
//! [`SdoAbort`]; a peer's abort is kept apart from transport failures
//! ([`SdoError`]).
//!
//! What it does not do: block transfer (§7.2.4.3.9 ff.; a server answers it
//! with abort 0x05040001, the client never starts one), SDO over network
//! (CiA 301 §7.2.4.3.21 "network indication"), or several concurrent
//! transfers per client/server pair, which CiA 301 does not allow anyway.

mod abort;
mod client;
mod codec;
mod server;

pub use abort::SdoAbort;
pub use client::{
    ClientEvent, DEFAULT_CLIENT_TIMEOUT, DEFAULT_MAX_UPLOAD, ProtocolViolation, SdoClient, SdoData,
    SdoError, StartError, Transfer, TransportError,
};
pub use codec::{
    CodecError, Expedited, InitiateData, SdoRequest, SdoResponse, SegmentData, multiplexer,
};
pub use server::{DEFAULT_MAX_DOWNLOAD, DEFAULT_SERVER_TIMEOUT, SdoServer};

#[cfg(test)]
mod tests;
