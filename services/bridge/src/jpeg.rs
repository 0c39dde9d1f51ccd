//! A frame for viewers: its luma, every `scale`-th pixel of every `scale`-th row, as a grey JPEG. Pure.
//!
//! Grey because a viewer's preview needs no colour and the luma is every other byte of YUYV (no conversion);
//! subsampled rather than averaged because the preview is for looking at, not for measuring.

use crate::config::JpegConfig;
use gaze_common::msg::{FOURCC_MJPG, FOURCC_YUYV, FrameHeader};
use jpeg_encoder::{ColorType, Encoder};

/// The preview's header (its size, `MJPG`, `bytes_used` its length) and its bytes; `None` for a frame that
/// is not YUYV or does not fit its header.
pub fn preview(
    header: &FrameHeader,
    pixels: &[u8],
    cfg: JpegConfig,
) -> Option<(FrameHeader, Vec<u8>)> {
    let (w, h, stride) = (
        header.width as usize,
        header.height as usize,
        header.stride as usize,
    );
    let s = cfg.scale.max(1) as usize;
    if header.fourcc != FOURCC_YUYV
        || header
            .yuyv_bytes_needed()
            .is_none_or(|need| need > pixels.len())
    {
        return None;
    }
    let (ow, oh) = (w.div_ceil(s), h.div_ceil(s));
    let mut grey = Vec::with_capacity(ow * oh);
    for v in (0..h).step_by(s) {
        let row = &pixels[v * stride..];
        grey.extend((0..w).step_by(s).map(|u| row[2 * u]));
    }
    let mut out = Vec::new();
    Encoder::new(&mut out, cfg.quality)
        .encode(&grey, ow as u16, oh as u16, ColorType::Luma)
        .ok()?;
    let header = FrameHeader {
        width: ow as u32,
        height: oh as u32,
        stride: ow as u32,
        fourcc: FOURCC_MJPG,
        bytes_used: out.len() as u32,
        ..*header
    };
    Some((header, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A YUYV frame whose luma is a horizontal ramp, chroma 128.
    fn ramp(w: u32, h: u32) -> (FrameHeader, Vec<u8>) {
        let mut px = Vec::new();
        for _ in 0..h {
            for u in 0..w {
                px.extend([(u * 255 / (w - 1)) as u8, 128]);
            }
        }
        let header = FrameHeader {
            seq: 3,
            t_ns: 99,
            camera: 1,
            ..FrameHeader::yuyv(w, h)
        };
        (header, px)
    }

    #[test]
    fn the_preview_is_the_luma_at_the_scaled_size_and_keeps_the_frames_stamp() {
        let (h, px) = ramp(320, 240);
        let (ph, jpeg) = preview(
            &h,
            &px,
            JpegConfig {
                scale: 2,
                quality: 90,
            },
        )
        .unwrap();
        assert_eq!((ph.width, ph.height, ph.fourcc), (160, 120, FOURCC_MJPG));
        assert_eq!((ph.seq, ph.t_ns, ph.camera), (3, 99, 1));
        assert_eq!(ph.bytes_used as usize, jpeg.len());
        assert!(jpeg.len() < px.len() / 10, "{} bytes", jpeg.len());
        let mut d =
            zune_jpeg::JpegDecoder::new(zune_jpeg::zune_core::bytestream::ZCursor::new(&jpeg));
        let grey = d.decode().unwrap();
        let info = d.info().unwrap();
        assert_eq!((info.width, info.height), (160, 120));
        // The ramp survives: dark on the left, bright on the right (one row, every channel the decoder gave).
        let ch = grey.len() / (160 * 120);
        let (left, right) = (grey[0], grey[(159) * ch]);
        assert!(left < 20 && right > 235, "{left} {right}");
    }

    #[test]
    fn a_frame_that_is_not_yuyv_or_too_short_has_no_preview() {
        let (h, px) = ramp(8, 4);
        let cfg = JpegConfig {
            scale: 1,
            quality: 50,
        };
        assert!(preview(&h, &px, cfg).is_some());
        assert!(
            preview(
                &FrameHeader {
                    fourcc: FOURCC_MJPG,
                    ..h
                },
                &px,
                cfg
            )
            .is_none()
        );
        assert!(preview(&h, &px[..px.len() - 1], cfg).is_none());
        // An odd size rounds up: every scale-th pixel from the first.
        let (h, px) = ramp(9, 5);
        let (ph, _) = preview(
            &h,
            &px,
            JpegConfig {
                scale: 2,
                quality: 50,
            },
        )
        .unwrap();
        assert_eq!((ph.width, ph.height), (5, 3));
    }
}
