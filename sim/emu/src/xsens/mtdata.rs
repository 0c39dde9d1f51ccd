//! MTData (0x32) as the emulated MTx builds it, written from the manual's description (gaze-imu reads it
//! with its own `services/imu/src/mtdata.rs`). OutputMode says which groups are sent, OutputSettings in
//! which form; the groups always come in this order: raw, temperature, calibrated acc/gyr/mag (each unless
//! its CalibMode bit removes it), orientation, auxiliary inputs, status, sample counter. Big-endian.
//! Facts and sources: docs/protocols.md (Xsens MTx, MTData).

use super::motion::Measurement;

/// OutputMode bits (2 bytes).
pub mod mode {
    pub const TEMP: u16 = 0x0001;
    pub const CALIB: u16 = 0x0002;
    pub const ORIENT: u16 = 0x0004;
    pub const AUX: u16 = 0x0008;
    pub const STATUS: u16 = 0x0800;
    /// Raw sensor counts; not combined with any other group.
    pub const RAW: u16 = 0x4000;
    /// Every group an MTx has (position, velocity and raw GPS are the MTi-G's).
    pub const MTX: u16 = TEMP | CALIB | ORIENT | AUX | STATUS | RAW;
}

/// OutputSettings bits (4 bytes).
pub mod settings {
    pub const SAMPLE_COUNTER: u32 = 0x0000_0001;
    pub const TIMESTAMP_MASK: u32 = 0x0000_0003;
    pub const EULER: u32 = 0x0000_0004;
    pub const MATRIX: u32 = 0x0000_0008;
    pub const ORIENT_MASK: u32 = 0x0000_000C;
    /// CalibMode: a set bit removes that sensor.
    pub const NO_ACC: u32 = 0x0000_0010;
    pub const NO_GYR: u32 = 0x0000_0020;
    pub const NO_MAG: u32 = 0x0000_0040;
    /// DataFormat: float (0) or 12.20 fixed point.
    pub const FIXED_12_20: u32 = 0x0000_0100;
    pub const FORMAT_MASK: u32 = 0x0000_0300;
    pub const NO_AIN1: u32 = 0x0000_0400;
    pub const NO_AIN2: u32 = 0x0000_0800;
    /// The bits the emulated MTx accepts.
    pub const MTX: u32 =
        SAMPLE_COUNTER | ORIENT_MASK | NO_ACC | NO_GYR | NO_MAG | FORMAT_MASK | NO_AIN1 | NO_AIN2;
}

/// The raw counts the emulator sends: 0x8000 at zero, ±full scale at these magnitudes (acc m/s², gyr rad/s
/// (1200°/s), mag earth fields). A real MTx's raw scale is its own calibration's; a host converts raw counts
/// with that device's calibration data, so no host can rely on these.
const RAW_FULL_SCALE: [f64; 3] = [50.0, 20.94, 2.0];
/// Raw temperature: counts per °C (emulator's choice, as above).
const RAW_TEMP_PER_C: f64 = 256.0;
/// The analogue inputs of the emulated MTx read 0 (nothing is wired to them).
const AIN: u16 = 0;
/// Status byte: no flag set.
const STATUS: u8 = 0;

/// A validated output configuration: the MTData layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    mode: u16,
    settings: u32,
}

/// Checks an OutputMode on its own (its groups do not depend on the settings).
pub fn check_mode(m: u16) -> Result<(), &'static str> {
    if m & !mode::MTX != 0 {
        return Err("position, velocity, raw GPS and MT9 outputs are not on an MTx");
    }
    if m & mode::RAW != 0 && m != mode::RAW {
        return Err("raw data is not combined with other outputs");
    }
    Ok(())
}

/// Checks OutputSettings on their own.
pub fn check_settings(s: u32) -> Result<(), &'static str> {
    if s & !settings::MTX != 0 {
        return Err("UTC time stamps, NED coordinates and unknown bits are not emulated");
    }
    if s & settings::ORIENT_MASK == settings::ORIENT_MASK {
        return Err("orientation mode 0xC does not exist");
    }
    if s & settings::FORMAT_MASK > settings::FIXED_12_20 {
        return Err("only float and 12.20 fixed point are emulated");
    }
    Ok(())
}

impl Layout {
    pub fn new(mode: u16, settings: u32) -> Result<Self, &'static str> {
        check_mode(mode)?;
        check_settings(settings)?;
        Ok(Self { mode, settings })
    }

    pub fn mode(&self) -> u16 {
        self.mode
    }

    pub fn settings(&self) -> u32 {
        self.settings
    }

    fn has(&self, m: u16) -> bool {
        self.mode & m != 0
    }

    fn set(&self, s: u32) -> bool {
        self.settings & s != 0
    }

    /// Acc, gyr, mag: which calibrated triples are sent.
    fn calibrated(&self) -> [bool; 3] {
        [settings::NO_ACC, settings::NO_GYR, settings::NO_MAG]
            .map(|off| self.has(mode::CALIB) && !self.set(off))
    }

    fn aux(&self) -> [bool; 2] {
        [settings::NO_AIN1, settings::NO_AIN2].map(|off| self.has(mode::AUX) && !self.set(off))
    }

    /// Values in the orientation group: quaternion 4, Euler 3, matrix 9.
    fn orientation_values(&self) -> usize {
        match (
            self.has(mode::ORIENT),
            self.settings & settings::ORIENT_MASK,
        ) {
            (false, _) => 0,
            (true, settings::EULER) => 3,
            (true, settings::MATRIX) => 9,
            (true, _) => 4,
        }
    }

    fn counter(&self) -> bool {
        self.settings & settings::TIMESTAMP_MASK == settings::SAMPLE_COUNTER
    }

    /// Bytes of MTData. Float and 12.20 fixed point are both 4 bytes a value.
    pub fn data_len(&self) -> usize {
        let calibrated = self.calibrated().iter().filter(|on| **on).count();
        let aux = self.aux().iter().filter(|on| **on).count();
        20 * self.has(mode::RAW) as usize
            + 4 * self.has(mode::TEMP) as usize
            + 12 * calibrated
            + 4 * self.orientation_values()
            + 2 * aux
            + self.has(mode::STATUS) as usize
            + 2 * self.counter() as usize
    }

    fn real(&self, out: &mut Vec<u8>, v: f64) {
        if self.set(settings::FIXED_12_20) {
            // 12 integer bits, 20 fraction bits, two's complement.
            let fixed = (v * (1 << 20) as f64)
                .round()
                .clamp(i32::MIN as f64, i32::MAX as f64) as i32;
            out.extend_from_slice(&fixed.to_be_bytes());
        } else {
            out.extend_from_slice(&(v as f32).to_be_bytes());
        }
    }

    /// The MTData data for `m` with sample counter `counter`.
    pub fn encode(&self, m: &Measurement, counter: u16) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.data_len());
        if self.has(mode::RAW) {
            for (triple, full) in [m.acc, m.gyr, m.mag].iter().zip(RAW_FULL_SCALE) {
                for v in triple {
                    out.extend_from_slice(&raw_counts(v / full).to_be_bytes());
                }
            }
            let temp = (m.temp_c * RAW_TEMP_PER_C).round().clamp(0.0, 65535.0) as u16;
            out.extend_from_slice(&temp.to_be_bytes());
        }
        if self.has(mode::TEMP) {
            self.real(&mut out, m.temp_c);
        }
        for (on, triple) in self.calibrated().into_iter().zip([m.acc, m.gyr, m.mag]) {
            if on {
                triple.iter().for_each(|v| self.real(&mut out, *v));
            }
        }
        let orientation: Vec<f64> = match self.orientation_values() {
            0 => vec![],
            3 => euler_deg(m.quat).to_vec(),
            9 => rotation(m.quat).concat(),
            _ => normalised(m.quat).to_vec(),
        };
        orientation.iter().for_each(|v| self.real(&mut out, *v));
        for on in self.aux() {
            if on {
                out.extend_from_slice(&AIN.to_be_bytes());
            }
        }
        if self.has(mode::STATUS) {
            out.push(STATUS);
        }
        if self.counter() {
            out.extend_from_slice(&counter.to_be_bytes());
        }
        debug_assert_eq!(out.len(), self.data_len());
        out
    }
}

/// Counts of a raw channel at `fraction` of full scale.
fn raw_counts(fraction: f64) -> u16 {
    (32768.0 + fraction * 32767.0).round().clamp(0.0, 65535.0) as u16
}

fn normalised(q: [f64; 4]) -> [f64; 4] {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    q.map(|v| v / n)
}

/// R (sensor to earth) of the quaternion (w, x, y, z), row by row.
fn rotation(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = normalised(q);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Roll, pitch, yaw in degrees, XYZ earth-fixed: R = Rz(yaw) · Ry(pitch) · Rx(roll).
fn euler_deg(q: [f64; 4]) -> [f64; 3] {
    let r = rotation(q);
    [
        r[2][1].atan2(r[2][2]),
        -r[2][0].clamp(-1.0, 1.0).asin(),
        r[1][0].atan2(r[0][0]),
    ]
    .map(f64::to_degrees)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// At rest, tilted 90° about z (yaw 90°): q = (cos 45°, 0, 0, sin 45°).
    fn yawed() -> Measurement {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        Measurement {
            acc: [0.0, 0.0, 9.81],
            gyr: [1.0, -0.5, 0.25],
            mag: [0.0, -0.42, -0.907],
            quat: [h, 0.0, 0.0, h],
            temp_c: 25.0,
        }
    }

    fn layout(mode: u16, settings: u32) -> Layout {
        Layout::new(mode, settings).unwrap()
    }

    fn f32_at(d: &[u8], i: usize) -> f32 {
        f32::from_be_bytes(d[i..i + 4].try_into().unwrap())
    }

    #[test]
    fn calibrated_euler_and_counter_are_50_bytes_of_floats() {
        let l = layout(
            mode::CALIB | mode::ORIENT,
            settings::EULER | settings::SAMPLE_COUNTER,
        );
        assert_eq!(l.data_len(), 50);
        let d = l.encode(&yawed(), 0x1234);
        assert_eq!(d.len(), 50);
        assert_eq!(&d[8..12], &[0x41, 0x1C, 0xF5, 0xC3], "acc z 9.81");
        assert_eq!(&d[12..16], &[0x3F, 0x80, 0x00, 0x00], "gyr x 1.0");
        let euler = [f32_at(&d, 36), f32_at(&d, 40), f32_at(&d, 44)];
        assert!(euler[0].abs() < 1e-4 && euler[1].abs() < 1e-4, "{euler:?}");
        assert!((euler[2] - 90.0).abs() < 1e-4, "{euler:?}");
        assert_eq!(&d[48..50], &[0x12, 0x34]);
    }

    #[test]
    fn fixed_point_is_12_20_twos_complement() {
        let l = layout(
            mode::TEMP | mode::CALIB,
            settings::FIXED_12_20 | settings::NO_MAG,
        );
        assert_eq!(l.data_len(), 4 + 24);
        let d = l.encode(&yawed(), 0);
        assert_eq!(&d[0..4], &[0x01, 0x90, 0x00, 0x00], "25.0 °C = 25 · 2^20");
        assert_eq!(&d[16..20], &[0x00, 0x10, 0x00, 0x00], "gyr x 1.0");
        assert_eq!(&d[20..24], &[0xFF, 0xF8, 0x00, 0x00], "gyr y -0.5");
        assert_eq!(&d[24..28], &[0x00, 0x04, 0x00, 0x00], "gyr z 0.25");
    }

    #[test]
    fn quaternion_and_matrix_describe_the_same_rotation() {
        let q = layout(mode::ORIENT, 0).encode(&yawed(), 0);
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let got: Vec<f32> = (0..4).map(|i| f32_at(&q, 4 * i)).collect();
        assert!(
            got.iter()
                .zip([h, 0.0, 0.0, h])
                .all(|(a, b)| (a - b).abs() < 1e-6)
        );
        // Yaw 90°: the sensor's x axis points along the earth's y. Row by row: [0 -1 0; 1 0 0; 0 0 1].
        let m = layout(mode::ORIENT, settings::MATRIX).encode(&yawed(), 0);
        let got: Vec<f32> = (0..9).map(|i| f32_at(&m, 4 * i)).collect();
        let want = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        assert!(
            got.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6),
            "{got:?}"
        );
    }

    #[test]
    fn raw_aux_and_status_groups() {
        let raw = layout(mode::RAW, settings::SAMPLE_COUNTER);
        assert_eq!(raw.data_len(), 22);
        let d = raw.encode(&yawed(), 7);
        assert_eq!(&d[0..2], &[0x80, 0x00], "acc x 0 is mid-scale");
        assert_eq!(&d[18..20], &(25 * 256u16).to_be_bytes());
        assert_eq!(&d[20..22], &[0, 7]);
        let aux = layout(mode::AUX | mode::STATUS, settings::NO_AIN2);
        assert_eq!(aux.data_len(), 2 + 1);
        assert_eq!(aux.encode(&yawed(), 0), [0, 0, 0]);
        assert_eq!(layout(0, 0).data_len(), 0);
    }

    #[test]
    fn what_an_mtx_does_not_output_is_refused() {
        assert!(check_mode(0x0010).is_err(), "position");
        assert!(check_mode(0x0020).is_err(), "velocity");
        assert!(check_mode(0x1000).is_err(), "raw GPS");
        assert!(check_mode(mode::RAW | mode::CALIB).is_err());
        assert!(check_settings(0x0000_000C).is_err());
        assert!(check_settings(0x0000_0200).is_err(), "16.32");
        assert!(check_settings(0x0000_0300).is_err(), "double");
        assert!(check_settings(0x0000_0002).is_err(), "UTC");
        assert!(check_settings(0x8000_0000).is_err(), "NED");
        assert!(check_settings(settings::MTX & !settings::FORMAT_MASK & !0x4).is_ok());
    }
}
