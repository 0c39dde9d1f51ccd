//! gaze-emu: the devices on pseudo-terminals. An emulated Xsens MTx (`xsens`, with its own reading of the
//! manual) and an emulated Faulhaber MCDC 3003 bus (`faulhaber`, with its own reading too), each on a pty
//! with a stable link (`pty`).
//! The live simulator (gaze-sim) runs both behind the plant; the driver tests, the benches and the soak run
//! them in process or as the binaries gaze-emu-xsens and gaze-emu-faulhaber.

pub mod faulhaber;
pub mod pty;
pub mod xsens;
