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

/// The middle of the exposure, CLOCK_MONOTONIC ns, from a V4L2 timestamp: the driver stamps the start of
/// exposure (SOE) or the end of the frame (EOF, most UVC cameras); the readout after the exposure is not
/// known and is left out.
pub fn exposure_mid_ns(
    sec: i64,
    usec: i64,
    flags: u32,
    exposure_ns: u64,
) -> Result<u64, BufferError> {
    if flags & flags::TIMESTAMP_MASK != flags::TIMESTAMP_MONOTONIC {
        return Err(BufferError::NotMonotonic(flags));
    }
    let t = (sec.max(0) as u64) * 1_000_000_000 + (usec.max(0) as u64) * 1000;
    Ok(if flags & flags::TSTAMP_SRC_MASK == flags::TSTAMP_SRC_SOE {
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
    /// Takes the next sequence number; returns the cumulative count of dropped frames.
    pub fn next(&mut self, sequence: u32) -> u64 {
        if let Some(last) = self.last {
            let gap = sequence.wrapping_sub(last);
            // A jump backwards (more than half the range) is a restarted stream, not 4 billion drops.
            if gap > 1 && gap < u32::MAX / 2 {
                self.dropped += (gap - 1) as u64;
            }
        }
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
        // End of frame (the default source): half an exposure earlier.
        assert_eq!(
            exposure_mid_ns(2, 500, mono, 10_000_000).unwrap(),
            2_000_500_000 - 5_000_000
        );
        // Start of exposure: half an exposure later.
        assert_eq!(
            exposure_mid_ns(2, 500, mono | flags::TSTAMP_SRC_SOE, 10_000_000).unwrap(),
            2_000_500_000 + 5_000_000
        );
        assert!(matches!(
            exposure_mid_ns(2, 0, 0x4000, 0),
            Err(BufferError::NotMonotonic(_))
        ));
    }

    #[test]
    fn sequence_gaps_count_as_drops_and_restarts_do_not() {
        let mut d = DropCounter::default();
        assert_eq!(d.next(10), 0);
        assert_eq!(d.next(11), 0);
        assert_eq!(d.next(14), 2);
        // Wraps around 2³².
        let mut w = DropCounter::default();
        w.next(u32::MAX - 1);
        assert_eq!(w.next(1), 2);
        // The driver restarted its count: not a drop.
        assert_eq!(d.next(0), 2);
        d.restart();
        assert_eq!(d.next(500), 2);
        assert_eq!(d.dropped(), 2);
    }
}
