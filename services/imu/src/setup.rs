//! The device configuration sequence as a state machine (no IO, no clock): the driver sends what it is told,
//! feeds back every reply, and reports reply timeouts.
//!
//! GoToConfig → ReqDID → SetOutputMode → SetOutputSettings → SetPeriod → SetOutputSkipFactor 0 →
//! ReqConfiguration → GoToMeasurement (ethz `configure_legacy`, iCub XSensMTx), each step waiting for its
//! acknowledgement. The Configuration is checked against what was set: what gaze-imu then decodes is what
//! the device reports. A device that is streaming may take several GoToConfig before it listens (the iCub
//! driver tries 10 times), so every step is retried.
//!
//! A device found at another baud rate than the configured one is switched first: GoToConfig → SetBaudrate
//! → Reset, then the port is reopened at the new rate (the rate takes effect at the Reset); there the
//! device's WakeUp is answered with WakeUpAck, which keeps it in config state, and the sequence above runs.

use crate::configuration::DeviceConfiguration;
use crate::message::{Command, ErrorCode, Reply, mid};
use crate::mtdata::OutputFormat;

/// Where a configuration starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// The line runs at the configured rate.
    AtRate,
    /// The line runs at another rate: set the device to `baud` (SetBaudrate code `code`), reset it, reopen.
    Switch { code: u8, baud: u32 },
    /// The port was just reopened at the new rate after the Reset: the device's WakeUp comes first.
    AfterReset,
}

/// What the driver should do next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Progress {
    /// Write these commands in order and wait for the reply to the last one.
    Send(Vec<Command>),
    /// Write nothing; wait for the device's WakeUp.
    Listen,
    /// Nothing to do: the reply was not the one awaited (e.g. MTData still streaming).
    Waiting,
    /// Close the port and open it at `baud`, then run a setup that starts [`Start::AfterReset`].
    Reopen {
        baud: u32,
    },
    /// The device is measuring; `format` is what its Configuration reports.
    Done {
        device_id: Option<u32>,
        configuration: DeviceConfiguration,
        format: OutputFormat,
    },
    Failed(SetupError),
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SetupError {
    #[error("no answer to GoToConfig after {attempts} attempts at this baud rate")]
    Unheard { attempts: u32 },
    #[error("no acknowledgement of message {mid:#04x} after {attempts} attempts")]
    NoAnswer { mid: u8, attempts: u32 },
    #[error("the device refused message {mid:#04x}: error {code}")]
    Rejected { mid: u8, code: ErrorCode },
    #[error("the device answered message {mid:#04x} with an Error message without a code")]
    RejectedWithoutCode { mid: u8 },
    #[error("the Configuration is {0} bytes long, not the manual's 118")]
    BadConfiguration(usize),
    #[error("the device reports {field} {reported} where gaze-imu set {set}")]
    Mismatch {
        field: &'static str,
        set: String,
        reported: String,
    },
    #[error(
        "the device reports {reported}-byte MTData for output mode {mode:#06x} and settings {settings:#010x}; \
         by the manual's layout they make {expected} bytes"
    )]
    DataLength {
        mode: u16,
        settings: u32,
        reported: u16,
        expected: usize,
    },
    #[error(
        "the device reports output mode {mode:#06x} and settings {settings:#010x}, which gaze-imu does not decode"
    )]
    Undecodable { mode: u16, settings: u32 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    /// Send this command; wait for its acknowledgement.
    Ask(Command),
    /// Reopen the port at this rate.
    Reopen(u32),
    /// Wait for the device's WakeUp; answer WakeUpAck.
    WakeUp,
}

#[derive(Debug, Clone)]
pub struct Setup {
    plan: Vec<Step>,
    /// Where the sequence starts over when the device resets itself (its GoToConfig).
    restart_at: usize,
    step: usize,
    attempts: u32,
    max_attempts: u32,
    format: OutputFormat,
    period_ticks: u16,
    device_id: Option<u32>,
    configuration: Option<DeviceConfiguration>,
}

impl Setup {
    pub fn new(start: Start, format: OutputFormat, period_ticks: u16, max_attempts: u32) -> Self {
        let configure = [
            Command::ReqDid,
            Command::SetOutputMode(format.mode()),
            Command::SetOutputSettings(format.settings()),
            Command::SetPeriod(period_ticks),
            Command::SetOutputSkipFactor(0),
            Command::ReqConfiguration,
            Command::GoToMeasurement,
        ]
        .map(Step::Ask);
        let go_to_config = Step::Ask(Command::GoToConfig);
        let plan: Vec<Step> = match start {
            Start::AtRate => [&[go_to_config][..], &configure].concat(),
            Start::Switch { code, baud } => vec![
                go_to_config,
                Step::Ask(Command::SetBaudrate(code)),
                Step::Ask(Command::Reset),
                Step::Reopen(baud),
            ],
            Start::AfterReset => [&[Step::WakeUp, go_to_config][..], &configure].concat(),
        };
        Self {
            restart_at: plan
                .iter()
                .position(|s| *s == go_to_config)
                .expect("every plan goes to config"),
            plan,
            step: 0,
            attempts: 0,
            max_attempts: max_attempts.max(1),
            format,
            period_ticks,
            device_id: None,
            configuration: None,
        }
    }

    /// What to do first on a fresh port; call again to restart.
    pub fn start(&mut self) -> Progress {
        self.step = 0;
        self.attempts = 0;
        self.enter()
    }

    /// The command whose acknowledgement is awaited, if any.
    pub fn current(&self) -> Option<Command> {
        match self.plan[self.step] {
            Step::Ask(c) => Some(c),
            _ => None,
        }
    }

    fn mid(&self) -> u8 {
        self.current().map_or(mid::WAKE_UP, |c| c.mid())
    }

    /// Starts the current step.
    fn enter(&mut self) -> Progress {
        match self.plan[self.step] {
            Step::Ask(c) => {
                self.attempts += 1;
                Progress::Send(vec![c])
            }
            Step::Reopen(baud) => Progress::Reopen { baud },
            Step::WakeUp => Progress::Listen,
        }
    }

    fn advance(&mut self) -> Progress {
        self.step += 1;
        self.attempts = 0;
        if self.step < self.plan.len() {
            return self.enter();
        }
        match self.configuration {
            Some(configuration) => Progress::Done {
                device_id: self.device_id,
                configuration,
                format: OutputFormat::new(configuration.mode, configuration.settings)
                    .expect("checked when the Configuration came"),
            },
            None => unreachable!("every measuring plan asks for the Configuration"),
        }
    }

    /// WakeUpAck first, then whatever `next` says to send.
    fn acknowledging_wake_up(next: Progress) -> Progress {
        match next {
            Progress::Send(cmds) => Progress::Send([vec![Command::WakeUpAck], cmds].concat()),
            _ => Progress::Send(vec![Command::WakeUpAck]),
        }
    }

    /// The Configuration, checked against what this setup sent.
    fn check(&self, data: &[u8]) -> Result<DeviceConfiguration, SetupError> {
        let c = DeviceConfiguration::parse(data).map_err(|e| SetupError::BadConfiguration(e.0))?;
        let f = self.format;
        for (field, set, reported) in [
            (
                "output mode",
                format!("{:#06x}", f.mode().0),
                format!("{:#06x}", c.mode.0),
            ),
            (
                "output settings",
                format!("{:#010x}", f.settings().0),
                format!("{:#010x}", c.settings.0),
            ),
            (
                "period",
                format!("{} ticks", self.period_ticks),
                format!("{} ticks", c.period_ticks),
            ),
            ("skip factor", "0".into(), c.skip_factor.to_string()),
        ] {
            if set != reported {
                return Err(SetupError::Mismatch {
                    field,
                    set,
                    reported,
                });
            }
        }
        let reported =
            OutputFormat::new(c.mode, c.settings).map_err(|_| SetupError::Undecodable {
                mode: c.mode.0,
                settings: c.settings.0,
            })?;
        if reported.data_len() != c.data_len as usize {
            return Err(SetupError::DataLength {
                mode: c.mode.0,
                settings: c.settings.0,
                reported: c.data_len,
                expected: reported.data_len(),
            });
        }
        Ok(c)
    }

    /// Feeds one message from the device.
    pub fn on_reply(&mut self, reply: &Reply<'_>) -> Progress {
        let step = self.plan[self.step];
        match (step, *reply) {
            (Step::Ask(cmd), Reply::Ack { of, data }) if of == cmd.mid() => {
                match cmd {
                    Command::ReqDid => {
                        self.device_id = <[u8; 4]>::try_from(data).ok().map(u32::from_be_bytes);
                    }
                    Command::ReqConfiguration => match self.check(data) {
                        Ok(c) => self.configuration = Some(c),
                        Err(e) => return Progress::Failed(e),
                    },
                    _ => {}
                }
                self.advance()
            }
            (Step::WakeUp, Reply::WakeUp) => {
                let next = self.advance();
                Self::acknowledging_wake_up(next)
            }
            (_, Reply::Error(Some(code))) => Progress::Failed(SetupError::Rejected {
                mid: self.mid(),
                code,
            }),
            (_, Reply::Error(None)) => {
                Progress::Failed(SetupError::RejectedWithoutCode { mid: self.mid() })
            }
            // The device reset itself and waits for WakeUpAck: keep it in config state and start over.
            (_, Reply::WakeUp) => {
                self.step = if self.step >= self.restart_at {
                    self.restart_at
                } else {
                    0
                };
                self.attempts = 0;
                let next = self.enter();
                Self::acknowledging_wake_up(next)
            }
            _ => Progress::Waiting,
        }
    }

    /// No reply came in time: send again, give up, or (no WakeUp) go on to GoToConfig.
    pub fn on_timeout(&mut self) -> Progress {
        match self.plan[self.step] {
            // It woke before the port was open, or the WakeUp was lost: GoToConfig finds it either way.
            Step::WakeUp => self.advance(),
            Step::Reopen(baud) => Progress::Reopen { baud },
            Step::Ask(cmd) if self.attempts < self.max_attempts => {
                self.attempts += 1;
                Progress::Send(vec![cmd])
            }
            Step::Ask(Command::GoToConfig) if self.step == 0 => {
                Progress::Failed(SetupError::Unheard {
                    attempts: self.attempts,
                })
            }
            Step::Ask(cmd) => Progress::Failed(SetupError::NoAnswer {
                mid: cmd.mid(),
                attempts: self.attempts,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mtdata::{OutputMode, OutputSettings};

    fn format() -> OutputFormat {
        OutputFormat::new(
            OutputMode(OutputMode::CALIB | OutputMode::ORIENT),
            OutputSettings(OutputSettings::SAMPLE_COUNTER),
        )
        .unwrap()
    }

    fn setup(start: Start) -> Setup {
        Setup::new(start, format(), 1920, 3)
    }

    fn ack<'a>(c: Command, data: &'a [u8]) -> Reply<'a> {
        Reply::Ack { of: c.mid(), data }
    }

    fn send(c: Command) -> Progress {
        Progress::Send(vec![c])
    }

    /// The Configuration a device reporting `mode`, `settings`, `period` and `len` sends.
    fn configuration(mode: u16, settings: u32, period: u16, len: u16) -> Vec<u8> {
        let mut d = vec![0u8; 118];
        d[0..4].copy_from_slice(&[0x00, 0x50, 0x01, 0x23]);
        d[4..6].copy_from_slice(&period.to_be_bytes());
        d[96..98].copy_from_slice(&1u16.to_be_bytes());
        d[98..102].copy_from_slice(&[0x00, 0x50, 0x01, 0x23]);
        d[102..104].copy_from_slice(&len.to_be_bytes());
        d[104..106].copy_from_slice(&mode.to_be_bytes());
        d[106..110].copy_from_slice(&settings.to_be_bytes());
        d
    }

    /// Acknowledges every step up to ReqConfiguration.
    fn to_configuration(s: &mut Setup) {
        assert_eq!(s.start(), send(Command::GoToConfig));
        assert_eq!(s.on_reply(&Reply::MtData(&[0; 54])), Progress::Waiting);
        assert_eq!(
            s.on_reply(&ack(Command::GoToConfig, &[])),
            send(Command::ReqDid)
        );
        // A duplicate acknowledgement of a retried GoToConfig is not the DeviceID.
        assert_eq!(
            s.on_reply(&ack(Command::GoToConfig, &[])),
            Progress::Waiting
        );
        let p = s.on_reply(&ack(Command::ReqDid, &[0x00, 0x50, 0x01, 0x23]));
        assert_eq!(p, send(Command::SetOutputMode(format().mode())));
        let p = s.on_reply(&ack(Command::SetOutputMode(format().mode()), &[]));
        assert_eq!(p, send(Command::SetOutputSettings(format().settings())));
        let p = s.on_reply(&ack(Command::SetOutputSettings(format().settings()), &[]));
        assert_eq!(p, send(Command::SetPeriod(1920)));
        let p = s.on_reply(&ack(Command::SetPeriod(1920), &[]));
        assert_eq!(p, send(Command::SetOutputSkipFactor(0)));
        let p = s.on_reply(&ack(Command::SetOutputSkipFactor(0), &[]));
        assert_eq!(p, send(Command::ReqConfiguration));
    }

    #[test]
    fn walks_the_sequence_and_measures_what_the_device_reports() {
        let mut s = setup(Start::AtRate);
        to_configuration(&mut s);
        let c = configuration(0x0006, 0x0000_0001, 1920, 54);
        assert_eq!(
            s.on_reply(&ack(Command::ReqConfiguration, &c)),
            send(Command::GoToMeasurement)
        );
        let Progress::Done {
            device_id,
            configuration,
            format: f,
        } = s.on_reply(&ack(Command::GoToMeasurement, &[]))
        else {
            panic!("not done");
        };
        assert_eq!(device_id, Some(0x0050_0123));
        assert_eq!((configuration.data_len, configuration.devices), (54, 1));
        assert_eq!(f, format());
    }

    #[test]
    fn a_configuration_that_disagrees_is_a_clear_error() {
        let cases = [
            (
                configuration(0x0002, 0x0000_0001, 1920, 38),
                "the device reports output mode 0x0002 where gaze-imu set 0x0006",
            ),
            (
                configuration(0x0006, 0x0000_0001, 1152, 54),
                "the device reports period 1152 ticks where gaze-imu set 1920 ticks",
            ),
            (
                configuration(0x0006, 0x0000_0001, 1920, 50),
                "the device reports 50-byte MTData for output mode 0x0006 and settings 0x00000001; \
                 by the manual's layout they make 54 bytes",
            ),
            (
                vec![0; 117],
                "the Configuration is 117 bytes long, not the manual's 118",
            ),
        ];
        for (c, message) in cases {
            let mut s = setup(Start::AtRate);
            to_configuration(&mut s);
            match s.on_reply(&ack(Command::ReqConfiguration, &c)) {
                Progress::Failed(e) => assert_eq!(e.to_string(), message),
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn retries_then_gives_up() {
        let mut s = setup(Start::AtRate);
        s.start();
        assert_eq!(s.on_timeout(), send(Command::GoToConfig));
        assert_eq!(s.on_timeout(), send(Command::GoToConfig));
        // Nothing heard at this rate.
        assert_eq!(
            s.on_timeout(),
            Progress::Failed(SetupError::Unheard { attempts: 3 })
        );
        s.start();
        s.on_reply(&ack(Command::GoToConfig, &[]));
        s.on_timeout();
        s.on_timeout();
        assert_eq!(
            s.on_timeout(),
            Progress::Failed(SetupError::NoAnswer {
                mid: 0x00,
                attempts: 3
            })
        );
    }

    #[test]
    fn an_error_reply_fails_with_its_code() {
        let mut s = setup(Start::AtRate);
        s.start();
        s.on_reply(&ack(Command::GoToConfig, &[]));
        assert_eq!(
            s.on_reply(&Reply::Error(Some(ErrorCode::INVALID_PERIOD))),
            Progress::Failed(SetupError::Rejected {
                mid: 0x00,
                code: ErrorCode::INVALID_PERIOD
            })
        );
    }

    #[test]
    fn a_wake_up_is_acknowledged_and_the_sequence_restarts() {
        let mut s = setup(Start::AtRate);
        s.start();
        s.on_reply(&ack(Command::GoToConfig, &[]));
        s.on_reply(&ack(Command::ReqDid, &[0, 0, 0, 1]));
        assert_eq!(
            s.on_reply(&Reply::WakeUp),
            Progress::Send(vec![Command::WakeUpAck, Command::GoToConfig])
        );
        assert_eq!(s.current(), Some(Command::GoToConfig));
    }

    #[test]
    fn a_device_at_another_rate_is_switched_reset_and_reopened() {
        let mut s = setup(Start::Switch {
            code: 0x80,
            baud: 921_600,
        });
        assert_eq!(s.start(), send(Command::GoToConfig));
        assert_eq!(
            s.on_reply(&ack(Command::GoToConfig, &[])),
            send(Command::SetBaudrate(0x80))
        );
        assert_eq!(
            s.on_reply(&ack(Command::SetBaudrate(0x80), &[])),
            send(Command::Reset)
        );
        assert_eq!(
            s.on_reply(&ack(Command::Reset, &[])),
            Progress::Reopen { baud: 921_600 }
        );
        // At the new rate: the WakeUp is answered, and the configuration runs.
        let mut s = setup(Start::AfterReset);
        assert_eq!(s.start(), Progress::Listen);
        assert_eq!(s.on_reply(&Reply::MtData(&[])), Progress::Waiting);
        assert_eq!(
            s.on_reply(&Reply::WakeUp),
            Progress::Send(vec![Command::WakeUpAck, Command::GoToConfig])
        );
        assert_eq!(
            s.on_reply(&ack(Command::GoToConfig, &[])),
            send(Command::ReqDid)
        );
        // No WakeUp heard (it came before the port was open): GoToConfig all the same.
        let mut s = setup(Start::AfterReset);
        s.start();
        assert_eq!(s.on_timeout(), send(Command::GoToConfig));
    }
}
