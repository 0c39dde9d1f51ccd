//! Raw frames to the YUYV the bus carries (docs/design.md: stride 2·width, no padding), written once
//! into the frame's slot: padded YUYV rows copied without their padding, planar YU12 interleaved.

/// YUYV rows of `stride` bytes (at least 2·width) → packed rows of 2·width.
pub fn copy_yuyv(src: &[u8], width: usize, stride: usize, out: &mut [u8]) {
    let row = 2 * width;
    for (o, s) in out.chunks_exact_mut(row).zip(src.chunks(stride)) {
        o.copy_from_slice(&s[..row]);
    }
}

/// Planar YUV 4:2:0 (Y rows of `stride` bytes, then Cb and Cr rows of stride/2, one per two Y rows) →
/// packed YUYV, each chroma sample shared by the two rows it covers.
pub fn yu12_to_yuyv(src: &[u8], width: usize, height: usize, stride: usize, out: &mut [u8]) {
    let cstride = stride / 2;
    let (y, chroma) = src.split_at(stride * height);
    let (cb, cr) = chroma.split_at(cstride * height.div_ceil(2));
    for (r, o) in out.chunks_exact_mut(2 * width).take(height).enumerate() {
        let yr = &y[r * stride..];
        let (br, rr) = (&cb[(r / 2) * cstride..], &cr[(r / 2) * cstride..]);
        for (p, px) in o.chunks_exact_mut(4).enumerate() {
            px.copy_from_slice(&[yr[2 * p], br[p], yr[2 * p + 1], rr[p]]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_yuyv_rows_lose_their_padding() {
        // 2×2 pixels, rows of 4 bytes padded to 6 (padding 0xEE).
        let src = [1, 2, 3, 4, 0xEE, 0xEE, 5, 6, 7, 8, 0xEE, 0xEE];
        let mut out = [0u8; 8];
        copy_yuyv(&src, 2, 6, &mut out);
        assert_eq!(out, [1, 2, 3, 4, 5, 6, 7, 8]);
        // Unpadded: a plain copy.
        let mut same = [0u8; 8];
        copy_yuyv(&out, 2, 4, &mut same);
        assert_eq!(same, out);
    }

    #[test]
    fn yu12_is_interleaved_with_its_chroma_shared_by_row_pairs() {
        // 4×2 pixels, Y rows padded to 6 bytes (chroma rows to 3): Y 10.., Cb 100.., Cr 200...
        let y = [10, 11, 12, 13, 0, 0, 20, 21, 22, 23, 0, 0];
        let cb = [100, 101, 0];
        let cr = [200, 201, 0];
        let src: Vec<u8> = [&y[..], &cb, &cr].concat();
        let mut out = [0u8; 16];
        yu12_to_yuyv(&src, 4, 2, 6, &mut out);
        assert_eq!(
            out,
            [
                10, 100, 11, 200, 12, 101, 13, 201, //
                20, 100, 21, 200, 22, 101, 23, 201,
            ]
        );
    }

    #[test]
    fn yu12_of_an_odd_height_has_a_chroma_row_for_its_last_row() {
        // 2×3: chroma rows for Y rows 0–1 and 2.
        let src = [1, 2, 3, 4, 5, 6, 50, 51, 60, 61];
        let mut out = [0u8; 12];
        yu12_to_yuyv(&src, 2, 3, 2, &mut out);
        assert_eq!(out, [1, 50, 2, 60, 3, 50, 4, 60, 5, 51, 6, 61]);
    }
}
