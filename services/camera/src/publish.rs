//! From a captured frame to a published one: the header (sequence, drops, mid-exposure time, size, stride,
//! fourcc) and the pixels, written once into the loaned shared-memory slice.

use crate::buffer::DropCounter;
use crate::mjpg::{DecodeError, MjpgDecoder, pack_yuyv};
use crate::source::{Captured, Encoding, StreamFormat};
use gaze_common::bus::{BusError, FramePub};
use gaze_common::msg::{Eye, FOURCC_YUYV, FrameHeader};

#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    #[error(transparent)]
    Decode(#[from] DecodeError),
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// The pixels of a frame ready to be written into its slot.
pub enum Pixels<'a> {
    /// YUYV as captured: copied as is.
    Raw(&'a [u8]),
    /// Decoded YCbCr, packed to YUYV on the way in.
    Decoded(&'a [u8]),
}

impl Pixels<'_> {
    pub fn write(&self, out: &mut [u8]) {
        match self {
            Pixels::Raw(d) => out.copy_from_slice(d),
            Pixels::Decoded(ycbcr) => pack_yuyv(ycbcr, out),
        }
    }
}

/// Turns one camera's captured frames into published ones.
pub struct FramePublisher {
    eye: Eye,
    format: StreamFormat,
    seq: u64,
    drops: DropCounter,
    decoder: Option<MjpgDecoder>,
}

impl FramePublisher {
    pub fn new(eye: Eye, format: StreamFormat) -> Self {
        let decoder = match format.encoding {
            Encoding::Mjpg => Some(MjpgDecoder::new(format.width, format.height)),
            Encoding::Yuyv { .. } => None,
        };
        Self {
            eye,
            format,
            seq: 0,
            drops: DropCounter::default(),
            decoder,
        }
    }

    /// The largest frame this publishes (size the shared-memory segment with it).
    pub fn max_frame_bytes(&self) -> usize {
        match self.format.encoding {
            Encoding::Yuyv { stride } => stride as usize * self.format.height as usize,
            Encoding::Mjpg => self.format.width as usize * self.format.height as usize * 2,
        }
    }

    /// Cumulative frames dropped by the source.
    pub fn dropped(&self) -> u64 {
        self.drops.dropped()
    }

    /// The source reopened (possibly in another format): its sequence numbers start over; ours and the
    /// drop count go on.
    pub fn source_restarted(&mut self, format: StreamFormat) {
        self.drops.restart();
        if format != self.format {
            let Self { seq, drops, .. } = std::mem::replace(self, Self::new(self.eye, format));
            self.seq = seq;
            self.drops = drops;
        }
    }

    /// The header and pixels of a captured frame (decoding MJPG first, so a bad JPEG is never published).
    pub fn prepare<'a>(
        &'a mut self,
        cap: &Captured<'a>,
    ) -> Result<(FrameHeader, Pixels<'a>), DecodeError> {
        let (stride, pixels) = match (&mut self.decoder, self.format.encoding) {
            (Some(dec), _) => (
                2 * self.format.width,
                Pixels::Decoded(dec.decode(cap.data)?),
            ),
            (None, Encoding::Yuyv { stride }) => (stride, Pixels::Raw(cap.data)),
            (None, Encoding::Mjpg) => unreachable!("MJPG streams always have a decoder"),
        };
        let bytes_used = match &pixels {
            Pixels::Raw(d) => d.len(),
            Pixels::Decoded(_) => self.format.width as usize * self.format.height as usize * 2,
        } as u32;
        self.seq += 1;
        let dropped = self.drops.next(cap.sequence);
        Ok((
            FrameHeader {
                seq: self.seq,
                t_ns: cap.t_ns,
                dropped,
                camera: self.eye.index() as u32,
                width: self.format.width,
                height: self.format.height,
                stride,
                fourcc: FOURCC_YUYV,
                bytes_used,
            },
            pixels,
        ))
    }

    /// Publishes one frame: one write into the loaned slot, none after.
    pub fn publish(
        &mut self,
        cap: &Captured<'_>,
        out: &FramePub,
    ) -> Result<FrameHeader, PublishError> {
        let (hdr, pixels) = self.prepare(cap)?;
        out.send_with(hdr, |buf| pixels.write(buf))?;
        Ok(hdr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers_carry_sequence_drops_time_and_layout() {
        let fmt = StreamFormat {
            width: 4,
            height: 2,
            encoding: Encoding::Yuyv { stride: 10 },
        };
        let mut p = FramePublisher::new(Eye::Right, fmt);
        assert_eq!(p.max_frame_bytes(), 20);
        let data = [7u8; 20];
        let cap = |sequence| Captured {
            t_ns: 99,
            sequence,
            data: &data,
        };
        let (h, px) = p.prepare(&cap(5)).unwrap();
        assert_eq!((h.seq, h.dropped, h.t_ns, h.camera), (1, 0, 99, 1));
        assert_eq!((h.width, h.height, h.stride, h.bytes_used), (4, 2, 10, 20));
        assert_eq!(h.fourcc, FOURCC_YUYV);
        let mut out = [0u8; 20];
        px.write(&mut out);
        assert_eq!(out, data);
        let (h, _) = p.prepare(&cap(8)).unwrap();
        assert_eq!((h.seq, h.dropped), (2, 2));
    }
}
