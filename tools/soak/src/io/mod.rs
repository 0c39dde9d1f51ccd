//! The soak's IO: the processes it starts (the supervisor with the set, the bus emulator), the watcher of
//! the bus, and the [`Rig`] that polls them, injects the faults and winds the run down.

mod child;
mod emulator;
mod rig;
mod set;
mod setup;
mod watcher;

pub use rig::Rig;
pub use setup::Setup;
