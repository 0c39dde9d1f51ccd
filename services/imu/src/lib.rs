//! gaze-imu: the Xsens MT (MTx, legacy Xbus) binary protocol and the driver service built on it.
//!
//! The codec is pure (no IO, no clock): framing and checksum ([`frame`]), the streaming
//! decoder that resynchronises on garbage ([`decoder`]), host commands and device replies ([`message`]),
//! the MTData layout ([`mtdata`]), the device's Configuration report ([`configuration`]) and the device
//! configuration sequence as a state machine ([`setup`]). The driver service on it (`service`: the session
//! and the reopen loop, generic over the device, ports and clock) is what the binary (`gaze-imu`) wires to
//! the serial port and the bus. The emulator in gaze-emu has its own reading of the manual, not this codec.
//! Protocol facts and their sources: `docs/protocols.md` (Xsens MTx).

pub mod config;
pub mod configuration;
pub mod decoder;
pub mod frame;
pub mod message;
pub mod mtdata;
pub mod sample;
pub mod service;
pub mod setup;

pub use decoder::{DecodeStats, Decoder};
pub use frame::{Frame, FrameError, encode};
pub use message::{Command, ErrorCode, Reply};
pub use mtdata::{MtData, Orientation, OutputFormat, OutputMode, OutputSettings};
