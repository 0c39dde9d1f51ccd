//! gaze-emu: the devices on pseudo-terminals. An emulated Xsens MTx (`xsens`) and an emulated Faulhaber
//! MCDC 3003 bus (`faulhaber`), each speaking its driver's own codec, on a pty with a stable link (`pty`).
//! The live simulator (gaze-sim) runs both behind the plant; the driver tests, the benches and the soak run
//! them in process or as the binaries gaze-emu-xsens and gaze-emu-faulhaber.

pub mod faulhaber;
pub mod pty;
pub mod xsens;
