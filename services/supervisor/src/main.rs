//! `gaze-supervisor run --config FILE` runs a process set in the foreground; `gaze-supervisor ctl ...` talks
//! to a running one over the control service.

use anyhow::{Context as _, bail};
use clap::{Parser, Subcommand};
use gaze_common::bus::Instance;
use gaze_common::msg::ControlKind;
use gaze_supervisor::{config, control, driver};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(
    about = "Starts, watches, restarts and swaps the gaze processes (instance from GAZE_INSTANCE)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Runs a process set until Ctrl-C, SIGTERM or `ctl shutdown`.
    Run {
        #[arg(long, default_value = "config/sim.toml")]
        config: PathBuf,
    },
    /// Checks a process-set file and prints the start order.
    Check {
        #[arg(long, default_value = "config/sim.toml")]
        config: PathBuf,
    },
    /// Sends a control request to the running supervisor.
    Ctl {
        #[command(subcommand)]
        req: Ctl,
        /// How long to wait for the answer, seconds.
        #[arg(long, default_value_t = 60.0, global = true)]
        timeout: f64,
    },
}

#[derive(Subcommand)]
enum Ctl {
    /// Per process: name, pid, state, restarts, CPU %, ms since the last heartbeat.
    Status {
        #[arg(long)]
        json: bool,
    },
    Start {
        name: String,
    },
    Stop {
        name: String,
    },
    Restart {
        name: String,
    },
    /// Hot-swaps the tracker: another algorithm, or another command line (split on whitespace).
    Swap {
        #[arg(long, conflicts_with = "cmd", required_unless_present = "cmd")]
        algo: Option<String>,
        #[arg(long)]
        cmd: Option<String>,
    },
    /// Stops every process (in reverse start order) and the supervisor.
    Shutdown,
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    let instance = Instance::from_env()?;
    match cli.cmd {
        Cmd::Run { config } => {
            let set = config::load(&config)?;
            let ctx = driver::context_for(&config, instance);
            driver::run(set, ctx)?;
        }
        Cmd::Check { config } => {
            let set = config::load(&config)?;
            let order = config::start_order(&set.process).map_err(anyhow::Error::msg)?;
            let names: Vec<&str> = order
                .iter()
                .map(|&i| set.process[i].name.as_str())
                .collect();
            println!(
                "{}: ok; start order {}",
                config.display(),
                names.join(" → ")
            );
        }
        Cmd::Ctl { req, timeout } => {
            let timeout = Duration::from_secs_f64(timeout.max(0.1));
            let (kind, name, arg, json) = match &req {
                Ctl::Status { json } => (ControlKind::Status, "", "", *json),
                Ctl::Start { name } => (ControlKind::Start, name.as_str(), "", false),
                Ctl::Stop { name } => (ControlKind::Stop, name.as_str(), "", false),
                Ctl::Restart { name } => (ControlKind::Restart, name.as_str(), "", false),
                Ctl::Swap { algo, cmd } => (
                    ControlKind::SwapTracker,
                    algo.as_deref().unwrap_or(""),
                    cmd.as_deref().unwrap_or(""),
                    false,
                ),
                Ctl::Shutdown => (ControlKind::Shutdown, "", "", false),
            };
            let resp = control::call(&instance, control::request(kind, name, arg), timeout)
                .with_context(|| format!("instance {}", instance.name()))?;
            let rows = control::rows(&resp);
            if json {
                println!("{}", control::to_json(&rows));
            } else {
                let msg = control::message(&resp);
                if !msg.is_empty() {
                    println!("{msg}");
                }
                if matches!(req, Ctl::Status { .. }) {
                    print!("{}", control::to_table(&rows));
                }
            }
            if !resp.ok {
                bail!("the supervisor refused: {}", control::message(&resp));
            }
        }
    }
    Ok(())
}
