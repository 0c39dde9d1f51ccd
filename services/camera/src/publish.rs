//! From a captured frame to a published one: the header (sequence, drops, mid-exposure time, size, stride,
//! fourcc) and the pixels, written once into the loaned shared-memory slice as the YUYV the bus carries
//! (stride 2·width: padded rows lose their padding, YU12 is interleaved, MJPG decoded).

use crate::buffer::DropCounter;
use crate::mjpg::{DecodeError, MjpgDecoder, pack_yuyv};
use crate::pixels::{copy_yuyv, yu12_to_yuyv};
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

/// Where frames go: the frame service, or in a unit test a `Vec` that keeps them.
pub trait FrameSink {
    /// Loans `header.bytes_used` bytes, lets `fill` write every one of them, sends.
    fn send_with(
        &mut self,
        header: FrameHeader,
        fill: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), BusError>;
}

impl FrameSink for &FramePub {
    fn send_with(
        &mut self,
        header: FrameHeader,
        fill: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), BusError> {
        FramePub::send_with(self, header, |buf| fill(buf)).map(drop)
    }
}

#[cfg(test)]
impl FrameSink for Vec<(FrameHeader, Vec<u8>)> {
    fn send_with(
        &mut self,
        header: FrameHeader,
        fill: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), BusError> {
        let mut px = vec![0; header.bytes_used as usize];
        fill(&mut px);
        self.push((header, px));
        Ok(())
    }
}

/// The pixels of a frame ready to be written into its slot.
pub enum Pixels<'a> {
    /// YUYV as captured, rows of `stride` bytes.
    Yuyv { data: &'a [u8], stride: usize },
    /// Planar YUV 4:2:0 as captured, Y rows of `stride` bytes.
    Yu12 { data: &'a [u8], stride: usize },
    /// Decoded YCbCr.
    Decoded(&'a [u8]),
}

impl Pixels<'_> {
    /// Writes the frame, `width`×`height`, as packed YUYV into `out`.
    pub fn write(&self, width: usize, height: usize, out: &mut [u8]) {
        match *self {
            Pixels::Yuyv { data, stride } => copy_yuyv(data, width, stride, out),
            Pixels::Yu12 { data, stride } => yu12_to_yuyv(data, width, height, stride, out),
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
            Encoding::Yuyv { .. } | Encoding::Yu12 { .. } => None,
        };
        Self {
            eye,
            format,
            seq: 0,
            drops: DropCounter::default(),
            decoder,
        }
    }

    /// Cumulative frames dropped by the source or skipped to publish a newer one.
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
        let pixels = match (&mut self.decoder, self.format.encoding) {
            (Some(dec), _) => Pixels::Decoded(dec.decode(cap.data)?),
            (None, Encoding::Yuyv { stride }) => Pixels::Yuyv {
                data: cap.data,
                stride: stride as usize,
            },
            (None, Encoding::Yu12 { stride }) => Pixels::Yu12 {
                data: cap.data,
                stride: stride as usize,
            },
            (None, Encoding::Mjpg) => unreachable!("MJPG streams always have a decoder"),
        };
        self.seq += 1;
        let dropped = self.drops.next(cap.sequence, cap.skipped);
        Ok((
            FrameHeader {
                seq: self.seq,
                t_ns: cap.t_ns,
                dropped,
                camera: self.eye.index() as u32,
                width: self.format.width,
                height: self.format.height,
                stride: 2 * self.format.width,
                fourcc: FOURCC_YUYV,
                bytes_used: self.format.published_bytes() as u32,
            },
            pixels,
        ))
    }

    /// Publishes one frame: one write into the loaned slot, none after.
    pub fn publish(
        &mut self,
        cap: &Captured<'_>,
        out: &mut impl FrameSink,
    ) -> Result<FrameHeader, PublishError> {
        let (w, h) = (self.format.width as usize, self.format.height as usize);
        let (hdr, pixels) = self.prepare(cap)?;
        out.send_with(hdr, &mut |buf| pixels.write(w, h, buf))?;
        Ok(hdr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers_carry_sequence_drops_time_and_the_published_layout() {
        // 4×2 YUYV captured with rows padded to 10 bytes: published packed, stride 8.
        let fmt = StreamFormat {
            width: 4,
            height: 2,
            encoding: Encoding::Yuyv { stride: 10 },
        };
        let mut p = FramePublisher::new(Eye::Right, fmt);
        let data: Vec<u8> = (0..20).collect();
        let cap = |sequence, skipped| Captured {
            t_ns: 99,
            sequence,
            skipped,
            data: &data,
        };
        let mut out: Vec<(FrameHeader, Vec<u8>)> = Vec::new();
        let h = p.publish(&cap(5, 0), &mut out).unwrap();
        assert_eq!((h.seq, h.dropped, h.t_ns, h.camera), (1, 0, 99, 1));
        assert_eq!((h.width, h.height, h.stride, h.bytes_used), (4, 2, 8, 16));
        assert_eq!(h.fourcc, FOURCC_YUYV);
        let want: Vec<u8> = (0..8).chain(10..18).collect();
        assert_eq!(out[0].1, want);
        let h = p.publish(&cap(8, 2), &mut out).unwrap();
        assert_eq!((h.seq, h.dropped), (2, 2));
    }
}
