//! gaze-sim: the test bench. The plant (head, neck, eyes, target), sensor models, device emulators on
//! pseudo-terminals, the camera renderer, stub producers and the offline runner. Library code is pure where it
//! can be (models, renderer); the emulators and the live simulator do IO.

pub mod faulhaber_emu;
pub mod live;
pub mod metrics;
pub mod plant;
pub mod plots;
pub mod pty;
pub mod render;
pub mod runner;
pub mod stubs;
pub mod vision;
pub mod xsens_emu;
