//! What comes out of a dequeued V4L2 buffer: the payload (sliced to `bytesused`), its mid-exposure time, and
//! dropped frames from the sequence numbers. Pure: flags and numbers in, results out.

/// `v4l2_buffer.flags` bits used here (linux/videodev2.h).
pub mod flags {
    pub const ERROR: u32 = 0x0000_0040;
    pub const TIMESTAMP_MASK: u32 = 0x0000_e000;
    pub const TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
    pub const TSTAMP_SRC_MASK: u32 = 0x0007_0000;
    pub const TSTAMP_SRC_SOE: u32 = 0x0001_0000;
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BufferError {
    #[error("driver flagged the buffer as corrupt")]
    Corrupt,
    #[error("bytesused {bytesused} exceeds the mapped buffer's {mapped} bytes")]
    Overrun { bytesused: u32, mapped: usize },
    #[error("frame has {got} bytes, {need} expected")]
    Short { got: usize, need: usize },
    #[error("timestamps are not CLOCK_MONOTONIC (flags {0:#x})")]
    NotMonotonic(u32),
}

/// The payload of a mapped buffer: the first `bytesused` bytes (the rest is stale or padding). For an
/// uncompressed format `need` is the frame's size and the payload must have at least that much; the frame
/// is then exactly `need` bytes.
pub fn payload(
    mapped: &[u8],
    bytesused: u32,
    flags: u32,
    need: Option<usize>,
) -> Result<&[u8], BufferError> {
    if flags & flags::ERROR != 0 {
        return Err(BufferError::Corrupt);
    }
    let data = mapped
        .get(..bytesused as usize)
        .ok_or(BufferError::Overrun {
            bytesused,
            mapped: mapped.len(),
        })?;
    match need {
        Some(need) if data.len() < need => Err(BufferError::Short {
            got: data.len(),
            need,
        }),
        Some(need) => Ok(&data[..need]),
        None if data.is_empty() => Err(BufferError::Short { got: 0, need: 1 }),
        None => Ok(data),
    }
}

/// What a buffer stamped "start of exposure" (`TSTAMP_SRC_SOE`) was stamped at, from this driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SoeStamp {
    /// What the flag says: the exposure began then.
    StartOfExposure,
    /// uvcvideo flags every buffer SOE but stamps it when the frame's first USB packet arrives (unless its
    /// `hwtimestamps` module option is on, which is off by default): about when the exposure ended.
    FirstPacket,
}

impl SoeStamp {
    /// From the driver's name and, for uvcvideo, its `hwtimestamps` module parameter as sysfs shows it
    /// (`Y`/`1` on; missing or anything else off): on, it stamps from the camera's own clock at the start
    /// of the frame's capture, as the flag says.
    pub fn of_driver(driver: &str, uvc_hwtimestamps: Option<&str>) -> Self {
        let hw = uvc_hwtimestamps.is_some_and(|v| matches!(v.trim(), "1" | "Y" | "y"));
        if driver == "uvcvideo" && !hw {
            SoeStamp::FirstPacket
        } else {
            SoeStamp::StartOfExposure
        }
    }
}

/// The middle of the exposure, CLOCK_MONOTONIC ns, from a V4L2 timestamp and the exposure the camera was
/// granted. The buffer's flags say what was stamped: the start of exposure (SOE; half an exposure later),
/// or the end of the frame (EOF; half an exposure earlier, the readout after the exposure not being known).
/// A first-packet stamp flagged SOE (`SoeStamp::FirstPacket`) is about the end of the exposure: as EOF.
pub fn exposure_mid_ns(
    sec: i64,
    usec: i64,
    flags: u32,
    soe: SoeStamp,
    exposure_ns: u64,
) -> Result<u64, BufferError> {
    if flags & flags::TIMESTAMP_MASK != flags::TIMESTAMP_MONOTONIC {
        return Err(BufferError::NotMonotonic(flags));
    }
    let t = (sec.max(0) as u64) * 1_000_000_000 + (usec.max(0) as u64) * 1000;
    let at_start =
        flags & flags::TSTAMP_SRC_MASK == flags::TSTAMP_SRC_SOE && soe == SoeStamp::StartOfExposure;
    Ok(if at_start {
        t + exposure_ns / 2
    } else {
        t.saturating_sub(exposure_ns / 2)
    })
}

/// Counts frames the driver dropped, from gaps in its 32-bit sequence numbers.
#[derive(Debug, Clone, Default)]
pub struct DropCounter {
    last: Option<u32>,
    dropped: u64,
}

impl DropCounter {
    /// Takes the next sequence number and the frames skipped to reach it (older frames left unpublished);
    /// returns the cumulative count of dropped frames. The skipped frames are in the sequence gap when the
    /// driver numbers its frames, and are counted even when it does not.
    pub fn next(&mut self, sequence: u32, skipped: u32) -> u64 {
        let mut missed = skipped as u64;
        if let Some(last) = self.last {
            let gap = sequence.wrapping_sub(last);
            // A jump backwards (more than half the range) is a restarted stream, not 4 billion drops.
            if gap > 1 && gap < u32::MAX / 2 {
                missed = missed.max((gap - 1) as u64);
            }
        }
        self.dropped += missed;
        self.last = Some(sequence);
        self.dropped
    }

    /// After reopening the device, its sequence starts over.
    pub fn restart(&mut self) {
        self.last = None;
    }

    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_is_sliced_to_bytesused() {
        let mapped: Vec<u8> = (0..=255).collect();
        // MJPG: whatever bytesused says.
        assert_eq!(payload(&mapped, 10, 0, None).unwrap(), &mapped[..10]);
        // YUYV in a page-rounded buffer: the frame is exactly its size.
        assert_eq!(payload(&mapped, 200, 0, Some(160)).unwrap().len(), 160);
        assert_eq!(
            payload(&mapped, 100, 0, Some(160)),
            Err(BufferError::Short {
                got: 100,
                need: 160
            })
        );
        assert_eq!(
            payload(&mapped, 300, 0, None),
            Err(BufferError::Overrun {
                bytesused: 300,
                mapped: 256
            })
        );
        assert_eq!(
            payload(&mapped, 0, 0, None),
            Err(BufferError::Short { got: 0, need: 1 })
        );
        assert_eq!(
            payload(&mapped, 10, flags::ERROR, None),
            Err(BufferError::Corrupt)
        );
    }

    #[test]
    fn timestamps_move_to_the_middle_of_the_exposure() {
        let mono = flags::TIMESTAMP_MONOTONIC;
        let soe = mono | flags::TSTAMP_SRC_SOE;
        let honest = SoeStamp::of_driver("vivid", None);
        let uvc = SoeStamp::of_driver("uvcvideo", Some("N\n"));
        assert_eq!(
            (honest, uvc),
            (SoeStamp::StartOfExposure, SoeStamp::FirstPacket)
        );
        assert_eq!(SoeStamp::of_driver("uvcvideo", None), uvc);
        for on in ["Y\n", "1"] {
            assert_eq!(
                SoeStamp::of_driver("uvcvideo", Some(on)),
                SoeStamp::StartOfExposure,
                "hwtimestamps={on:?}"
            );
        }
        // End of frame (the default source): half an exposure earlier, whatever the driver.
        for d in [honest, uvc] {
            assert_eq!(
                exposure_mid_ns(2, 500, mono, d, 10_000_000).unwrap(),
                2_000_500_000 - 5_000_000
            );
        }
        // Start of exposure: half an exposure later.
        assert_eq!(
            exposure_mid_ns(2, 500, soe, honest, 10_000_000).unwrap(),
            2_000_500_000 + 5_000_000
        );
        // uvcvideo's "start of exposure" is its first packet, after the exposure: half an exposure earlier.
        assert_eq!(
            exposure_mid_ns(2, 500, soe, uvc, 10_000_000).unwrap(),
            2_000_500_000 - 5_000_000
        );
        assert!(matches!(
            exposure_mid_ns(2, 0, 0x4000, honest, 0),
            Err(BufferError::NotMonotonic(_))
        ));
    }

    #[test]
    fn sequence_gaps_count_as_drops_and_restarts_do_not() {
        let mut d = DropCounter::default();
        assert_eq!(d.next(10, 0), 0);
        assert_eq!(d.next(11, 0), 0);
        assert_eq!(d.next(14, 0), 2);
        // Wraps around 2³².
        let mut w = DropCounter::default();
        w.next(u32::MAX - 1, 0);
        assert_eq!(w.next(1, 0), 2);
        // The driver restarted its count: not a drop.
        assert_eq!(d.next(0, 0), 2);
        d.restart();
        assert_eq!(d.next(500, 0), 2);
        assert_eq!(d.dropped(), 2);
    }

    #[test]
    fn skipped_frames_count_as_dropped_once() {
        let mut d = DropCounter::default();
        d.next(1, 0);
        // Frames 2 and 3 were skipped to publish 4: in the gap, not counted twice.
        assert_eq!(d.next(4, 2), 2);
        // A driver that does not number its frames: the skipped ones still count.
        let mut z = DropCounter::default();
        z.next(0, 0);
        assert_eq!(z.next(0, 3), 3);
    }
}
