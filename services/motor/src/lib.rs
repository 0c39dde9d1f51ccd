//! gaze-motor: the Faulhaber MCDC 3003 bus. Pure parts: the ASCII protocol (`codec`), the configuration and
//! its bus budget (`config`, `budget`), the per-cycle bus plan with its safety rules (`plan`), the status
//! reads and what they mean (`watch`), where a joint stood when a reset took its counter (`history`), the
//! command checks (`command`), rate-limited logging (`log_limit`), and the one-shot that leaves the drives
//! in a safe state (`safe_state`). `driver` is the IO on the serial line (identification, set-up and
//! referencing, cycles);
//! `service` the rules between commands and cycles (hold, neck on eye cycles, stale and late writes); the
//! binary wires the two to the iceoryx2 services. The emulator in gaze-emu has its own reading of the
//! protocol, so a test against it can show this codec wrong.

pub mod budget;
pub mod codec;
pub mod command;
pub mod config;
pub mod driver;
pub mod history;
pub mod log_limit;
pub mod plan;
pub mod safe_state;
pub mod service;
pub mod watch;
