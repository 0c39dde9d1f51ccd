//! What the emulated sensor measures: the live simulator's IMU model, or [`SineMotion`] standalone.

/// What the sensor measures at one instant (the emulator's input).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Specific force, sensor frame, m/s².
    pub acc: [f64; 3],
    /// Rate of turn, sensor frame, rad/s.
    pub gyr: [f64; 3],
    /// Magnetic field, sensor frame, normalised to the earth field.
    pub mag: [f64; 3],
    /// Orientation of the sensor in the earth frame (w, x, y, z).
    pub quat: [f64; 4],
    pub temp_c: f64,
}

/// Where measurements come from.
pub trait ImuSource: Send {
    /// The measurement at `t_s` seconds since the emulator started.
    fn measure(&mut self, t_s: f64) -> Measurement;

    /// Whether the sensor sends nothing for its sample at `t_s` (an outage: the line is silent, the sample
    /// counter runs on). Never, unless the source says so.
    fn silent(&self, _t_s: f64) -> bool {
        false
    }
}

impl<F: FnMut(f64) -> Measurement + Send> ImuSource for F {
    fn measure(&mut self, t_s: f64) -> Measurement {
        self(t_s)
    }
}

/// A deterministic motion: rotation about one fixed axis, angle `amplitude · sin(2π f t)`, sensor at rest
/// otherwise. About a fixed axis the body rate is exactly axis · dθ/dt, so rate and orientation agree.
#[derive(Debug, Clone, Copy)]
pub struct SineMotion {
    pub axis: [f64; 3],
    pub amplitude_rad: f64,
    pub freq_hz: f64,
}

impl Default for SineMotion {
    fn default() -> Self {
        // 10° at 0.45 Hz about a tilted axis: the paper's fast neck-roll stimulus, on all three axes.
        Self {
            axis: [0.8, 0.36, 0.48],
            amplitude_rad: 10f64.to_radians(),
            freq_hz: 0.45,
        }
    }
}

/// Gravity and the earth field in the earth frame (z up; the field dips downwards, normalised).
const GRAVITY: [f64; 3] = [0.0, 0.0, 9.81];
const EARTH_FIELD: [f64; 3] = [0.42, 0.0, -0.907];

impl ImuSource for SineMotion {
    fn measure(&mut self, t_s: f64) -> Measurement {
        let axis = nalgebra::Unit::new_normalize(nalgebra::Vector3::from(self.axis));
        let w = 2.0 * std::f64::consts::PI * self.freq_hz;
        let angle = self.amplitude_rad * (w * t_s).sin();
        let rate = self.amplitude_rad * w * (w * t_s).cos();
        let q = nalgebra::UnitQuaternion::from_axis_angle(&axis, angle);
        let to_sensor = |v: [f64; 3]| {
            let s = q.inverse_transform_vector(&nalgebra::Vector3::from(v));
            [s.x, s.y, s.z]
        };
        Measurement {
            acc: to_sensor(GRAVITY),
            gyr: (axis.into_inner() * rate).into(),
            mag: to_sensor(EARTH_FIELD),
            quat: [q.w, q.i, q.j, q.k],
            temp_c: 25.0,
        }
    }
}
