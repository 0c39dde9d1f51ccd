//! gaze-soak: the soak and fault run of the gaze process set (see the crate's library for what it does and
//! what it checks). Parses the arguments, starts the rig, drives the soak, writes `DIR/soak.json`, and
//! exits non-zero when an invariant broke.

use anyhow::{Context as _, bail};
use clap::Parser;
use gaze_common::bus::Instance;
use gaze_common::clock::now_ns;
use gaze_soak::io::{Rig, Setup};
use gaze_soak::soak::{Plan, Soak};
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Soak and fault run of the gaze process set; writes DIR/soak.json")]
struct Args {
    /// The process set.
    #[arg(long, default_value = "config/soak.toml")]
    set: PathBuf,
    /// How long faults are injected, minutes.
    #[arg(long, default_value_t = 1.0)]
    minutes: f64,
    /// Seconds between faults.
    #[arg(long, default_value_t = 10.0)]
    kill_every: f64,
    #[arg(long, default_value = "runs/soak")]
    out: PathBuf,
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let instance = Instance::new(&format!("soak{}", std::process::id()))?;
    let setup = Setup::read(&args.set, &instance)?;
    std::fs::create_dir_all(&args.out)?;
    gaze_common::private_files::private_dir(&setup.run_dir)?;

    let mut rig = Rig::start(&instance, &setup, &args.set, &args.out)?;
    tracing::info!(instance = instance.name(), run_dir = %setup.run_dir.display(), "soak set starting");
    let up = rig.wait_up(&args.out)?;
    let plan = Plan {
        instance: instance.name().to_string(),
        run_dir: setup.run_dir,
        minutes: args.minutes,
        kill_every_s: args.kill_every,
        deadline_ns: setup.deadline_ns,
        nodes: setup.nodes,
    };
    let mut soak = Soak::new(plan, up, now_ns());
    tracing::info!(victims = ?soak.victims(), "set up; injecting faults");
    rig.drive(&mut soak);
    let (ending, watched) = rig.wind_down(&mut soak);
    let report = soak.finish(ending);

    let file = args.out.join("soak.json");
    let json = report.to_json()?;
    std::fs::write(&file, &json)?;
    println!("{json}");
    println!("wrote {}", file.display());
    watched.context("watcher")?;
    let broken = report.broken();
    if !broken.is_empty() {
        bail!(
            "soak invariants broken: {} (see {})",
            broken.join("; "),
            file.display()
        );
    }
    Ok(())
}
