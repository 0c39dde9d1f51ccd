//! The emulated MTx's protocol state, pure (no IO, no clock of its own): config and measurement states, the
//! reset and wake-up handshake, the stored settings, acknowledgements (MID + 1) and Error 0x42 for what
//! the device refuses. Every message, what it answers and the sources: docs/protocols.md (Xsens MTx,
//! conformance).

use super::configuration::{self, Report};
use super::motion::Measurement;
use super::mtdata::{Layout, check_mode, check_settings, mode, settings};
use super::wire::{BID_MASTER, Message, message};

/// Message ids (the acknowledgement of MID is MID + 1).
pub mod mid {
    pub const REQ_DID: u8 = 0x00;
    pub const SET_PERIOD: u8 = 0x04;
    pub const REQ_DATA_LENGTH: u8 = 0x0A;
    pub const REQ_CONFIGURATION: u8 = 0x0C;
    pub const RESTORE_FACTORY_DEF: u8 = 0x0E;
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

/// Error (0x42) codes.
pub mod error {
    pub const INVALID_PERIOD: u8 = 0x03;
    pub const INVALID_MESSAGE: u8 = 0x04;
    pub const BAUD_RATE_INVALID: u8 = 0x20;
    pub const PARAMETER_INVALID: u8 = 0x21;
}

/// SetBaudrate codes and their rates.
pub const BAUD_RATES: [(u8, u32); 12] = [
    (0x80, 921_600),
    (0x00, 460_800),
    (0x01, 230_400),
    (0x02, 115_200),
    (0x03, 76_800),
    (0x04, 57_600),
    (0x05, 38_400),
    (0x06, 28_800),
    (0x07, 19_200),
    (0x08, 14_400),
    (0x09, 9_600),
    (0x0B, 4_800),
];
const FACTORY_BAUD_CODE: u8 = 0x02;

/// SetPeriod counts ticks of 1/115200 s.
pub const PERIOD_TICK_HZ: u64 = 115_200;
/// Shortest period: 512 Hz.
const MIN_PERIOD_TICKS: u16 = 225;
/// The skip factor that stops the stream: MTData only on ReqData.
pub const POLLED: u16 = 0xFFFF;

pub const DEVICE_ID: u32 = 0x0050_0A1B;
const FIRMWARE: [u8; 3] = [2, 5, 0];
const PRODUCT_CODE: &[u8] = b"MTx-49A53G25";

/// From Reset to WakeUp: the device boots (emulator's choice; long enough for a host to reopen its port at
/// a new baud rate after the Reset's acknowledgement).
pub const BOOT_NS: u64 = 100_000_000;
/// How long the device waits for WakeUpAck after its WakeUp before it measures by itself.
pub const WAKE_UP_WINDOW_NS: u64 = 500_000_000;

/// What the device keeps in non-volatile memory: it survives a Reset and a power cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stored {
    pub layout: Layout,
    pub period_ticks: u16,
    pub skip_factor: u16,
    pub baud_code: u8,
}

impl Default for Stored {
    /// The CMT library's default output (orientation quaternion, sample counter) plus calibrated data, at
    /// 100 Hz and 115200 baud (the device's own factory output is unconfirmed: docs/protocols.md).
    fn default() -> Self {
        Self {
            layout: Layout::new(mode::CALIB | mode::ORIENT, settings::SAMPLE_COUNTER)
                .expect("an MTx layout"),
            period_ticks: 1152,
            skip_factor: 0,
            baud_code: FACTORY_BAUD_CODE,
        }
    }
}

/// The device's protocol state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Config,
    /// Measuring because the host said GoToMeasurement.
    Measurement,
    /// Measuring by itself: after power-on, or after a Reset whose WakeUp nobody acknowledged.
    PowerOnMeasurement,
    /// Reset: deaf until it sends WakeUp at `wake_at_ns`.
    Booting {
        wake_at_ns: u64,
    },
    /// WakeUp sent: a WakeUpAck before `until_ns` keeps it in config state.
    AwaitWakeUpAck {
        until_ns: u64,
    },
}

/// What the device does about one message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Response {
    /// These bytes (an acknowledgement or an Error; none for a message it does not answer).
    Reply(Vec<u8>),
    /// An MTData of a measurement taken now (ReqData in polled mode): see [`Device::mtdata`].
    Sample,
}

#[derive(Debug, Clone)]
pub struct Device {
    pub state: State,
    stored: Stored,
    /// The baud code the line runs at now (the stored one takes effect at the next Reset or power-on).
    line_code: u8,
    counter: u16,
}

impl Default for Device {
    /// Powered on with the factory settings.
    fn default() -> Self {
        Self::with_stored(Stored::default())
    }
}

fn ack(of: u8, data: &[u8]) -> Response {
    Response::Reply(message(of.wrapping_add(1), data))
}

fn refuse(code: u8) -> Response {
    Response::Reply(message(mid::ERROR, &[code]))
}

const SILENT: Response = Response::Reply(Vec::new());

/// The rate of a SetBaudrate code.
pub fn baud_of(code: u8) -> Option<u32> {
    BAUD_RATES.iter().find(|(c, _)| *c == code).map(|(_, b)| *b)
}

impl Device {
    /// Powered on with `stored` settings.
    pub fn with_stored(stored: Stored) -> Self {
        let mut d = Self {
            state: State::Config,
            stored,
            line_code: stored.baud_code,
            counter: 0,
        };
        d.power_on();
        d
    }

    pub fn stored(&self) -> Stored {
        self.stored
    }

    pub fn measuring(&self) -> bool {
        matches!(self.state, State::Measurement | State::PowerOnMeasurement)
    }

    /// Measuring and sending MTData every output period (not polled).
    pub fn streaming(&self) -> bool {
        self.measuring() && self.stored.skip_factor != POLLED
    }

    /// The line's rate now, bit/s.
    pub fn line_baud(&self) -> u32 {
        baud_of(self.line_code).expect("only known codes are stored")
    }

    /// `n` output periods (sampling period × (skip factor + 1)) in ns, without accumulated rounding.
    pub fn output_periods_ns(&self, n: u64) -> u64 {
        let ticks = self.stored.period_ticks as u64 * (self.stored.skip_factor as u64 + 1);
        n * ticks * 1_000_000_000 / PERIOD_TICK_HZ
    }

    /// Power cycle: the stored settings stay (the baud rate included), the device measures by itself.
    pub fn power_on(&mut self) {
        self.state = State::PowerOnMeasurement;
        self.line_code = self.stored.baud_code;
        self.counter = 0;
    }

    /// Time passes: the end of the boot after a Reset (the WakeUp, at the stored baud rate, is returned)
    /// and of the wake-up window.
    pub fn tick(&mut self, now_ns: u64) -> Vec<u8> {
        match self.state {
            State::Booting { wake_at_ns } if now_ns >= wake_at_ns => {
                self.line_code = self.stored.baud_code;
                self.state = State::AwaitWakeUpAck {
                    until_ns: now_ns + WAKE_UP_WINDOW_NS,
                };
                message(mid::WAKE_UP, &[])
            }
            State::AwaitWakeUpAck { until_ns } if now_ns >= until_ns => {
                self.power_on();
                Vec::new()
            }
            _ => Vec::new(),
        }
    }

    fn report(&self) -> Report {
        Report {
            device_id: DEVICE_ID,
            period_ticks: self.stored.period_ticks,
            skip_factor: self.stored.skip_factor,
            layout: self.stored.layout,
        }
    }

    /// Answers one message from the host.
    pub fn handle(&mut self, msg: &Message, now_ns: u64) -> Response {
        if msg.bid != BID_MASTER {
            // Addressed to another device on the bus.
            return SILENT;
        }
        match self.state {
            State::Booting { .. } => return SILENT,
            State::AwaitWakeUpAck { .. } => {
                if (msg.mid, msg.data.as_slice()) == (mid::WAKE_UP_ACK, &[]) {
                    self.state = State::Config;
                }
                return SILENT;
            }
            _ => {}
        }
        let measuring = self.measuring();
        let d = msg.data.as_slice();
        match (msg.mid, d) {
            (mid::GO_TO_CONFIG, []) => {
                self.state = State::Config;
                ack(msg.mid, &[])
            }
            (mid::RESET, []) => {
                self.state = State::Booting {
                    wake_at_ns: now_ns + BOOT_NS,
                };
                ack(msg.mid, &[])
            }
            // Outside the wake-up window there is nothing to acknowledge; it has no answer of its own.
            (mid::WAKE_UP_ACK, []) => SILENT,
            (mid::REQ_DATA, []) if measuring && self.stored.skip_factor == POLLED => {
                Response::Sample
            }
            _ if measuring => refuse(error::INVALID_MESSAGE),
            (mid::GO_TO_MEASUREMENT, []) => {
                self.state = State::Measurement;
                self.counter = 0;
                ack(msg.mid, &[])
            }
            (mid::REQ_DID, []) => ack(msg.mid, &DEVICE_ID.to_be_bytes()),
            (mid::REQ_FW_REV, []) => ack(msg.mid, &FIRMWARE),
            (mid::REQ_PRODUCT_CODE, []) => ack(msg.mid, PRODUCT_CODE),
            (mid::REQ_DATA_LENGTH, []) => ack(
                msg.mid,
                &(self.stored.layout.data_len() as u16).to_be_bytes(),
            ),
            (mid::REQ_CONFIGURATION, []) => ack(msg.mid, &configuration::encode(&self.report())),
            (mid::RESTORE_FACTORY_DEF, []) => {
                self.stored = Stored::default();
                ack(msg.mid, &[])
            }
            (mid::SET_PERIOD, []) => ack(msg.mid, &self.stored.period_ticks.to_be_bytes()),
            (mid::SET_PERIOD, [a, b]) => match u16::from_be_bytes([*a, *b]) {
                p if p < MIN_PERIOD_TICKS => refuse(error::INVALID_PERIOD),
                p => {
                    self.stored.period_ticks = p;
                    ack(msg.mid, &[])
                }
            },
            (mid::SET_OUTPUT_SKIP_FACTOR, []) => {
                ack(msg.mid, &self.stored.skip_factor.to_be_bytes())
            }
            (mid::SET_OUTPUT_SKIP_FACTOR, [a, b]) => {
                self.stored.skip_factor = u16::from_be_bytes([*a, *b]);
                ack(msg.mid, &[])
            }
            (mid::SET_OUTPUT_MODE, []) => ack(msg.mid, &self.stored.layout.mode().to_be_bytes()),
            (mid::SET_OUTPUT_MODE, [a, b]) => {
                let m = u16::from_be_bytes([*a, *b]);
                self.set_layout(check_mode(m), m, self.stored.layout.settings(), msg.mid)
            }
            (mid::SET_OUTPUT_SETTINGS, []) => {
                ack(msg.mid, &self.stored.layout.settings().to_be_bytes())
            }
            (mid::SET_OUTPUT_SETTINGS, [a, b, c, e]) => {
                let s = u32::from_be_bytes([*a, *b, *c, *e]);
                self.set_layout(check_settings(s), self.stored.layout.mode(), s, msg.mid)
            }
            (mid::SET_BAUDRATE, []) => ack(msg.mid, &[self.stored.baud_code]),
            (mid::SET_BAUDRATE, [code]) if baud_of(*code).is_some() => {
                self.stored.baud_code = *code;
                ack(msg.mid, &[])
            }
            (mid::SET_BAUDRATE, [_]) => refuse(error::BAUD_RATE_INVALID),
            // Unknown, not emulated, ReqData when not polled, or the wrong data length.
            _ => refuse(error::INVALID_MESSAGE),
        }
    }

    fn set_layout(
        &mut self,
        check: Result<(), &'static str>,
        mode: u16,
        settings: u32,
        of: u8,
    ) -> Response {
        match check.and_then(|()| Layout::new(mode, settings)) {
            Ok(layout) => {
                self.stored.layout = layout;
                ack(of, &[])
            }
            Err(why) => {
                tracing::debug!(mode, settings, "output configuration refused: {why}");
                refuse(error::PARAMETER_INVALID)
            }
        }
    }

    /// The MTData message of `m` with the next sample counter (one count per message sent).
    pub fn mtdata(&mut self, m: &Measurement) -> Vec<u8> {
        let data = self.stored.layout.encode(m, self.counter);
        self.counter = self.counter.wrapping_add(1);
        message(mid::MT_DATA, &data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::xsens::motion::{ImuSource, SineMotion};
    use crate::xsens::wire::Reader;

    /// The host's bytes, through the emulator's reader, answered by `d` at `now_ns`.
    fn send_at(d: &mut Device, bytes: &[u8], now_ns: u64) -> Response {
        let mut r = Reader::default();
        r.push(bytes);
        let m = r.next_message().expect("a whole message");
        d.handle(&m, now_ns)
    }

    /// The reply bytes to the message `mid` with `data`.
    fn ask(d: &mut Device, mid: u8, data: &[u8]) -> Vec<u8> {
        match send_at(d, &message(mid, data), 0) {
            Response::Reply(b) => b,
            Response::Sample => panic!("a sample for {mid:#04x}"),
        }
    }

    fn configured() -> Device {
        let mut d = Device::default();
        assert_eq!(
            send_at(&mut d, &[0xFA, 0xFF, 0x30, 0x00, 0xD1], 0),
            Response::Reply(vec![0xFA, 0xFF, 0x31, 0x00, 0xD0])
        );
        d
    }

    fn data_of(reply: &[u8], ack_mid: u8) -> Vec<u8> {
        assert_eq!(&reply[..3], &[0xFA, 0xFF, ack_mid], "{reply:02X?}");
        assert_eq!(reply[1..].iter().fold(0u8, |s, b| s.wrapping_add(*b)), 0);
        reply[4..reply.len() - 1].to_vec()
    }

    const INVALID_MESSAGE: [u8; 6] = [0xFA, 0xFF, 0x42, 0x01, 0x04, 0xBA];

    #[test]
    fn powers_on_measuring_and_hears_only_go_to_config_reset_and_polls() {
        let mut d = Device::default();
        assert!(d.streaming());
        assert_eq!(d.state, State::PowerOnMeasurement);
        for (m, data) in [
            (mid::SET_PERIOD, &[0x07, 0x80][..]),
            (mid::REQ_CONFIGURATION, &[]),
            (mid::REQ_DID, &[]),
            (mid::REQ_DATA, &[]),
            (mid::GO_TO_MEASUREMENT, &[]),
        ] {
            assert_eq!(ask(&mut d, m, data), INVALID_MESSAGE, "{m:#04x}");
        }
        assert_eq!(ask(&mut d, mid::WAKE_UP_ACK, &[]), Vec::<u8>::new());
        assert_eq!(
            ask(&mut d, mid::GO_TO_CONFIG, &[]),
            [0xFA, 0xFF, 0x31, 0x00, 0xD0]
        );
        assert_eq!(d.state, State::Config);
    }

    #[test]
    fn identification() {
        let mut d = configured();
        assert_eq!(
            ask(&mut d, mid::REQ_DID, &[]),
            [0xFA, 0xFF, 0x01, 0x04, 0x00, 0x50, 0x0A, 0x1B, 0x87]
        );
        assert_eq!(data_of(&ask(&mut d, mid::REQ_FW_REV, &[]), 0x13), [2, 5, 0]);
        assert_eq!(
            data_of(&ask(&mut d, mid::REQ_PRODUCT_CODE, &[]), 0x1D),
            b"MTx-49A53G25"
        );
        // The wrong data length is an invalid message.
        assert_eq!(ask(&mut d, mid::REQ_DID, &[1]), INVALID_MESSAGE);
    }

    #[test]
    fn req_configuration_reports_the_live_settings() {
        let mut d = configured();
        let c = data_of(&ask(&mut d, mid::REQ_CONFIGURATION, &[]), 0x0D);
        assert_eq!(c.len(), 118);
        // Factory: 1152 ticks (100 Hz), skip 0, Calib|Orient, quaternion + counter: 36 + 16 + 2 = 54 bytes.
        assert_eq!(&c[4..8], &[0x04, 0x80, 0x00, 0x00]);
        assert_eq!(&c[102..110], &[0, 54, 0x00, 0x06, 0, 0, 0, 0x01]);
        ask(&mut d, mid::SET_PERIOD, &[0x07, 0x80]);
        ask(&mut d, mid::SET_OUTPUT_SKIP_FACTOR, &[0x00, 0x02]);
        ask(&mut d, mid::SET_OUTPUT_MODE, &[0x08, 0x03]); // Status | Calib | Temp
        ask(&mut d, mid::SET_OUTPUT_SETTINGS, &[0, 0, 0x01, 0x45]); // fixed, no mag, Euler, counter
        let c = data_of(&ask(&mut d, mid::REQ_CONFIGURATION, &[]), 0x0D);
        assert_eq!(&c[0..4], &DEVICE_ID.to_be_bytes());
        assert_eq!(&c[4..8], &[0x07, 0x80, 0x00, 0x02]);
        assert_eq!(&c[96..102], &[0, 1, 0x00, 0x50, 0x0A, 0x1B]);
        // Temp 4 + acc, gyr 24 + status 1 + counter 2 (Euler is not sent: Orient is off).
        assert_eq!(&c[102..110], &[0, 31, 0x08, 0x03, 0, 0, 0x01, 0x45]);
        assert_eq!(
            data_of(&ask(&mut d, mid::REQ_DATA_LENGTH, &[]), 0x0B),
            [0, 31]
        );
    }

    #[test]
    fn period_skip_factor_mode_and_settings_are_set_and_read_back() {
        let mut d = configured();
        assert_eq!(
            ask(&mut d, mid::SET_PERIOD, &[0x07, 0x80]),
            [0xFA, 0xFF, 0x05, 0x00, 0xFC]
        );
        assert_eq!(
            ask(&mut d, mid::SET_PERIOD, &[]),
            [0xFA, 0xFF, 0x05, 0x02, 0x07, 0x80, 0x73]
        );
        assert_eq!(d.output_periods_ns(3), 50_000_000);
        // Faster than 512 Hz: invalid period.
        assert_eq!(
            ask(&mut d, mid::SET_PERIOD, &[0x00, 0x73]),
            [0xFA, 0xFF, 0x42, 0x01, 0x03, 0xBB]
        );
        assert_eq!(
            ask(&mut d, mid::SET_OUTPUT_SKIP_FACTOR, &[0, 1]),
            message(0xD5, &[])
        );
        assert_eq!(
            data_of(&ask(&mut d, mid::SET_OUTPUT_SKIP_FACTOR, &[]), 0xD5),
            [0, 1]
        );
        assert_eq!(d.output_periods_ns(3), 100_000_000, "every second sample");
        assert_eq!(
            ask(&mut d, mid::SET_OUTPUT_MODE, &[0x00, 0x06]),
            [0xFA, 0xFF, 0xD1, 0x00, 0x30]
        );
        assert_eq!(
            data_of(&ask(&mut d, mid::SET_OUTPUT_MODE, &[]), 0xD1),
            [0, 6]
        );
        assert_eq!(
            ask(&mut d, mid::SET_OUTPUT_SETTINGS, &[0, 0, 0, 5]),
            [0xFA, 0xFF, 0xD3, 0x00, 0x2E]
        );
        assert_eq!(
            data_of(&ask(&mut d, mid::SET_OUTPUT_SETTINGS, &[]), 0xD3),
            [0, 0, 0, 5]
        );
        // What an MTx does not output: parameter invalid, and the old value stays.
        let parameter_invalid = [0xFA, 0xFF, 0x42, 0x01, 0x21, 0x9D];
        for (m, data) in [
            (mid::SET_OUTPUT_MODE, &[0x00, 0x10][..]),
            (mid::SET_OUTPUT_MODE, &[0x40, 0x02]),
            (mid::SET_OUTPUT_SETTINGS, &[0, 0, 0x02, 0x00]),
            (mid::SET_OUTPUT_SETTINGS, &[0, 0, 0, 0x0C]),
        ] {
            assert_eq!(
                ask(&mut d, m, data),
                parameter_invalid,
                "{m:#04x} {data:02X?}"
            );
        }
        assert_eq!(d.stored().layout.mode(), 0x0006);
        assert_eq!(d.stored().layout.settings(), 0x0005);
        assert_eq!(ask(&mut d, mid::SET_PERIOD, &[1, 2, 3]), INVALID_MESSAGE);
    }

    #[test]
    fn unknown_and_unemulated_messages_are_invalid() {
        let mut d = configured();
        for m in [
            0x0B, 0x36, 0x42, 0x6A, 0xA0, 0xA4, 0xC0, 0xD6, 0xDA, 0xE0, 0x77,
        ] {
            assert_eq!(ask(&mut d, m, &[]), INVALID_MESSAGE, "{m:#04x}");
        }
        // Polling is for measurement state with skip factor 0xFFFF only.
        assert_eq!(ask(&mut d, mid::REQ_DATA, &[]), INVALID_MESSAGE);
        // Another bus id is another device: no answer.
        let mut r = Reader::default();
        r.push(&[0xFA, 0x01, 0x00, 0x00, 0xFF]);
        let m = r.next_message().unwrap();
        assert_eq!(d.handle(&m, 0), SILENT);
    }

    #[test]
    fn go_to_measurement_streams_from_counter_zero() {
        let mut d = configured();
        assert_eq!(
            ask(&mut d, mid::GO_TO_MEASUREMENT, &[]),
            [0xFA, 0xFF, 0x11, 0x00, 0xF0]
        );
        assert_eq!(d.state, State::Measurement);
        assert!(d.streaming());
        let m = SineMotion::default().measure(0.2);
        for want in 0..3u16 {
            let f = d.mtdata(&m);
            // FA FF 32 36: 54 bytes of calibrated data, quaternion and counter.
            assert_eq!(&f[..4], &[0xFA, 0xFF, 0x32, 54]);
            assert_eq!(&f[56..58], &want.to_be_bytes());
        }
    }

    #[test]
    fn req_data_in_polled_mode_asks_for_one_sample() {
        let mut d = configured();
        ask(&mut d, mid::SET_OUTPUT_SKIP_FACTOR, &[0xFF, 0xFF]);
        ask(&mut d, mid::GO_TO_MEASUREMENT, &[]);
        assert!(d.measuring() && !d.streaming());
        assert_eq!(
            send_at(&mut d, &[0xFA, 0xFF, 0x34, 0x00, 0xCD], 0),
            Response::Sample
        );
        let m = SineMotion::default().measure(0.0);
        assert_eq!(&d.mtdata(&m)[56..58], &[0, 0]);
        assert_eq!(&d.mtdata(&m)[56..58], &[0, 1]);
    }

    #[test]
    fn reset_wakes_up_after_booting_and_a_wake_up_ack_keeps_it_in_config() {
        let mut d = configured();
        assert_eq!(
            send_at(&mut d, &[0xFA, 0xFF, 0x40, 0x00, 0xC1], 1_000),
            Response::Reply(vec![0xFA, 0xFF, 0x41, 0x00, 0xC0])
        );
        // Booting: deaf, nothing sent.
        assert_eq!(ask(&mut d, mid::GO_TO_CONFIG, &[]), Vec::<u8>::new());
        assert!(d.tick(1_000 + BOOT_NS - 1).is_empty());
        let wake = 1_000 + BOOT_NS;
        assert_eq!(d.tick(wake), [0xFA, 0xFF, 0x3E, 0x00, 0xC3]);
        // In the window only WakeUpAck counts; it has no answer.
        assert_eq!(ask(&mut d, mid::GO_TO_CONFIG, &[]), Vec::<u8>::new());
        assert_eq!(
            send_at(&mut d, &[0xFA, 0xFF, 0x3F, 0x00, 0xC2], wake + 1),
            SILENT
        );
        assert_eq!(d.state, State::Config);
        assert!(d.tick(wake + WAKE_UP_WINDOW_NS).is_empty());
        assert_eq!(d.state, State::Config);
    }

    #[test]
    fn an_unanswered_wake_up_ends_in_measurement_with_the_stored_settings() {
        let mut d = configured();
        ask(&mut d, mid::SET_PERIOD, &[0x03, 0xC0]);
        ask(&mut d, mid::RESET, &[]);
        d.tick(BOOT_NS);
        assert!(d.tick(BOOT_NS + WAKE_UP_WINDOW_NS).is_empty());
        assert_eq!(d.state, State::PowerOnMeasurement);
        assert_eq!(d.stored().period_ticks, 960);
    }

    #[test]
    fn set_baudrate_takes_effect_at_the_reset_and_survives_a_power_cycle() {
        let mut d = configured();
        assert_eq!(d.line_baud(), 115_200);
        assert_eq!(
            ask(&mut d, mid::SET_BAUDRATE, &[0x80]),
            [0xFA, 0xFF, 0x19, 0x00, 0xE8]
        );
        assert_eq!(data_of(&ask(&mut d, mid::SET_BAUDRATE, &[]), 0x19), [0x80]);
        assert_eq!(d.line_baud(), 115_200, "not before the reset");
        assert_eq!(
            ask(&mut d, mid::SET_BAUDRATE, &[0x0A]),
            [0xFA, 0xFF, 0x42, 0x01, 0x20, 0x9E]
        );
        ask(&mut d, mid::RESET, &[]);
        d.tick(BOOT_NS);
        assert_eq!(d.line_baud(), 921_600);
        d.power_on();
        assert_eq!(d.line_baud(), 921_600);
        for (code, baud) in [(0x0B, 4_800), (0x09, 9_600), (0x00, 460_800)] {
            assert_eq!(baud_of(code), Some(baud));
        }
    }

    #[test]
    fn restore_factory_defaults_keeps_the_line_until_the_reset() {
        let mut d = configured();
        ask(&mut d, mid::SET_BAUDRATE, &[0x00]);
        ask(&mut d, mid::SET_PERIOD, &[0x03, 0xC0]);
        ask(&mut d, mid::RESET, &[]);
        d.tick(BOOT_NS);
        ask(&mut d, mid::WAKE_UP_ACK, &[]);
        assert_eq!(d.line_baud(), 460_800);
        assert_eq!(
            ask(&mut d, mid::RESTORE_FACTORY_DEF, &[]),
            [0xFA, 0xFF, 0x0F, 0x00, 0xF2]
        );
        assert_eq!(d.stored(), Stored::default());
        assert_eq!(d.line_baud(), 460_800);
    }
}
