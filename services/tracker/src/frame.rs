//! A checked view of a YUYV frame as it arrives from shared memory (no copy).

use gaze_common::msg::{FOURCC_YUYV, FrameHeader};

/// Why a frame was rejected. Every rejection is counted by the service.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("pixel format {0:?} is not YUYV")]
    Format(String),
    #[error("frame is {got_w}×{got_h}, the tracker is calibrated for {want_w}×{want_h}")]
    Size {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("stride {stride} is less than 2 × width {width}")]
    Stride { stride: u32, width: u32 },
    #[error("payload has {got} bytes, header says {bytes_used} and the rows need {need}")]
    Truncated {
        got: usize,
        bytes_used: u32,
        need: usize,
    },
}

/// Readable name of a fourcc for messages.
pub fn fourcc_name(fourcc: u32) -> String {
    fourcc
        .to_le_bytes()
        .iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
        .collect()
}

/// YUYV 4:2:2: per pixel pair `Y0 U Y1 V`, rows `stride` bytes apart.
#[derive(Debug, Clone, Copy)]
pub struct Yuyv<'a> {
    pub width: usize,
    pub height: usize,
    stride: usize,
    data: &'a [u8],
}

impl<'a> Yuyv<'a> {
    /// Checks the header against the expected size and the payload against the header.
    pub fn new(
        hdr: &FrameHeader,
        data: &'a [u8],
        want_w: u32,
        want_h: u32,
    ) -> Result<Self, FrameError> {
        if hdr.fourcc != FOURCC_YUYV {
            return Err(FrameError::Format(fourcc_name(hdr.fourcc)));
        }
        if (hdr.width, hdr.height) != (want_w, want_h) {
            return Err(FrameError::Size {
                got_w: hdr.width,
                got_h: hdr.height,
                want_w,
                want_h,
            });
        }
        let Some(need) = hdr.yuyv_bytes_needed() else {
            return Err(FrameError::Stride {
                stride: hdr.stride,
                width: hdr.width,
            });
        };
        let (w, h, stride) = (hdr.width as usize, hdr.height as usize, hdr.stride as usize);
        if data.len() != hdr.bytes_used as usize || data.len() < need {
            return Err(FrameError::Truncated {
                got: data.len(),
                bytes_used: hdr.bytes_used,
                need,
            });
        }
        Ok(Self {
            width: w,
            height: h,
            stride,
            data,
        })
    }

    /// Luma of pixel (u, v).
    #[inline]
    pub fn y(&self, u: usize, v: usize) -> u8 {
        self.data[v * self.stride + 2 * u]
    }

    /// Red-difference chroma (Cr) of pixel pair `pair` (pixels 2·pair and 2·pair+1) in row v.
    #[inline]
    pub fn cr(&self, pair: usize, v: usize) -> u8 {
        self.data[v * self.stride + 4 * pair + 3]
    }

    /// Row v's bytes (2·width of them).
    #[inline]
    pub fn row(&self, v: usize) -> &'a [u8] {
        &self.data[v * self.stride..v * self.stride + 2 * self.width]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hdr(w: u32, h: u32) -> FrameHeader {
        FrameHeader::yuyv(w, h)
    }

    #[test]
    fn accepts_a_matching_frame_and_reads_channels() {
        let mut data = vec![0u8; 8 * 2 * 2];
        data[16 + 4 + 3] = 200; // row 1, pair 1, Cr
        data[16 + 2 * 3] = 77; // row 1, pixel 3, Y
        let f = Yuyv::new(&hdr(8, 2), &data, 8, 2).unwrap();
        assert_eq!(f.cr(1, 1), 200);
        assert_eq!(f.y(3, 1), 77);
    }

    #[test]
    fn rejects_wrong_format_size_stride_and_length() {
        let data = vec![0u8; 8 * 2 * 2];
        let mjpg = FrameHeader {
            fourcc: gaze_common::msg::FOURCC_MJPG,
            ..hdr(8, 2)
        };
        assert_eq!(
            Yuyv::new(&mjpg, &data, 8, 2).unwrap_err(),
            FrameError::Format("MJPG".into())
        );
        assert!(matches!(
            Yuyv::new(&hdr(8, 2), &data, 16, 2),
            Err(FrameError::Size { want_w: 16, .. })
        ));
        let narrow = FrameHeader {
            stride: 10,
            ..hdr(8, 2)
        };
        assert!(matches!(
            Yuyv::new(&narrow, &data, 8, 2),
            Err(FrameError::Stride { .. })
        ));
        assert!(matches!(
            Yuyv::new(&hdr(8, 2), &data[..20], 8, 2),
            Err(FrameError::Truncated { got: 20, .. })
        ));
    }

    #[test]
    fn padded_rows_are_read_at_the_stride() {
        let h = FrameHeader {
            stride: 20,
            bytes_used: 36,
            ..hdr(8, 2)
        };
        let mut data = vec![0u8; 36];
        data[20] = 9;
        let f = Yuyv::new(&h, &data, 8, 2).unwrap();
        assert_eq!(f.y(0, 1), 9);
        assert_eq!(f.row(1).len(), 16);
    }
}
