//! What the device offers in the formats this service reads, from `VIDIOC_ENUM_FMT`, `_FRAMESIZES` and
//! `_FRAMEINTERVALS`. A driver that refuses to list the sizes or rates of a format (some do) does not fail
//! the open: the format is offered `Unlisted`, to be asked for and what is granted checked (`negotiate`).

use crate::device::{FrameInterval, FrameSize, V4l2};
use crate::errno::{again, unplugged};
use crate::negotiate::{Interval, Intervals, Offer, encoding};
use std::io;

/// A driver that never says "no more" cannot hang the open.
const MAX_ENTRIES: u32 = 256;

/// Entries 0, 1, … of an enumeration until the driver says there are no more (EINVAL).
fn list<T>(mut entry: impl FnMut(u32) -> io::Result<T>) -> io::Result<Vec<T>> {
    let mut out = Vec::new();
    for i in 0..MAX_ENTRIES {
        match again(|| entry(i)) {
            Ok(x) => out.push(x),
            Err(e) if e.raw_os_error() == Some(libc::EINVAL) => break,
            Err(e) => return Err(e),
        }
    }
    Ok(out)
}

/// A list the driver may refuse: empty if it does (only a gone device is an error).
fn listed<T>(entry: impl FnMut(u32) -> io::Result<T>) -> io::Result<Vec<T>> {
    match list(entry) {
        Err(e) if !unplugged(&e) => {
            tracing::debug!("the driver does not list: {e}");
            Ok(Vec::new())
        }
        r => r,
    }
}

/// Whether a stepwise grid holds `v`.
fn on_grid(v: u32, lo: u32, hi: u32, step: u32) -> bool {
    v >= lo && v <= hi && (v - lo).is_multiple_of(step.max(1))
}

/// The sizes of `size` worth listing for a request of `width`×`height` (a grid serves only the request).
fn sizes(size: FrameSize, width: u32, height: u32) -> Option<(u32, u32)> {
    match size {
        FrameSize::Discrete { width, height } => Some((width, height)),
        FrameSize::Stepwise {
            min_width,
            max_width,
            step_width,
            min_height,
            max_height,
            step_height,
        } => (on_grid(width, min_width, max_width, step_width)
            && on_grid(height, min_height, max_height, step_height))
        .then_some((width, height)),
    }
}

fn intervals(listed: Vec<FrameInterval>) -> Intervals {
    let fps = |i: Interval| i.fps();
    let mut discrete = Vec::new();
    for iv in listed {
        match iv {
            FrameInterval::Discrete(i) => discrete.push(i),
            // The shortest interval is the highest rate.
            FrameInterval::Stepwise { min, max } => {
                return Intervals::Range {
                    min_fps: fps(max),
                    max_fps: fps(min),
                };
            }
        }
    }
    if discrete.is_empty() {
        Intervals::Unlisted
    } else {
        Intervals::Discrete(discrete)
    }
}

/// Every size and rate the device offers in a format this service reads, for a request of
/// `width`×`height`.
pub fn offers<D: V4l2>(dev: &mut D, width: u32, height: u32) -> io::Result<Vec<Offer>> {
    let mut out = Vec::new();
    for fourcc in list(|i| dev.enum_format(i))? {
        if encoding(&fourcc, 0).is_none() {
            continue;
        }
        let listed_sizes = listed(|i| dev.enum_frame_size(fourcc, i))?;
        if listed_sizes.is_empty() {
            out.push(Offer {
                fourcc,
                width,
                height,
                intervals: Intervals::Unlisted,
            });
        }
        for (w, h) in listed_sizes
            .into_iter()
            .filter_map(|s| sizes(s, width, height))
        {
            let intervals = intervals(listed(|i| dev.enum_frame_interval(fourcc, w, h, i))?);
            out.push(Offer {
                fourcc,
                width: w,
                height: h,
                intervals,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn iv(numerator: u32, denominator: u32) -> Interval {
        Interval {
            numerator,
            denominator,
        }
    }

    #[test]
    fn a_stepwise_grid_serves_the_request_only_if_it_is_on_it() {
        let grid = FrameSize::Stepwise {
            min_width: 160,
            max_width: 640,
            step_width: 16,
            min_height: 120,
            max_height: 480,
            step_height: 8,
        };
        assert_eq!(sizes(grid, 320, 240), Some((320, 240)));
        assert_eq!(sizes(grid, 328, 240), None, "off the width grid");
        assert_eq!(sizes(grid, 320, 500), None, "beyond the height");
        let one = FrameSize::Discrete {
            width: 32,
            height: 16,
        };
        assert_eq!(sizes(one, 320, 240), Some((32, 16)), "listed as offered");
    }

    #[test]
    fn intervals_are_listed_ranged_or_unlisted() {
        let d = intervals(vec![
            FrameInterval::Discrete(iv(1, 30)),
            FrameInterval::Discrete(iv(1, 15)),
        ]);
        assert_eq!(d, Intervals::Discrete(vec![iv(1, 30), iv(1, 15)]));
        // The shortest interval is the highest rate.
        let r = intervals(vec![FrameInterval::Stepwise {
            min: iv(1, 60),
            max: iv(1, 5),
        }]);
        assert_eq!(
            r,
            Intervals::Range {
                min_fps: 5.0,
                max_fps: 60.0
            }
        );
        assert_eq!(intervals(vec![]), Intervals::Unlisted);
    }

    #[test]
    fn an_enumeration_ends_at_einval_and_other_errors_are_kept() {
        let three = list(|i| {
            if i < 3 {
                Ok(i)
            } else {
                Err(io::Error::from_raw_os_error(libc::EINVAL))
            }
        });
        assert_eq!(three.unwrap(), [0, 1, 2]);
        let refused = listed(|_| Err::<u32, _>(io::Error::from_raw_os_error(libc::ENOTTY)));
        assert!(refused.unwrap().is_empty());
        let gone = listed(|_| Err::<u32, _>(io::Error::from_raw_os_error(libc::ENODEV)));
        assert!(gone.is_err());
        // A driver that never ends its list.
        assert_eq!(list(Ok).unwrap().len(), MAX_ENTRIES as usize);
    }
}
