//! gaze-stub: publishes any of the services at any rate with plausible content and heartbeats, with faults
//! on demand, standing in for a process in soak, fault and supervisor tests.
//!
//! `gaze-stub --name tracker --publish target@15 --tracker-id 2 --hang-after 3`

use clap::Parser;
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::{now_ns, sleep_until_ns};
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::ProcState;
use gaze_common::topics;
use gaze_sim::stub::{Counts, StreamState};
use gaze_sim::stubs::{Context, Faults, StreamSpec};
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
        .map(|spec| StreamState::open(&bus, spec, &ctx, t0))
        .collect::<Result<Vec<_>, _>>()?;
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
                s.run_due(now, &faults, &ctx, t0, &mut counts);
            }
            if !args.no_heartbeat && now >= next_beat {
                let beat = hb.beat(ProcState::Running, 0, &counts.heartbeat(tracker_id));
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
