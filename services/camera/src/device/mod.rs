//! The V4L2 calls the capture path makes, behind one narrow trait: `V4l2`, implemented by the kernel
//! (`kernel::KernelDevice`: the real ioctls) and, in the tests, by a scripted driver (`fake`) that behaves as
//! real drivers do. One method per call, plain values in and out; an error is the call's errno
//! (`io::Error::raw_os_error`), and what it means for the capture is decided by the caller (`crate::errno`).

pub mod kernel;

#[cfg(test)]
pub mod fake;

use crate::negotiate::Interval;
use std::io;
use std::path::Path;
use std::time::Duration;

/// `VIDIOC_QUERYCAP`: who the device is and what this node does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caps {
    /// The kernel driver (`uvcvideo`, `pwc`, `gspca_…`).
    pub driver: String,
    pub card: String,
    /// Where it is plugged in (`usb-0000:00:14.0-1`): the same camera in the same port, whatever its
    /// `/dev/videoN`.
    pub bus_info: String,
    /// What this node does (`device_caps`, else `capabilities`): the `cap` bits.
    pub caps: u32,
}

/// `v4l2_capability` bits used here (linux/videodev2.h).
pub mod cap {
    pub const VIDEO_CAPTURE: u32 = 0x0000_0001;
    pub const META_CAPTURE: u32 = 0x0080_0000;
    pub const STREAMING: u32 = 0x0400_0000;
}

/// A single-planar pixel format (`v4l2_pix_format`), asked for or granted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixFormat {
    pub fourcc: [u8; 4],
    pub width: u32,
    pub height: u32,
    /// Bytes per row (of the Y plane for planar formats): more than the pixels need if rows are padded.
    pub bytesperline: u32,
    /// Bytes of a whole frame (the most, for compressed formats).
    pub sizeimage: u32,
}

/// One answer of `VIDIOC_ENUM_FRAMESIZES`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameSize {
    Discrete {
        width: u32,
        height: u32,
    },
    /// Any size on this grid (continuous sizes have steps of 1).
    Stepwise {
        min_width: u32,
        max_width: u32,
        step_width: u32,
        min_height: u32,
        max_height: u32,
        step_height: u32,
    },
}

/// One answer of `VIDIOC_ENUM_FRAMEINTERVALS`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameInterval {
    Discrete(Interval),
    /// Any interval from `min` (the fastest rate) to `max`.
    Stepwise {
        min: Interval,
        max: Interval,
    },
}

/// A buffer `VIDIOC_DQBUF` handed back, filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dequeued {
    pub index: u32,
    pub bytesused: u32,
    /// `v4l2_buffer.flags` (`crate::buffer::flags`).
    pub flags: u32,
    /// The driver's frame counter.
    pub sequence: u32,
    pub sec: i64,
    pub usec: i64,
}

/// A V4L2 video capture node: opened by path, then one call per method. The caller keeps the buffer
/// protocol (`crate::stream`); an implementation only makes the calls.
pub trait V4l2 {
    /// Opens the node (non-blocking), closing what was open.
    fn open(&mut self, path: &Path) -> io::Result<()>;
    /// Stops streaming, unmaps the buffers and closes the node (a no-op if nothing is open).
    fn close(&mut self);
    fn query_cap(&mut self) -> io::Result<Caps>;
    /// The `index`-th pixel format of video capture; EINVAL past the last.
    fn enum_format(&mut self, index: u32) -> io::Result<[u8; 4]>;
    /// EINVAL past the last; some drivers refuse even the first (ENOTTY or EINVAL).
    fn enum_frame_size(&mut self, fourcc: [u8; 4], index: u32) -> io::Result<FrameSize>;
    fn enum_frame_interval(
        &mut self,
        fourcc: [u8; 4],
        width: u32,
        height: u32,
        index: u32,
    ) -> io::Result<FrameInterval>;
    /// `VIDIOC_S_FMT`: asks for `want`, returns what the driver granted.
    fn set_format(&mut self, want: &PixFormat) -> io::Result<PixFormat>;
    /// `VIDIOC_S_PARM`: asks for a frame interval, returns the granted one.
    fn set_interval(&mut self, want: Interval) -> io::Result<Interval>;
    fn set_control(&mut self, id: u32, value: i32) -> io::Result<()>;
    fn get_control(&mut self, id: u32) -> io::Result<i32>;
    /// `VIDIOC_REQBUFS` for memory-mapped buffers: returns how many the driver allocated.
    fn request_buffers(&mut self, count: u32) -> io::Result<u32>;
    /// `VIDIOC_QUERYBUF` and `mmap` of buffer `index`.
    fn map_buffer(&mut self, index: u32) -> io::Result<()>;
    /// The mapped bytes of buffer `index` (empty if it is not mapped).
    fn buffer(&self, index: u32) -> &[u8];
    /// `VIDIOC_QBUF`.
    fn queue(&mut self, index: u32) -> io::Result<()>;
    /// `VIDIOC_DQBUF` on the non-blocking node: EAGAIN if no buffer is filled yet.
    fn dequeue(&mut self) -> io::Result<Dequeued>;
    fn stream_on(&mut self) -> io::Result<()>;
    fn stream_off(&mut self) -> io::Result<()>;
    /// Waits up to `timeout` for the node to be readable: true if it is, or if it reports an error or a
    /// hang-up (the next `dequeue` says which); false on a timeout.
    fn poll(&mut self, timeout: Duration) -> io::Result<bool>;
    /// A kernel module's parameter as `/sys/module/MODULE/parameters/NAME` reads; None if it has none.
    fn module_param(&self, module: &str, name: &str) -> Option<String>;
}
