//! Every message that crosses a process boundary.
//!
//! Rules (docs/design.md, "Messages"): `#[repr(C)]`, `ZeroCopySend`, plain fixed-size fields, an explicit
//! versioned type name (iceoryx2 checks only name, size and alignment, so a layout change must bump the
//! version).
//! Every message carries its publisher's `seq` and the acquisition time `t_ns` (CLOCK_MONOTONIC) of the
//! data it derives from, so latency can be traced end to end. Angles are radians, lengths metres.

use iceoryx2::prelude::ZeroCopySend;
use serde::ser::{Serialize, SerializeMap, SerializeStruct, Serializer};

/// Number of joints on the head: neck (3) + left eye (3) + right eye (3).
pub const JOINTS: usize = 9;
/// Index of the first joint of each eye in `MotorState::joints` (neck is 0..3).
pub const EYE_JOINT_BASE: [usize; 2] = [3, 6];
/// Maximum number of processes a `SupervisorStatus` reports.
pub const MAX_PROCESSES: usize = 16;

/// A fixed-capacity, NUL-padded UTF-8 string for names inside messages.
#[derive(Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("gaze.Name32.v1")]
#[repr(C)]
pub struct Name32 {
    pub bytes: [u8; 32],
}

impl Name32 {
    /// Truncates at a character boundary to fit 32 bytes.
    pub fn new(s: &str) -> Self {
        let mut bytes = [0u8; 32];
        let mut end = s.len().min(32);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        bytes[..end].copy_from_slice(&s.as_bytes()[..end]);
        Self { bytes }
    }
    pub fn as_str(&self) -> &str {
        let end = self.bytes.iter().position(|&b| b == 0).unwrap_or(32);
        std::str::from_utf8(&self.bytes[..end]).unwrap_or("<invalid utf-8>")
    }
}

impl Serialize for Name32 {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl std::fmt::Debug for Name32 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// Which camera / eye. Stored as `u32` in messages (0 = left, 1 = right).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Eye {
    Left = 0,
    Right = 1,
}

impl Eye {
    pub const BOTH: [Eye; 2] = [Eye::Left, Eye::Right];
    pub fn index(self) -> usize {
        self as usize
    }
    pub fn from_u32(v: u32) -> Option<Eye> {
        match v {
            0 => Some(Eye::Left),
            1 => Some(Eye::Right),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Eye::Left => "left",
            Eye::Right => "right",
        }
    }
}

/// `ImuSample::flags` bits.
pub mod imu_flags {
    /// The sensor counter jumped: samples were lost between this one and the previous.
    pub const COUNTER_GAP: u32 = 1 << 0;
    /// The orientation quaternion came from the device (otherwise it is identity / unknown).
    pub const HAS_ORIENTATION: u32 = 1 << 1;
    /// Magnetometer values are valid.
    pub const HAS_MAG: u32 = 1 << 2;
}

/// One inertial measurement (Xsens MTData), published on `imu`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("gaze.ImuSample.v1")]
#[repr(C)]
pub struct ImuSample {
    pub seq: u64,
    /// CLOCK_MONOTONIC ns at which the frame's last byte arrived.
    pub t_ns: u64,
    /// The device's own sample counter (16 bit on an MTx, widened).
    pub sensor_counter: u32,
    pub flags: u32,
    /// Specific force in the sensor frame, m/s² (includes gravity, as the device reports it).
    pub acc: [f64; 3],
    /// Rate of turn in the sensor frame, rad/s.
    pub gyr: [f64; 3],
    /// Magnetic field, normalised to earth field.
    pub mag: [f64; 3],
    /// Orientation of the sensor in the earth frame, unit quaternion (w, x, y, z).
    pub quat: [f64; 4],
}

/// Header of a camera frame; the pixels are the `[u8]` payload of the same sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("gaze.FrameHeader.v1")]
#[repr(C)]
pub struct FrameHeader {
    pub seq: u64,
    /// CLOCK_MONOTONIC ns of the middle of the exposure.
    pub t_ns: u64,
    /// Frames the driver dropped before this one (sequence gaps), cumulative.
    pub dropped: u64,
    pub camera: u32,
    pub width: u32,
    pub height: u32,
    /// Bytes per row.
    pub stride: u32,
    /// V4L2 fourcc, little-endian (`u32::from_le_bytes(*b"YUYV")`).
    pub fourcc: u32,
    /// Bytes of pixel data that follow (== payload length).
    pub bytes_used: u32,
}

impl FrameHeader {
    /// A packed YUYV 4:2:2 frame of `width` × `height` (2 bytes a pixel, no row padding), seq, stamp and
    /// camera 0: set them with struct update syntax.
    pub fn yuyv(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            stride: 2 * width,
            fourcc: FOURCC_YUYV,
            bytes_used: 2 * width * height,
            ..Self::default()
        }
    }

    /// The bytes of pixels a YUYV frame of this header needs: `stride` a row but the last, which needs only
    /// its pixels (2 bytes each); `None` for no pixels or a stride shorter than a row.
    pub fn yuyv_bytes_needed(&self) -> Option<usize> {
        let (w, h, stride) = (
            self.width as usize,
            self.height as usize,
            self.stride as usize,
        );
        (w > 0 && h > 0 && stride >= 2 * w).then(|| stride * (h - 1) + 2 * w)
    }
}

/// The fourcc of YUYV 4:2:2 as V4L2 encodes it.
pub const FOURCC_YUYV: u32 = u32::from_le_bytes(*b"YUYV");
/// The fourcc of Motion-JPEG.
pub const FOURCC_MJPG: u32 = u32::from_le_bytes(*b"MJPG");

/// What a tracker saw in one frame, published on `target`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("gaze.TargetObs.v1")]
#[repr(C)]
pub struct TargetObs {
    pub seq: u64,
    /// Exposure time of the frame this observation comes from (the time it is valid at).
    pub t_ns: u64,
    pub frame_seq: u64,
    /// Time the tracker took on this frame, ns.
    pub processing_ns: u64,
    pub camera: u32,
    /// Which tracker instance produced it (the supervisor names the active one).
    pub tracker_id: u32,
    pub found: bool,
    /// The roll entry of `direction` is measured (triangle tracker), not just zero.
    pub has_roll: bool,
    #[serde(skip)]
    pub _pad: [u8; 6],
    /// Target centre in pixels (u right, v down).
    pub pixel: [f64; 2],
    /// Target direction in the camera frame: yaw, pitch (Fick, radians) and the image roll of the target.
    pub direction: [f64; 3],
    /// 0..1.
    pub confidence: f64,
    /// Target depth from stereo, metres; 0 when unknown.
    pub depth_m: f64,
}

/// Control modes. On the bus as `u32`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// Vision and inertial reflexes together.
    Full = 0,
    /// Inertial only (no vision, or vision lost).
    VorOnly = 1,
    /// Vision only (no IMU, or IMU lost).
    OkrOnly = 2,
    /// Hold the eyes still in the head.
    Hold = 3,
}

impl Mode {
    pub fn from_u32(v: u32) -> Option<Mode> {
        match v {
            0 => Some(Mode::Full),
            1 => Some(Mode::VorOnly),
            2 => Some(Mode::OkrOnly),
            3 => Some(Mode::Hold),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Mode::Full => "full",
            Mode::VorOnly => "vor-only",
            Mode::OkrOnly => "okr-only",
            Mode::Hold => "hold",
        }
    }
}

/// Gimbal angles of one eye, in the configured joint order, with rates.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("gaze.EyeAngles.v1")]
#[repr(C)]
pub struct EyeAngles {
    pub angles: [f64; 3],
    pub rates: [f64; 3],
}

/// The fusion's command for both eyes, published on `eye_command`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("gaze.EyeCommand.v1")]
#[repr(C)]
pub struct EyeCommand {
    pub seq: u64,
    /// `ImuSample::t_ns` of the sample that caused this command (acquisition time of its data).
    pub t_ns: u64,
    pub origin_imu_seq: u64,
    /// When fusion published it.
    pub published_ns: u64,
    /// `Mode` as u32.
    pub mode: u32,
    pub _pad: u32,
    pub eyes: [EyeAngles; 2],
}

// Recordings carry the mode's name beside its number.
impl Serialize for EyeCommand {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_struct("EyeCommand", 7)?;
        m.serialize_field("seq", &self.seq)?;
        m.serialize_field("t_ns", &self.t_ns)?;
        m.serialize_field("origin_imu_seq", &self.origin_imu_seq)?;
        m.serialize_field("published_ns", &self.published_ns)?;
        m.serialize_field("mode", &self.mode)?;
        m.serialize_field(
            "mode_name",
            Mode::from_u32(self.mode).map_or("unknown", Mode::name),
        )?;
        m.serialize_field("eyes", &self.eyes)?;
        m.end()
    }
}

/// Neck angles (the paper's stimulus goes over the motor bus), published on `neck_command`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("gaze.NeckCommand.v1")]
#[repr(C)]
pub struct NeckCommand {
    pub seq: u64,
    pub t_ns: u64,
    /// Neck joints in their configured order.
    pub angles: [f64; 3],
}

/// `JointState::status` bits.
pub mod joint_status {
    pub const ENABLED: u32 = 1 << 0;
    /// The last commanded target was clamped to the joint limits.
    pub const CLAMPED: u32 = 1 << 1;
    /// The drive did not answer its last query.
    pub const NO_REPLY: u32 = 1 << 2;
    /// The drive reported a fault (e.g. overtemperature).
    pub const FAULT: u32 = 1 << 3;
    /// The position is fresh (read back in this cycle).
    pub const FRESH: u32 = 1 << 4;
}

#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("gaze.JointState.v1")]
#[repr(C)]
pub struct JointState {
    /// Encoder angle, radians at the output shaft.
    pub angle: f64,
    /// Last target sent, radians.
    pub target: f64,
    /// CLOCK_MONOTONIC ns at which `angle` was read: when its query's last byte was written (the drive reads
    /// as it parses it). A reply held up past its wire time is not used (gaze-motor counts `untimed_reads`).
    pub read_ns: u64,
    pub status: u32,
    #[serde(skip)]
    pub _pad: u32,
}

/// Motor bus state after each command, published on `motor_state`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("gaze.MotorState.v2")]
#[repr(C)]
pub struct MotorState {
    pub seq: u64,
    /// Origin acquisition time of the command this state follows (`EyeCommand::t_ns`).
    pub t_ns: u64,
    pub origin_imu_seq: u64,
    pub command_seq: u64,
    /// CLOCK_MONOTONIC ns at which the command's last byte was written to the bus; when the cycle wrote no
    /// command bytes (`command_bytes == 0`), the cycle's start.
    pub written_ns: u64,
    /// CLOCK_MONOTONIC ns just before the command's first byte went to the kernel (right after the last
    /// freshness check passed); 0 when the cycle wrote no command bytes.
    pub write_start_ns: u64,
    /// Every byte the cycle wrote on the bus: the command and the position queries.
    pub bytes_written: u32,
    /// Bytes of the command alone (changed targets and the broadcast start); 0 when no target changed.
    pub command_bytes: u32,
    /// 0 = executed, 1 = held because stale, 2 = held because invalid (NaN), 3 = neck.
    pub outcome: u32,
    pub _pad: u32,
    pub joints: [JointState; JOINTS],
}
// No implicit padding (ZeroCopySend copies every byte): 6 × u64 + 4 × u32 + the joints.
const _: () = assert!(
    std::mem::size_of::<MotorState>() == 6 * 8 + 4 * 4 + JOINTS * std::mem::size_of::<JointState>()
);

impl MotorState {
    /// Wire-to-wire latency of the command this cycle wrote, ns: the IMU frame's last byte in gaze-imu →
    /// the command's last byte written. `None` when the cycle put no command on the wire (held, a neck
    /// cycle, no target changed) or its stamps are out of order (a stub that did not fill them in).
    pub fn wire_to_wire_ns(&self) -> Option<u64> {
        (self.outcome == motor_outcome::EXECUTED
            && self.command_bytes > 0
            && self.t_ns != 0
            && self.written_ns >= self.t_ns)
            .then(|| self.written_ns - self.t_ns)
    }
}

// Recordings carry the wire-to-wire latency (null for a cycle that put no command on the wire).
impl Serialize for MotorState {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_struct("MotorState", 11)?;
        m.serialize_field("seq", &self.seq)?;
        m.serialize_field("t_ns", &self.t_ns)?;
        m.serialize_field("origin_imu_seq", &self.origin_imu_seq)?;
        m.serialize_field("command_seq", &self.command_seq)?;
        m.serialize_field("written_ns", &self.written_ns)?;
        m.serialize_field("write_start_ns", &self.write_start_ns)?;
        m.serialize_field("bytes_written", &self.bytes_written)?;
        m.serialize_field("command_bytes", &self.command_bytes)?;
        m.serialize_field("outcome", &self.outcome)?;
        m.serialize_field(
            "wire_to_wire_us",
            &self.wire_to_wire_ns().map(|ns| ns as f64 / 1e3),
        )?;
        m.serialize_field("joints", &self.joints)?;
        m.end()
    }
}

/// `MotorState::outcome` values.
pub mod motor_outcome {
    pub const EXECUTED: u32 = 0;
    pub const STALE_HELD: u32 = 1;
    pub const INVALID_HELD: u32 = 2;
    pub const NECK: u32 = 3;
}

/// A named counter in a heartbeat.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("gaze.Counter.v1")]
#[repr(C)]
pub struct Counter {
    pub name: Name32,
    pub value: u64,
}

/// Process states as reported in `Health::state` and by the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcState {
    Starting = 0,
    Running = 1,
    Stopped = 2,
    Failed = 3,
    /// Running but degraded (e.g. fusion in VOR-only, motor holding).
    Degraded = 4,
}

impl ProcState {
    pub fn from_u32(v: u32) -> Option<ProcState> {
        match v {
            0 => Some(ProcState::Starting),
            1 => Some(ProcState::Running),
            2 => Some(ProcState::Stopped),
            3 => Some(ProcState::Failed),
            4 => Some(ProcState::Degraded),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            ProcState::Starting => "starting",
            ProcState::Running => "running",
            ProcState::Stopped => "stopped",
            ProcState::Failed => "failed",
            ProcState::Degraded => "degraded",
        }
    }
}

/// Counters a heartbeat can carry (gaze-motor sends 19; a bridge with 10 routes, 31).
pub const HEALTH_COUNTERS: usize = 32;

/// Per-process heartbeat, published on `health` by every process.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("gaze.Health.v4")]
#[repr(C)]
pub struct Health {
    pub seq: u64,
    pub t_ns: u64,
    pub name: Name32,
    pub pid: u32,
    /// `ProcState` as u32.
    pub state: u32,
    /// Process-specific mode (fusion: `Mode`), else 0.
    pub mode: u32,
    pub n_counters: u32,
    pub counters: [Counter; HEALTH_COUNTERS],
}

impl Health {
    pub fn counter(&self, name: &str) -> Option<u64> {
        self.counters[..(self.n_counters as usize).min(HEALTH_COUNTERS)]
            .iter()
            .find(|c| c.name.as_str() == name)
            .map(|c| c.value)
    }
}

// Recordings carry the state's name, and the counters in use as a map of name to value.
impl Serialize for Health {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        struct Counters<'a>(&'a [Counter]);
        impl Serialize for Counters<'_> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut m = s.serialize_map(Some(self.0.len()))?;
                for c in self.0 {
                    m.serialize_entry(c.name.as_str(), &c.value)?;
                }
                m.end()
            }
        }
        let n = (self.n_counters as usize).min(HEALTH_COUNTERS);
        let mut m = s.serialize_struct("Health", 8)?;
        m.serialize_field("seq", &self.seq)?;
        m.serialize_field("t_ns", &self.t_ns)?;
        m.serialize_field("name", &self.name)?;
        m.serialize_field("pid", &self.pid)?;
        m.serialize_field("state", &self.state)?;
        m.serialize_field(
            "state_name",
            ProcState::from_u32(self.state).map_or("unknown", ProcState::name),
        )?;
        m.serialize_field("mode", &self.mode)?;
        m.serialize_field("counters", &Counters(&self.counters[..n]))?;
        m.end()
    }
}

/// The tracker whose observations fusion uses, on `active_tracker`: published by the supervisor alone (the
/// topic allows one publisher, and the supervisor takes it before it starts any process).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("gaze.ActiveTracker.v1")]
#[repr(C)]
pub struct ActiveTracker {
    pub seq: u64,
    /// When the supervisor published it.
    pub t_ns: u64,
    /// `TargetObs::tracker_id` of the active tracker.
    pub tracker_id: u32,
    #[serde(skip)]
    pub _pad: u32,
}

/// Ground truth from the simulator, on `truth`. Metrics only: no controller may read it.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("gaze.Truth.v1")]
#[repr(C)]
pub struct Truth {
    pub seq: u64,
    pub t_ns: u64,
    /// Simulated time since the start of the experiment, s.
    pub sim_time_s: f64,
    /// Head orientation in the world (w, x, y, z) and position, m.
    pub head_quat: [f64; 4],
    pub head_pos: [f64; 3],
    /// Head angles about x (roll), y (pitch), z (yaw) for plots.
    pub head_rpy: [f64; 3],
    /// Each eye's orientation in the world (w, x, y, z).
    pub eye_quat: [[f64; 4]; 2],
    /// Each eye's gimbal angles relative to the head.
    pub eye_in_head: [[f64; 3]; 2],
    /// Target position in the world.
    pub target_pos: [f64; 3],
    /// Gaze error per eye: geodesic angle (rad) and its yaw/pitch/roll parts.
    pub gaze_error: [f64; 2],
    pub gaze_error_ypr: [[f64; 3]; 2],
    /// Target image velocity per eye, px/s.
    pub retinal_slip_px_s: [f64; 2],
}

/// Supervisor control requests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlKind {
    Status = 0,
    Start = 1,
    Stop = 2,
    Restart = 3,
    SwapTracker = 4,
    Shutdown = 5,
}

impl ControlKind {
    pub fn from_u32(v: u32) -> Option<ControlKind> {
        match v {
            0 => Some(ControlKind::Status),
            1 => Some(ControlKind::Start),
            2 => Some(ControlKind::Stop),
            3 => Some(ControlKind::Restart),
            4 => Some(ControlKind::SwapTracker),
            5 => Some(ControlKind::Shutdown),
            _ => None,
        }
    }
}

/// `ControlRequest::flags`: a stop or restart of a process its set marks `stop_request = "with-force"`.
pub const CONTROL_FORCE: u32 = 1;

/// A request carries names only, never a command line: what a name starts is in the set file.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("gaze.ControlRequest.v2")]
#[repr(C)]
pub struct ControlRequest {
    /// `ControlKind` as u32.
    pub kind: u32,
    /// `CONTROL_FORCE` or 0; any other bit is refused.
    pub flags: u32,
    /// Process name (start/stop/restart), or a tracker algorithm the set's `[swap.algos]` lists (swap);
    /// empty for status and shutdown.
    pub name: Name32,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("gaze.ProcessStatus.v3")]
#[repr(C)]
pub struct ProcessStatus {
    pub name: Name32,
    pub pid: u32,
    /// `ProcState` as u32.
    pub state: u32,
    pub restarts: u32,
    /// Resident memory, KiB (saturating); 0 until it was read.
    pub rss_kib: u32,
    /// Where the kernel lets it run, `Cpus_allowed_list` as `/proc` writes it (`1`, `0-1`); empty until it
    /// was read. Read by the supervisor, so that a status seen from another host says it too.
    pub cpus_allowed: Name32,
    /// Its real-time priority under SCHED_FIFO; 0 under any other policy (FIFO's are 1-99) or until read.
    pub fifo_priority: u32,
    pub _pad: u32,
    pub cpu_percent: f64,
    /// ms since the last heartbeat; negative if none yet.
    pub heartbeat_age_ms: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("gaze.ControlResponse.v3")]
#[repr(C)]
pub struct ControlResponse {
    pub ok: bool,
    pub _pad: [u8; 3],
    pub n_processes: u32,
    pub processes: [ProcessStatus; MAX_PROCESSES],
    /// Human-readable result, NUL-padded UTF-8.
    pub message: [u8; 256],
}

impl ControlResponse {
    pub fn processes(&self) -> &[ProcessStatus] {
        &self.processes[..(self.n_processes as usize).min(MAX_PROCESSES)]
    }
}

impl Default for ControlResponse {
    fn default() -> Self {
        Self {
            ok: false,
            _pad: [0; 3],
            n_processes: 0,
            processes: [ProcessStatus::default(); MAX_PROCESSES],
            message: [0; 256],
        }
    }
}

/// The supervisor's process table, on `set_status` with each of its heartbeats: what a status request
/// answers, for those who cannot ask (`gaze top --remote`, through the bridge; recordings).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("gaze.SetStatus.v2")]
#[repr(C)]
pub struct SetStatus {
    pub seq: u64,
    /// When the supervisor published it.
    pub t_ns: u64,
    pub n_processes: u32,
    pub _pad: u32,
    pub processes: [ProcessStatus; MAX_PROCESSES],
    /// What a status answer says besides the rows (the safe state, once entered), NUL-padded UTF-8.
    pub message: [u8; 256],
}

impl Default for SetStatus {
    fn default() -> Self {
        Self {
            seq: 0,
            t_ns: 0,
            n_processes: 0,
            _pad: 0,
            processes: [ProcessStatus::default(); MAX_PROCESSES],
            message: [0; 256],
        }
    }
}

impl SetStatus {
    pub fn processes(&self) -> &[ProcessStatus] {
        &self.processes[..(self.n_processes as usize).min(MAX_PROCESSES)]
    }
}

// Recordings carry the rows in use, each state by name, and the message as text.
impl Serialize for SetStatus {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        struct Row<'a>(&'a ProcessStatus);
        impl Serialize for Row<'_> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let p = self.0;
                let mut m = s.serialize_struct("ProcessStatus", 9)?;
                m.serialize_field("name", &p.name)?;
                m.serialize_field("pid", &p.pid)?;
                m.serialize_field(
                    "state",
                    ProcState::from_u32(p.state).map_or("unknown", ProcState::name),
                )?;
                m.serialize_field("restarts", &p.restarts)?;
                m.serialize_field("rss_kib", &p.rss_kib)?;
                m.serialize_field("cpus_allowed", &p.cpus_allowed)?;
                m.serialize_field("fifo_priority", &p.fifo_priority)?;
                m.serialize_field("cpu_percent", &p.cpu_percent)?;
                m.serialize_field("heartbeat_age_ms", &p.heartbeat_age_ms)?;
                m.end()
            }
        }
        let rows: Vec<Row> = self.processes().iter().map(Row).collect();
        let mut m = s.serialize_struct("SetStatus", 4)?;
        m.serialize_field("seq", &self.seq)?;
        m.serialize_field("t_ns", &self.t_ns)?;
        m.serialize_field("processes", &rows)?;
        m.serialize_field("message", read_text(&self.message))?;
        m.end()
    }
}

/// Writes `s` into a NUL-padded byte field, truncating at a character boundary.
pub fn write_text(field: &mut [u8], s: &str) {
    field.fill(0);
    let mut end = s.len().min(field.len());
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    field[..end].copy_from_slice(&s.as_bytes()[..end]);
}

/// Reads a NUL-padded UTF-8 field written by `write_text`.
pub fn read_text(field: &[u8]) -> &str {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    std::str::from_utf8(&field[..end]).unwrap_or("<invalid utf-8>")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_yuyv_header_is_packed_two_bytes_a_pixel() {
        let h = FrameHeader::yuyv(320, 240);
        assert_eq!(
            (h.stride, h.bytes_used, h.fourcc),
            (640, 153_600, FOURCC_YUYV)
        );
        assert_eq!((h.seq, h.t_ns, h.camera, h.dropped), (0, 0, 0, 0));
        assert_eq!(h.yuyv_bytes_needed(), Some(153_600));
    }

    #[test]
    fn a_padded_frame_needs_no_padding_after_its_last_row_and_a_bad_geometry_needs_nothing() {
        let padded = FrameHeader {
            stride: 700,
            ..FrameHeader::yuyv(320, 240)
        };
        assert_eq!(padded.yuyv_bytes_needed(), Some(700 * 239 + 640));
        let short_stride = FrameHeader {
            stride: 639,
            ..FrameHeader::yuyv(320, 240)
        };
        assert_eq!(short_stride.yuyv_bytes_needed(), None);
        assert_eq!(FrameHeader::yuyv(0, 240).yuyv_bytes_needed(), None);
        assert_eq!(FrameHeader::yuyv(320, 0).yuyv_bytes_needed(), None);
    }

    #[test]
    fn name32_truncates_at_char_boundary() {
        let n = Name32::new("ααααααααααααααααα"); // 17 × 2 bytes
        assert_eq!(n.as_str().len(), 32);
        let n = Name32::new("aααααααααααααααααα");
        assert_eq!(n.as_str().len(), 31);
        assert_eq!(Name32::new("imu").as_str(), "imu");
    }

    #[test]
    fn text_fields_round_trip() {
        let mut f = [0u8; 8];
        write_text(&mut f, "hello world");
        assert_eq!(read_text(&f), "hello wo");
        write_text(&mut f, "ok");
        assert_eq!(read_text(&f), "ok");
    }

    #[test]
    fn enums_round_trip_through_u32() {
        for m in [Mode::Full, Mode::VorOnly, Mode::OkrOnly, Mode::Hold] {
            assert_eq!(Mode::from_u32(m as u32), Some(m));
        }
        assert_eq!(Mode::from_u32(9), None);
        for s in 0..5 {
            assert_eq!(ProcState::from_u32(s).unwrap() as u32, s);
        }
        assert_eq!(Eye::from_u32(2), None);
    }

    #[test]
    fn health_counter_lookup_respects_count() {
        let mut h = Health::default();
        h.counters[0] = Counter {
            name: Name32::new("frames"),
            value: 5,
        };
        h.counters[1] = Counter {
            name: Name32::new("errors"),
            value: 2,
        };
        h.n_counters = 1;
        assert_eq!(h.counter("frames"), Some(5));
        assert_eq!(h.counter("errors"), None);
    }
}
