//! Where frames come from: a V4L2 device (`camera`) or a file of frames (`FileSource`), behind one trait so
//! the publishing path is the same for both.

use crate::buffer::BufferError;
use gaze_common::clock::{now_ns, sleep_until_ns};
use std::path::Path;
use std::time::Duration;

/// How the source's frames are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// YUYV with this many bytes per row.
    Yuyv { stride: u32 },
    /// Planar YUV 4:2:0 (Y, then Cb, then Cr) with this many bytes per Y row, half as many per chroma row.
    Yu12 { stride: u32 },
    /// One JPEG per frame.
    Mjpg,
}

/// The negotiated stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamFormat {
    pub width: u32,
    pub height: u32,
    pub encoding: Encoding,
}

impl StreamFormat {
    /// Bytes of an uncompressed frame (None for MJPG, whose size varies).
    pub fn raw_frame_bytes(&self) -> Option<usize> {
        let h = self.height as usize;
        match self.encoding {
            Encoding::Yuyv { stride } => Some(stride as usize * h),
            Encoding::Yu12 { stride } => {
                let s = stride as usize;
                Some(s * h + 2 * (s / 2) * h.div_ceil(2))
            }
            Encoding::Mjpg => None,
        }
    }

    /// Bytes of the frame as published: YUYV without padding, whatever it was captured in.
    pub fn published_bytes(&self) -> usize {
        2 * self.width as usize * self.height as usize
    }
}

/// One captured frame, borrowed from the source until the next call.
#[derive(Debug)]
pub struct Captured<'a> {
    /// Middle of the exposure, CLOCK_MONOTONIC ns.
    pub t_ns: u64,
    /// The source's own frame counter (gaps are dropped frames).
    pub sequence: u32,
    /// Newer frames were waiting: this many older ones were skipped to publish this one.
    pub skipped: u32,
    pub data: &'a [u8],
}

/// What a wait for the next frame gave.
#[derive(Debug)]
pub enum Next<'a> {
    Frame(Captured<'a>),
    /// No frame within the wait (or a signal cut it short): ask again.
    Idle,
    /// The stream broke and was restarted in place (why is given); frames follow.
    Restarted(std::io::Error),
}

#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// This frame is bad; the stream goes on.
    #[error(transparent)]
    Frame(#[from] BufferError),
    /// The device is gone (or broken beyond a restart of its stream): reopen it.
    #[error("{what}: {source}")]
    Lost {
        what: String,
        source: std::io::Error,
    },
    #[error("end of the frame file")]
    End,
    /// No frame for this many ms: the device is reopened.
    #[error("no frame for {0} ms")]
    Silent(u64),
    #[error("{0}")]
    File(String),
}

pub trait FrameSource {
    fn format(&self) -> StreamFormat;
    /// The next frame, waiting up to `wait` for it (a file source paces itself instead).
    fn next_frame(&mut self, wait: Duration) -> Result<Next<'_>, SourceError>;
}

/// Frames from a file, paced at a frame rate and stamped with the time they are "exposed": raw YUYV frames
/// back to back (`ffmpeg -f rawvideo -pix_fmt yuyv422`), or a Motion-JPEG stream (`ffmpeg -f mjpeg`).
pub struct FileSource {
    format: StreamFormat,
    data: Vec<u8>,
    /// Byte ranges of the frames in `data`.
    frames: Vec<(usize, usize)>,
    next: usize,
    repeat: bool,
    period_ns: u64,
    next_t_ns: u64,
    sequence: u32,
}

impl FileSource {
    pub fn open(
        path: &Path,
        format: StreamFormat,
        fps: f64,
        repeat: bool,
    ) -> Result<Self, SourceError> {
        let data = std::fs::read(path)
            .map_err(|e| SourceError::File(format!("read {}: {e}", path.display())))?;
        Self::from_bytes(data, format, fps, repeat)
            .map_err(|e| SourceError::File(format!("{}: {e}", path.display())))
    }

    pub fn from_bytes(
        data: Vec<u8>,
        format: StreamFormat,
        fps: f64,
        repeat: bool,
    ) -> Result<Self, String> {
        let frames = match format.raw_frame_bytes() {
            Some(n) => {
                if n == 0 || data.is_empty() || !data.len().is_multiple_of(n) {
                    return Err(format!(
                        "{} bytes is not a whole number of {n}-byte frames",
                        data.len()
                    ));
                }
                (0..data.len() / n).map(|i| (i * n, (i + 1) * n)).collect()
            }
            None => split_mjpeg(&data)?,
        };
        if !(fps > 0.0 && fps.is_finite()) {
            return Err(format!("frame rate {fps} must be positive"));
        }
        Ok(Self {
            format,
            data,
            frames,
            next: 0,
            repeat,
            period_ns: (1e9 / fps) as u64,
            next_t_ns: now_ns(),
            sequence: 0,
        })
    }

    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }
}

impl FrameSource for FileSource {
    fn format(&self) -> StreamFormat {
        self.format
    }

    fn next_frame(&mut self, _wait: Duration) -> Result<Next<'_>, SourceError> {
        if self.next == self.frames.len() {
            if !self.repeat {
                return Err(SourceError::End);
            }
            self.next = 0;
        }
        sleep_until_ns(self.next_t_ns);
        let t_ns = self.next_t_ns;
        // Paced on a fixed grid; after a stall, start a new grid instead of bursting to catch up.
        self.next_t_ns = (self.next_t_ns + self.period_ns).max(now_ns());
        let (a, b) = self.frames[self.next];
        self.next += 1;
        self.sequence = self.sequence.wrapping_add(1);
        Ok(Next::Frame(Captured {
            t_ns,
            sequence: self.sequence,
            skipped: 0,
            data: &self.data[a..b],
        }))
    }
}

/// Splits a Motion-JPEG stream into its JPEGs: each starts with SOI (FF D8); its header is walked up to SOS
/// (`jpeg::header`), and the entropy-coded data runs to the EOI (FF D9), where a 0xFF in the data is always
/// followed by 00 or a restart marker.
pub fn split_mjpeg(data: &[u8]) -> Result<Vec<(usize, usize)>, String> {
    let mut frames = Vec::new();
    let mut i = 0;
    while i < data.len() {
        let start = i;
        i = crate::jpeg::header(data, start)?.scan;
        // Entropy-coded data up to EOI.
        loop {
            let pair = data
                .get(i..i + 2)
                .ok_or_else(|| format!("JPEG at byte {start} has no end (FF D9)"))?;
            if pair == [0xFF, 0xD9] {
                i += 2;
                break;
            }
            i += 1;
        }
        frames.push((start, i));
    }
    if frames.is_empty() {
        return Err("no frames".into());
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn yuyv(w: u32, h: u32) -> StreamFormat {
        StreamFormat {
            width: w,
            height: h,
            encoding: Encoding::Yuyv { stride: 2 * w },
        }
    }

    #[test]
    fn raw_file_gives_its_frames_in_order_then_ends_or_repeats() {
        let data: Vec<u8> = (0..3u8).flat_map(|i| [i; 8]).collect();
        let mut s = FileSource::from_bytes(data.clone(), yuyv(2, 2), 1000.0, false).unwrap();
        assert_eq!(s.frame_count(), 3);
        let mut firsts = vec![];
        let mut last_t = 0;
        while let Ok(Next::Frame(f)) = s.next_frame(Duration::ZERO) {
            assert_eq!(f.data.len(), 8);
            assert!(f.t_ns > last_t);
            last_t = f.t_ns;
            firsts.push((f.data[0], f.sequence));
        }
        assert_eq!(firsts, [(0, 1), (1, 2), (2, 3)]);
        assert!(matches!(
            s.next_frame(Duration::ZERO),
            Err(SourceError::End)
        ));
        let mut r = FileSource::from_bytes(data, yuyv(2, 2), 1000.0, true).unwrap();
        let seen: Vec<u8> = (0..5)
            .map(|_| match r.next_frame(Duration::ZERO) {
                Ok(Next::Frame(f)) => f.data[0],
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(seen, [0, 1, 2, 0, 1]);
    }

    #[test]
    fn partial_raw_frames_are_refused() {
        let e = FileSource::from_bytes(vec![0; 10], yuyv(2, 2), 15.0, false)
            .err()
            .unwrap();
        assert!(e.contains("10 bytes"), "{e}");
    }

    #[test]
    fn mjpeg_stream_splits_at_frame_ends_not_at_ff_bytes_inside() {
        // SOI, a comment segment containing FF D9, SOS header, data with a stuffed FF 00, EOI.
        let jpeg = [
            0xFF, 0xD8, 0xFF, 0xFE, 0x00, 0x04, 0xFF, 0xD9, 0xFF, 0xDA, 0x00, 0x02, 0x12, 0xFF,
            0x00, 0x34, 0xFF, 0xD9,
        ];
        let mut two = jpeg.to_vec();
        two.extend_from_slice(&jpeg);
        assert_eq!(split_mjpeg(&two).unwrap(), [(0, 18), (18, 36)]);
        assert!(split_mjpeg(&two[..30]).unwrap_err().contains("no end"));
        assert!(
            split_mjpeg(&[0x00, 0x01])
                .unwrap_err()
                .contains("no JPEG start")
        );
    }
}
