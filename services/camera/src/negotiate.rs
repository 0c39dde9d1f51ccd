//! Format negotiation: what to ask the driver for, given what it offers and what the config wants, and a
//! check of what it actually granted. Pure: the V4L2 calls live in `v4l_source`.

use std::fmt;

/// A frame interval, seconds per frame as a fraction (V4L2's `v4l2_fract`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Interval {
    pub numerator: u32,
    pub denominator: u32,
}

impl Interval {
    pub fn fps(&self) -> f64 {
        if self.numerator == 0 {
            0.0
        } else {
            self.denominator as f64 / self.numerator as f64
        }
    }
}

/// Frame intervals the device offers for one size and format.
#[derive(Debug, Clone, PartialEq)]
pub enum Intervals {
    Discrete(Vec<Interval>),
    /// Any rate between these (fps), as V4L2 stepwise/continuous intervals.
    Range {
        min_fps: f64,
        max_fps: f64,
    },
}

/// One size the device offers in one pixel format.
#[derive(Debug, Clone, PartialEq)]
pub struct Offer {
    pub fourcc: [u8; 4],
    pub width: u32,
    pub height: u32,
    pub intervals: Intervals,
}

/// Which pixel format to capture in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FormatChoice {
    /// YUYV only.
    Yuyv,
    /// Motion-JPEG only (decoded to YUYV before publishing).
    Mjpg,
    /// YUYV if the device can serve the size and rate in it, else MJPG.
    Auto,
}

/// What the config asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub format: FormatChoice,
}

/// What to set on the device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    pub fourcc: [u8; 4],
    pub width: u32,
    pub height: u32,
    pub interval: Interval,
}

impl Plan {
    pub fn is_mjpg(&self) -> bool {
        &self.fourcc == b"MJPG"
    }
}

/// What the driver granted after `VIDIOC_S_FMT` / `VIDIOC_S_PARM`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Granted {
    pub fourcc: [u8; 4],
    pub width: u32,
    pub height: u32,
    pub stride: u32,
    pub interval: Interval,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NegotiationError {
    #[error("the device cannot serve {want}; it offers: {offers}")]
    NotOffered { want: String, offers: String },
    #[error("asked the driver for {asked}, it chose {chose}")]
    DriverChose { asked: String, chose: String },
    #[error("driver's row stride {stride} is less than 2 × width {width}")]
    Stride { stride: u32, width: u32 },
}

/// Two rates are the same if within 1 % (drivers round 1/15 s to 333333/5000000 and the like).
fn same_rate(a: f64, b: f64) -> bool {
    (a - b).abs() <= 0.01 * b.max(1e-9)
}

fn fourcc_str(f: &[u8; 4]) -> String {
    String::from_utf8_lossy(f).into_owned()
}

impl fmt::Display for Offer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} {}×{} @ ",
            fourcc_str(&self.fourcc),
            self.width,
            self.height
        )?;
        match &self.intervals {
            Intervals::Discrete(v) => {
                let rates: Vec<String> = v.iter().map(|i| format!("{:.4}", i.fps())).collect();
                write!(f, "{} fps", rates.join("/"))
            }
            Intervals::Range { min_fps, max_fps } => write!(f, "{min_fps:.4}–{max_fps:.4} fps"),
        }
    }
}

/// The interval in `intervals` that gives `fps`, if any.
fn matching_interval(intervals: &Intervals, fps: f64) -> Option<Interval> {
    match intervals {
        Intervals::Discrete(v) => v.iter().copied().find(|i| same_rate(i.fps(), fps)),
        Intervals::Range { min_fps, max_fps } => {
            (fps >= min_fps * 0.99 && fps <= max_fps * 1.01).then(|| interval_for(fps))
        }
    }
}

/// 1/fps as a fraction with a microsecond-exact numerator for non-integer rates.
pub fn interval_for(fps: f64) -> Interval {
    if fps.fract() == 0.0 {
        Interval {
            numerator: 1,
            denominator: fps as u32,
        }
    } else {
        Interval {
            numerator: 1000,
            denominator: (fps * 1000.0).round() as u32,
        }
    }
}

/// Chooses the format to capture in: the exact size and rate, YUYV preferred (no decode), MJPG where the
/// config allows it and YUYV cannot serve.
pub fn choose(offers: &[Offer], req: &Request) -> Result<Plan, NegotiationError> {
    let candidates: &[&[u8; 4]] = match req.format {
        FormatChoice::Yuyv => &[b"YUYV"],
        FormatChoice::Mjpg => &[b"MJPG"],
        FormatChoice::Auto => &[b"YUYV", b"MJPG"],
    };
    for fourcc in candidates {
        let found = offers
            .iter()
            .filter(|o| &o.fourcc == *fourcc && o.width == req.width && o.height == req.height)
            .find_map(|o| matching_interval(&o.intervals, req.fps));
        if let Some(interval) = found {
            return Ok(Plan {
                fourcc: **fourcc,
                width: req.width,
                height: req.height,
                interval,
            });
        }
    }
    let list: Vec<String> = offers.iter().map(|o| o.to_string()).collect();
    Err(NegotiationError::NotOffered {
        want: format!(
            "{}×{} @ {} fps in {:?}",
            req.width, req.height, req.fps, req.format
        ),
        offers: if list.is_empty() {
            "nothing".into()
        } else {
            list.join(", ")
        },
    })
}

/// Checks that the driver granted the plan: same format, size and rate, and a usable stride.
pub fn verify(plan: &Plan, granted: &Granted) -> Result<(), NegotiationError> {
    let same = granted.fourcc == plan.fourcc
        && granted.width == plan.width
        && granted.height == plan.height
        && same_rate(granted.interval.fps(), plan.interval.fps());
    if !same {
        let show = |f: &[u8; 4], w: u32, h: u32, i: &Interval| {
            format!("{} {w}×{h} @ {:.4} fps", fourcc_str(f), i.fps())
        };
        return Err(NegotiationError::DriverChose {
            asked: show(&plan.fourcc, plan.width, plan.height, &plan.interval),
            chose: show(
                &granted.fourcc,
                granted.width,
                granted.height,
                &granted.interval,
            ),
        });
    }
    if !plan.is_mjpg() && granted.stride < 2 * granted.width {
        return Err(NegotiationError::Stride {
            stride: granted.stride,
            width: granted.width,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn iv(n: u32, d: u32) -> Interval {
        Interval {
            numerator: n,
            denominator: d,
        }
    }

    /// A QuickCam-like webcam: YUYV up to 640×480 at 15/30 fps (640×480 only at 15), MJPG at 30 everywhere.
    fn webcam() -> Vec<Offer> {
        vec![
            Offer {
                fourcc: *b"YUYV",
                width: 320,
                height: 240,
                intervals: Intervals::Discrete(vec![iv(1, 30), iv(1, 15)]),
            },
            Offer {
                fourcc: *b"YUYV",
                width: 640,
                height: 480,
                intervals: Intervals::Discrete(vec![iv(1, 15)]),
            },
            Offer {
                fourcc: *b"MJPG",
                width: 640,
                height: 480,
                intervals: Intervals::Discrete(vec![iv(333_333, 10_000_000), iv(1, 15)]),
            },
        ]
    }

    fn req(w: u32, h: u32, fps: f64, format: FormatChoice) -> Request {
        Request {
            width: w,
            height: h,
            fps,
            format,
        }
    }

    #[test]
    fn yuyv_is_preferred_when_it_serves_the_request() {
        let p = choose(&webcam(), &req(320, 240, 15.0, FormatChoice::Auto)).unwrap();
        assert_eq!((&p.fourcc, p.interval), (b"YUYV", iv(1, 15)));
        assert!(!p.is_mjpg());
    }

    #[test]
    fn mjpg_is_used_where_only_it_serves_and_the_config_allows_it() {
        // 640×480 at 30 fps: YUYV only does 15 there; the driver's 333333/10⁷ s is 30 fps within 1 %.
        let p = choose(&webcam(), &req(640, 480, 30.0, FormatChoice::Auto)).unwrap();
        assert!(p.is_mjpg());
        assert_eq!(p.interval, iv(333_333, 10_000_000));
        let e = choose(&webcam(), &req(640, 480, 30.0, FormatChoice::Yuyv)).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("640×480 @ 30 fps"), "{msg}");
        assert!(
            msg.contains("YUYV 640×480 @ 15.0000 fps"),
            "lists what is offered: {msg}"
        );
    }

    #[test]
    fn unknown_sizes_fail_clearly() {
        let e = choose(&webcam(), &req(1280, 720, 30.0, FormatChoice::Auto)).unwrap_err();
        assert!(matches!(e, NegotiationError::NotOffered { .. }));
        let e = choose(&[], &req(320, 240, 15.0, FormatChoice::Auto)).unwrap_err();
        assert!(e.to_string().contains("offers: nothing"), "{e}");
    }

    #[test]
    fn continuous_rates_are_matched_by_range() {
        let offers = [Offer {
            fourcc: *b"YUYV",
            width: 320,
            height: 240,
            intervals: Intervals::Range {
                min_fps: 5.0,
                max_fps: 60.0,
            },
        }];
        let p = choose(&offers, &req(320, 240, 12.5, FormatChoice::Yuyv)).unwrap();
        assert_eq!(p.interval, iv(1000, 12_500));
        assert!(choose(&offers, &req(320, 240, 90.0, FormatChoice::Yuyv)).is_err());
    }

    #[test]
    fn a_driver_that_changes_the_request_is_caught() {
        let plan = choose(&webcam(), &req(320, 240, 30.0, FormatChoice::Auto)).unwrap();
        let granted = Granted {
            fourcc: *b"YUYV",
            width: 320,
            height: 240,
            stride: 640,
            interval: iv(1, 30),
        };
        assert!(verify(&plan, &granted).is_ok());
        let smaller = Granted {
            width: 176,
            height: 144,
            ..granted
        };
        let e = verify(&plan, &smaller).unwrap_err();
        assert!(e.to_string().contains("it chose YUYV 176×144"), "{e}");
        let slower = Granted {
            interval: iv(1, 15),
            ..granted
        };
        assert!(matches!(
            verify(&plan, &slower),
            Err(NegotiationError::DriverChose { .. })
        ));
        let bad_stride = Granted {
            stride: 320,
            ..granted
        };
        assert!(matches!(
            verify(&plan, &bad_stride),
            Err(NegotiationError::Stride { .. })
        ));
    }
}
