//! What the emulated bus is built from: each drive's node number, the joint it moves, its encoder, where
//! its shaft and its counter stand at the start, its limit switch and index, and what it says it is.

use gaze_motor::config::{Home, MotorConfig};
use gaze_plant::servo::ServoParams;

/// What every emulated drive answers to `GTYP` (emulator: the answer's form is not in our sources).
pub const DRIVE_TYPE: &str = "MCDC3003S";
/// What every emulated drive answers to `VER` (emulator: the answer's form is not in our sources).
pub const FIRMWARE: &str = "gaze-emu MCDC 3003 1.0";

/// One emulated drive's wiring.
#[derive(Debug, Clone, PartialEq)]
pub struct EmuNode {
    pub address: u8,
    /// Which joint of the head it moves (for `joint_positions`).
    pub joint: usize,
    pub counts_per_rad: f64,
    /// Shaft angle when the emulator starts, rad.
    pub initial_rad: f64,
    /// Shaft angle at which the counter reads 0 when the emulator starts, rad: where the shaft was when the
    /// drive was powered up (= `initial_rad` for a drive powered up just now).
    pub counter_zero_rad: f64,
    /// The `GTYP` answer.
    pub model: String,
    /// The `GSER` answer.
    pub serial: u32,
    /// The limit switch on digital input 1: closed at and below this shaft angle, rad (`None`: no switch).
    pub limit_switch_rad: Option<f64>,
    /// Shaft angle of one of the encoder's index pulses (they repeat once per motor revolution), rad.
    pub index_phase_rad: f64,
}

impl EmuNode {
    /// A drive just powered up at shaft angle 0, with no limit switch and an index pulse at 0.
    pub fn new(address: u8, joint: usize, counts_per_rad: f64) -> Self {
        Self {
            address,
            joint,
            counts_per_rad,
            initial_rad: 0.0,
            counter_zero_rad: 0.0,
            model: DRIVE_TYPE.into(),
            serial: 100_000 + u32::from(address),
            limit_switch_rad: None,
            index_phase_rad: 0.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct EmuConfig {
    /// The line's rate, and every drive's saved rate, bit/s.
    pub baud: u32,
    pub nodes: Vec<EmuNode>,
    /// Position loop bandwidth of every shaft, Hz.
    pub bandwidth_hz: f64,
    /// Answer mode every drive powers up in (its saved `ANSW`; emulator: the manual's default is not in
    /// our sources).
    pub answer_mode: u8,
}

impl EmuConfig {
    /// The drives a motor configuration expects, just powered up at rest at zero, each with the limit
    /// switch or index its `home` method looks for at `home_deg`.
    pub fn from_motor_config(cfg: &MotorConfig) -> Self {
        Self {
            baud: cfg.baud,
            nodes: cfg
                .nodes
                .iter()
                .map(|n| {
                    let mut node = EmuNode::new(n.address, n.joint, n.counts_per_rad);
                    let home_rad = n.home_deg.to_radians();
                    match n.home {
                        Home::Current => {}
                        Home::Limit => node.limit_switch_rad = Some(home_rad),
                        Home::Index => node.index_phase_rad = home_rad,
                    }
                    node
                })
                .collect(),
            bandwidth_hz: ServoParams::default().bandwidth_hz,
            answer_mode: 2,
        }
    }
}
