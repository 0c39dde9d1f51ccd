//! Latency of the gaze-imu hop on this machine: the emulator measures (just before it writes a frame to
//! the pty), gaze-imu stamps the frame's arrival (`t_ns`) and publishes, this program receives.
//! Prints the figures and writes `DIR/imu_hop.json`. A figure, not a test: it depends on the machine.
//!
//! `cargo build -p gaze-imu --release && cargo run -p gaze-bench --release --example imu_hop -- --out DIR`

use anyhow::{Context, Result};
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::now_ns;
use gaze_common::topics::IMU;
use gaze_emu::xsens::{EmuOptions, FaultPlan, ImuSource, Measurement, SineMotion, spawn};
use gaze_eval::percentiles::Percentiles;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Records when each measurement was taken (it is written to the pty right after).
struct Timed {
    inner: SineMotion,
    times: Arc<Mutex<Vec<u64>>>,
}

impl ImuSource for Timed {
    fn measure(&mut self, t_s: f64) -> Measurement {
        self.times.lock().unwrap().push(now_ns());
        self.inner.measure(t_s)
    }
}

fn main() -> Result<()> {
    let mut out = PathBuf::from("runs/bench");
    let mut frames = 600u64;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = args.next().context("--out DIR")?.into(),
            "--frames" => frames = args.next().context("--frames N")?.parse()?,
            other => anyhow::bail!("unknown argument {other}"),
        }
    }
    let name = format!("hop{}", std::process::id());
    let instance = Instance::new(&name)?;
    let dir = std::env::temp_dir().join(format!("gaze-imu-{name}"));
    std::fs::create_dir_all(&dir)?;
    let link = dir.join("imu.tty");
    let bus = Bus::open(&instance, "imu-hop")?;
    let sub = bus.subscriber(&IMU)?;
    let times = Arc::new(Mutex::new(Vec::new()));
    let source = Timed {
        inner: SineMotion::default(),
        times: times.clone(),
    };
    let emu = spawn(
        EmuOptions {
            link: link.clone(),
            faults: FaultPlan::default(),
            max_slots: Some(frames),
            reopen_after: None,
        },
        Box::new(source),
    )?;
    // The driver binary of this example's profile.
    let driver_path = gaze_test_support::binary("gaze-imu");
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/devices/xsens.toml");
    let mut driver = std::process::Command::new(&driver_path)
        .arg("--config")
        .arg(config)
        .arg("--port")
        .arg(&link)
        .env(Instance::ENV, instance.name())
        .env("RUST_LOG", "warn")
        .spawn()
        .with_context(|| format!("start {}", driver_path.display()))?;
    let mut got = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(frames / 60 + 30);
    while (got.len() as u64) < frames && Instant::now() < deadline {
        if let Some(s) = sub.receive_timeout(Duration::from_millis(50))? {
            got.push((s, now_ns()));
        }
    }
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(driver.id() as i32, libc::SIGTERM) };
    driver.wait()?;
    let stats = emu.stop()?;
    let _ = std::fs::remove_dir_all(&dir);
    let times = times.lock().unwrap();
    let first = stats.unsolicited as usize;
    let (mut wire_in, mut total) = (Vec::new(), Vec::new());
    for (s, rx) in &got {
        let written = times[first + s.sensor_counter as usize];
        wire_in.push((s.t_ns - written) as f64 * 1e-3);
        total.push((rx - written) as f64 * 1e-3);
    }
    let summary = |v: &[f64]| {
        let p = Percentiles::of(v);
        serde_json::json!({
            "p50_us": p.map(|p| p.p50), "p99_us": p.map(|p| p.p99), "max_us": p.map(|p| p.max),
        })
    };
    let json = serde_json::json!({
        "frames_sent": stats.good, "samples_received": got.len(),
        "rate_hz": 60.0,
        "write_to_arrival_stamp": summary(&wire_in),
        "write_to_subscriber": summary(&total),
    });
    std::fs::create_dir_all(&out)?;
    let path = out.join("imu_hop.json");
    std::fs::write(&path, serde_json::to_string_pretty(&json)?)?;
    println!("{}", serde_json::to_string_pretty(&json)?);
    println!("wrote {}", path.display());
    Ok(())
}
