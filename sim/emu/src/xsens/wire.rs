//! Xbus framing, written for the emulator from the MT manual's description alone (gaze-imu has its own
//! reading in `services/imu/src/frame.rs` and `decoder.rs`; the tests between driver and emulator compare
//! the two).
//!
//! A message is `FA BID MID LEN DATA CS`. LEN 0xFF announces a two-byte big-endian length after it. The
//! checksum byte makes the sum of every byte after the preamble, itself included, 0 mod 256.

pub const PREAMBLE: u8 = 0xFA;
/// The bus id a host uses for a single MT (the "master device").
pub const BID_MASTER: u8 = 0xFF;
/// LEN value announcing the two-byte length.
const EXTENDED_LEN: u8 = 0xFF;
/// Longest data of any message.
const MAX_DATA_LEN: usize = 8192;

/// One message from the host, checksum checked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    pub bid: u8,
    pub mid: u8,
    pub data: Vec<u8>,
}

/// The bytes of the message `mid` with `data`, addressed as the master device.
pub fn message(mid: u8, data: &[u8]) -> Vec<u8> {
    assert!(data.len() <= MAX_DATA_LEN, "{} data bytes", data.len());
    let mut out = Vec::with_capacity(data.len() + 7);
    out.extend_from_slice(&[PREAMBLE, BID_MASTER, mid]);
    match u8::try_from(data.len()) {
        Ok(len) if len < EXTENDED_LEN => out.push(len),
        _ => {
            out.push(EXTENDED_LEN);
            out.extend_from_slice(&(data.len() as u16).to_be_bytes());
        }
    }
    out.extend_from_slice(data);
    out.push(sum(&out[1..]).wrapping_neg());
    out
}

fn sum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0u8, |s, b| s.wrapping_add(*b))
}

/// Host bytes in any chunks → checked messages. Bytes that cannot begin a message are dropped, and a
/// candidate whose checksum fails loses only its preamble, so a message that began inside it is still found.
#[derive(Debug, Default)]
pub struct Reader {
    buf: Vec<u8>,
    /// Bytes dropped while looking for messages.
    pub dropped: u64,
}

/// Header length and data length of the candidate at the start of `b`, once they have arrived.
fn lengths(b: &[u8]) -> Option<(usize, usize)> {
    match *b.get(3)? {
        EXTENDED_LEN => Some((6, u16::from_be_bytes([*b.get(4)?, *b.get(5)?]) as usize)),
        len => Some((4, len as usize)),
    }
}

impl Reader {
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    fn drop_front(&mut self, n: usize) {
        self.buf.drain(..n);
        self.dropped += n as u64;
    }

    /// The next complete message, if the bytes received hold one.
    pub fn next_message(&mut self) -> Option<Message> {
        loop {
            let start = self.buf.iter().position(|b| *b == PREAMBLE);
            self.drop_front(start.unwrap_or(self.buf.len()));
            let (header, len) = lengths(&self.buf)?;
            if len > MAX_DATA_LEN {
                self.drop_front(1);
                continue;
            }
            let total = header + len + 1;
            if self.buf.len() < total {
                return None;
            }
            if sum(&self.buf[1..total]) == 0 {
                let m = Message {
                    bid: self.buf[1],
                    mid: self.buf[2],
                    data: self.buf[header..total - 1].to_vec(),
                };
                self.buf.drain(..total);
                return Some(m);
            }
            self.drop_front(1);
        }
    }

    /// The line went quiet: a candidate still incomplete never will be, so it loses its preamble.
    pub fn idle(&mut self) {
        if !self.buf.is_empty() {
            self.drop_front(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_the_manuals_frames() {
        // The MT low-level communication example (docs/protocols.md, worked frames).
        assert_eq!(message(0x30, &[]), [0xFA, 0xFF, 0x30, 0x00, 0xD1]);
        assert_eq!(message(0x10, &[]), [0xFA, 0xFF, 0x10, 0x00, 0xF1]);
        assert_eq!(
            message(0x04, &[0x07, 0x80]),
            [0xFA, 0xFF, 0x04, 0x02, 0x07, 0x80, 0x74]
        );
        // 254 data bytes still fit LEN; 255 take the extended form.
        assert_eq!(message(0x32, &[0; 254])[3], 254);
        let long = message(0x32, &[0; 255]);
        assert_eq!(&long[3..6], &[0xFF, 0x00, 0xFF]);
        assert_eq!(long.len(), 255 + 7);
        assert_eq!(sum(&long[1..]), 0);
    }

    #[test]
    fn reads_messages_in_any_chunks_through_noise() {
        let mut r = Reader::default();
        // Noise, then a message cut short by the next one.
        let mut bytes = vec![0x00, 0x13, 0xFA, 0xFF, 0x04, 0x02, 0x07];
        bytes.extend(message(0x04, &[0x07, 0x80]));
        bytes.extend([0xFA, 0xFF, 0x30, 0x00, 0x00]); // bad checksum
        bytes.extend(message(0xD2, &[0, 0, 0, 5]));
        let mut got = Vec::new();
        for chunk in bytes.chunks(3) {
            r.push(chunk);
            while let Some(m) = r.next_message() {
                got.push(m);
            }
        }
        let mids: Vec<(u8, Vec<u8>)> = got.into_iter().map(|m| (m.mid, m.data)).collect();
        assert_eq!(
            mids,
            [(0x04, vec![0x07, 0x80]), (0xD2, vec![0, 0, 0, 5])],
            "the message that began inside the one cut short is found"
        );
        assert_eq!(r.dropped, 2 + 5 + 5);
    }

    #[test]
    fn an_extended_length_is_read_and_an_incomplete_candidate_dropped_when_idle() {
        let mut r = Reader::default();
        r.push(&message(0x0C, &[7; 300]));
        assert_eq!(r.next_message().unwrap().data.len(), 300);
        r.push(&[0xFA, 0xFF, 0x30]);
        assert_eq!(r.next_message(), None);
        r.idle();
        r.push(&message(0x30, &[]));
        assert_eq!(r.next_message().unwrap().mid, 0x30);
    }
}
