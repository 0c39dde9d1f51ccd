//! Motion-JPEG frames decoded to YUYV, for cameras that offer the configured size and rate only as MJPG.
//!
//! A frame without Huffman tables (as UVC cameras send them) gets the standard ones (`huffman`); zune-jpeg
//! decodes to interleaved YCbCr (no RGB round trip); `pack_yuyv` then writes it out as YUYV, the chroma of
//! each pixel pair averaged, straight into the frame's shared-memory slot.

use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("JPEG: {0}")]
    Jpeg(String),
    #[error("JPEG is {got_w}×{got_h}, the stream was negotiated at {want_w}×{want_h}")]
    Size {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
}

/// Decodes MJPG frames of one size, reusing its buffer.
#[derive(Debug)]
pub struct MjpgDecoder {
    width: u32,
    height: u32,
    ycbcr: Vec<u8>,
    /// A frame with the Huffman tables it left out.
    with_tables: Vec<u8>,
}

impl MjpgDecoder {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            ycbcr: vec![0; width as usize * height as usize * 3],
            with_tables: Vec::new(),
        }
    }

    /// Decodes one JPEG to YCbCr in the decoder's buffer (checked before a frame slot is loaned, so a bad
    /// frame is never published).
    pub fn decode(&mut self, jpeg: &[u8]) -> Result<&[u8], DecodeError> {
        let jpeg = crate::huffman::with_tables(jpeg, &mut self.with_tables);
        let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::YCbCr);
        let mut dec = JpegDecoder::new_with_options(ZCursor::new(jpeg), opts);
        dec.decode_headers()
            .map_err(|e| DecodeError::Jpeg(format!("{e:?}")))?;
        let info = dec
            .info()
            .ok_or_else(|| DecodeError::Jpeg("no image header".into()))?;
        let (w, h) = (info.width as u32, info.height as u32);
        if (w, h) != (self.width, self.height) {
            return Err(DecodeError::Size {
                got_w: w,
                got_h: h,
                want_w: self.width,
                want_h: self.height,
            });
        }
        dec.decode_into(&mut self.ycbcr)
            .map_err(|e| DecodeError::Jpeg(format!("{e:?}")))?;
        Ok(&self.ycbcr)
    }

    /// Bytes of the YUYV frame `pack_yuyv` writes.
    pub fn yuyv_len(&self) -> usize {
        self.width as usize * self.height as usize * 2
    }
}

/// Interleaved YCbCr (3 bytes a pixel, even width) → YUYV (stride = 2·width).
pub fn pack_yuyv(ycbcr: &[u8], out: &mut [u8]) {
    for (px, o) in ycbcr.chunks_exact(6).zip(out.chunks_exact_mut(4)) {
        o[0] = px[0];
        o[1] = (px[1] as u16 + px[4] as u16).div_ceil(2) as u8;
        o[2] = px[3];
        o[3] = (px[2] as u16 + px[5] as u16).div_ceil(2) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_averages_chroma_per_pair() {
        let ycbcr = [10, 100, 200, 20, 102, 210];
        let mut out = [0u8; 4];
        pack_yuyv(&ycbcr, &mut out);
        assert_eq!(out, [10, 101, 20, 205]);
    }

    /// The fixture (see tests/data/README.md): quadrants of known colour, 4:2:2 like a webcam's MJPG.
    const FIXTURE: &[u8] = include_bytes!("../tests/data/two-frames-32x16.mjpg");

    /// Full-range BT.601 (JFIF) of an RGB colour: (Y, Cb, Cr).
    fn ycbcr(r: f64, g: f64, b: f64) -> [f64; 3] {
        [
            0.299 * r + 0.587 * g + 0.114 * b,
            128.0 - 0.168736 * r - 0.331264 * g + 0.5 * b,
            128.0 + 0.5 * r - 0.418688 * g - 0.081312 * b,
        ]
    }

    #[test]
    fn a_real_mjpg_frame_decodes_to_the_right_yuyv() {
        let frames = crate::source::split_mjpeg(FIXTURE).unwrap();
        assert_eq!(frames.len(), 2);
        let mut d = MjpgDecoder::new(32, 16);
        let (a, b) = frames[0];
        let ycc = d.decode(&FIXTURE[a..b]).unwrap().to_vec();
        let mut out = vec![0u8; d.yuyv_len()];
        pack_yuyv(&ycc, &mut out);
        // Pixel pair in the middle of each quadrant: (u, v) → expected colour.
        let quadrants = [
            ((4, 2), ycbcr(200.0, 40.0, 40.0)),
            ((24, 2), ycbcr(128.0, 128.0, 128.0)),
            ((4, 12), ycbcr(240.0, 240.0, 240.0)),
            ((24, 12), ycbcr(16.0, 16.0, 16.0)),
        ];
        for ((u, v), want) in quadrants {
            let i = (v * 32 + u) * 2;
            let got = [out[i], out[i + 1], out[i + 3]].map(|x| x as f64);
            for c in 0..3 {
                assert!(
                    (got[c] - want[c]).abs() < 4.0,
                    "({u},{v}) channel {c}: {got:?} vs {want:?}"
                );
            }
            assert!((out[i + 2] as f64 - want[0]).abs() < 4.0);
        }
        // The second frame is the first mirrored: red is now top right.
        let (a, b) = frames[1];
        let ycc = d.decode(&FIXTURE[a..b]).unwrap();
        assert!(ycc[(2 * 32 + 28) * 3 + 2] > 190, "Cr of top right");
        assert!(ycc[(2 * 32 + 2) * 3 + 2] < 135, "Cr of top left");
    }

    /// The fixture with its DHT segments stripped (see tests/data/README.md), as UVC cameras send frames.
    const NO_DHT: &[u8] = include_bytes!("../tests/data/two-frames-32x16-no-dht.mjpg");

    #[test]
    fn frames_without_huffman_tables_decode_to_the_same_pixels() {
        let with = crate::source::split_mjpeg(FIXTURE).unwrap();
        let without = crate::source::split_mjpeg(NO_DHT).unwrap();
        assert_eq!(without.len(), 2);
        let mut d = MjpgDecoder::new(32, 16);
        for ((a, b), (c, e)) in with.into_iter().zip(without) {
            assert!(!crate::jpeg::header(NO_DHT, c).unwrap().has_dht);
            // zune-jpeg alone cannot decode it.
            let mut bare = JpegDecoder::new(ZCursor::new(&NO_DHT[c..e]));
            assert!(bare.decode().is_err());
            let want = d.decode(&FIXTURE[a..b]).unwrap().to_vec();
            assert_eq!(d.decode(&NO_DHT[c..e]).unwrap(), &want[..]);
        }
    }

    #[test]
    fn a_jpeg_of_another_size_is_refused() {
        let (a, b) = crate::source::split_mjpeg(FIXTURE).unwrap()[0];
        let mut d = MjpgDecoder::new(320, 240);
        assert!(matches!(
            d.decode(&FIXTURE[a..b]),
            Err(DecodeError::Size {
                got_w: 32,
                got_h: 16,
                ..
            })
        ));
    }

    #[test]
    fn a_truncated_jpeg_is_an_error() {
        let (a, b) = crate::source::split_mjpeg(FIXTURE).unwrap()[0];
        let mut d = MjpgDecoder::new(32, 16);
        assert!(d.decode(&FIXTURE[a..a + (b - a) / 2]).is_err());
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let mut d = MjpgDecoder::new(32, 16);
        assert!(matches!(d.decode(&[0u8; 100]), Err(DecodeError::Jpeg(_))));
        assert!(matches!(d.decode(&[]), Err(DecodeError::Jpeg(_))));
    }
}
