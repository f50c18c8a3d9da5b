//! Live face streams, for driving a character while the performer performs.
//!
//! - [`packet`]: the Live Link Face UDP packet (protocol version 6) — [`Packet::decode`] and
//!   [`Packet::encode`], with every field checked before it is trusted ([`PacketError`]).
//! - [`recording`]: recorded packets (`*.gesichter`), to replay real streams.
//! - [`vmc`]: the VMC protocol over OSC, as VTuber apps send and receive it.
//! - [`server`]: the loop — receive on UDP, run a [`FrameHandler`] per frame, send Live Link
//!   Face and VMC — with memory bounded whatever arrives.
//! - [`stats`]: what the loop counts: packets in, dropped and why, frames out, latency.
//!
//! ```
//! use live::packet::{FrameTime, Packet, VALUE_COUNT};
//!
//! let mut values = [0.0; VALUE_COUNT];
//! values[17] = 0.8; // JawOpen
//! let time = FrameTime { frame: 0, sub_frame: 0.0, rate_numerator: 60, rate_denominator: 1 };
//! let sent = Packet { device_id: live::packet::device_id_for("iPhone"), subject: "iPhone".into(), time, values };
//! let received = Packet::decode(&sent.encode()).unwrap();
//! assert_eq!(received.value("JawOpen"), Some(0.8));
//! assert!(Packet::decode(&sent.encode()[..40]).is_err());
//! ```

pub mod packet;
pub mod recording;
pub mod server;
pub mod stats;
pub mod vmc;

pub use packet::{Packet, PacketError};
pub use recording::{Recording, RecordingError};
pub use server::{FrameHandler, InputFrame, Recorded, ServeError, Served, Server, ServerOptions, Subject};
pub use stats::{Latency, Stats};
