//! gaze-camera: V4L2 capture published zero-copy on `camera/left` / `camera/right`.
//!
//! The pure parts (format negotiation, buffer slicing and time stamps, drop counting, MJPG decoding, the
//! frame header) are tested without a camera; `FileSource` feeds the same publishing path from a file of
//! frames, and `V4lSource` from a real device (not run here: there is no camera on these machines); `service`
//! streams either into the frame service, counting and reopening.

pub mod buffer;
pub mod config;
pub mod mjpg;
pub mod negotiate;
pub mod publish;
pub mod service;
pub mod source;
pub mod v4l_source;
