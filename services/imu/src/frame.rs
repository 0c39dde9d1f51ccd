//! Xbus framing: `PRE BID MID LEN [LENH LENL] DATA CS`.
//!
//! The checksum makes the sum of every byte after the preamble, checksum included, 0 mod 256. LEN 0xFF
//! announces an extended 16-bit big-endian length (CMT_EXTLENCODE), used for data longer than 254 bytes.

/// Preamble of every message.
pub const PREAMBLE: u8 = 0xFA;
/// Bus ID of the master device, which is how a single MT is addressed.
pub const BID_MASTER: u8 = 0xFF;
/// LEN value announcing the extended length.
pub const EXT_LEN: u8 = 0xFF;
/// Longest data a standard LEN byte can carry (255 is the extended-length code).
pub const MAX_STD_LEN: usize = 254;
/// Longest data of any message (CMT_MAXDATALEN).
pub const MAX_DATA_LEN: usize = 8192;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("message data of {0} bytes exceeds the protocol maximum of {MAX_DATA_LEN}")]
    TooLong(usize),
}

/// One checked message, borrowed from the decoder's buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    pub bid: u8,
    pub mid: u8,
    pub data: &'a [u8],
    /// Stream offset one past the frame's last byte (so a reader can tell when that byte arrived).
    pub end: u64,
}

/// The checksum byte for the bytes after the preamble.
pub fn checksum(bytes: &[u8]) -> u8 {
    bytes
        .iter()
        .fold(0u8, |s, b| s.wrapping_add(*b))
        .wrapping_neg()
}

/// Appends one complete message to `out`.
pub fn encode_into(out: &mut Vec<u8>, mid: u8, data: &[u8]) -> Result<(), FrameError> {
    if data.len() > MAX_DATA_LEN {
        return Err(FrameError::TooLong(data.len()));
    }
    let start = out.len();
    out.extend_from_slice(&[PREAMBLE, BID_MASTER, mid]);
    if data.len() > MAX_STD_LEN {
        out.push(EXT_LEN);
        out.extend_from_slice(&(data.len() as u16).to_be_bytes());
    } else {
        out.push(data.len() as u8);
    }
    out.extend_from_slice(data);
    let cs = checksum(&out[start + 1..]);
    out.push(cs);
    Ok(())
}

/// One complete message.
pub fn encode(mid: u8, data: &[u8]) -> Result<Vec<u8>, FrameError> {
    let mut out = Vec::with_capacity(data.len() + 7);
    encode_into(&mut out, mid, data)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_frames() {
        // The MT low-level communication protocol example (GoToConfig, GoToMeasurement) and frames whose
        // checksums follow from the checksum rule (docs/protocols.md, worked frames).
        assert_eq!(encode(0x30, &[]).unwrap(), [0xFA, 0xFF, 0x30, 0x00, 0xD1]);
        assert_eq!(encode(0x10, &[]).unwrap(), [0xFA, 0xFF, 0x10, 0x00, 0xF1]);
        assert_eq!(encode(0x00, &[]).unwrap(), [0xFA, 0xFF, 0x00, 0x00, 0x01]);
        assert_eq!(
            encode(0x04, &[0x07, 0x80]).unwrap(),
            [0xFA, 0xFF, 0x04, 0x02, 0x07, 0x80, 0x74]
        );
    }

    #[test]
    fn extended_length_above_254_bytes() {
        let data = vec![0x11; 300];
        let f = encode(0x32, &data).unwrap();
        assert_eq!(&f[..6], &[0xFA, 0xFF, 0x32, 0xFF, 0x01, 0x2C]);
        assert_eq!(f.len(), 300 + 7);
        assert_eq!(f[1..].iter().fold(0u8, |s, b| s.wrapping_add(*b)), 0);
        // 254 bytes still use the one-byte length.
        assert_eq!(encode(0x32, &[0; 254]).unwrap()[3], 254);
        assert_eq!(
            encode(0x32, &vec![0; MAX_DATA_LEN + 1]),
            Err(FrameError::TooLong(MAX_DATA_LEN + 1))
        );
    }
}
