//! The device's Configuration (0x0D, the answer to ReqConfiguration 0x0C): 118 bytes, big-endian. gaze-imu
//! reads the fields a stand-alone MT reports about itself; offsets and sources: docs/protocols.md (Xsens
//! MTx, Configuration).

use crate::mtdata::{OutputMode, OutputSettings};

/// Length of the Configuration's data.
pub const LEN: usize = 118;

/// What the device says it is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceConfiguration {
    pub master_id: u32,
    /// Ticks of 1/115200 s.
    pub period_ticks: u16,
    pub skip_factor: u16,
    pub devices: u16,
    /// The first (for a stand-alone MT, the only) device.
    pub device_id: u32,
    /// Bytes of its MTData.
    pub data_len: u16,
    pub mode: OutputMode,
    pub settings: OutputSettings,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a Configuration of {0} bytes; the manual's is {LEN}")]
pub struct BadLength(pub usize);

impl DeviceConfiguration {
    pub fn parse(data: &[u8]) -> Result<Self, BadLength> {
        let d: &[u8; LEN] = data.try_into().map_err(|_| BadLength(data.len()))?;
        let u16_at = |i: usize| u16::from_be_bytes([d[i], d[i + 1]]);
        let u32_at = |i: usize| u32::from_be_bytes([d[i], d[i + 1], d[i + 2], d[i + 3]]);
        Ok(Self {
            master_id: u32_at(0),
            period_ticks: u16_at(4),
            skip_factor: u16_at(6),
            devices: u16_at(96),
            device_id: u32_at(98),
            data_len: u16_at(102),
            mode: OutputMode(u16_at(104)),
            settings: OutputSettings(u32_at(106)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_fields_at_the_manuals_offsets() {
        let mut d = [0u8; LEN];
        d[0..4].copy_from_slice(&[0x00, 0x50, 0x01, 0x23]);
        d[4..8].copy_from_slice(&[0x07, 0x80, 0x00, 0x00]);
        d[96..98].copy_from_slice(&[0x00, 0x01]);
        d[98..102].copy_from_slice(&[0x00, 0x50, 0x01, 0x23]);
        d[102..110].copy_from_slice(&[0x00, 0x36, 0x00, 0x06, 0x00, 0x00, 0x00, 0x01]);
        assert_eq!(
            DeviceConfiguration::parse(&d),
            Ok(DeviceConfiguration {
                master_id: 0x0050_0123,
                period_ticks: 1920,
                skip_factor: 0,
                devices: 1,
                device_id: 0x0050_0123,
                data_len: 54,
                mode: OutputMode(0x0006),
                settings: OutputSettings(0x0000_0001),
            })
        );
        assert_eq!(DeviceConfiguration::parse(&d[..117]), Err(BadLength(117)));
    }
}
