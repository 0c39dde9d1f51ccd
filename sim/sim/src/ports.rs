//! The simulator's ports on the bus: `Outputs` of the cycle published over iceoryx2, each camera's frames
//! rendered straight into the loaned shared-memory slot.

use crate::cycle::{Counters, Exposure, Outputs};
use gaze_common::bus::{Bus, BusError, FramePub, Pub};
use gaze_common::geometry::Vec3;
use gaze_common::health::Heartbeat;
use gaze_common::msg::{Eye, Health, NeckCommand, ProcState, Truth};
use gaze_common::topics::{HEALTH, NECK_COMMAND, TRUTH};
use gaze_emu::faulhaber::FaulhaberBus;
use gaze_emu::xsens::EmuHandle;
use gaze_plant::PlantConfig;
use gaze_plant::camera_render::{camera_pose, render_view, renderer};
use gaze_plant::render::{RenderError, Renderer};

/// The process name on the bus and in heartbeats.
pub const PROCESS: &str = "sim";

#[derive(Debug, thiserror::Error)]
pub enum PortError {
    #[error("bus: {0}")]
    Bus(#[from] BusError),
    #[error("render: {0}")]
    Render(#[from] RenderError),
}

pub struct BusPorts<'a> {
    truth: Pub<Truth>,
    neck: Pub<NeckCommand>,
    health: Pub<Health>,
    heartbeat: Heartbeat,
    cameras: [FramePub; 2],
    renderers: [Renderer; 2],
    /// The emulators, whose counters go into the heartbeat.
    imu: &'a EmuHandle,
    motors: &'a FaulhaberBus,
}

impl<'a> BusPorts<'a> {
    /// Opens the publishers; each camera renders the screen with the target (starting at `target`; each
    /// frame where its exposure saw it), with its own noise seed from `seed`.
    pub fn open(
        bus: &Bus,
        plant: &PlantConfig,
        target: &Vec3,
        seed: u64,
        imu: &'a EmuHandle,
        motors: &'a FaulhaberBus,
    ) -> Result<Self, BusError> {
        let renderers = [0u64, 1].map(|e| renderer(plant, target, seed * 2 + e));
        let frame_bytes = renderers[0].frame_bytes();
        Ok(Self {
            truth: bus.publisher(&TRUTH)?,
            neck: bus.publisher(&NECK_COMMAND)?,
            health: bus.publisher(&HEALTH)?,
            heartbeat: Heartbeat::new(PROCESS),
            cameras: [
                bus.frame_publisher(Eye::Left, frame_bytes)?,
                bus.frame_publisher(Eye::Right, frame_bytes)?,
            ],
            renderers,
            imu,
            motors,
        })
    }
}

impl Outputs for BusPorts<'_> {
    type Error = PortError;

    fn truth(&mut self, truth: Truth) -> Result<(), PortError> {
        self.truth.send(truth)?;
        Ok(())
    }

    fn neck_command(&mut self, command: NeckCommand) -> Result<(), PortError> {
        self.neck.send(command)?;
        Ok(())
    }

    fn frame(&mut self, x: &Exposure) -> Result<(), PortError> {
        let e = x.eye.index();
        let renderer = &mut self.renderers[e];
        let header = renderer.frame_header(x.eye as u32, x.seq, x.t_ns);
        let mut result = Ok(());
        self.cameras[e].send_with(header, |buf| {
            result = render_view(renderer, &x.view, &[camera_pose(&x.view)], buf)
        })?;
        Ok(result?)
    }

    fn heartbeat(&mut self, c: &Counters, started: bool) -> Result<(), PortError> {
        let imu = self.imu.stats();
        let bus = self.motors.stats();
        self.health.send(self.heartbeat.beat(
            ProcState::Running,
            0,
            &[
                ("truth", c.truth),
                ("frames", c.frames),
                ("neck_commands", c.neck_commands),
                ("imu_frames", imu.good),
                ("imu_overruns", imu.overruns),
                ("bus_lines", bus.lines),
                ("started", u64::from(started)),
            ],
        ))?;
        self.truth.update_connections()?;
        Ok(())
    }
}
