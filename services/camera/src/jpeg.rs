//! The header of a JPEG: its segments walked by their lengths, from SOI (FF D8) up to SOS (FF DA), where the
//! entropy-coded data begins.

/// What the header holds and where it ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// A Huffman table segment (DHT, FF C4) is present.
    pub has_dht: bool,
    /// Offset of the SOS marker.
    pub sos: usize,
    /// Offset of the entropy-coded data (just past the SOS segment).
    pub scan: usize,
}

/// Walks the header of the JPEG whose SOI is at `start`.
pub fn header(data: &[u8], start: usize) -> Result<Header, String> {
    if data.get(start..start + 2) != Some(&[0xFF, 0xD8]) {
        return Err(format!("no JPEG start (FF D8) at byte {start}"));
    }
    let mut i = start + 2;
    let mut has_dht = false;
    loop {
        let seg = data
            .get(i..i + 4)
            .ok_or_else(|| format!("JPEG at byte {start} ends inside its headers"))?;
        if seg[0] != 0xFF {
            return Err(format!("bad JPEG marker at byte {i}"));
        }
        let len = u16::from_be_bytes([seg[2], seg[3]]) as usize;
        match seg[1] {
            0xC4 => has_dht = true,
            0xDA => {
                return Ok(Header {
                    has_dht,
                    sos: i,
                    scan: i + 2 + len,
                });
            }
            _ => {}
        }
        i += 2 + len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_is_walked_to_the_scan() {
        // SOI, DHT (length 3), SOS (length 2), data.
        let j = [
            0xFF, 0xD8, 0xFF, 0xC4, 0x00, 0x03, 0x00, 0xFF, 0xDA, 0x00, 0x02, 0x12,
        ];
        assert_eq!(
            header(&j, 0),
            Ok(Header {
                has_dht: true,
                sos: 7,
                scan: 11
            })
        );
        // Without the DHT.
        let j = [0xFF, 0xD8, 0xFF, 0xDA, 0x00, 0x02, 0x12];
        assert!(!header(&j, 0).unwrap().has_dht);
        assert!(
            header(&j[..4], 0)
                .unwrap_err()
                .contains("inside its headers")
        );
        assert!(header(&[0, 1], 0).unwrap_err().contains("no JPEG start"));
    }
}
