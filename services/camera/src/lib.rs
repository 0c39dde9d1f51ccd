//! gaze-camera: V4L2 capture published zero-copy on `camera/left` / `camera/right`.
//!
//! The capture path is written against one narrow trait of V4L2 calls (`device::V4l2`): the kernel's, and
//! in the tests a scripted driver that behaves as real ones do (slow first frames, signals, unplugs, queue
//! errors, padded rows, metadata nodes, …), so that opening, streaming, restarting and reopening are
//! tested without a camera. `FileSource` feeds the same publishing path from a file of frames; `service`
//! streams either into the frame service, counting and reopening.

pub mod buffer;
pub mod camera;
pub mod config;
pub mod device;
pub mod enumerate;
pub mod errno;
pub mod exposure;
pub mod huffman;
pub mod jpeg;
pub mod mjpg;
pub mod negotiate;
pub mod pixels;
pub mod publish;
pub mod service;
pub mod setup;
pub mod source;
pub mod stream;
