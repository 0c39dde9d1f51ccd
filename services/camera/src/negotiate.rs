//! Format negotiation: what to ask the driver for, given what it offers and what the config wants, and a
//! check of what it actually granted. Pure: the V4L2 calls live in `enumerate` and `open`.

use crate::source::Encoding;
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
    /// The driver does not list its sizes or rates for this format (some refuse the enumeration): it can only
    /// be asked, and what it grants checked.
    Unlisted,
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
    /// Planar YUV 4:2:0 only (`YU12`, what pwc cameras give), interleaved to YUYV before publishing.
    Yu12,
    /// Motion-JPEG only (`MJPG`, or `JPEG` as gspca drivers name it), decoded to YUYV before publishing.
    Mjpg,
    /// The first of YUYV, YU12, MJPG/JPEG that the device serves at the size and rate.
    Auto,
}

impl FormatChoice {
    /// The fourccs this choice accepts, preferred first.
    pub fn fourccs(self) -> &'static [[u8; 4]] {
        const ALL: [[u8; 4]; 4] = [*b"YUYV", *b"YU12", *b"MJPG", *b"JPEG"];
        match self {
            FormatChoice::Yuyv => &ALL[..1],
            FormatChoice::Yu12 => &ALL[1..2],
            FormatChoice::Mjpg => &ALL[2..],
            FormatChoice::Auto => &ALL,
        }
    }
}

/// How a fourcc this service reads is laid out, with `stride` bytes per row (of the Y plane).
pub fn encoding(fourcc: &[u8; 4], stride: u32) -> Option<Encoding> {
    match fourcc {
        b"YUYV" => Some(Encoding::Yuyv { stride }),
        b"YU12" => Some(Encoding::Yu12 { stride }),
        b"MJPG" | b"JPEG" => Some(Encoding::Mjpg),
        _ => None,
    }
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

/// What the driver granted after `VIDIOC_S_FMT` / `VIDIOC_S_PARM`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Granted {
    pub fourcc: [u8; 4],
    pub width: u32,
    pub height: u32,
    pub stride: u32,
    /// None if the driver cannot set the rate (it runs at its own).
    pub interval: Option<Interval>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NegotiationError {
    #[error("the device cannot serve {want}; it offers: {offers}")]
    NotOffered { want: String, offers: String },
    #[error("asked the driver for {asked}, it chose {chose}")]
    DriverChose { asked: String, chose: String },
    #[error(
        "driver's row stride {stride} is less than the {need} bytes of a row of {width} pixels"
    )]
    Stride { stride: u32, width: u32, need: u32 },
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
        if self.intervals == Intervals::Unlisted {
            return write!(
                f,
                "{} (sizes or rates not listed)",
                fourcc_str(&self.fourcc)
            );
        }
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
            Intervals::Unlisted => unreachable!("written above"),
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
        Intervals::Unlisted => Some(interval_for(fps)),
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

/// Chooses the format to capture in: the exact size and rate, in the config's order of preference (YUYV
/// first: no conversion). A format the driver lists as serving comes before one it does not list at all.
pub fn choose(offers: &[Offer], req: &Request) -> Result<Plan, NegotiationError> {
    let serves = |o: &Offer, listed: bool| {
        (o.intervals != Intervals::Unlisted) == listed
            && (o.intervals == Intervals::Unlisted
                || (o.width == req.width && o.height == req.height))
    };
    for listed in [true, false] {
        for fourcc in req.format.fourccs() {
            let found = offers
                .iter()
                .filter(|o| &o.fourcc == fourcc && serves(o, listed))
                .find_map(|o| matching_interval(&o.intervals, req.fps));
            if let Some(interval) = found {
                return Ok(Plan {
                    fourcc: *fourcc,
                    width: req.width,
                    height: req.height,
                    interval,
                });
            }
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

/// Checks what the driver granted against the plan, and returns how its frames are laid out. The driver may
/// pick another format than the one asked (drivers do): it is taken if the config allows it. The size must
/// be the one asked, the rate within 1 % (unless the driver cannot set one), the stride wide enough.
pub fn verify(
    plan: &Plan,
    granted: &Granted,
    choice: FormatChoice,
) -> Result<Encoding, NegotiationError> {
    let allowed = choice.fourccs().contains(&granted.fourcc);
    let same = allowed
        && granted.width == plan.width
        && granted.height == plan.height
        && granted
            .interval
            .is_none_or(|i| same_rate(i.fps(), plan.interval.fps()));
    let encoding = encoding(&granted.fourcc, granted.stride).filter(|_| same);
    let Some(encoding) = encoding else {
        let show = |f: &[u8; 4], w: u32, h: u32, i: Option<&Interval>| {
            let rate = i.map_or("its own rate".into(), |i| format!("{:.4} fps", i.fps()));
            format!("{} {w}×{h} @ {rate}", fourcc_str(f))
        };
        return Err(NegotiationError::DriverChose {
            asked: show(&plan.fourcc, plan.width, plan.height, Some(&plan.interval)),
            chose: show(
                &granted.fourcc,
                granted.width,
                granted.height,
                granted.interval.as_ref(),
            ),
        });
    };
    let need = match encoding {
        Encoding::Yuyv { .. } => 2 * granted.width,
        Encoding::Yu12 { .. } => granted.width,
        Encoding::Mjpg => 0,
    };
    if granted.stride < need {
        return Err(NegotiationError::Stride {
            stride: granted.stride,
            width: granted.width,
            need,
        });
    }
    Ok(encoding)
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
    }

    #[test]
    fn mjpg_is_used_where_only_it_serves_and_the_config_allows_it() {
        // 640×480 at 30 fps: YUYV only does 15 there; the driver's 333333/10⁷ s is 30 fps within 1 %.
        let p = choose(&webcam(), &req(640, 480, 30.0, FormatChoice::Auto)).unwrap();
        assert_eq!(&p.fourcc, b"MJPG");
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

    fn offer(fourcc: &[u8; 4], intervals: Intervals) -> Offer {
        Offer {
            fourcc: *fourcc,
            width: 320,
            height: 240,
            intervals,
        }
    }

    #[test]
    fn yu12_and_jpeg_cameras_are_served_where_the_config_allows() {
        // pwc (QuickCam Pro 4000): YU12 only; gspca: JPEG only.
        let pwc = [offer(b"YU12", Intervals::Discrete(vec![iv(1, 15)]))];
        let gspca = [offer(b"JPEG", Intervals::Discrete(vec![iv(1, 15)]))];
        let auto = req(320, 240, 15.0, FormatChoice::Auto);
        assert_eq!(&choose(&pwc, &auto).unwrap().fourcc, b"YU12");
        assert_eq!(&choose(&gspca, &auto).unwrap().fourcc, b"JPEG");
        let mjpg = req(320, 240, 15.0, FormatChoice::Mjpg);
        assert_eq!(&choose(&gspca, &mjpg).unwrap().fourcc, b"JPEG");
        assert!(choose(&pwc, &mjpg).is_err());
        let yuyv = req(320, 240, 15.0, FormatChoice::Yuyv);
        assert!(choose(&pwc, &yuyv).is_err());
    }

    #[test]
    fn formats_the_driver_does_not_list_are_tried_after_those_it_lists() {
        let offers = [
            offer(b"YUYV", Intervals::Unlisted),
            offer(b"MJPG", Intervals::Discrete(vec![iv(1, 15)])),
        ];
        // YUYV is preferred, but MJPG is known to serve.
        let p = choose(&offers, &req(320, 240, 15.0, FormatChoice::Auto)).unwrap();
        assert_eq!(&p.fourcc, b"MJPG");
        // Only YUYV allowed: it is asked for at the configured size and rate.
        let p = choose(&offers, &req(640, 480, 12.5, FormatChoice::Yuyv)).unwrap();
        assert_eq!(
            (&p.fourcc, p.width, p.height, p.interval),
            (b"YUYV", 640, 480, iv(1000, 12_500))
        );
        assert!(offers[0].to_string().contains("not listed"));
    }

    fn granted(fourcc: &[u8; 4], stride: u32, interval: Option<Interval>) -> Granted {
        Granted {
            fourcc: *fourcc,
            width: 320,
            height: 240,
            stride,
            interval,
        }
    }

    #[test]
    fn a_driver_that_changes_the_request_is_caught() {
        let plan = choose(&webcam(), &req(320, 240, 30.0, FormatChoice::Auto)).unwrap();
        let auto = FormatChoice::Auto;
        let ok = granted(b"YUYV", 640, Some(iv(1, 30)));
        assert_eq!(verify(&plan, &ok, auto), Ok(Encoding::Yuyv { stride: 640 }));
        let smaller = Granted {
            width: 176,
            height: 144,
            ..ok
        };
        let e = verify(&plan, &smaller, auto).unwrap_err();
        assert!(e.to_string().contains("it chose YUYV 176×144"), "{e}");
        let slower = granted(b"YUYV", 640, Some(iv(1, 15)));
        assert!(matches!(
            verify(&plan, &slower, auto),
            Err(NegotiationError::DriverChose { .. })
        ));
        let bad_stride = granted(b"YUYV", 320, Some(iv(1, 30)));
        assert!(matches!(
            verify(&plan, &bad_stride, auto),
            Err(NegotiationError::Stride { need: 640, .. })
        ));
    }

    #[test]
    fn what_the_driver_granted_is_used_if_the_config_allows_it() {
        let plan = choose(&webcam(), &req(320, 240, 15.0, FormatChoice::Auto)).unwrap();
        // Asked YUYV, granted MJPG: fine under `auto`, refused under `yuyv`.
        let mjpg = granted(b"MJPG", 0, Some(iv(1, 15)));
        assert_eq!(verify(&plan, &mjpg, FormatChoice::Auto), Ok(Encoding::Mjpg));
        let e = verify(&plan, &mjpg, FormatChoice::Yuyv).unwrap_err();
        assert!(e.to_string().contains("it chose MJPG 320×240"), "{e}");
        // Padded rows: the granted stride is the one used.
        let padded = granted(b"YUYV", 768, Some(iv(1, 15)));
        assert_eq!(
            verify(&plan, &padded, FormatChoice::Auto),
            Ok(Encoding::Yuyv { stride: 768 })
        );
        // YU12's stride is the Y plane's: one byte a pixel.
        let yu12 = granted(b"YU12", 320, Some(iv(1, 15)));
        assert_eq!(
            verify(&plan, &yu12, FormatChoice::Auto),
            Ok(Encoding::Yu12 { stride: 320 })
        );
        // A driver that cannot set the rate runs at its own.
        let own_rate = granted(b"YUYV", 640, None);
        assert!(verify(&plan, &own_rate, FormatChoice::Auto).is_ok());
        let e = verify(&plan, &granted(b"BGR3", 960, None), FormatChoice::Auto).unwrap_err();
        assert!(e.to_string().contains("its own rate"), "{e}");
    }
}
