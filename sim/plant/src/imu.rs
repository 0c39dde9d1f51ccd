//! The Xsens MTx as the controller sees it: calibrated rate of turn and specific force averaged over each
//! output period, through each triad's scale factors and axis misalignment (`unit::AxisError`), with white
//! noise, a turn-on bias and a random-walk bias drift on every axis, and an orientation output with its own
//! slowly varying error (a first-order Gauss-Markov rotation).

use crate::unit::AxisError;
use gaze_common::config::{Invalid, Validate, in_range};
use gaze_common::geometry::{Rot, Vec3};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Deserialize;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuParams {
    pub rate_hz: f64,
    /// From the end of the averaging window to the `t_ns` stamp (transmission of the frame), s.
    pub latency_s: f64,
    /// A frame arrives up to this much later than `latency_s` (uniform), s.
    pub frame_jitter_s: f64,
    pub gyro_noise_density_deg_s_rthz: f64,
    pub gyro_bias_sigma_deg_s: f64,
    pub gyro_bias_walk_deg_s_rts: f64,
    pub acc_noise_density_m_s2_rthz: f64,
    pub acc_bias_sigma_m_s2: f64,
    pub acc_bias_walk_m_s2_rts: f64,
    pub orientation_error_deg: f64,
    pub orientation_error_tau_s: f64,
}

impl ImuParams {
    /// The same sensor without noise or bias (rate and latency kept): for tests that check geometry.
    pub fn without_noise(&self) -> Self {
        Self {
            gyro_noise_density_deg_s_rthz: 0.0,
            gyro_bias_sigma_deg_s: 0.0,
            gyro_bias_walk_deg_s_rts: 0.0,
            acc_noise_density_m_s2_rthz: 0.0,
            acc_bias_sigma_m_s2: 0.0,
            acc_bias_walk_m_s2_rts: 0.0,
            ..self.clone()
        }
    }
}

impl Validate for ImuParams {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("rate_hz", self.rate_hz, 1.0, 512.0)?;
        in_range("latency_s", self.latency_s, 0.0, 0.1)?;
        in_range("frame_jitter_s", self.frame_jitter_s, 0.0, 0.01)?;
        in_range(
            "gyro_noise_density_deg_s_rthz",
            self.gyro_noise_density_deg_s_rthz,
            0.0,
            10.0,
        )?;
        in_range(
            "gyro_bias_sigma_deg_s",
            self.gyro_bias_sigma_deg_s,
            0.0,
            10.0,
        )?;
        in_range(
            "gyro_bias_walk_deg_s_rts",
            self.gyro_bias_walk_deg_s_rts,
            0.0,
            1.0,
        )?;
        in_range(
            "acc_noise_density_m_s2_rthz",
            self.acc_noise_density_m_s2_rthz,
            0.0,
            1.0,
        )?;
        in_range("acc_bias_sigma_m_s2", self.acc_bias_sigma_m_s2, 0.0, 1.0)?;
        in_range(
            "acc_bias_walk_m_s2_rts",
            self.acc_bias_walk_m_s2_rts,
            0.0,
            0.1,
        )?;
        in_range(
            "orientation_error_deg",
            self.orientation_error_deg,
            0.0,
            10.0,
        )?;
        in_range(
            "orientation_error_tau_s",
            self.orientation_error_tau_s,
            0.01,
            1e4,
        )
    }
}

/// One output of the sensor (what becomes an `ImuSample`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    pub gyr: Vec3,
    pub acc: Vec3,
    /// World ← sensor, with the device filter's error.
    pub orientation: Rot,
}

/// True motion of the sensor over one output period, which the model turns into a reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuTruth {
    /// Mean angular velocity over the period, sensor frame (log of the rotation over the period / period).
    pub mean_rate: Vec3,
    /// Mean specific force over the period, sensor frame.
    pub mean_specific_force: Vec3,
    /// Orientation at the end of the period.
    pub orientation: Rot,
}

pub struct ImuModel {
    p: ImuParams,
    gyro_axes: AxisError,
    acc_axes: AxisError,
    rng: ChaCha8Rng,
    gyro_bias: Vec3,
    acc_bias: Vec3,
    orientation_error: Vec3,
}

fn normal3(rng: &mut ChaCha8Rng) -> Vec3 {
    Vec3::from_fn(|_, _| StandardNormal.sample(rng))
}

impl ImuModel {
    /// Draws the turn-on biases from `rng`.
    pub fn new(p: ImuParams, mut rng: ChaCha8Rng) -> Self {
        let gyro_bias = normal3(&mut rng) * p.gyro_bias_sigma_deg_s.to_radians();
        let acc_bias = normal3(&mut rng) * p.acc_bias_sigma_m_s2;
        let orientation_error = normal3(&mut rng) * p.orientation_error_deg.to_radians();
        Self {
            p,
            gyro_axes: AxisError::default(),
            acc_axes: AxisError::default(),
            rng,
            gyro_bias,
            acc_bias,
            orientation_error,
        }
    }

    /// The same sensor with these triads' scale factors and misalignment (the unit's).
    pub fn with_axes(self, gyro: AxisError, acc: AxisError) -> Self {
        Self {
            gyro_axes: gyro,
            acc_axes: acc,
            ..self
        }
    }

    pub fn params(&self) -> &ImuParams {
        &self.p
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.p.rate_hz
    }

    pub fn gyro_bias(&self) -> Vec3 {
        self.gyro_bias
    }

    /// One output period: the biases walk, white noise of the output bandwidth (rate/2) is added.
    pub fn read(&mut self, truth: &ImuTruth) -> ImuReading {
        let dt = self.period_s();
        let p = &self.p;
        let bw = (p.rate_hz / 2.0).sqrt();
        self.gyro_bias +=
            normal3(&mut self.rng) * p.gyro_bias_walk_deg_s_rts.to_radians() * dt.sqrt();
        self.acc_bias += normal3(&mut self.rng) * p.acc_bias_walk_m_s2_rts * dt.sqrt();
        let gyr = self.gyro_axes.apply(&truth.mean_rate)
            + self.gyro_bias
            + normal3(&mut self.rng) * p.gyro_noise_density_deg_s_rthz.to_radians() * bw;
        let acc = self.acc_axes.apply(&truth.mean_specific_force)
            + self.acc_bias
            + normal3(&mut self.rng) * p.acc_noise_density_m_s2_rthz * bw;
        // Gauss-Markov: x' = −x/τ + w, stationary σ = orientation_error.
        let a = (-dt / p.orientation_error_tau_s).exp();
        let sigma = p.orientation_error_deg.to_radians();
        self.orientation_error =
            self.orientation_error * a + normal3(&mut self.rng) * sigma * (1.0 - a * a).sqrt();
        ImuReading {
            gyr,
            acc,
            orientation: truth.orientation * Rot::new(self.orientation_error),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::geometry::rotation_angle;
    use rand::SeedableRng;

    fn params() -> ImuParams {
        ImuParams {
            rate_hz: 60.0,
            latency_s: 0.005,
            frame_jitter_s: 0.0,
            gyro_noise_density_deg_s_rthz: 0.1,
            gyro_bias_sigma_deg_s: 0.5,
            gyro_bias_walk_deg_s_rts: 0.0,
            acc_noise_density_m_s2_rthz: 0.004,
            acc_bias_sigma_m_s2: 0.02,
            acc_bias_walk_m_s2_rts: 0.0,
            orientation_error_deg: 0.5,
            orientation_error_tau_s: 5.0,
        }
    }

    #[test]
    fn the_triads_read_through_their_scale_and_misalignment() {
        let mut gyro = AxisError::default();
        gyro.scale[0] = 0.01;
        let mut acc = AxisError::default();
        acc.misalignment_rad[0][2] = 0.001; // x leans towards z: it feels 0.1 % of gravity
        let mut m = ImuModel::new(params().without_noise(), ChaCha8Rng::seed_from_u64(1))
            .with_axes(gyro, acc);
        let r = m.read(&ImuTruth {
            mean_rate: Vec3::new(1.0, 0.5, 0.0),
            mean_specific_force: Vec3::new(0.0, 0.0, 9.81),
            orientation: Rot::identity(),
        });
        assert!(
            (r.gyr.x - 1.01).abs() < 1e-12 && (r.gyr.y - 0.5).abs() < 1e-12,
            "{r:?}"
        );
        assert!(
            (r.acc.x - 0.00981).abs() < 1e-12 && (r.acc.z - 9.81).abs() < 1e-12,
            "{r:?}"
        );
    }

    #[test]
    fn noise_statistics_match_their_parameters() {
        let truth = ImuTruth {
            mean_rate: Vec3::zeros(),
            mean_specific_force: Vec3::new(0.0, 0.0, 9.81),
            orientation: Rot::identity(),
        };
        let n = 20_000;
        // Many sensors: the turn-on bias spread; one sensor: the white noise around its bias.
        let mut biases = Vec::new();
        for seed in 0..400 {
            biases.push(
                ImuModel::new(params(), ChaCha8Rng::seed_from_u64(seed))
                    .gyro_bias()
                    .x,
            );
        }
        let sd = (biases.iter().map(|b| b * b).sum::<f64>() / biases.len() as f64).sqrt();
        assert!(
            (sd.to_degrees() - 0.5).abs() < 0.06,
            "bias σ {}°/s",
            sd.to_degrees()
        );

        let mut m = ImuModel::new(params(), ChaCha8Rng::seed_from_u64(7));
        let b = m.gyro_bias();
        let (mut g2, mut a2, mut ori) = (0.0, 0.0, 0.0f64);
        for _ in 0..n {
            let r = m.read(&truth);
            g2 += (r.gyr.y - b.y).powi(2);
            a2 += (r.acc.z - 9.81 - m.acc_bias.z).powi(2);
            ori = ori.max(rotation_angle(&r.orientation));
        }
        let g_sd = (g2 / n as f64).sqrt().to_degrees();
        let a_sd = (a2 / n as f64).sqrt();
        // σ = density·√(rate/2): 0.1·√30 = 0.548 °/s, 0.004·√30 = 0.0219 m/s².
        assert!((g_sd - 0.548).abs() < 0.02, "gyro σ {g_sd}");
        assert!((a_sd - 0.0219).abs() < 0.001, "acc σ {a_sd}");
        assert!(
            ori.to_degrees() > 0.5 && ori.to_degrees() < 4.0,
            "orientation error {ori}"
        );
    }
}
