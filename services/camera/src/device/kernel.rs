//! `V4l2` on a real device node: the ioctls through the v4l crate's raw wrapper (`v4l::v4l2::ioctl`) and
//! its kernel structs, `open`/`mmap`/`poll` through libc. Only the calls: what they mean is decided by the
//! callers (`crate::open`, `crate::stream`). NOT RUN AGAINST A DEVICE here (services/camera/README.md).

use super::{Caps, Dequeued, FrameInterval, FrameSize, PixFormat, V4l2};
use crate::negotiate::Interval;
use std::ffi::{CString, c_void};
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::ffi::OsStrExt;
use std::path::Path;
use std::time::Duration;
use v4l::v4l_sys::*;
use v4l::v4l2::{self, vidioc};

const CAPTURE: u32 = v4l2_buf_type_V4L2_BUF_TYPE_VIDEO_CAPTURE;
const MMAP: u32 = v4l2_memory_V4L2_MEMORY_MMAP;

/// One memory-mapped buffer, unmapped on drop.
struct Mapping {
    ptr: *mut u8,
    len: usize,
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: `ptr`/`len` are exactly what mmap returned, and nothing borrows the mapping any more (the
        // slices `buffer` hands out borrow the device, which is being changed to drop this).
        unsafe { libc::munmap(self.ptr.cast(), self.len) };
    }
}

/// The kernel's V4L2 device: the open node and its mapped buffers.
#[derive(Default)]
pub struct KernelDevice {
    // Field order: the mappings go before the node is closed.
    maps: Vec<Mapping>,
    fd: Option<OwnedFd>,
}

fn fourcc(v: u32) -> [u8; 4] {
    v.to_le_bytes()
}

fn fourcc_u32(f: [u8; 4]) -> u32 {
    u32::from_le_bytes(f)
}

fn text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

fn interval(f: v4l2_fract) -> Interval {
    Interval {
        numerator: f.numerator,
        denominator: f.denominator,
    }
}

/// A kernel struct of all zeros: every V4L2 argument struct is plain data for which zero is valid.
fn zeroed<T>() -> T {
    // SAFETY: only used for the C structs of linux/videodev2.h (integers, arrays, unions of those, and
    // pointers that are null when zero).
    unsafe { std::mem::zeroed() }
}

impl KernelDevice {
    fn ioctl<T>(&self, request: vidioc::_IOC_TYPE, arg: &mut T) -> io::Result<()> {
        let fd = self
            .fd
            .as_ref()
            .ok_or_else(|| io::Error::from_raw_os_error(libc::EBADF))?;
        // SAFETY: `arg` is the struct `request` is defined with (the v4l crate's `vidioc` pairs them), and
        // lives for the call.
        unsafe { v4l2::ioctl(fd.as_raw_fd(), request, (arg as *mut T).cast::<c_void>()) }
    }

    fn buffer_desc(index: u32) -> v4l2_buffer {
        v4l2_buffer {
            index,
            type_: CAPTURE,
            memory: MMAP,
            ..zeroed()
        }
    }
}

impl V4l2 for KernelDevice {
    fn module_param(&self, module: &str, name: &str) -> Option<String> {
        std::fs::read_to_string(format!("/sys/module/{module}/parameters/{name}")).ok()
    }

    fn open(&mut self, path: &Path) -> io::Result<()> {
        self.close();
        let c_path = CString::new(path.as_os_str().as_bytes())
            .map_err(|_| io::Error::from_raw_os_error(libc::EINVAL))?;
        // SAFETY: a NUL-terminated path; the returned descriptor is owned below.
        let fd = unsafe {
            libc::open(
                c_path.as_ptr(),
                libc::O_RDWR | libc::O_NONBLOCK | libc::O_CLOEXEC,
            )
        };
        if fd < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: `fd` was just opened and is owned by nothing else.
        self.fd = Some(unsafe { OwnedFd::from_raw_fd(fd) });
        Ok(())
    }

    fn close(&mut self) {
        // Closing the node stops the stream and frees the buffers; the mappings must go first.
        self.maps.clear();
        self.fd = None;
    }

    fn query_cap(&mut self) -> io::Result<Caps> {
        let mut c: v4l2_capability = zeroed();
        self.ioctl(vidioc::VIDIOC_QUERYCAP, &mut c)?;
        Ok(Caps {
            driver: text(&c.driver),
            card: text(&c.card),
            bus_info: text(&c.bus_info),
            caps: if c.capabilities & V4L2_CAP_DEVICE_CAPS != 0 {
                c.device_caps
            } else {
                c.capabilities
            },
        })
    }

    fn enum_format(&mut self, index: u32) -> io::Result<[u8; 4]> {
        let mut d = v4l2_fmtdesc {
            index,
            type_: CAPTURE,
            ..zeroed()
        };
        self.ioctl(vidioc::VIDIOC_ENUM_FMT, &mut d)?;
        Ok(fourcc(d.pixelformat))
    }

    fn enum_frame_size(&mut self, f: [u8; 4], index: u32) -> io::Result<FrameSize> {
        let mut e = v4l2_frmsizeenum {
            index,
            pixel_format: fourcc_u32(f),
            ..zeroed()
        };
        self.ioctl(vidioc::VIDIOC_ENUM_FRAMESIZES, &mut e)?;
        // SAFETY: `type_` says which member of the union the driver filled.
        Ok(unsafe {
            if e.type_ == v4l2_frmsizetypes_V4L2_FRMSIZE_TYPE_DISCRETE {
                let d = e.__bindgen_anon_1.discrete;
                FrameSize::Discrete {
                    width: d.width,
                    height: d.height,
                }
            } else {
                let s = e.__bindgen_anon_1.stepwise;
                FrameSize::Stepwise {
                    min_width: s.min_width,
                    max_width: s.max_width,
                    step_width: s.step_width,
                    min_height: s.min_height,
                    max_height: s.max_height,
                    step_height: s.step_height,
                }
            }
        })
    }

    fn enum_frame_interval(
        &mut self,
        f: [u8; 4],
        width: u32,
        height: u32,
        index: u32,
    ) -> io::Result<FrameInterval> {
        let mut e = v4l2_frmivalenum {
            index,
            pixel_format: fourcc_u32(f),
            width,
            height,
            ..zeroed()
        };
        self.ioctl(vidioc::VIDIOC_ENUM_FRAMEINTERVALS, &mut e)?;
        // SAFETY: `type_` says which member of the union the driver filled.
        Ok(unsafe {
            if e.type_ == v4l2_frmivaltypes_V4L2_FRMIVAL_TYPE_DISCRETE {
                FrameInterval::Discrete(interval(e.__bindgen_anon_1.discrete))
            } else {
                let s = e.__bindgen_anon_1.stepwise;
                FrameInterval::Stepwise {
                    min: interval(s.min),
                    max: interval(s.max),
                }
            }
        })
    }

    fn set_format(&mut self, want: &PixFormat) -> io::Result<PixFormat> {
        // A fresh request: the driver computes bytesperline and sizeimage for this mode (zero asks it to).
        let mut f = v4l2_format {
            type_: CAPTURE,
            ..zeroed()
        };
        f.fmt.pix = v4l2_pix_format {
            width: want.width,
            height: want.height,
            pixelformat: fourcc_u32(want.fourcc),
            field: v4l2_field_V4L2_FIELD_ANY,
            bytesperline: want.bytesperline,
            sizeimage: want.sizeimage,
            ..zeroed()
        };
        self.ioctl(vidioc::VIDIOC_S_FMT, &mut f)?;
        // SAFETY: a VIDEO_CAPTURE format is the `pix` member.
        let p = unsafe { f.fmt.pix };
        Ok(PixFormat {
            fourcc: fourcc(p.pixelformat),
            width: p.width,
            height: p.height,
            bytesperline: p.bytesperline,
            sizeimage: p.sizeimage,
        })
    }

    fn set_interval(&mut self, want: Interval) -> io::Result<Interval> {
        let mut p = v4l2_streamparm {
            type_: CAPTURE,
            ..zeroed()
        };
        p.parm.capture = v4l2_captureparm {
            timeperframe: v4l2_fract {
                numerator: want.numerator,
                denominator: want.denominator,
            },
            ..zeroed()
        };
        self.ioctl(vidioc::VIDIOC_S_PARM, &mut p)?;
        // SAFETY: a VIDEO_CAPTURE stream's parameters are the `capture` member.
        Ok(interval(unsafe { p.parm.capture.timeperframe }))
    }

    fn set_control(&mut self, id: u32, value: i32) -> io::Result<()> {
        self.ioctl(vidioc::VIDIOC_S_CTRL, &mut v4l2_control { id, value })
    }

    fn get_control(&mut self, id: u32) -> io::Result<i32> {
        let mut c = v4l2_control { id, value: 0 };
        self.ioctl(vidioc::VIDIOC_G_CTRL, &mut c)?;
        Ok(c.value)
    }

    fn request_buffers(&mut self, count: u32) -> io::Result<u32> {
        // The driver cannot free buffers that are still mapped.
        self.maps.clear();
        let mut r = v4l2_requestbuffers {
            count,
            type_: CAPTURE,
            memory: MMAP,
            ..zeroed()
        };
        self.ioctl(vidioc::VIDIOC_REQBUFS, &mut r)?;
        Ok(r.count)
    }

    fn map_buffer(&mut self, index: u32) -> io::Result<()> {
        if index as usize != self.maps.len() {
            // Buffers are mapped in order, each once.
            return Err(io::Error::from_raw_os_error(libc::EINVAL));
        }
        let mut b = Self::buffer_desc(index);
        self.ioctl(vidioc::VIDIOC_QUERYBUF, &mut b)?;
        let fd = self.fd.as_ref().map_or(-1, |f| f.as_raw_fd());
        let len = b.length as usize;
        // SAFETY: maps the buffer at the offset QUERYBUF gave; the mapping is owned by `Mapping`.
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                fd,
                b.m.offset as libc::off_t,
            )
        };
        if ptr == libc::MAP_FAILED {
            return Err(io::Error::last_os_error());
        }
        self.maps.push(Mapping {
            ptr: ptr.cast(),
            len,
        });
        Ok(())
    }

    fn buffer(&self, index: u32) -> &[u8] {
        match self.maps.get(index as usize) {
            // SAFETY: a live mapping of `len` bytes. The driver writes a buffer only while it is queued; the
            // capture reads one only between its DQBUF and its next QBUF (`crate::stream`).
            Some(m) => unsafe { std::slice::from_raw_parts(m.ptr, m.len) },
            None => &[],
        }
    }

    fn queue(&mut self, index: u32) -> io::Result<()> {
        self.ioctl(vidioc::VIDIOC_QBUF, &mut Self::buffer_desc(index))
    }

    fn dequeue(&mut self) -> io::Result<Dequeued> {
        let mut b = Self::buffer_desc(0);
        self.ioctl(vidioc::VIDIOC_DQBUF, &mut b)?;
        Ok(Dequeued {
            index: b.index,
            bytesused: b.bytesused,
            flags: b.flags,
            sequence: b.sequence,
            sec: b.timestamp.tv_sec,
            usec: b.timestamp.tv_usec,
        })
    }

    fn stream_on(&mut self) -> io::Result<()> {
        let mut t = CAPTURE as libc::c_int;
        self.ioctl(vidioc::VIDIOC_STREAMON, &mut t)
    }

    fn stream_off(&mut self) -> io::Result<()> {
        let mut t = CAPTURE as libc::c_int;
        self.ioctl(vidioc::VIDIOC_STREAMOFF, &mut t)
    }

    fn poll(&mut self, timeout: Duration) -> io::Result<bool> {
        let fd = self
            .fd
            .as_ref()
            .ok_or_else(|| io::Error::from_raw_os_error(libc::EBADF))?;
        let mut p = libc::pollfd {
            fd: fd.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // Rounded up: a wait shorter than a millisecond must not become a busy poll.
        let ms = timeout.as_nanos().div_ceil(1_000_000).min(i32::MAX as u128) as libc::c_int;
        // SAFETY: one valid pollfd.
        match unsafe { libc::poll(&mut p, 1, ms) } {
            n if n < 0 => Err(io::Error::last_os_error()),
            0 => Ok(false),
            _ => Ok(true),
        }
    }
}
