//! gaze-stub: publishes any of the services at any rate with plausible content and heartbeats, with faults
//! on demand, standing in for a process in soak, fault and supervisor tests.
//!
//! `gaze-stub --name tracker --publish target@15 --tracker-id 2 --hang-after 3`

use anyhow::Context as _;
use clap::Parser;
use gaze_common::bus::{Bus, FramePub, Instance, Pub};
use gaze_common::clock::{now_ns, sleep_until_ns};
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::{Eye, ProcState};
use gaze_common::topics::{self};
use gaze_sim::stubs::{self, Action, Context, Faults, FramePainter, Sample, Stream, StreamSpec};
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(about = "Stub producer: any service at any rate, heartbeats, faults on demand")]
struct Args {
    /// Process name in heartbeats.
    #[arg(long, default_value = "stub")]
    name: String,
    /// STREAM@HZ, repeatable: imu, target, eye_command, neck_command, motor_state, camera/left, camera/right.
    #[arg(long = "publish")]
    publish: Vec<StreamSpec>,
    /// Tracker id in `TargetObs` (default: GAZE_TRACKER_ID, else 1).
    #[arg(long)]
    tracker_id: Option<u32>,
    /// Camera frame size, WIDTHxHEIGHT.
    #[arg(long, default_value = "320x240", value_parser = parse_size)]
    frame_size: (u32, u32),
    /// Every Nth tick of each stream starts a gap of `--gap-len` ticks.
    #[arg(long, default_value_t = 0)]
    gap_every: u64,
    #[arg(long, default_value_t = 1)]
    gap_len: u64,
    /// Every Nth tick sends `--burst-len` samples at once.
    #[arg(long, default_value_t = 0)]
    burst_every: u64,
    #[arg(long, default_value_t = 5)]
    burst_len: u64,
    /// Every Nth sample carries NaN values.
    #[arg(long, default_value_t = 0)]
    nan_every: u64,
    /// Every Nth sample carries infinite values.
    #[arg(long, default_value_t = 0)]
    inf_every: u64,
    /// Every Nth frame's header announces a size its payload does not have.
    #[arg(long, default_value_t = 0)]
    wrong_size_every: u64,
    /// Exit after this many seconds with `--exit-code`.
    #[arg(long)]
    exit_after: Option<f64>,
    #[arg(long, default_value_t = 0)]
    exit_code: i32,
    /// After this many seconds stop heartbeating and publishing, but stay alive.
    #[arg(long)]
    hang_after: Option<f64>,
    /// Ignore SIGTERM/SIGINT (only SIGKILL stops it), to test escalation.
    #[arg(long)]
    ignore_term: bool,
    /// Send no heartbeats at all.
    #[arg(long)]
    no_heartbeat: bool,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or("expected WIDTHxHEIGHT")?;
    let w: u32 = w.parse().map_err(|_| "bad width")?;
    let h: u32 = h.parse().map_err(|_| "bad height")?;
    if w == 0 || h == 0 || w > 4096 || h > 4096 || !w.is_multiple_of(2) {
        return Err("size must be even width, 1..4096 each".into());
    }
    Ok((w, h))
}

enum Port {
    Msg(Stream, PubAny),
    Frame(u32, FramePub, Box<FramePainter>),
}

/// One publisher per message type.
enum PubAny {
    Imu(Pub<gaze_common::msg::ImuSample>),
    Target(Pub<gaze_common::msg::TargetObs>),
    Eye(Pub<gaze_common::msg::EyeCommand>),
    Neck(Pub<gaze_common::msg::NeckCommand>),
    Motor(Pub<gaze_common::msg::MotorState>),
}

impl PubAny {
    fn send(&self, s: Sample) -> anyhow::Result<()> {
        match (self, s) {
            (PubAny::Imu(p), Sample::Imu(v)) => p.send(v)?,
            (PubAny::Target(p), Sample::Target(v)) => p.send(v)?,
            (PubAny::Eye(p), Sample::EyeCommand(v)) => p.send(v)?,
            (PubAny::Neck(p), Sample::NeckCommand(v)) => p.send(v)?,
            (PubAny::Motor(p), Sample::MotorState(v)) => p.send(v)?,
            _ => anyhow::bail!("sample does not match its publisher"),
        };
        Ok(())
    }
}

struct StreamState {
    port: Port,
    period_ns: u64,
    next_ns: u64,
    tick: u64,
    seq: u64,
}

#[derive(Default)]
struct Counts {
    sent: u64,
    skipped: u64,
    poisoned: u64,
    bursts: u64,
    wrong_size: u64,
    errors: u64,
}

fn open_port(bus: &Bus, stream: Stream, ctx: &Context) -> anyhow::Result<Port> {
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
            let eye = Eye::from_u32(c).context("camera index")?;
            let bytes = (ctx.width * ctx.height * 2) as usize;
            Port::Frame(
                c,
                bus.frame_publisher(eye, bytes)?,
                Box::new(FramePainter::new(ctx)),
            )
        }
    })
}

/// Sends what tick `k` of one stream calls for, stamped with its scheduled time.
fn tick(
    s: &mut StreamState,
    faults: &Faults,
    ctx: &Context,
    t0: u64,
    counts: &mut Counts,
) -> anyhow::Result<()> {
    s.tick += 1;
    let action = faults.action(s.tick);
    let n = match action {
        Action::Skip => {
            counts.skipped += 1;
            s.seq += 1; // a gap: the consumer sees the sequence jump
            return Ok(());
        }
        Action::Burst(n) => {
            counts.bursts += 1;
            n
        }
        _ => 1,
    };
    for _ in 0..n {
        s.seq += 1;
        let t_ns = s.next_ns;
        let t_s = t_ns.saturating_sub(t0) as f64 * 1e-9;
        match &mut s.port {
            Port::Msg(stream, p) => {
                let mut v =
                    stubs::sample(*stream, s.seq, t_ns, t_s, ctx).context("message stream")?;
                if let Action::Poison(x) = action {
                    v.poison(x);
                    counts.poisoned += 1;
                }
                p.send(v)?;
            }
            Port::Frame(c, p, painter) => {
                let wrong = action == Action::WrongSize;
                counts.wrong_size += wrong as u64;
                let h = stubs::frame_header(*c, s.seq, t_ns, ctx, wrong);
                p.send_with(h, |buf| painter.paint(buf, t_s))?;
            }
        }
        counts.sent += 1;
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let instance = Instance::from_env()?;
    let bus = Bus::open(&instance, &format!("{}.{}", args.name, std::process::id()))?;
    let tracker_id = args
        .tracker_id
        .or_else(|| std::env::var("GAZE_TRACKER_ID").ok()?.parse().ok())
        .unwrap_or(1);
    let ctx = Context {
        tracker_id,
        width: args.frame_size.0,
        height: args.frame_size.1,
    };
    let faults = Faults {
        gap_every: args.gap_every,
        gap_len: args.gap_len,
        burst_every: args.burst_every,
        burst_len: args.burst_len,
        nan_every: args.nan_every,
        inf_every: args.inf_every,
        wrong_size_every: args.wrong_size_every,
    };
    let t0 = now_ns();
    let mut streams = args
        .publish
        .iter()
        .map(|spec| {
            let period_ns = (1e9 / spec.rate_hz) as u64;
            Ok(StreamState {
                port: open_port(&bus, spec.stream, &ctx)?,
                period_ns,
                next_ns: t0 + period_ns,
                tick: 0,
                seq: 0,
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let health = bus.publisher(&topics::HEALTH)?;
    let mut hb = Heartbeat::new(&args.name);
    let mut next_beat = t0;
    let exit_at = args.exit_after.map(|s| t0 + (s * 1e9) as u64);
    let hang_at = args.hang_after.map(|s| t0 + (s * 1e9) as u64);
    let mut counts = Counts::default();
    tracing::info!(name = %args.name, instance = instance.name(), tracker_id, streams = streams.len(), "stub up");
    loop {
        // Err on SIGTERM/SIGINT (iceoryx2's handler); a stub told to ignore them carries on.
        if bus.node().wait(Duration::ZERO).is_err() && !args.ignore_term {
            break;
        }
        let now = now_ns();
        if exit_at.is_some_and(|t| now >= t) {
            tracing::info!(code = args.exit_code, "exit-after reached");
            drop((streams, health, bus));
            std::process::exit(args.exit_code);
        }
        let hung = hang_at.is_some_and(|t| now >= t);
        if !hung {
            for s in &mut streams {
                // Catch up a short delay sample by sample; after a long stall, start again from now.
                if now > s.next_ns + 4 * s.period_ns {
                    s.next_ns = now;
                }
                while s.next_ns <= now {
                    if let Err(e) = tick(s, &faults, &ctx, t0, &mut counts) {
                        counts.errors += 1;
                        tracing::warn!("send: {e}");
                    }
                    s.next_ns += s.period_ns;
                }
            }
            if !args.no_heartbeat && now >= next_beat {
                let beat = hb.beat(
                    ProcState::Running,
                    0,
                    &[
                        ("sent", counts.sent),
                        ("skipped", counts.skipped),
                        ("poisoned", counts.poisoned),
                        ("bursts", counts.bursts),
                        ("wrong_size", counts.wrong_size),
                        ("errors", counts.errors),
                        ("tracker_id", tracker_id as u64),
                    ],
                );
                let _ = health.send(beat);
                next_beat = now + HEARTBEAT_PERIOD_NS;
            }
        }
        let next = if hung {
            u64::MAX
        } else {
            streams
                .iter()
                .map(|s| s.next_ns)
                .chain((!args.no_heartbeat).then_some(next_beat))
                .min()
                .unwrap_or(u64::MAX)
        };
        // Wake at least every 50 ms to notice signals and deadlines.
        sleep_until_ns(next.clamp(now, now + 50_000_000));
    }
    tracing::info!(sent = counts.sent, "stub stopping");
    Ok(())
}
