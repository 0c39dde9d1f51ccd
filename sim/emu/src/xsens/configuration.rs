//! The 118-byte Configuration (0x0D) that answers ReqConfiguration (0x0C), big-endian:
//!
//! | offset | bytes | field |
//! |---|---|---|
//! | 0 | 4 | master device id |
//! | 4 | 2 | sampling period (ticks of 1/115200 s) |
//! | 6 | 2 | output skip factor |
//! | 8 | 2 | SyncIn mode |
//! | 10 | 2 | SyncIn skip factor |
//! | 12 | 4 | SyncIn offset |
//! | 16 | 8 | date |
//! | 24 | 8 | time |
//! | 32 | 32 | reserved for the host |
//! | 64 | 32 | reserved for the client |
//! | 96 | 2 | number of devices |
//! | 98 | 4 | device id |
//! | 102 | 2 | MTData length |
//! | 104 | 2 | output mode |
//! | 106 | 4 | output settings |
//! | 110 | 8 | reserved |
//!
//! Source and what is unconfirmed: docs/protocols.md (Xsens MTx, Configuration).

use super::mtdata::Layout;

pub const LEN: usize = 118;

/// What the Configuration reports of one stand-alone MTx.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Report {
    pub device_id: u32,
    pub period_ticks: u16,
    pub skip_factor: u16,
    pub layout: Layout,
}

/// The Configuration's data. A stand-alone MTx is its own master and the only device; SyncIn is off and
/// date, time and the reserved blocks are zeros (the emulator's choice).
pub fn encode(r: &Report) -> [u8; LEN] {
    let mut out = [0u8; LEN];
    let mut put = |at: usize, bytes: &[u8]| out[at..at + bytes.len()].copy_from_slice(bytes);
    put(0, &r.device_id.to_be_bytes());
    put(4, &r.period_ticks.to_be_bytes());
    put(6, &r.skip_factor.to_be_bytes());
    put(96, &1u16.to_be_bytes());
    put(98, &r.device_id.to_be_bytes());
    put(102, &(r.layout.data_len() as u16).to_be_bytes());
    put(104, &r.layout.mode().to_be_bytes());
    put(106, &r.layout.settings().to_be_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_sit_where_the_layout_puts_them() {
        let layout = Layout::new(0x0006, 0x0000_0005).unwrap();
        let c = encode(&Report {
            device_id: 0x0050_0A1B,
            period_ticks: 1920,
            skip_factor: 3,
            layout,
        });
        assert_eq!(&c[0..4], &[0x00, 0x50, 0x0A, 0x1B]);
        assert_eq!(&c[4..8], &[0x07, 0x80, 0x00, 0x03]);
        assert!(c[8..96].iter().all(|b| *b == 0));
        assert_eq!(&c[96..98], &[0x00, 0x01]);
        assert_eq!(&c[98..102], &[0x00, 0x50, 0x0A, 0x1B]);
        // Calibrated (36) + Euler (12) + sample counter (2) = 50 = 0x32.
        assert_eq!(&c[102..104], &[0x00, 0x32]);
        assert_eq!(&c[104..110], &[0x00, 0x06, 0x00, 0x00, 0x00, 0x05]);
        assert!(c[110..].iter().all(|b| *b == 0));
    }
}
