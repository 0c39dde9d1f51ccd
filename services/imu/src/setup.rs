//! The device configuration sequence as a state machine (no IO, no clock): the driver sends what it is told,
//! feeds back every reply, and reports reply timeouts.
//!
//! GoToConfig → ReqDID → SetOutputMode → SetOutputSettings → SetPeriod → GoToMeasurement (ethz
//! `configure_legacy`, iCub XSensMTx), each step waiting for its acknowledgement. A device that is streaming
//! may take several GoToConfig before it listens (the iCub driver tries 10 times), so every step is retried.

use crate::message::{Command, ErrorCode, Reply, mid};
use crate::mtdata::OutputFormat;

/// What the driver should do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Write this command and wait for its acknowledgement.
    Send(Command),
    /// Nothing to do: the reply was not the one awaited (e.g. MTData still streaming).
    Waiting,
    /// The device is measuring with the requested configuration.
    Done {
        device_id: Option<u32>,
    },
    Failed(SetupError),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SetupError {
    #[error("no acknowledgement of message {mid:#04x} after {attempts} attempts")]
    NoAnswer { mid: u8, attempts: u32 },
    #[error("the device refused message {mid:#04x}: error {code}")]
    Rejected { mid: u8, code: ErrorCode },
    #[error("the device answered message {mid:#04x} with an Error message without a code")]
    RejectedWithoutCode { mid: u8 },
}

#[derive(Debug, Clone)]
pub struct Setup {
    plan: [Command; 6],
    step: usize,
    attempts: u32,
    max_attempts: u32,
    device_id: Option<u32>,
}

impl Setup {
    pub fn new(format: OutputFormat, period_ticks: u16, max_attempts: u32) -> Self {
        Self {
            plan: [
                Command::GoToConfig,
                Command::ReqDid,
                Command::SetOutputMode(format.mode()),
                Command::SetOutputSettings(format.settings()),
                Command::SetPeriod(period_ticks),
                Command::GoToMeasurement,
            ],
            step: 0,
            attempts: 0,
            max_attempts: max_attempts.max(1),
            device_id: None,
        }
    }

    /// The first command; call again to restart.
    pub fn start(&mut self) -> Progress {
        self.step = 0;
        self.send()
    }

    /// The command whose acknowledgement is awaited.
    pub fn current(&self) -> Command {
        self.plan[self.step]
    }

    fn send(&mut self) -> Progress {
        self.attempts += 1;
        Progress::Send(self.current())
    }

    /// Feeds one message from the device.
    pub fn on_reply(&mut self, reply: &Reply<'_>) -> Progress {
        let cmd = self.current();
        match *reply {
            Reply::Ack { of, data } if of == cmd.mid() => {
                if of == mid::REQ_DID {
                    self.device_id = <[u8; 4]>::try_from(data).ok().map(u32::from_be_bytes);
                }
                self.step += 1;
                self.attempts = 0;
                if self.step == self.plan.len() {
                    self.step = 0;
                    Progress::Done {
                        device_id: self.device_id,
                    }
                } else {
                    self.send()
                }
            }
            Reply::Error(Some(code)) => Progress::Failed(SetupError::Rejected {
                mid: cmd.mid(),
                code,
            }),
            Reply::Error(None) => {
                Progress::Failed(SetupError::RejectedWithoutCode { mid: cmd.mid() })
            }
            // The device reset itself: it is measuring again, start over.
            Reply::WakeUp => {
                self.attempts = 0;
                self.start()
            }
            _ => Progress::Waiting,
        }
    }

    /// No acknowledgement came in time: send again, or give up.
    pub fn on_timeout(&mut self) -> Progress {
        if self.attempts >= self.max_attempts {
            Progress::Failed(SetupError::NoAnswer {
                mid: self.current().mid(),
                attempts: self.attempts,
            })
        } else {
            self.send()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mtdata::{OutputMode, OutputSettings};

    fn setup() -> Setup {
        let f = OutputFormat::new(
            OutputMode(OutputMode::CALIB | OutputMode::ORIENT),
            OutputSettings(OutputSettings::SAMPLE_COUNTER),
        )
        .unwrap();
        Setup::new(f, 1920, 3)
    }

    fn ack<'a>(c: Command, data: &'a [u8]) -> Reply<'a> {
        Reply::Ack { of: c.mid(), data }
    }

    #[test]
    fn walks_the_sequence_ignoring_stray_messages() {
        let mut s = setup();
        assert_eq!(s.start(), Progress::Send(Command::GoToConfig));
        assert_eq!(s.on_reply(&Reply::MtData(&[0; 54])), Progress::Waiting);
        assert_eq!(
            s.on_reply(&ack(Command::GoToConfig, &[])),
            Progress::Send(Command::ReqDid)
        );
        // A duplicate acknowledgement of a retried GoToConfig is not the DeviceID.
        assert_eq!(
            s.on_reply(&ack(Command::GoToConfig, &[])),
            Progress::Waiting
        );
        let p = s.on_reply(&ack(Command::ReqDid, &[0x00, 0x50, 0x01, 0x23]));
        assert!(matches!(p, Progress::Send(Command::SetOutputMode(_))));
        let p = s.on_reply(&Reply::Ack {
            of: 0xD0,
            data: &[],
        });
        assert!(matches!(p, Progress::Send(Command::SetOutputSettings(_))));
        let p = s.on_reply(&Reply::Ack {
            of: 0xD2,
            data: &[],
        });
        assert_eq!(p, Progress::Send(Command::SetPeriod(1920)));
        let p = s.on_reply(&Reply::Ack {
            of: 0x04,
            data: &[],
        });
        assert_eq!(p, Progress::Send(Command::GoToMeasurement));
        let p = s.on_reply(&Reply::Ack {
            of: 0x10,
            data: &[],
        });
        assert_eq!(
            p,
            Progress::Done {
                device_id: Some(0x0050_0123)
            }
        );
    }

    #[test]
    fn retries_then_gives_up() {
        let mut s = setup();
        s.start();
        assert_eq!(s.on_timeout(), Progress::Send(Command::GoToConfig));
        assert_eq!(s.on_timeout(), Progress::Send(Command::GoToConfig));
        assert_eq!(
            s.on_timeout(),
            Progress::Failed(SetupError::NoAnswer {
                mid: 0x30,
                attempts: 3
            })
        );
    }

    #[test]
    fn an_error_reply_fails_with_its_code() {
        let mut s = setup();
        s.start();
        s.on_reply(&ack(Command::GoToConfig, &[]));
        s.on_reply(&ack(Command::ReqDid, &[0, 0, 0, 1]));
        s.on_reply(&Reply::Ack {
            of: 0xD0,
            data: &[],
        });
        s.on_reply(&Reply::Ack {
            of: 0xD2,
            data: &[],
        });
        assert_eq!(
            s.on_reply(&Reply::Error(Some(ErrorCode::INVALID_PERIOD))),
            Progress::Failed(SetupError::Rejected {
                mid: 0x04,
                code: ErrorCode::INVALID_PERIOD
            })
        );
    }

    #[test]
    fn a_wake_up_restarts_the_sequence() {
        let mut s = setup();
        s.start();
        s.on_reply(&ack(Command::GoToConfig, &[]));
        assert_eq!(
            s.on_reply(&Reply::WakeUp),
            Progress::Send(Command::GoToConfig)
        );
        assert_eq!(s.current(), Command::GoToConfig);
    }
}
