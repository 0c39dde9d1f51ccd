//! Streaming decoder: bytes in arbitrary chunks → checked frames.
//!
//! It hunts for `FA FF`, waits for the whole announced length, and checks the checksum. A candidate that
//! fails is not thrown away whole: only its preamble is dropped and the scan restarts one byte later, so a
//! real frame that began inside a false or cut-short candidate is still found. Every failure is counted:
//! a failed candidate inside which a good frame begins was a **truncated** frame (the next frame cut it
//! short); one with no good frame inside it had a **bad checksum**.

use crate::frame::{BID_MASTER, EXT_LEN, Frame, MAX_DATA_LEN, PREAMBLE, checksum};

/// What the decoder has seen since it was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Good frames returned.
    pub frames: u64,
    /// Bytes skipped while hunting for a preamble.
    pub garbage_bytes: u64,
    /// Candidates whose checksum failed and inside which no good frame began.
    pub bad_checksum: u64,
    /// Candidates cut short by a following frame, or left incomplete when the line went idle.
    pub truncated: u64,
    /// Candidates announcing more data than the decoder accepts.
    pub bad_length: u64,
}

impl DecodeStats {
    /// Every kind of error together.
    pub fn errors(&self) -> u64 {
        self.bad_checksum + self.truncated + self.bad_length
    }
}

/// The streaming decoder. Feed it with [`Decoder::push`], take frames with [`Decoder::next_frame`].
#[derive(Debug, Clone)]
pub struct Decoder {
    buf: Vec<u8>,
    /// Start of the unscanned bytes in `buf`.
    pos: usize,
    /// Stream offset of `buf[0]`.
    base: u64,
    /// End (stream offset) of a failed candidate not yet classified as truncated or bad checksum.
    failed_until: Option<u64>,
    max_data_len: usize,
    /// The line went idle since the last push: no more bytes are coming for now.
    quiet: bool,
    stats: DecodeStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new(MAX_DATA_LEN)
    }
}

/// Where the next complete candidate is, or why there is none yet.
enum Scan {
    NeedMore,
    Good { header: usize, len: usize },
    BadChecksum { total: usize },
    BadLength,
}

/// The candidate at the start of `b` (which starts with `FA FF`), on its own.
fn scan_at(b: &[u8], max_data_len: usize) -> Scan {
    if b.len() < 4 {
        return Scan::NeedMore;
    }
    let (header, len) = if b[3] == EXT_LEN {
        if b.len() < 6 {
            return Scan::NeedMore;
        }
        (6, u16::from_be_bytes([b[4], b[5]]) as usize)
    } else {
        (4, b[3] as usize)
    };
    if len > max_data_len {
        return Scan::BadLength;
    }
    let total = header + len + 1;
    if b.len() < total {
        return Scan::NeedMore;
    }
    if checksum(&b[1..total - 1]) == b[total - 1] {
        Scan::Good { header, len }
    } else {
        Scan::BadChecksum { total }
    }
}

impl Decoder {
    /// A decoder that rejects messages with more than `max_data_len` data bytes. A false header in noise can
    /// announce up to 8 kB and hold back the frames behind it until that much has arrived, so a driver
    /// that knows its messages are short should say so.
    pub fn new(max_data_len: usize) -> Self {
        Self {
            buf: Vec::with_capacity(1024),
            pos: 0,
            base: 0,
            failed_until: None,
            max_data_len: max_data_len.min(MAX_DATA_LEN),
            quiet: false,
            stats: DecodeStats::default(),
        }
    }

    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Stream offset of the first byte not yet consumed (returned in a frame or skipped).
    pub fn consumed(&self) -> u64 {
        self.base + self.pos as u64
    }

    /// Stream offset one past the last byte pushed.
    pub fn offset(&self) -> u64 {
        self.base + self.buf.len() as u64
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.pos > 0 {
            self.buf.drain(..self.pos);
            self.base += self.pos as u64;
            self.pos = 0;
        }
        self.buf.extend_from_slice(bytes);
        self.quiet = false;
    }

    /// The next good frame, if the buffered bytes hold one.
    pub fn next_frame(&mut self) -> Option<Frame<'_>> {
        let (start, header, len) = loop {
            if !self.hunt() {
                return None;
            }
            let at = self.base + self.pos as u64;
            self.settle_before(at);
            match self.scan() {
                Scan::NeedMore => return None,
                Scan::Good { header, len } => {
                    if self.failed_until.take().is_some() {
                        // settle_before() kept it, so this frame begins inside the failed candidate.
                        self.stats.truncated += 1;
                    }
                    break (self.pos, header, len);
                }
                Scan::BadChecksum { total } => {
                    self.failed_until.get_or_insert(at + total as u64);
                    self.skip_preamble();
                }
                Scan::BadLength => {
                    if self.failed_until.is_none() {
                        self.stats.bad_length += 1;
                    }
                    self.skip_preamble();
                }
            }
        };
        self.pos = start + header + len + 1;
        self.stats.frames += 1;
        let b = &self.buf[start..];
        Some(Frame {
            bid: b[1],
            mid: b[2],
            data: &b[header..header + len],
            end: self.base + self.pos as u64,
        })
    }

    /// The line has been quiet (the caller's read timed out): a candidate still waiting for bytes will not
    /// get them, so it is counted as truncated and the scan moves past it. Call `next_frame` again after.
    pub fn idle(&mut self) {
        self.quiet = true;
        loop {
            if !self.hunt() {
                // Nothing but garbage left: a failed candidate can no longer turn out truncated.
                self.settle_before(u64::MAX);
                return;
            }
            if !matches!(self.scan(), Scan::NeedMore) {
                // A complete candidate follows: `next_frame` takes it from here.
                return;
            }
            let at = self.base + self.pos as u64;
            self.settle_before(at);
            if self.failed_until.is_none() {
                self.stats.truncated += 1;
            }
            self.skip_preamble();
        }
    }

    /// Moves `pos` to the next `FA FF` (true) or to the end, keeping a trailing `FA` (false).
    fn hunt(&mut self) -> bool {
        let rest = &self.buf[self.pos..];
        let found = rest
            .windows(2)
            .position(|w| w[0] == PREAMBLE && w[1] == BID_MASTER);
        let skip = match found {
            Some(i) => i,
            None if rest.last() == Some(&PREAMBLE) => rest.len() - 1,
            None => rest.len(),
        };
        self.stats.garbage_bytes += skip as u64;
        self.pos += skip;
        found.is_some()
    }

    /// Examines the candidate at `pos` (which starts with `FA FF`).
    fn scan(&self) -> Scan {
        let b = &self.buf[self.pos..];
        let scan = scan_at(b, self.max_data_len);
        let Scan::Good { header, len } = scan else {
            return scan;
        };
        // A cut-short frame swallows the start of the next one, and in 1 case of 256 the checksum
        // matches. Then a good frame begins inside this one: that gives it away (a real frame whose data
        // holds a whole valid frame is far rarer than that).
        let total = header + len + 1;
        for q in header..total - 1 {
            if b[q] != PREAMBLE || b[q + 1] != BID_MASTER {
                continue;
            }
            match scan_at(&b[q..], self.max_data_len) {
                Scan::NeedMore if !self.quiet => return Scan::NeedMore,
                Scan::Good { .. } => return Scan::BadChecksum { total },
                _ => {}
            }
        }
        scan
    }

    fn skip_preamble(&mut self) {
        self.pos += 1;
        self.stats.garbage_bytes += 1;
    }

    /// A failed candidate that ended at or before `at` had no good frame inside: a bad checksum.
    fn settle_before(&mut self, at: u64) {
        if self.failed_until.is_some_and(|end| end <= at) {
            self.failed_until = None;
            self.stats.bad_checksum += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::encode;

    fn frames(d: &mut Decoder) -> Vec<(u8, Vec<u8>)> {
        let mut v = Vec::new();
        while let Some(f) = d.next_frame() {
            v.push((f.mid, f.data.to_vec()));
        }
        v
    }

    #[test]
    fn decodes_the_manual_frames_byte_by_byte() {
        let stream = [
            0xFA, 0xFF, 0x30, 0x00, 0xD1, 0xFA, 0xFF, 0x04, 0x02, 0x07, 0x80, 0x74,
        ];
        let mut d = Decoder::default();
        let mut got = Vec::new();
        for b in stream {
            d.push(&[b]);
            got.extend(frames(&mut d));
        }
        assert_eq!(got, vec![(0x30, vec![]), (0x04, vec![0x07, 0x80])]);
        assert_eq!(d.stats().errors(), 0);
        assert_eq!(d.stats().garbage_bytes, 0);
    }

    #[test]
    fn skips_garbage_and_reports_frame_end_offsets() {
        let mut d = Decoder::default();
        d.push(&[1, 2, 0xFA, 3]);
        d.push(&encode(0x10, &[]).unwrap());
        let f = d.next_frame().unwrap();
        assert_eq!((f.mid, f.end), (0x10, 9));
        assert_eq!(d.stats().garbage_bytes, 4);
    }

    #[test]
    fn bad_checksum_is_counted_and_the_next_frame_recovered() {
        let mut bad = encode(0x32, &[1, 2, 3, 4]).unwrap();
        *bad.last_mut().unwrap() ^= 0x55;
        let mut d = Decoder::default();
        d.push(&bad);
        d.push(&encode(0x31, &[]).unwrap());
        assert_eq!(frames(&mut d), vec![(0x31, vec![])]);
        assert_eq!(d.stats().bad_checksum, 1);
        assert_eq!(d.stats().truncated, 0);
    }

    #[test]
    fn truncated_frame_is_counted_and_the_frame_that_cut_it_recovered() {
        let whole = encode(0x32, &[9; 50]).unwrap();
        let mut d = Decoder::default();
        d.push(&whole[..20]);
        d.push(&whole);
        d.push(&whole);
        assert_eq!(frames(&mut d).len(), 2);
        assert_eq!(d.stats().truncated, 1);
        assert_eq!(d.stats().bad_checksum, 0);
    }

    #[test]
    fn idle_line_flushes_an_incomplete_frame() {
        let whole = encode(0x32, &[9; 50]).unwrap();
        let mut d = Decoder::default();
        d.push(&whole[..30]);
        assert!(d.next_frame().is_none());
        d.idle();
        assert_eq!(d.stats().truncated, 1);
        d.push(&whole);
        assert_eq!(frames(&mut d).len(), 1);
        assert_eq!(d.stats().errors(), 1);
    }

    #[test]
    fn oversized_length_is_rejected_without_waiting() {
        let mut d = Decoder::new(254);
        d.push(&[0xFA, 0xFF, 0x32, 0xFF, 0x10, 0x00]);
        d.push(&encode(0x11, &[]).unwrap());
        assert_eq!(frames(&mut d), vec![(0x11, vec![])]);
        assert_eq!(d.stats().bad_length, 1);
    }

    #[test]
    fn extended_length_frame_round_trips() {
        let data: Vec<u8> = (0..1000u32).map(|i| i as u8).collect();
        let mut d = Decoder::default();
        for chunk in encode(0x32, &data).unwrap().chunks(7) {
            d.push(chunk);
        }
        assert_eq!(frames(&mut d), vec![(0x32, data)]);
    }

    #[test]
    fn data_holding_a_preamble_waits_for_what_it_announces_then_is_delivered() {
        // The data `FA FF 00 10` could be a frame start announcing 16 bytes; this frame is only accepted
        // once those bytes show that no good frame begins there (or the line goes idle).
        let f = encode(0x32, &[1, 0xFA, 0xFF, 0x00, 0x10, 2]).unwrap();
        let mut d = Decoder::default();
        d.push(&f);
        assert!(d.next_frame().is_none());
        d.idle();
        assert_eq!(d.next_frame().map(|f| f.data.len()), Some(6));
        d.push(&f);
        d.push(&encode(0x31, &[0; 16]).unwrap());
        assert_eq!(frames(&mut d).len(), 2);
        assert_eq!(d.stats().errors(), 0);
    }
}
