//! Host commands and device replies of the MT legacy protocol (CMT names; the reply to MID is MID + 1).

use crate::frame::{Frame, encode};
use crate::mtdata::{OutputMode, OutputSettings};

/// Message identifiers (cmtdef.h).
pub mod mid {
    pub const REQ_DID: u8 = 0x00;
    pub const DEVICE_ID: u8 = 0x01;
    pub const SET_PERIOD: u8 = 0x04;
    pub const REQ_CONFIGURATION: u8 = 0x0C;
    pub const CONFIGURATION: u8 = 0x0D;
    pub const GO_TO_MEASUREMENT: u8 = 0x10;
    pub const REQ_FW_REV: u8 = 0x12;
    pub const SET_BAUDRATE: u8 = 0x18;
    pub const REQ_PRODUCT_CODE: u8 = 0x1C;
    pub const GO_TO_CONFIG: u8 = 0x30;
    pub const MT_DATA: u8 = 0x32;
    pub const REQ_DATA: u8 = 0x34;
    pub const WAKE_UP: u8 = 0x3E;
    pub const WAKE_UP_ACK: u8 = 0x3F;
    pub const RESET: u8 = 0x40;
    pub const ERROR: u8 = 0x42;
    pub const SET_OUTPUT_MODE: u8 = 0xD0;
    pub const SET_OUTPUT_SETTINGS: u8 = 0xD2;
    pub const SET_OUTPUT_SKIP_FACTOR: u8 = 0xD4;
}

/// SetBaudrate codes and the rates they select (CMT; docs/protocols.md, sampling and baud rate).
pub const BAUD_CODES: [(u32, u8); 12] = [
    (921_600, 0x80),
    (460_800, 0x00),
    (230_400, 0x01),
    (115_200, 0x02),
    (76_800, 0x03),
    (57_600, 0x04),
    (38_400, 0x05),
    (28_800, 0x06),
    (19_200, 0x07),
    (14_400, 0x08),
    (9_600, 0x09),
    (4_800, 0x0B),
];

/// The SetBaudrate code of `baud`, if an MTx runs at that rate.
pub fn baud_code(baud: u32) -> Option<u8> {
    BAUD_CODES.iter().find(|(b, _)| *b == baud).map(|(_, c)| *c)
}

/// Units of SetPeriod: ticks of 1/115200 s.
pub const PERIOD_TICK_HZ: u32 = 115_200;

/// A message from the host to the device. The `Req*` forms are the same MID without data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    ReqDid,
    ReqConfiguration,
    GoToConfig,
    GoToMeasurement,
    ReqFwRev,
    ReqProductCode,
    Reset,
    ReqData,
    WakeUpAck,
    ReqPeriod,
    SetPeriod(u16),
    ReqOutputMode,
    SetOutputMode(OutputMode),
    ReqOutputSettings,
    SetOutputSettings(OutputSettings),
    /// Send one MTData every `n + 1` samples (0xFFFF: only on ReqData).
    SetOutputSkipFactor(u16),
    /// A baud-rate code (0x02 = 115200); takes effect after a Reset.
    SetBaudrate(u8),
}

/// Why a frame is not a command the device knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    #[error("unknown message id {0:#04x}")]
    UnknownMid(u8),
    #[error("message id {mid:#04x} with {len} data bytes")]
    BadLength { mid: u8, len: usize },
}

impl Command {
    pub fn mid(&self) -> u8 {
        use Command::*;
        match self {
            ReqDid => mid::REQ_DID,
            ReqConfiguration => mid::REQ_CONFIGURATION,
            GoToConfig => mid::GO_TO_CONFIG,
            GoToMeasurement => mid::GO_TO_MEASUREMENT,
            ReqFwRev => mid::REQ_FW_REV,
            ReqProductCode => mid::REQ_PRODUCT_CODE,
            Reset => mid::RESET,
            ReqData => mid::REQ_DATA,
            WakeUpAck => mid::WAKE_UP_ACK,
            ReqPeriod | SetPeriod(_) => mid::SET_PERIOD,
            ReqOutputMode | SetOutputMode(_) => mid::SET_OUTPUT_MODE,
            ReqOutputSettings | SetOutputSettings(_) => mid::SET_OUTPUT_SETTINGS,
            SetBaudrate(_) => mid::SET_BAUDRATE,
            SetOutputSkipFactor(_) => mid::SET_OUTPUT_SKIP_FACTOR,
        }
    }

    /// The MID of the device's acknowledgement.
    pub fn ack_mid(&self) -> u8 {
        self.mid().wrapping_add(1)
    }

    /// The complete frame.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut data = Vec::with_capacity(4);
        match self {
            Command::SetPeriod(p) | Command::SetOutputSkipFactor(p) => {
                data.extend_from_slice(&p.to_be_bytes())
            }
            Command::SetOutputMode(m) => data.extend_from_slice(&m.0.to_be_bytes()),
            Command::SetOutputSettings(s) => data.extend_from_slice(&s.0.to_be_bytes()),
            Command::SetBaudrate(code) => data.push(*code),
            _ => {}
        }
        encode(self.mid(), &data).expect("command data is at most 4 bytes")
    }

    /// Parses a frame the host sent (the device's side).
    pub fn from_frame(f: &Frame<'_>) -> Result<Command, CommandError> {
        use Command::*;
        let d = f.data;
        let bad = || CommandError::BadLength {
            mid: f.mid,
            len: d.len(),
        };
        let no_data = |c: Command| if d.is_empty() { Ok(c) } else { Err(bad()) };
        match f.mid {
            mid::REQ_DID => no_data(ReqDid),
            mid::REQ_CONFIGURATION => no_data(ReqConfiguration),
            mid::GO_TO_CONFIG => no_data(GoToConfig),
            mid::GO_TO_MEASUREMENT => no_data(GoToMeasurement),
            mid::REQ_FW_REV => no_data(ReqFwRev),
            mid::REQ_PRODUCT_CODE => no_data(ReqProductCode),
            mid::RESET => no_data(Reset),
            mid::REQ_DATA => no_data(ReqData),
            mid::WAKE_UP_ACK => no_data(WakeUpAck),
            mid::SET_PERIOD => match d {
                [] => Ok(ReqPeriod),
                [a, b] => Ok(SetPeriod(u16::from_be_bytes([*a, *b]))),
                _ => Err(bad()),
            },
            mid::SET_OUTPUT_MODE => match d {
                [] => Ok(ReqOutputMode),
                [a, b] => Ok(SetOutputMode(OutputMode(u16::from_be_bytes([*a, *b])))),
                _ => Err(bad()),
            },
            mid::SET_OUTPUT_SETTINGS => match d {
                [] => Ok(ReqOutputSettings),
                [a, b, c, e] => Ok(SetOutputSettings(OutputSettings(u32::from_be_bytes([
                    *a, *b, *c, *e,
                ])))),
                _ => Err(bad()),
            },
            mid::SET_BAUDRATE => match d {
                [code] => Ok(SetBaudrate(*code)),
                _ => Err(bad()),
            },
            mid::SET_OUTPUT_SKIP_FACTOR => match d {
                [a, b] => Ok(SetOutputSkipFactor(u16::from_be_bytes([*a, *b]))),
                _ => Err(bad()),
            },
            other => Err(CommandError::UnknownMid(other)),
        }
    }
}

/// The one-byte code of an Error (0x42) message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ErrorCode(pub u8);

impl ErrorCode {
    pub const INVALID_PERIOD: ErrorCode = ErrorCode(0x03);
    pub const INVALID_MESSAGE: ErrorCode = ErrorCode(0x04);
    pub const BAUD_RATE_INVALID: ErrorCode = ErrorCode(0x20);
    pub const PARAMETER_INVALID: ErrorCode = ErrorCode(0x21);

    pub fn describe(self) -> &'static str {
        match self.0 {
            0x03 => "invalid period",
            0x04 => "invalid message",
            0x20 => "baud rate invalid",
            0x21 => "parameter invalid",
            _ => "unknown error",
        }
    }

    /// The Error message carrying this code.
    pub fn to_bytes(self) -> Vec<u8> {
        encode(mid::ERROR, &[self.0]).expect("one byte")
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#04x} ({})", self.0, self.describe())
    }
}

/// A message from the device to the host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply<'a> {
    /// Measurement data; parse with [`crate::mtdata::MtData::parse`].
    MtData(&'a [u8]),
    /// An Error message; `None` if it came without its code byte.
    Error(Option<ErrorCode>),
    /// Sent after a Reset; the host answers WakeUpAck to keep the device in config state.
    WakeUp,
    /// The acknowledgement of the command with MID `of`, with the value asked for (if any).
    Ack {
        of: u8,
        data: &'a [u8],
    },
    Other {
        mid: u8,
        data: &'a [u8],
    },
}

impl<'a> Reply<'a> {
    pub fn from_frame(f: &Frame<'a>) -> Reply<'a> {
        Reply::new(f.mid, f.data)
    }

    pub fn new(mid: u8, data: &'a [u8]) -> Reply<'a> {
        match mid {
            mid::MT_DATA => Reply::MtData(data),
            mid::ERROR => Reply::Error(data.first().map(|c| ErrorCode(*c))),
            mid::WAKE_UP => Reply::WakeUp,
            m if m & 1 == 1 => Reply::Ack { of: m - 1, data },
            m => Reply::Other { mid: m, data },
        }
    }
}

/// The acknowledgement of `command` with its data (the device's side).
pub fn ack(command: &Command, data: &[u8]) -> Vec<u8> {
    encode(command.ack_mid(), data).expect("acknowledgements are short")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decoder::Decoder;
    use crate::mtdata::{OutputMode, OutputSettings};

    #[test]
    fn commands_match_the_manual_bytes() {
        let cases: [(Command, &[u8]); 10] = [
            (Command::GoToConfig, &[0xFA, 0xFF, 0x30, 0x00, 0xD1]),
            (Command::GoToMeasurement, &[0xFA, 0xFF, 0x10, 0x00, 0xF1]),
            (Command::ReqDid, &[0xFA, 0xFF, 0x00, 0x00, 0x01]),
            (
                Command::SetPeriod(1920),
                &[0xFA, 0xFF, 0x04, 0x02, 0x07, 0x80, 0x74],
            ),
            (
                Command::SetOutputMode(OutputMode(OutputMode::CALIB | OutputMode::ORIENT)),
                &[0xFA, 0xFF, 0xD0, 0x02, 0x00, 0x06, 0x29],
            ),
            (
                Command::SetOutputSettings(OutputSettings(
                    OutputSettings::EULER | OutputSettings::SAMPLE_COUNTER,
                )),
                &[0xFA, 0xFF, 0xD2, 0x04, 0x00, 0x00, 0x00, 0x05, 0x26],
            ),
            (
                Command::SetBaudrate(0x02),
                &[0xFA, 0xFF, 0x18, 0x01, 0x02, 0xE6],
            ),
            (Command::ReqData, &[0xFA, 0xFF, 0x34, 0x00, 0xCD]),
            // Derived with the checksum rule.
            (Command::ReqConfiguration, &[0xFA, 0xFF, 0x0C, 0x00, 0xF5]),
            (
                Command::SetOutputSkipFactor(0),
                &[0xFA, 0xFF, 0xD4, 0x02, 0x00, 0x00, 0x2B],
            ),
        ];
        for (cmd, bytes) in cases {
            assert_eq!(cmd.to_bytes(), bytes, "{cmd:?}");
            let mut d = Decoder::default();
            d.push(bytes);
            let f = d.next_frame().unwrap();
            assert_eq!(Command::from_frame(&f), Ok(cmd));
        }
    }

    #[test]
    fn unknown_and_malformed_commands_are_errors() {
        let f = |mid, data: &'static [u8]| Frame {
            bid: 0xFF,
            mid,
            data,
            end: 0,
        };
        assert_eq!(
            Command::from_frame(&f(0x77, &[])),
            Err(CommandError::UnknownMid(0x77))
        );
        assert_eq!(
            Command::from_frame(&f(0x04, &[1, 2, 3])),
            Err(CommandError::BadLength { mid: 0x04, len: 3 })
        );
        assert_eq!(
            Command::from_frame(&f(0x30, &[1])),
            Err(CommandError::BadLength { mid: 0x30, len: 1 })
        );
    }

    #[test]
    fn replies_are_classified() {
        let mut d = Decoder::default();
        d.push(&ErrorCode::INVALID_PERIOD.to_bytes());
        d.push(&ack(&Command::ReqDid, &[0x00, 0x50, 0x01, 0x23]));
        d.push(&ack(&Command::GoToConfig, &[]));
        let f = d.next_frame().unwrap();
        assert_eq!(f.mid, 0x42);
        assert_eq!(Reply::from_frame(&f), Reply::Error(Some(ErrorCode(0x03))));
        let f = d.next_frame().unwrap();
        assert_eq!(
            Reply::from_frame(&f),
            Reply::Ack {
                of: 0x00,
                data: &[0x00, 0x50, 0x01, 0x23]
            }
        );
        let f = d.next_frame().unwrap();
        assert_eq!(f.mid, 0x31);
        assert_eq!(
            Reply::from_frame(&f),
            Reply::Ack {
                of: 0x30,
                data: &[]
            }
        );
    }
}
