//! The real camera as a frame source: a V4L2 capture device opened for one eye (`setup`) and streamed
//! through our memory-mapped buffer ring (`stream`). Each filled buffer is sliced to `bytesused` and stamped
//! at the middle of the exposure, by the buffer's timestamp flags, the driver and the granted exposure.
//! Generic over the device: the kernel's (`device::kernel`) or a scripted driver in the tests.

use crate::buffer::{SoeStamp, exposure_mid_ns, payload};
use crate::config::CameraConfig;
use crate::device::{Caps, V4l2};
use crate::exposure::Exposure;
use crate::setup::{self, OpenError};
use crate::source::{Captured, FrameSource, Next, SourceError, StreamFormat};
use crate::stream::{self, MmapStream};
use std::time::Duration;

pub struct Camera<'d, D: V4l2> {
    dev: &'d mut D,
    caps: Caps,
    format: StreamFormat,
    exposure: Exposure,
    soe: SoeStamp,
    stream: MmapStream,
}

impl<'d, D: V4l2> Camera<'d, D> {
    /// Opens the configured device and starts streaming; `bus_info`: this eye's camera, if known (another
    /// device at the path is refused).
    pub fn open(
        dev: &'d mut D,
        cfg: &CameraConfig,
        bus_info: Option<&str>,
    ) -> Result<Self, OpenError> {
        match setup::open(dev, cfg, bus_info) {
            Ok(s) => Ok(Self {
                soe: SoeStamp::of_driver(
                    &s.caps.driver,
                    dev.module_param("uvcvideo", "hwtimestamps").as_deref(),
                ),
                dev,
                caps: s.caps,
                format: s.format,
                exposure: s.exposure,
                stream: s.stream,
            }),
            Err(e) => {
                dev.close();
                Err(e)
            }
        }
    }

    pub fn caps(&self) -> &Caps {
        &self.caps
    }

    pub fn exposure(&self) -> Exposure {
        self.exposure
    }

    pub fn soe_stamp(&self) -> SoeStamp {
        self.soe
    }
}

impl<D: V4l2> Drop for Camera<'_, D> {
    fn drop(&mut self) {
        self.dev.close();
    }
}

impl<D: V4l2> FrameSource for Camera<'_, D> {
    fn format(&self) -> StreamFormat {
        self.format
    }

    fn next_frame(&mut self, wait: Duration) -> Result<Next<'_>, SourceError> {
        match self.stream.next(self.dev, wait) {
            Ok(stream::Next::Frame { buf, skipped }) => {
                let need = self.format.raw_frame_bytes();
                let data = payload(self.dev.buffer(buf.index), buf.bytesused, buf.flags, need)?;
                let t_ns =
                    exposure_mid_ns(buf.sec, buf.usec, buf.flags, self.soe, self.exposure.ns)?;
                Ok(Next::Frame(Captured {
                    t_ns,
                    sequence: buf.sequence,
                    skipped,
                    data,
                }))
            }
            Ok(stream::Next::Idle) => Ok(Next::Idle),
            Ok(stream::Next::Restarted(e)) => Ok(Next::Restarted(e)),
            Err(stream::Lost { what, source }) => Err(SourceError::Lost {
                what: what.into(),
                source,
            }),
        }
    }
}
