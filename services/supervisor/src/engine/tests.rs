//! The engine driven by hand on a fake clock: no process is spawned, no time is read.

mod lifecycle;
mod requests;
mod rig;
mod safe_state;
mod shutdown;
mod swap;
mod telemetry;
