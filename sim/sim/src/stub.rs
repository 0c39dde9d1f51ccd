//! The stub producer's publishing side (the gaze-stub binary): one port per stream, each ticking at its
//! rate and doing what its fault schedule says (`stubs::Faults`), with the counts for its heartbeat.

use crate::stubs::{self, Action, Context, Faults, FramePainter, Sample, Stream, StreamSpec};
use gaze_common::bus::{Bus, BusError, FramePub, Pub};
use gaze_common::msg::{Eye, EyeCommand, ImuSample, MotorState, NeckCommand, TargetObs};
use gaze_common::topics;

#[derive(Debug, thiserror::Error)]
pub enum StubError {
    #[error("bus: {0}")]
    Bus(#[from] BusError),
    #[error("{0}")]
    Stream(String),
}

enum Port {
    Msg(Stream, PubAny),
    Frame(u32, FramePub, Box<FramePainter>),
}

/// One publisher per message type.
enum PubAny {
    Imu(Pub<ImuSample>),
    Target(Pub<TargetObs>),
    Eye(Pub<EyeCommand>),
    Neck(Pub<NeckCommand>),
    Motor(Pub<MotorState>),
}

impl PubAny {
    fn send(&self, s: Sample) -> Result<(), StubError> {
        match (self, s) {
            (PubAny::Imu(p), Sample::Imu(v)) => p.send(v)?,
            (PubAny::Target(p), Sample::Target(v)) => p.send(v)?,
            (PubAny::Eye(p), Sample::EyeCommand(v)) => p.send(v)?,
            (PubAny::Neck(p), Sample::NeckCommand(v)) => p.send(v)?,
            (PubAny::Motor(p), Sample::MotorState(v)) => p.send(v)?,
            _ => {
                return Err(StubError::Stream(
                    "sample does not match its publisher".into(),
                ));
            }
        };
        Ok(())
    }
}

fn open_port(bus: &Bus, stream: Stream, ctx: &Context) -> Result<Port, StubError> {
    Ok(match stream {
        Stream::Imu => Port::Msg(stream, PubAny::Imu(bus.publisher(&topics::IMU)?)),
        Stream::Target => Port::Msg(stream, PubAny::Target(bus.publisher(&topics::TARGET)?)),
        Stream::EyeCommand => Port::Msg(stream, PubAny::Eye(bus.publisher(&topics::EYE_COMMAND)?)),
        Stream::NeckCommand => {
            Port::Msg(stream, PubAny::Neck(bus.publisher(&topics::NECK_COMMAND)?))
        }
        Stream::MotorState => {
            Port::Msg(stream, PubAny::Motor(bus.publisher(&topics::MOTOR_STATE)?))
        }
        Stream::Camera(c) => {
            let eye =
                Eye::from_u32(c).ok_or_else(|| StubError::Stream(format!("camera index {c}")))?;
            let bytes = (ctx.width * ctx.height * 2) as usize;
            Port::Frame(
                c,
                bus.frame_publisher(eye, bytes)?,
                Box::new(FramePainter::new(ctx)),
            )
        }
    })
}

/// What the stub has done, for its heartbeat.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Counts {
    pub sent: u64,
    pub skipped: u64,
    pub poisoned: u64,
    pub bursts: u64,
    pub wrong_size: u64,
    pub errors: u64,
}

impl Counts {
    /// The heartbeat's counters (with the tracker id the stub publishes as).
    pub fn heartbeat(&self, tracker_id: u32) -> [(&'static str, u64); 7] {
        [
            ("sent", self.sent),
            ("skipped", self.skipped),
            ("poisoned", self.poisoned),
            ("bursts", self.bursts),
            ("wrong_size", self.wrong_size),
            ("errors", self.errors),
            ("tracker_id", tracker_id as u64),
        ]
    }
}

/// One published stream and where it is in its schedule.
pub struct StreamState {
    port: Port,
    period_ns: u64,
    /// When its next tick is due (CLOCK_MONOTONIC, ns).
    pub next_ns: u64,
    tick: u64,
    seq: u64,
}

impl StreamState {
    /// Opens the stream's port; its first tick is one period after `t0`.
    pub fn open(bus: &Bus, spec: &StreamSpec, ctx: &Context, t0: u64) -> Result<Self, StubError> {
        let period_ns = (1e9 / spec.rate_hz) as u64;
        Ok(Self {
            port: open_port(bus, spec.stream, ctx)?,
            period_ns,
            next_ns: t0 + period_ns,
            tick: 0,
            seq: 0,
        })
    }

    /// Runs every tick due by `now` (catching up a short delay sample by sample; after a long stall it starts
    /// again from now). A tick that fails to send counts as an error and is logged.
    pub fn run_due(
        &mut self,
        now: u64,
        faults: &Faults,
        ctx: &Context,
        t0: u64,
        counts: &mut Counts,
    ) {
        if now > self.next_ns + 4 * self.period_ns {
            self.next_ns = now;
        }
        while self.next_ns <= now {
            if let Err(e) = self.tick(faults, ctx, t0, counts) {
                counts.errors += 1;
                tracing::warn!("send: {e}");
            }
            self.next_ns += self.period_ns;
        }
    }

    /// Sends what the next tick calls for, stamped with its scheduled time.
    fn tick(
        &mut self,
        faults: &Faults,
        ctx: &Context,
        t0: u64,
        counts: &mut Counts,
    ) -> Result<(), StubError> {
        self.tick += 1;
        let action = faults.action(self.tick);
        let n = match action {
            Action::Skip => {
                counts.skipped += 1;
                self.seq += 1; // a gap: the consumer sees the sequence jump
                return Ok(());
            }
            Action::Burst(n) => {
                counts.bursts += 1;
                n
            }
            _ => 1,
        };
        for _ in 0..n {
            self.seq += 1;
            let t_ns = self.next_ns;
            let t_s = t_ns.saturating_sub(t0) as f64 * 1e-9;
            match &mut self.port {
                Port::Msg(stream, p) => {
                    let mut v = stubs::sample(*stream, self.seq, t_ns, t_s, ctx)
                        .ok_or_else(|| StubError::Stream("not a message stream".into()))?;
                    if let Action::Poison(x) = action {
                        v.poison(x);
                        counts.poisoned += 1;
                    }
                    p.send(v)?;
                }
                Port::Frame(c, p, painter) => {
                    let wrong = action == Action::WrongSize;
                    counts.wrong_size += wrong as u64;
                    let h = stubs::frame_header(*c, self.seq, t_ns, ctx, wrong);
                    p.send_with(h, |buf| painter.paint(buf, t_s))?;
                }
            }
            counts.sent += 1;
        }
        Ok(())
    }
}
