//! What a sample looks like on zenoh. No protocol of our own: zenoh carries the payload, its encoding and an
//! attachment; this module only says which bytes go in each. Pure.
//!
//! - A message's payload is its bytes as on the bus: every message is `#[repr(C)]` plain data without
//!   implicit padding (docs/design.md, "Messages": padding is an explicit `_pad` field), so its bytes are its
//!   value; the encoding is `application/octet-stream` with the iceoryx2 type name as schema
//!   (`application/octet-stream;gaze.TargetObs.v1`), which an importer checks as iceoryx2 checks the type
//!   name: another version is refused.
//! - A frame's payload is its pixels (raw YUYV, or a JPEG), and its `FrameHeader` is in the attachment.
//! - Every attachment starts with the time the bridge handed the sample to zenoh (CLOCK_MONOTONIC ns), for
//!   the latency across a link whose two ends share a clock (network namespaces on one machine; between two
//!   machines the figure means nothing and is not used).

use gaze_common::msg::*;
use gaze_common::topics::Message;
use iceoryx2::prelude::ZeroCopySend;
use std::mem::{offset_of, size_of};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("encoding {got:?}, expected {want:?}")]
    Encoding { got: String, want: String },
    #[error("{got} bytes, a {what} has {want}")]
    Size {
        got: usize,
        want: usize,
        what: &'static str,
    },
    #[error("byte {offset} is {value}, not a bool")]
    NotBool { offset: usize, value: u8 },
    #[error("no attachment")]
    NoAttachment,
    #[error("frame: {0}")]
    Frame(String),
}

/// A message that crosses zenoh as its own bytes.
pub trait Wire: Message {
    /// Offsets of the `bool` fields: the only fields some byte values are not valid for.
    const BOOLS: &'static [usize] = &[];

    fn type_name() -> &'static str {
        // SAFETY: returns the `#[type_name]` string; no other effect.
        unsafe { <Self as ZeroCopySend>::type_name() }
    }

    /// Makes an imported message the importing bridge's own where the message names its sender: an
    /// observation becomes the observation of the tracker the bridge stands in for (its `--tracker-id`).
    fn claim(&mut self, _tracker_id: u32) {}
}

impl Wire for ImuSample {}
impl Wire for TargetObs {
    const BOOLS: &'static [usize] = &[
        offset_of!(TargetObs, found),
        offset_of!(TargetObs, has_roll),
    ];

    fn claim(&mut self, tracker_id: u32) {
        self.tracker_id = tracker_id;
    }
}
impl Wire for EyeCommand {}
impl Wire for NeckCommand {}
impl Wire for MotorState {}
impl Wire for Health {}
impl Wire for Truth {}
impl Wire for ActiveTracker {}
impl Wire for SetStatus {}

fn bytes_of<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: `T` is plain data without implicit padding (module comment), so every byte is initialised.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) }
}

/// The encoding of a payload whose schema is the type name `type_name`.
pub fn encoding(type_name: &str) -> String {
    format!("application/octet-stream;{type_name}")
}

fn check_encoding(got: &str, type_name: &str) -> Result<(), WireError> {
    let want = encoding(type_name);
    if got == want {
        Ok(())
    } else {
        Err(WireError::Encoding {
            got: got.to_string(),
            want,
        })
    }
}

/// A message's payload.
pub fn encode<T: Wire>(m: &T) -> &[u8] {
    bytes_of(m)
}

/// A message from its payload and its encoding.
pub fn decode<T: Wire>(encoding: &str, payload: &[u8]) -> Result<T, WireError> {
    let want = <T as Wire>::type_name();
    check_encoding(encoding, want)?;
    if payload.len() != size_of::<T>() {
        return Err(WireError::Size {
            got: payload.len(),
            want: size_of::<T>(),
            what: want,
        });
    }
    for &offset in T::BOOLS {
        if payload[offset] > 1 {
            return Err(WireError::NotBool {
                offset,
                value: payload[offset],
            });
        }
    }
    // SAFETY: the size is `T`'s, the bools hold 0 or 1, and every other field (integers, floats, byte arrays)
    // is valid for any bytes; `read_unaligned` needs no alignment of the buffer.
    Ok(unsafe { std::ptr::read_unaligned(payload.as_ptr().cast::<T>()) })
}

const STAMP: usize = size_of::<u64>();
const HEADER: usize = size_of::<FrameHeader>();
// FrameHeader: 3 × u64 + 6 × u32, no padding (its bytes are its value, as a message's).
const _: () = assert!(HEADER == 3 * 8 + 6 * 4);

/// The schema of a raw frame's encoding: its header's type name.
pub fn frame_schema() -> &'static str {
    // SAFETY: as `Wire::type_name`.
    unsafe { <FrameHeader as ZeroCopySend>::type_name() }
}

/// A message's attachment: when it was handed to zenoh.
pub fn stamp(sent_ns: u64) -> [u8; STAMP] {
    sent_ns.to_le_bytes()
}

/// A frame's attachment: when it was handed to zenoh, and its header.
pub fn frame_attachment(sent_ns: u64, header: &FrameHeader) -> Vec<u8> {
    let mut a = Vec::with_capacity(STAMP + HEADER);
    a.extend_from_slice(&stamp(sent_ns));
    a.extend_from_slice(bytes_of(header));
    a
}

/// When the sample was handed to zenoh, from any attachment.
pub fn sent_ns(attachment: Option<&[u8]>) -> Result<u64, WireError> {
    let a = attachment.ok_or(WireError::NoAttachment)?;
    let bytes: [u8; STAMP] =
        a.get(..STAMP)
            .and_then(|b| b.try_into().ok())
            .ok_or(WireError::Size {
                got: a.len(),
                want: STAMP,
                what: "stamp",
            })?;
    Ok(u64::from_le_bytes(bytes))
}

/// Frames larger than this are refused (a 4K YUYV frame is 16.6 MB).
pub const MAX_FRAME_BYTES: usize = 32 << 20;

/// A raw frame's header from its attachment, checked against its pixels as a tracker needs them: YUYV,
/// `bytes_used` the payload's length, rows of at least `2 × width` bytes that fit the payload.
pub fn decode_raw_frame(
    encoding: &str,
    attachment: Option<&[u8]>,
    pixels: &[u8],
) -> Result<FrameHeader, WireError> {
    check_encoding(encoding, frame_schema())?;
    let a = attachment.ok_or(WireError::NoAttachment)?;
    if a.len() != STAMP + HEADER {
        return Err(WireError::Size {
            got: a.len(),
            want: STAMP + HEADER,
            what: "frame attachment",
        });
    }
    // SAFETY: the size is FrameHeader's, whose fields (integers) are valid for any bytes.
    let h: FrameHeader = unsafe { std::ptr::read_unaligned(a[STAMP..].as_ptr().cast()) };
    let bad = |m: String| Err(WireError::Frame(m));
    if h.fourcc != FOURCC_YUYV {
        return bad(format!(
            "fourcc {:#x}: only raw YUYV frames are imported",
            h.fourcc
        ));
    }
    if pixels.len() > MAX_FRAME_BYTES || h.bytes_used as usize != pixels.len() {
        return bad(format!(
            "{} bytes of pixels, bytes_used {}",
            pixels.len(),
            h.bytes_used
        ));
    }
    if h.yuyv_bytes_needed().is_none_or(|need| need > pixels.len()) {
        return bad(format!(
            "{}×{}, stride {} does not fit {} bytes",
            h.width,
            h.height,
            h.stride,
            pixels.len()
        ));
    }
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs() -> TargetObs {
        TargetObs {
            seq: 7,
            t_ns: 123_456_789,
            frame_seq: 5,
            camera: 1,
            tracker_id: 3,
            found: true,
            has_roll: false,
            pixel: [160.5, -2.25],
            direction: [0.1, -0.2, f64::NAN],
            confidence: 0.9,
            depth_m: 1.0,
            ..Default::default()
        }
    }

    fn schema<T: Wire>() -> String {
        encoding(<T as Wire>::type_name())
    }

    #[test]
    fn a_message_comes_back_as_it_was_sent() {
        let o = obs();
        let back: TargetObs = decode(&schema::<TargetObs>(), encode(&o)).unwrap();
        assert_eq!(
            (back.seq, back.found, back.pixel),
            (o.seq, o.found, o.pixel)
        );
        assert!(back.direction[2].is_nan());
        let mut h = Health::default();
        h.counters[23].value = u64::MAX;
        let back: Health = decode(&schema::<Health>(), encode(&h)).unwrap();
        assert_eq!(back, h);
        assert_eq!(<MotorState as Wire>::type_name(), "gaze.MotorState.v2");
        assert_eq!(frame_schema(), "gaze.FrameHeader.v1");
        let mut claimed = o;
        claimed.claim(9);
        assert_eq!((claimed.tracker_id, claimed.seq), (9, o.seq));
    }

    #[test]
    fn another_type_size_or_a_bad_bool_is_refused() {
        let o = obs();
        let e = decode::<TargetObs>(&schema::<Health>(), encode(&o)).unwrap_err();
        assert!(matches!(e, WireError::Encoding { .. }), "{e}");
        assert!(decode::<TargetObs>("application/octet-stream", encode(&o)).is_err());
        let short = &encode(&o)[1..];
        assert!(matches!(
            decode::<TargetObs>(&schema::<TargetObs>(), short),
            Err(WireError::Size { .. })
        ));
        let mut bytes = encode(&o).to_vec();
        bytes[offset_of!(TargetObs, has_roll)] = 2;
        let e = decode::<TargetObs>(&schema::<TargetObs>(), &bytes).unwrap_err();
        assert_eq!(
            e,
            WireError::NotBool {
                offset: offset_of!(TargetObs, has_roll),
                value: 2
            }
        );
    }

    fn fs() -> String {
        encoding(frame_schema())
    }

    fn header(w: u32, h: u32) -> FrameHeader {
        FrameHeader {
            seq: 9,
            t_ns: 42,
            ..FrameHeader::yuyv(w, h)
        }
    }

    #[test]
    fn a_raw_frame_comes_back_with_its_header_and_stamp() {
        let h = header(4, 2);
        let a = frame_attachment(77, &h);
        let pixels = vec![0u8; 16];
        assert_eq!(decode_raw_frame(&fs(), Some(&a), &pixels).unwrap(), h);
        assert_eq!(sent_ns(Some(&a)).unwrap(), 77);
        assert_eq!(sent_ns(Some(&stamp(5))).unwrap(), 5);
        assert_eq!(sent_ns(None), Err(WireError::NoAttachment));
    }

    #[test]
    fn a_frame_that_does_not_fit_its_header_or_is_not_yuyv_is_refused() {
        let pixels = vec![0u8; 16];
        let refused = |h: FrameHeader, px: &[u8]| {
            decode_raw_frame(&fs(), Some(&frame_attachment(1, &h)), px).is_err()
        };
        assert!(refused(header(4, 2), &pixels[..15]), "short payload");
        assert!(refused(
            FrameHeader {
                fourcc: FOURCC_MJPG,
                ..header(4, 2)
            },
            &pixels
        ));
        assert!(
            refused(
                FrameHeader {
                    stride: 6,
                    ..header(4, 2)
                },
                &pixels
            ),
            "stride below 2 × width"
        );
        assert!(
            refused(
                FrameHeader {
                    height: 3,
                    ..header(4, 2)
                },
                &pixels
            ),
            "rows past the payload"
        );
        assert!(refused(
            FrameHeader {
                width: 0,
                ..header(4, 2)
            },
            &pixels
        ));
        assert!(
            decode_raw_frame(&fs(), Some(&stamp(1)), &pixels).is_err(),
            "no header"
        );
        let a = frame_attachment(1, &header(4, 2));
        assert!(
            decode_raw_frame("image/jpeg", Some(&a), &pixels).is_err(),
            "another schema"
        );
    }
}
