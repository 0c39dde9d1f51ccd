//! One emulated MCDC 3003: its settings (in RAM, and the copy `SAVE` keeps for the next power-up), its
//! position counter, its motion on the plant's servo (position, velocity, homing), its notifications and
//! its faults.
//!
//! The counter is an incremental encoder's: it reads 0 where the shaft was at power-up (or where the node's
//! wiring says it was, for a drive already running when the emulator starts), not the shaft's absolute
//! angle, which only the plant knows. `HO` and the homing sequence move its zero.

use super::protocol::{Answer, Op, Refusal, Request};
use super::wiring::{EmuNode, FIRMWARE};
use gaze_plant::servo::{Servo, ServoParams};

/// Encoder counts per motor revolution (IE-512: 512 lines × 4): how `SP` (rpm) and `AC` (rev/s²) at the
/// motor become rad/s and rad/s² at the output for a given counts-per-radian, and how far apart the
/// encoder's index pulses are.
pub const COUNTS_PER_MOTOR_REV: f64 = 2048.0;

/// `OST` bits. Position attained and current limiting are in our sources (Ostantric, the MotionControl
/// builder); homing and overtemperature are the emulator's choice (docs/protocols.md, conformance).
pub mod ost {
    pub const HOMING: i64 = 1 << 0;
    pub const CURRENT_LIMIT: i64 = 1 << 4;
    pub const OVERTEMPERATURE: i64 = 1 << 7;
    pub const POSITION_ATTAINED: i64 = 1 << 16;
}

/// `CST` bits. Confirmations ("ack enabled"), power stage and position limits are the MotionControl
/// builder's; asynchronous responses are the emulator's choice.
pub mod cst {
    pub const ASYNC: i64 = 1 << 1;
    pub const CONFIRM: i64 = 1 << 2;
    pub const POWER: i64 = 1 << 10;
    pub const LIMITS: i64 = 1 << 13;
}

/// `HL` mask bits: the inputs that end the homing sequence (emulator: the reference gives `HL` only as
/// "homing limit mask"). Digital input 1 carries the limit switch.
pub mod home_input {
    pub const LIMIT_SWITCH: i64 = 1 << 0;
    pub const INDEX: i64 = 1 << 7;
}

/// `GST` bit (this emulator's reading of "drive status"): the power stage is enabled.
pub const GST_ENABLED: i64 = 1;

/// The rates `BAUD` takes (protocols reference, interface).
pub const BAUD_RATES: [i64; 9] = [600, 1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200];

/// "Position attained" and a notification of the target need the counter this close to the target, counts,
/// and the shaft this slow, counts/s (emulator: the position loop overshoots a little, and a drive reports
/// the target reached once it has settled there).
const CORRIDOR: i64 = 10;
const SETTLED_COUNTS_S: f64 = 100.0;

/// The homing sequence runs towards negative counts at this fraction of `SP` (emulator: the reference has
/// no homing speed).
const HOMING_SPEED_FRACTION: f64 = 1.0 / 8.0;

/// What the drive keeps in RAM and, after `SAVE`, over a power cycle.
#[derive(Debug, Clone, PartialEq)]
struct Settings {
    address: u8,
    baud: u32,
    answer: u8,
    speed_rpm: u32,
    accel: u32,
    decel: u32,
    limit_pos: i64,
    limit_neg: i64,
    limits_on: bool,
    home_mask: i64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DriveMode {
    Position,
    /// Velocity mode at this speed, rpm.
    Velocity(i32),
    /// The homing sequence is looking for its input.
    Homing,
}

/// A notification armed by `NP`/`NV`: fires when the value reaches `at` coming from the side it was on.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Crossing {
    at: i64,
    side: i64,
}

impl Crossing {
    fn new(at: i64, now: i64) -> Self {
        Self {
            at,
            side: (now - at).signum(),
        }
    }

    fn reached(&self, now: i64) -> bool {
        (now - self.at) * self.side <= 0
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum PositionNotify {
    /// `NP`: the loaded target is reached.
    Target,
    /// `NP<n>`: position n is reached.
    At(Crossing),
}

/// What a test or a simulator can see of one drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveSnapshot {
    pub address: u8,
    pub joint: usize,
    pub enabled: bool,
    pub mode: DriveMode,
    pub answer_mode: u8,
    pub baud: u32,
    pub limits_on: bool,
    /// The target loaded by `LA`/`LR`, counts.
    pub loaded: i64,
    /// The target of the running move (set by `M`), counts.
    pub moving_to: i64,
    /// The counter, counts.
    pub position: i64,
    /// True shaft angle, rad.
    pub angle: f64,
    /// `LA`/`LR` commands received.
    pub loads: u64,
    /// `M` commands executed.
    pub starts: u64,
    /// Homing sequences started.
    pub homings: u64,
    pub power_cycles: u64,
    pub eeprom_writes: u64,
    pub overtemperature: bool,
    pub current_limit: bool,
    pub silent: bool,
}

#[derive(Debug, Clone)]
pub struct Drive {
    wiring: EmuNode,
    ram: Settings,
    saved: Settings,
    servo: Servo,
    /// Counter = shaft counts + offset.
    offset: i64,
    enabled: bool,
    mode: DriveMode,
    loaded: i64,
    notify_position: Option<PositionNotify>,
    notify_speed: Option<Crossing>,
    /// The homing input has fired; `p` goes out once the drive has stopped there.
    homed_settling: bool,
    loads: u64,
    starts: u64,
    homings: u64,
    power_cycles: u64,
    eeprom_writes: u64,
    overtemperature: bool,
    current_limit: bool,
    /// Stops answering (it still executes, as a drive with a broken TX line would).
    pub silent: bool,
    /// The next target addressed to it is lost on its way in (a byte garbled on the line).
    pub lose_target: bool,
}

impl Drive {
    /// A drive just powered up with these settings in its EEPROM.
    pub fn new(wiring: EmuNode, bandwidth_hz: f64, baud: u32, answer: u8) -> Self {
        let saved = Settings {
            address: wiring.address,
            baud,
            answer,
            speed_rpm: 5000,
            accel: 500,
            decel: 500,
            limit_pos: i32::MAX.into(),
            limit_neg: (-i32::MAX).into(),
            limits_on: false,
            home_mask: 0,
        };
        let params = profile(
            wiring.counts_per_rad,
            bandwidth_hz,
            saved.speed_rpm,
            saved.accel,
        );
        let servo = Servo::new(params, wiring.initial_rad);
        let offset = -(wiring.counter_zero_rad * wiring.counts_per_rad).round() as i64;
        let mut d = Self {
            wiring,
            ram: saved.clone(),
            saved,
            servo,
            offset,
            enabled: false,
            mode: DriveMode::Position,
            loaded: 0,
            notify_position: None,
            notify_speed: None,
            homed_settling: false,
            loads: 0,
            starts: 0,
            homings: 0,
            power_cycles: 0,
            eeprom_writes: 0,
            overtemperature: false,
            current_limit: false,
            silent: false,
            lose_target: false,
        };
        d.loaded = d.position();
        d
    }

    pub fn address(&self) -> u8 {
        self.ram.address
    }

    pub fn baud(&self) -> u32 {
        self.ram.baud
    }

    pub fn answer_mode(&self) -> u8 {
        self.ram.answer
    }

    pub fn joint(&self) -> usize {
        self.wiring.joint
    }

    /// True shaft angle, rad.
    pub fn angle(&self) -> f64 {
        self.servo.position()
    }

    fn position(&self) -> i64 {
        self.servo.encoder_counts() + self.offset
    }

    fn cpr(&self) -> f64 {
        self.wiring.counts_per_rad
    }

    /// Shaft angle of a counter value, rad.
    fn rad(&self, counts: i64) -> f64 {
        (counts - self.offset) as f64 / self.cpr()
    }

    fn speed_rpm(&self) -> i64 {
        (self.servo.velocity() * self.cpr() / COUNTS_PER_MOTOR_REV * 60.0).round() as i64
    }

    fn attained(&self) -> bool {
        (self.position() - self.loaded).abs() <= CORRIDOR
            && self.servo.velocity().abs() * self.cpr() < SETTLED_COUNTS_S
    }

    pub fn ost(&self) -> i64 {
        let mut s = 0;
        if self.mode == DriveMode::Homing || self.homed_settling {
            s |= ost::HOMING;
        }
        if self.current_limit {
            s |= ost::CURRENT_LIMIT;
        }
        if self.overtemperature {
            s |= ost::OVERTEMPERATURE;
        }
        if self.attained() {
            s |= ost::POSITION_ATTAINED;
        }
        s
    }

    pub fn cst(&self) -> i64 {
        let mut s = 0;
        if self.ram.answer >= 1 {
            s |= cst::ASYNC;
        }
        if self.ram.answer == 2 {
            s |= cst::CONFIRM;
        }
        if self.enabled {
            s |= cst::POWER;
        }
        if self.ram.limits_on {
            s |= cst::LIMITS;
        }
        s
    }

    fn limited(&self, c: i64) -> i64 {
        if self.ram.limits_on {
            c.clamp(self.ram.limit_neg, self.ram.limit_pos)
        } else {
            c
        }
    }

    /// Executes one command; what the drive sends back, if anything. Queries (and `SAVE`) answer in every
    /// answer mode; any other command is confirmed, `OK` or its refusal, only in `ANSW2`, judged after the
    /// command took effect (so `ANSW2` is confirmed and `ANSW0` is not).
    pub fn execute(&mut self, r: &Request) -> Option<Answer> {
        let result = self.apply(r);
        let confirm = self.ram.answer == 2;
        match result {
            Ok(Some(a)) => Some(a),
            Ok(None) => confirm.then_some(Answer::Ok),
            Err(refusal) => confirm.then_some(Answer::Refusal(refusal)),
        }
    }

    /// The command's effect: its value (queries), nothing (done) or a refusal.
    fn apply(&mut self, r: &Request) -> Result<Option<Answer>, Refusal> {
        use Refusal::InvalidParameter as Bad;
        let arg = r.arg.unwrap_or(0);
        let in_i32 = |v: i64| i32::try_from(v).map(i64::from).map_err(|_| Bad);
        let in_range = |lo: i64, hi: i64| (lo..=hi).contains(&arg).then_some(arg).ok_or(Bad);
        let value = |v: i64| Ok(Some(Answer::Value(v)));
        match r.op {
            Op::Pos => return value(self.position()),
            Op::Tpos => return value(self.loaded),
            Op::Gn => return value(self.speed_rpm()),
            Op::Gv => {
                return value(match self.mode {
                    DriveMode::Velocity(rpm) => rpm.into(),
                    _ => 0,
                });
            }
            Op::Ost => return value(self.ost()),
            Op::Cst => return value(self.cst()),
            Op::Gst => return value(if self.enabled { GST_ENABLED } else { 0 }),
            Op::Ver => return Ok(Some(Answer::Text(FIRMWARE.into()))),
            Op::Gtyp => return Ok(Some(Answer::Text(self.wiring.model.clone()))),
            Op::Gser => return value(self.wiring.serial.into()),
            Op::Gsp => return value(self.ram.speed_rpm.into()),
            Op::Gac => return value(self.ram.accel.into()),
            Op::Gdec => return value(self.ram.decel.into()),
            Op::Gpl => return value(self.ram.limit_pos),
            Op::Gnl => return value(self.ram.limit_neg),
            Op::GNodeAdr => return value(self.ram.address.into()),
            Op::Save | Op::EepSav => {
                self.saved = self.ram.clone();
                self.eeprom_writes += 1;
                return Ok(Some(Answer::EepromDone));
            }
            Op::En => {
                if self.overtemperature {
                    return Err(Refusal::Overtemperature);
                }
                self.enabled = true;
                self.hold_here();
            }
            Op::Di => {
                self.enabled = false;
                self.mode = DriveMode::Position;
                self.homed_settling = false;
            }
            Op::La => {
                self.loaded = self.limited(in_i32(arg)?);
                self.loads += 1;
            }
            Op::Lr => {
                self.loaded = self.limited(self.loaded + in_i32(arg)?);
                self.loads += 1;
            }
            Op::M => {
                self.may_move()?;
                self.mode = DriveMode::Position;
                self.servo.set_target(self.rad(self.loaded));
                self.starts += 1;
            }
            Op::V => {
                let rpm = in_i32(arg)? as i32;
                self.may_move()?;
                self.hold_here();
                self.mode = DriveMode::Velocity(rpm);
            }
            Op::Ho => {
                // The shaft keeps its target; only the counter's frame moves.
                let shift = in_i32(arg)? - self.position();
                self.offset += shift;
                self.loaded += shift;
            }
            Op::Sp => {
                self.ram.speed_rpm = in_range(0, 30_000)? as u32;
                self.reprofile();
            }
            Op::Ac => {
                self.ram.accel = in_range(1, 30_000)? as u32;
                self.reprofile();
            }
            Op::Dec => {
                self.ram.decel = in_range(1, 30_000)? as u32;
                self.reprofile();
            }
            Op::Ll => match in_i32(arg)? {
                0 => return Err(Bad),
                c if c > 0 => self.ram.limit_pos = c,
                c => self.ram.limit_neg = c,
            },
            Op::Apl => self.ram.limits_on = in_range(0, 1)? == 1,
            Op::Answ => self.ram.answer = in_range(0, 2)? as u8,
            Op::NodeAdr => self.ram.address = in_range(0, 255)? as u8,
            Op::Baud => {
                if !BAUD_RATES.contains(&arg) {
                    return Err(Bad);
                }
                self.ram.baud = arg as u32;
            }
            Op::Np => {
                self.notify_position = Some(match r.arg {
                    None => PositionNotify::Target,
                    Some(n) => PositionNotify::At(Crossing::new(in_i32(n)?, self.position())),
                });
            }
            Op::NpOff => self.notify_position = None,
            Op::Nv => self.notify_speed = Some(Crossing::new(in_i32(arg)?, self.speed_rpm())),
            Op::NvOff => self.notify_speed = None,
            Op::Hl => self.ram.home_mask = in_range(0, 255)?,
            Op::GoHoSeq => {
                self.may_move()?;
                if self.ram.home_mask == 0 {
                    return Err(Refusal::NotAvailable);
                }
                self.hold_here();
                self.mode = DriveMode::Homing;
                self.homings += 1;
                if self.ram.home_mask & home_input::LIMIT_SWITCH != 0
                    && self.switch_closed(self.servo.position())
                {
                    self.homed_at(self.servo.position());
                }
            }
        }
        Ok(None)
    }

    /// A move may start: not overheated, enabled, and no homing sequence running.
    fn may_move(&self) -> Result<(), Refusal> {
        if self.overtemperature {
            Err(Refusal::Overtemperature)
        } else if !self.enabled || self.mode == DriveMode::Homing || self.homed_settling {
            Err(Refusal::NotAvailable)
        } else {
            Ok(())
        }
    }

    /// Target = where the shaft is (enable, velocity or homing start): no jump.
    fn hold_here(&mut self) {
        let here = self.servo.position();
        self.servo.set_target(here);
        self.loaded = self.position();
    }

    /// `SP`/`AC`/`DEC` changed: the profile generator starts again from the shaft's state at rest (the
    /// driver sets them while the drive is still, as the manual's setup sequences do).
    fn reprofile(&mut self) {
        let target = self.servo.target();
        let params = profile(
            self.cpr(),
            self.servo.params().bandwidth_hz,
            self.ram.speed_rpm,
            self.ram.accel.min(self.ram.decel),
        );
        self.servo = Servo::new(params, self.servo.position());
        self.servo.set_target(target);
    }

    /// The limit switch on input 1 is closed at and below its angle.
    fn switch_closed(&self, rad: f64) -> bool {
        self.wiring.limit_switch_rad.is_some_and(|s| rad <= s)
    }

    /// Where the homing input fired on the way from `from` down to `to`, if it did.
    fn homing_event(&self, from: f64, to: f64) -> Option<f64> {
        let mask = self.ram.home_mask;
        let switch = self
            .wiring
            .limit_switch_rad
            .filter(|s| mask & home_input::LIMIT_SWITCH != 0 && from > *s && to <= *s);
        let rev = COUNTS_PER_MOTOR_REV / self.cpr();
        let cell = |x: f64| ((x - self.wiring.index_phase_rad) / rev).floor();
        let index = (mask & home_input::INDEX != 0 && cell(to) < cell(from))
            .then(|| self.wiring.index_phase_rad + cell(from) * rev);
        // Moving down, the higher of the two comes first.
        match (switch, index) {
            (Some(s), Some(i)) => Some(s.max(i)),
            (s, i) => s.or(i),
        }
    }

    /// The homing input fired at shaft angle `at`: the counter reads 0 there, and the drive stops there.
    fn homed_at(&mut self, at: f64) {
        self.offset = -(at * self.cpr()).round() as i64;
        self.servo.set_target(at);
        self.loaded = 0;
        self.mode = DriveMode::Position;
        self.homed_settling = true;
    }

    /// Steps the shaft by `dt` s; the asynchronous responses that fall due (sent only in `ANSW1`/`ANSW2`;
    /// a notification that falls due in `ANSW0` is spent all the same).
    pub fn advance(&mut self, dt: f64) -> Vec<Answer> {
        if self.enabled {
            let per_rev = COUNTS_PER_MOTOR_REV / self.cpr();
            let drift_rpm = match self.mode {
                DriveMode::Velocity(rpm) => f64::from(rpm),
                DriveMode::Homing => -(f64::from(self.ram.speed_rpm) * HOMING_SPEED_FRACTION),
                DriveMode::Position => 0.0,
            };
            if drift_rpm != 0.0 {
                let t = self.servo.target() + drift_rpm / 60.0 * per_rev * dt;
                self.servo.set_target(t);
            }
            let from = self.servo.position();
            self.servo.advance(dt);
            if self.mode == DriveMode::Homing
                && let Some(at) = self.homing_event(from, self.servo.position())
            {
                self.homed_at(at);
            }
        }
        let mut due = Vec::new();
        if self.homed_settling && self.attained() {
            self.homed_settling = false;
            due.push(Answer::Notify(b'p'));
        }
        let moving_home = self.mode == DriveMode::Homing || self.homed_settling;
        let position_reached = match self.notify_position {
            Some(PositionNotify::Target) => self.attained() && !moving_home,
            Some(PositionNotify::At(c)) => c.reached(self.position()),
            None => false,
        };
        if position_reached {
            self.notify_position = None;
            due.push(Answer::Notify(b'p'));
        }
        if self
            .notify_speed
            .is_some_and(|c| c.reached(self.speed_rpm()))
        {
            self.notify_speed = None;
            due.push(Answer::Notify(b'v'));
        }
        if self.ram.answer == 0 {
            due.clear();
        }
        due
    }

    /// Power off and on: RAM settings back to the saved ones, the power stage off, the counter 0 where the
    /// shaft is, nothing armed, no move.
    pub fn power_cycle(&mut self) {
        self.ram = self.saved.clone();
        self.enabled = false;
        self.mode = DriveMode::Position;
        self.homed_settling = false;
        self.notify_position = None;
        self.notify_speed = None;
        self.current_limit = false;
        self.offset = -self.servo.encoder_counts();
        self.loaded = 0;
        let here = self.servo.position();
        self.servo.set_target(here);
        self.reprofile();
        self.power_cycles += 1;
    }

    /// Overheated: the drive disables itself and refuses to enable or move until it has cooled; it then
    /// stays disabled until `EN`.
    pub fn set_overtemperature(&mut self, hot: bool) {
        self.overtemperature = hot;
        if hot {
            self.enabled = false;
            self.mode = DriveMode::Position;
            self.homed_settling = false;
        }
    }

    /// Current limiting (emulator: reported in `OST`; the motion is not changed by it).
    pub fn set_current_limit(&mut self, on: bool) {
        self.current_limit = on;
    }

    pub fn snapshot(&self) -> DriveSnapshot {
        DriveSnapshot {
            address: self.ram.address,
            joint: self.wiring.joint,
            enabled: self.enabled,
            mode: self.mode,
            answer_mode: self.ram.answer,
            baud: self.ram.baud,
            limits_on: self.ram.limits_on,
            loaded: self.loaded,
            moving_to: (self.servo.target() * self.cpr()).round() as i64 + self.offset,
            position: self.position(),
            angle: self.servo.position(),
            loads: self.loads,
            starts: self.starts,
            homings: self.homings,
            power_cycles: self.power_cycles,
            eeprom_writes: self.eeprom_writes,
            overtemperature: self.overtemperature,
            current_limit: self.current_limit,
            silent: self.silent,
        }
    }
}

fn profile(counts_per_rad: f64, bandwidth_hz: f64, speed_rpm: u32, accel: u32) -> ServoParams {
    let per_rev = COUNTS_PER_MOTOR_REV / counts_per_rad;
    ServoParams {
        max_speed_rad_s: f64::from(speed_rpm) / 60.0 * per_rev,
        max_accel_rad_s2: f64::from(accel) * per_rev,
        bandwidth_hz,
        counts_per_rad,
    }
}
