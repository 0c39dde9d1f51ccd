//! MTData (0x32): the legacy measurement message. Which fields it holds, and in which form, is set by
//! OutputMode and OutputSettings; the fields always come in this order (ethz `parse_MTData`, CMT):
//! temperature, calibrated acc/gyr/mag (each present unless its CalibMode bit removes it), orientation
//! (quaternion, Euler or matrix), status, sample counter. Every value is big-endian.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use zerocopy::byteorder::big_endian::{F32, U16};
use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout, Unaligned};

/// OutputMode (SetOutputMode, 2 bytes): which groups of data the device sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OutputMode(pub u16);

impl OutputMode {
    pub const TEMP: u16 = 0x0001;
    pub const CALIB: u16 = 0x0002;
    pub const ORIENT: u16 = 0x0004;
    pub const AUXILIARY: u16 = 0x0008;
    pub const POSITION: u16 = 0x0010;
    pub const VELOCITY: u16 = 0x0020;
    pub const STATUS: u16 = 0x0800;
    pub const RAW_GPS: u16 = 0x1000;
    pub const RAW: u16 = 0x4000;
    /// The bits this codec decodes; the others are refused by [`OutputFormat::new`].
    pub const SUPPORTED: u16 = Self::TEMP | Self::CALIB | Self::ORIENT | Self::STATUS;

    fn has(self, bit: u16) -> bool {
        self.0 & bit != 0
    }
}

/// OutputSettings (SetOutputSettings, 4 bytes): timestamp, orientation form, which calibrated sensors,
/// number format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OutputSettings(pub u32);

impl OutputSettings {
    pub const SAMPLE_COUNTER: u32 = 0x0000_0001;
    pub const QUATERNION: u32 = 0x0000_0000;
    pub const EULER: u32 = 0x0000_0004;
    pub const MATRIX: u32 = 0x0000_0008;
    pub const ORIENT_MASK: u32 = 0x0000_000C;
    /// CalibMode: a set bit removes that sensor from the calibrated data.
    pub const NO_ACC: u32 = 0x0000_0010;
    pub const NO_GYR: u32 = 0x0000_0020;
    pub const NO_MAG: u32 = 0x0000_0040;
    /// DataFormat: 0 is IEEE float; fixed-point and double forms are not decoded here.
    pub const DATA_FORMAT_MASK: u32 = 0x0000_0300;
    pub const NED: u32 = 0x8000_0000;

    fn has(self, bit: u32) -> bool {
        self.0 & bit != 0
    }
}

/// Which orientation form the device outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OrientationKind {
    Quaternion,
    Euler,
    Matrix,
}

/// The orientation of the sensor in the earth frame, as the device sent it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Orientation {
    /// q0..q3, scalar first.
    Quaternion([f32; 4]),
    /// Roll, pitch, yaw in **degrees**; R = Rz(yaw) · Ry(pitch) · Rx(roll).
    Euler([f32; 3]),
    /// Elements a..i of R, taken row by row as the ethz driver does (UNCONFIRMED against the manual,
    /// docs/protocols.md; the emulator and the test client read it the same way, from the same source, so
    /// only hardware can show it wrong).
    Matrix([f32; 9]),
}

impl Orientation {
    /// As a unit quaternion (w, x, y, z); `None` if the values do not describe a rotation.
    pub fn to_wxyz(&self) -> Option<[f64; 4]> {
        let q = match *self {
            Orientation::Quaternion(q) => {
                let q =
                    nalgebra::Quaternion::new(q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64);
                UnitQuaternion::try_new(q, 1e-6)?
            }
            Orientation::Euler([r, p, y]) => UnitQuaternion::from_euler_angles(
                (r as f64).to_radians(),
                (p as f64).to_radians(),
                (y as f64).to_radians(),
            ),
            Orientation::Matrix(m) => {
                let m = Matrix3::from_row_iterator(m.iter().map(|v| *v as f64));
                UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
            }
        };
        let v = [q.w, q.i, q.j, q.k];
        v.iter().all(|x| x.is_finite()).then_some(v)
    }

    /// The device's form of a unit quaternion (w, x, y, z).
    pub fn from_wxyz(kind: OrientationKind, q: [f64; 4]) -> Orientation {
        let uq = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
        match kind {
            OrientationKind::Quaternion => {
                Orientation::Quaternion([uq.w as f32, uq.i as f32, uq.j as f32, uq.k as f32])
            }
            OrientationKind::Euler => {
                let (r, p, y) = uq.euler_angles();
                Orientation::Euler([
                    r.to_degrees() as f32,
                    p.to_degrees() as f32,
                    y.to_degrees() as f32,
                ])
            }
            OrientationKind::Matrix => {
                let m = uq.to_rotation_matrix();
                let mut out = [0f32; 9];
                for (i, v) in out.iter_mut().enumerate() {
                    *v = m[(i / 3, i % 3)] as f32;
                }
                Orientation::Matrix(out)
            }
        }
    }
}

/// A validated output configuration: what the MTData layout is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputFormat {
    mode: OutputMode,
    settings: OutputSettings,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MtDataError {
    #[error(
        "output mode {0:#06x} has bits this driver does not decode (supported: temp, calib, orient, status)"
    )]
    UnsupportedMode(u16),
    #[error("output settings {0:#010x}: only the float data format is decoded")]
    UnsupportedFormat(u32),
    #[error("output settings {0:#010x}: orientation mode 0xC does not exist")]
    BadOrientationMode(u32),
    #[error("MTData of {got} bytes, expected {expected} for this output configuration")]
    Length { expected: usize, got: usize },
}

#[derive(FromBytes, IntoBytes, KnownLayout, Immutable, Unaligned)]
#[repr(C)]
struct Be3([F32; 3]);
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable, Unaligned)]
#[repr(C)]
struct Be4([F32; 4]);
#[derive(FromBytes, IntoBytes, KnownLayout, Immutable, Unaligned)]
#[repr(C)]
struct Be9([F32; 9]);

fn from_be<const N: usize>(v: [F32; N]) -> [f32; N] {
    v.map(|x| x.get())
}
fn to_be<const N: usize>(v: [f32; N]) -> [F32; N] {
    v.map(F32::new)
}

impl OutputFormat {
    pub fn new(mode: OutputMode, settings: OutputSettings) -> Result<Self, MtDataError> {
        if mode.0 & !OutputMode::SUPPORTED != 0 {
            return Err(MtDataError::UnsupportedMode(mode.0));
        }
        if settings.0 & OutputSettings::DATA_FORMAT_MASK != 0 {
            return Err(MtDataError::UnsupportedFormat(settings.0));
        }
        if settings.0 & OutputSettings::ORIENT_MASK == OutputSettings::ORIENT_MASK {
            return Err(MtDataError::BadOrientationMode(settings.0));
        }
        Ok(Self { mode, settings })
    }

    pub fn mode(&self) -> OutputMode {
        self.mode
    }

    pub fn settings(&self) -> OutputSettings {
        self.settings
    }

    fn calib(&self) -> [bool; 3] {
        let on = self.mode.has(OutputMode::CALIB);
        let s = self.settings;
        [
            on && !s.has(OutputSettings::NO_ACC),
            on && !s.has(OutputSettings::NO_GYR),
            on && !s.has(OutputSettings::NO_MAG),
        ]
    }

    pub fn orientation(&self) -> Option<OrientationKind> {
        let kind = match self.settings.0 & OutputSettings::ORIENT_MASK {
            OutputSettings::EULER => OrientationKind::Euler,
            OutputSettings::MATRIX => OrientationKind::Matrix,
            _ => OrientationKind::Quaternion,
        };
        self.mode.has(OutputMode::ORIENT).then_some(kind)
    }

    pub fn has_counter(&self) -> bool {
        self.settings.has(OutputSettings::SAMPLE_COUNTER)
    }

    /// Bytes of MTData for this configuration.
    pub fn data_len(&self) -> usize {
        let calib = self.calib().iter().filter(|b| **b).count() * 12;
        let orient = match self.orientation() {
            None => 0,
            Some(OrientationKind::Quaternion) => 16,
            Some(OrientationKind::Euler) => 12,
            Some(OrientationKind::Matrix) => 36,
        };
        4 * self.mode.has(OutputMode::TEMP) as usize
            + calib
            + orient
            + self.mode.has(OutputMode::STATUS) as usize
            + 2 * self.has_counter() as usize
    }
}

/// One decoded MTData message; a field is `None` when the configuration leaves it out.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MtData {
    pub temp: Option<f32>,
    /// m/s², includes gravity.
    pub acc: Option<[f32; 3]>,
    /// rad/s.
    pub gyr: Option<[f32; 3]>,
    /// Normalised to the earth field.
    pub mag: Option<[f32; 3]>,
    pub orientation: Option<Orientation>,
    pub status: Option<u8>,
    /// Wraps at 65535.
    pub counter: Option<u16>,
}

/// Reads big-endian fields off the front of the data.
struct Cursor<'a>(&'a [u8]);

impl<'a> Cursor<'a> {
    fn take<T: FromBytes + KnownLayout + Immutable + Unaligned>(&mut self) -> T {
        let (v, rest) = T::read_from_prefix(self.0).expect("length checked against the format");
        self.0 = rest;
        v
    }
}

impl MtData {
    /// Decodes `data` laid out as `format` says.
    pub fn parse(format: &OutputFormat, data: &[u8]) -> Result<MtData, MtDataError> {
        let expected = format.data_len();
        if data.len() != expected {
            return Err(MtDataError::Length {
                expected,
                got: data.len(),
            });
        }
        let mut c = Cursor(data);
        let mut m = MtData::default();
        if format.mode.has(OutputMode::TEMP) {
            m.temp = Some(c.take::<F32>().get());
        }
        let [acc, gyr, mag] = format.calib();
        if acc {
            m.acc = Some(from_be(c.take::<Be3>().0));
        }
        if gyr {
            m.gyr = Some(from_be(c.take::<Be3>().0));
        }
        if mag {
            m.mag = Some(from_be(c.take::<Be3>().0));
        }
        m.orientation = format.orientation().map(|kind| match kind {
            OrientationKind::Quaternion => Orientation::Quaternion(from_be(c.take::<Be4>().0)),
            OrientationKind::Euler => Orientation::Euler(from_be(c.take::<Be3>().0)),
            OrientationKind::Matrix => Orientation::Matrix(from_be(c.take::<Be9>().0)),
        });
        if format.mode.has(OutputMode::STATUS) {
            m.status = Some(c.take::<u8>());
        }
        if format.has_counter() {
            m.counter = Some(c.take::<U16>().get());
        }
        Ok(m)
    }

    /// Encodes the fields `format` asks for (the device's side); a field the format wants but `self`
    /// lacks is sent as zeros.
    pub fn encode(&self, format: &OutputFormat) -> Vec<u8> {
        let mut out = Vec::with_capacity(format.data_len());
        if format.mode.has(OutputMode::TEMP) {
            out.extend_from_slice(F32::new(self.temp.unwrap_or(0.0)).as_bytes());
        }
        let [acc, gyr, mag] = format.calib();
        for (want, v) in [(acc, self.acc), (gyr, self.gyr), (mag, self.mag)] {
            if want {
                out.extend_from_slice(Be3(to_be(v.unwrap_or_default())).as_bytes());
            }
        }
        if let Some(kind) = format.orientation() {
            let o = match self.orientation {
                Some(o) => o,
                None => Orientation::from_wxyz(kind, [1.0, 0.0, 0.0, 0.0]),
            };
            match o {
                Orientation::Quaternion(q) => out.extend_from_slice(Be4(to_be(q)).as_bytes()),
                Orientation::Euler(e) => out.extend_from_slice(Be3(to_be(e)).as_bytes()),
                Orientation::Matrix(r) => out.extend_from_slice(Be9(to_be(r)).as_bytes()),
            }
        }
        if format.mode.has(OutputMode::STATUS) {
            out.push(self.status.unwrap_or(0));
        }
        if format.has_counter() {
            out.extend_from_slice(U16::new(self.counter.unwrap_or(0)).as_bytes());
        }
        debug_assert_eq!(out.len(), format.data_len());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fmt(mode: u16, settings: u32) -> OutputFormat {
        OutputFormat::new(OutputMode(mode), OutputSettings(settings)).unwrap()
    }

    #[test]
    fn calib_euler_counter_is_50_bytes_big_endian() {
        // docs/protocols.md (MTData): calib (36) + Euler (12) + sample counter (2) = 50 B.
        let f = fmt(
            OutputMode::CALIB | OutputMode::ORIENT,
            OutputSettings::EULER | OutputSettings::SAMPLE_COUNTER,
        );
        assert_eq!(f.data_len(), 50);
        let mut data = vec![0u8; 50];
        data[0..4].copy_from_slice(&[0x41, 0x1C, 0xF5, 0xC3]); // 9.81 f32 big-endian: acc x
        data[12..16].copy_from_slice(&[0x3F, 0x80, 0x00, 0x00]); // 1.0: gyr x
        data[44..48].copy_from_slice(&[0x42, 0xB4, 0x00, 0x00]); // 90.0: yaw
        data[48..50].copy_from_slice(&[0x12, 0x34]);
        let m = MtData::parse(&f, &data).unwrap();
        assert_eq!(m.acc, Some([9.81, 0.0, 0.0]));
        assert_eq!(m.gyr, Some([1.0, 0.0, 0.0]));
        assert_eq!(m.mag, Some([0.0; 3]));
        assert_eq!(m.orientation, Some(Orientation::Euler([0.0, 0.0, 90.0])));
        assert_eq!(m.counter, Some(0x1234));
        assert_eq!(m.encode(&f), data);
        // Yaw 90° is a rotation about z: w = x·... = cos 45°, z = sin 45°.
        let q = m.orientation.unwrap().to_wxyz().unwrap();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((q[0] - h).abs() < 1e-6 && (q[3] - h).abs() < 1e-6, "{q:?}");
    }

    #[test]
    fn calib_mode_bits_remove_sensors() {
        let f = fmt(OutputMode::CALIB, OutputSettings::NO_MAG);
        assert_eq!(f.data_len(), 24);
        let m = MtData {
            acc: Some([1.0, 2.0, 3.0]),
            gyr: Some([4.0, 5.0, 6.0]),
            ..Default::default()
        };
        let back = MtData::parse(&f, &m.encode(&f)).unwrap();
        assert_eq!(back.mag, None);
        assert_eq!(back.gyr, Some([4.0, 5.0, 6.0]));
        let f = fmt(
            OutputMode::TEMP | OutputMode::CALIB | OutputMode::STATUS,
            OutputSettings::NO_ACC | OutputSettings::NO_GYR | OutputSettings::SAMPLE_COUNTER,
        );
        assert_eq!(f.data_len(), 4 + 12 + 1 + 2);
    }

    #[test]
    fn wrong_length_and_unsupported_modes_are_errors() {
        let f = fmt(OutputMode::ORIENT, OutputSettings::SAMPLE_COUNTER);
        assert_eq!(f.data_len(), 18);
        assert_eq!(
            MtData::parse(&f, &[0; 17]),
            Err(MtDataError::Length {
                expected: 18,
                got: 17
            })
        );
        assert!(OutputFormat::new(OutputMode(OutputMode::RAW), OutputSettings(0)).is_err());
        assert!(OutputFormat::new(OutputMode(OutputMode::CALIB), OutputSettings(0x100)).is_err());
        assert!(OutputFormat::new(OutputMode(OutputMode::ORIENT), OutputSettings(0xC)).is_err());
    }

    #[test]
    fn every_orientation_form_round_trips_to_the_same_rotation() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.4, 2.0);
        let wxyz = [q.w, q.i, q.j, q.k];
        for kind in [
            OrientationKind::Quaternion,
            OrientationKind::Euler,
            OrientationKind::Matrix,
        ] {
            let back = Orientation::from_wxyz(kind, wxyz).to_wxyz().unwrap();
            let dot: f64 = back.iter().zip(wxyz.iter()).map(|(a, b)| a * b).sum();
            assert!(dot.abs() > 1.0 - 1e-6, "{kind:?}: {back:?} vs {wxyz:?}");
        }
        assert_eq!(Orientation::Quaternion([0.0; 4]).to_wxyz(), None);
        assert_eq!(Orientation::Euler([f32::NAN, 0.0, 0.0]).to_wxyz(), None);
    }
}
