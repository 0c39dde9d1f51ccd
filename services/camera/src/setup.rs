//! Opening one eye's camera: the node is a video capture device, it is this eye's camera (bus_info), it
//! offers the configured size and rate in a format this service reads and grants it; exposure is set to
//! manual; buffers are mapped and the stream started. Each step says what failed.

use crate::config::CameraConfig;
use crate::device::{Caps, PixFormat, V4l2, cap};
use crate::enumerate;
use crate::errno::{again, refused};
use crate::exposure::{self, Exposure};
use crate::negotiate::{self, Granted, Request};
use crate::source::StreamFormat;
use crate::stream::MmapStream;
use std::io;

#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// This device cannot be this eye's camera as configured: another device, not a capture node, a format
    /// it does not serve, a call it refuses. Asking it again will not help.
    #[error("{0}")]
    Refused(String),
    /// It may work later: absent, busy, out of USB bandwidth, a failed transfer.
    #[error("{what}: {source}")]
    Failed { what: String, source: io::Error },
}

/// An opened, streaming camera.
#[derive(Debug)]
pub struct Setup {
    pub caps: Caps,
    pub format: StreamFormat,
    pub exposure: Exposure,
    pub stream: MmapStream,
}

/// An error of step `what`, refused or failed by its errno.
fn step(what: &'static str) -> impl FnOnce(io::Error) -> OpenError {
    move |source| {
        if refused(&source) {
            OpenError::Refused(format!("{what}: {source}"))
        } else {
            OpenError::Failed {
                what: what.into(),
                source,
            }
        }
    }
}

/// Checks that the node is a streaming video capture device and, if `bus_info` is known, this eye's.
fn identify(caps: &Caps, bus_info: Option<&str>) -> Result<(), OpenError> {
    let who = format!("{} ({}, {})", caps.card, caps.driver, caps.bus_info);
    if caps.caps & cap::VIDEO_CAPTURE == 0 {
        let what = if caps.caps & cap::META_CAPTURE != 0 {
            "a metadata node (a UVC camera has one beside its video node)"
        } else {
            "not a video capture device"
        };
        return Err(OpenError::Refused(format!(
            "{who} is {what}: name the camera by its /dev/v4l/by-path/…-video-index0 (or by-id) link"
        )));
    }
    if caps.caps & cap::STREAMING == 0 {
        return Err(OpenError::Refused(format!(
            "{who} cannot stream memory-mapped buffers"
        )));
    }
    match bus_info {
        Some(want) if want != caps.bus_info => Err(OpenError::Refused(format!(
            "{who} is here, not this eye's camera at {want}: refused, the eyes would swap"
        ))),
        _ => Ok(()),
    }
}

/// Opens `cfg.device` and starts streaming (see the module comment). On an error the device may be left
/// open: the caller closes it.
pub fn open<D: V4l2>(
    dev: &mut D,
    cfg: &CameraConfig,
    bus_info: Option<&str>,
) -> Result<Setup, OpenError> {
    again(|| dev.open(&cfg.device)).map_err(step("open"))?;
    let caps = again(|| dev.query_cap()).map_err(step("query the device"))?;
    identify(&caps, bus_info)?;
    let format = negotiate_format(dev, cfg)?;
    let exposure = exposure::set_manual(dev, cfg.exposure_s).map_err(step("set the exposure"))?;
    let n = again(|| dev.request_buffers(cfg.buffers)).map_err(step("request buffers"))?;
    if n < 2 {
        return Err(OpenError::Refused(format!(
            "the driver gave {n} buffers, streaming needs 2"
        )));
    }
    for i in 0..n {
        again(|| dev.map_buffer(i)).map_err(step("map a buffer"))?;
    }
    let stream = MmapStream::start(dev, n).map_err(|e| {
        step(if e.raw_os_error() == Some(libc::ENOSPC) {
            "start streaming (no USB bandwidth left for this mode: another camera on the controller?)"
        } else {
            "start streaming"
        })(e)
    })?;
    Ok(Setup {
        caps,
        format,
        exposure,
        stream,
    })
}

/// Chooses a format from what the device offers, asks for it afresh (the driver computes the row stride
/// and frame size of the new mode) and the rate, and checks what was granted.
fn negotiate_format<D: V4l2>(dev: &mut D, cfg: &CameraConfig) -> Result<StreamFormat, OpenError> {
    let offers = enumerate::offers(dev, cfg.width, cfg.height).map_err(step("list the formats"))?;
    let req = Request {
        width: cfg.width,
        height: cfg.height,
        fps: cfg.fps,
        format: cfg.format,
    };
    let plan = negotiate::choose(&offers, &req).map_err(|e| OpenError::Refused(e.to_string()))?;
    let ask = PixFormat {
        fourcc: plan.fourcc,
        width: plan.width,
        height: plan.height,
        bytesperline: 0,
        sizeimage: 0,
    };
    let fmt = again(|| dev.set_format(&ask)).map_err(step("set the format"))?;
    let interval = match again(|| dev.set_interval(plan.interval)) {
        Ok(i) => Some(i).filter(|i| i.numerator != 0 && i.denominator != 0),
        Err(e) if refused(&e) => None,
        Err(e) => return Err(step("set the frame rate")(e)),
    };
    if interval.is_none() {
        tracing::warn!("the driver cannot set the frame rate: frames come at its own");
    }
    let granted = Granted {
        fourcc: fmt.fourcc,
        width: fmt.width,
        height: fmt.height,
        stride: fmt.bytesperline,
        interval,
    };
    let encoding = negotiate::verify(&plan, &granted, cfg.format)
        .map_err(|e| OpenError::Refused(e.to_string()))?;
    Ok(StreamFormat {
        width: fmt.width,
        height: fmt.height,
        encoding,
    })
}
