//! The real camera: a V4L2 capture device streamed through memory-mapped buffers.
//!
//! Opening negotiates the configured size, format and rate (see `negotiate`) and checks what the driver
//! granted; each dequeued buffer is sliced to `bytesused` and stamped with its monotonic timestamp moved to
//! the middle of the exposure. NOT RUN AGAINST A DEVICE: there is no camera on the development machines;
//! the pure parts are tested, this glue is not.

use crate::buffer::{exposure_mid_ns, payload};
use crate::config::CameraConfig;
use crate::negotiate::{self, Granted, Interval, Intervals, Offer, Plan, Request};
use crate::source::{Captured, Encoding, FrameSource, SourceError, StreamFormat};
use std::io;
use std::time::Duration;
use v4l::buffer::Type;
use v4l::capability::Flags as CapFlags;
use v4l::frameinterval::FrameIntervalEnum;
use v4l::framesize::FrameSizeEnum;
use v4l::io::mmap::Stream as MmapStream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::video::capture::Parameters;
use v4l::{Device, FourCC, Fraction};

pub struct V4lSource {
    stream: MmapStream<'static>,
    // The stream holds the device's handle; the device is kept for its lifetime's sake.
    _device: Device,
    format: StreamFormat,
    exposure_ns: u64,
}

fn device_err(what: &str, cfg: &CameraConfig) -> impl FnOnce(io::Error) -> SourceError {
    let what = format!("{} {}", what, cfg.device.display());
    move |source| SourceError::Device { what, source }
}

/// Every size and rate the device offers in YUYV and MJPG.
fn offers(dev: &Device, cfg: &CameraConfig) -> Result<Vec<Offer>, SourceError> {
    let mut out = Vec::new();
    for desc in dev
        .enum_formats()
        .map_err(device_err("list formats of", cfg))?
    {
        let fourcc = desc.fourcc.repr;
        if &fourcc != b"YUYV" && &fourcc != b"MJPG" {
            continue;
        }
        for size in dev
            .enum_framesizes(desc.fourcc)
            .map_err(device_err("list frame sizes of", cfg))?
        {
            let sizes: Vec<(u32, u32)> = match size.size {
                FrameSizeEnum::Discrete(d) => vec![(d.width, d.height)],
                // A stepwise device serves the configured size if it is on its grid.
                FrameSizeEnum::Stepwise(s) => {
                    let on = |v: u32, lo: u32, hi: u32, step: u32| {
                        v >= lo && v <= hi && (v - lo).is_multiple_of(step.max(1))
                    };
                    if on(cfg.width, s.min_width, s.max_width, s.step_width)
                        && on(cfg.height, s.min_height, s.max_height, s.step_height)
                    {
                        vec![(cfg.width, cfg.height)]
                    } else {
                        vec![]
                    }
                }
            };
            for (w, h) in sizes {
                let mut discrete = Vec::new();
                let mut range = None;
                for iv in dev
                    .enum_frameintervals(desc.fourcc, w, h)
                    .map_err(device_err("list frame intervals of", cfg))?
                {
                    match iv.interval {
                        FrameIntervalEnum::Discrete(f) => discrete.push(Interval {
                            numerator: f.numerator,
                            denominator: f.denominator,
                        }),
                        FrameIntervalEnum::Stepwise(s) => {
                            let fps =
                                |f: Fraction| f.denominator as f64 / f.numerator.max(1) as f64;
                            range = Some(Intervals::Range {
                                min_fps: fps(s.max),
                                max_fps: fps(s.min),
                            });
                        }
                    }
                }
                let intervals = range.unwrap_or(Intervals::Discrete(discrete));
                out.push(Offer {
                    fourcc,
                    width: w,
                    height: h,
                    intervals,
                });
            }
        }
    }
    Ok(out)
}

impl V4lSource {
    pub fn open(cfg: &CameraConfig) -> Result<Self, SourceError> {
        let dev = Device::with_path(&cfg.device).map_err(device_err("open", cfg))?;
        let caps = dev.query_caps().map_err(device_err("query", cfg))?;
        if !caps
            .capabilities
            .contains(CapFlags::VIDEO_CAPTURE | CapFlags::STREAMING)
        {
            return Err(SourceError::Device {
                what: format!("{}", cfg.device.display()),
                source: io::Error::other(format!(
                    "{} is not a streaming capture device ({})",
                    caps.card, caps.capabilities
                )),
            });
        }
        let req = Request {
            width: cfg.width,
            height: cfg.height,
            fps: cfg.fps,
            format: cfg.format,
        };
        let plan: Plan = negotiate::choose(&offers(&dev, cfg)?, &req)?;
        let mut fmt = dev.format().map_err(device_err("get format of", cfg))?;
        fmt.width = plan.width;
        fmt.height = plan.height;
        fmt.fourcc = FourCC::new(&plan.fourcc);
        let fmt = dev
            .set_format(&fmt)
            .map_err(device_err("set format of", cfg))?;
        let params = dev
            .set_params(&Parameters::new(Fraction::new(
                plan.interval.numerator,
                plan.interval.denominator,
            )))
            .map_err(device_err("set frame rate of", cfg))?;
        negotiate::verify(
            &plan,
            &Granted {
                fourcc: fmt.fourcc.repr,
                width: fmt.width,
                height: fmt.height,
                stride: fmt.stride,
                interval: Interval {
                    numerator: params.interval.numerator,
                    denominator: params.interval.denominator,
                },
            },
        )?;
        let mut stream = MmapStream::with_buffers(&dev, Type::VideoCapture, cfg.buffers)
            .map_err(device_err("map buffers of", cfg))?;
        stream.set_timeout(Duration::from_millis(cfg.timeout_ms));
        let encoding = if plan.is_mjpg() {
            Encoding::Mjpg
        } else {
            Encoding::Yuyv { stride: fmt.stride }
        };
        tracing::info!(device = %cfg.device.display(), card = caps.card, ?plan, "camera opened");
        Ok(Self {
            stream,
            _device: dev,
            format: StreamFormat {
                width: plan.width,
                height: plan.height,
                encoding,
            },
            exposure_ns: (cfg.exposure_s * 1e9) as u64,
        })
    }
}

impl FrameSource for V4lSource {
    fn format(&self) -> StreamFormat {
        self.format
    }

    fn next_frame(&mut self) -> Result<Option<Captured<'_>>, SourceError> {
        let need = self.format.raw_frame_bytes();
        let exposure_ns = self.exposure_ns;
        match self.stream.next() {
            Ok((buf, meta)) => {
                let flags: u32 = meta.flags.into();
                let data = payload(buf, meta.bytesused, flags, need)?;
                let t_ns =
                    exposure_mid_ns(meta.timestamp.sec, meta.timestamp.usec, flags, exposure_ns)?;
                Ok(Some(Captured {
                    t_ns,
                    sequence: meta.sequence,
                    data,
                }))
            }
            Err(e) if e.kind() == io::ErrorKind::TimedOut => Ok(None),
            Err(source) => Err(SourceError::Device {
                what: "dequeue a frame".into(),
                source,
            }),
        }
    }
}
