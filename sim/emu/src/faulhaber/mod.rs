//! An emulated Faulhaber MCDC 3003 bus on a pseudo-terminal: N drives with node numbers on one line.
//!
//! - `protocol`: the emulator's own reading of the ASCII syntax (commands in, answers out), written from
//!   the manual as docs/protocols.md states it, not from gaze-motor's codec;
//! - `drive`: one drive (settings, counter, motion on `gaze_plant::servo::Servo`, notifications, faults);
//! - `wiring`: what the bus is built from (node numbers, encoders, switches, what each drive says it is);
//! - `bus`: the drives on one line without IO (`DriveBus`: bytes in, bytes out, `advance(dt)`);
//! - `fault_lines`: faults typed as text, for the binaries' stdin and gaze-sim's fault pipe;
//! - `line`: the bus on a pty in a thread, paced at the baud rate, with faults on demand (`FaulhaberBus`),
//!   exposing the true shaft angles (`joint_positions`) for a simulator.
//!
//! Which commands it knows, what it answers and where that comes from: docs/protocols.md, Faulhaber,
//! conformance.

mod bus;
mod drive;
pub mod fault_lines;
mod line;
mod protocol;
mod wiring;

pub use bus::{DriveBus, EmuStats, Fault};
pub use drive::{
    COUNTS_PER_MOTOR_REV, DriveMode, DriveSnapshot, GST_ENABLED, cst, home_input, ost,
};
pub use line::{EmuError, FaulhaberBus, PositionObserver};
pub use wiring::{DRIVE_TYPE, EmuConfig, EmuNode, FIRMWARE};

#[cfg(test)]
mod tests;
