//! `gaze-supervisor run --config FILE` runs a process set in the foreground; `gaze-supervisor ctl ...` talks
//! to a running one over the control service; `install-systemd` writes the unit that runs a set at boot;
//! `safe-state` puts the drives in a set's safe state without running the set.

use anyhow::{Context as _, bail};
use clap::{Parser, Subcommand};
use gaze_common::bus::Instance;
use gaze_common::msg::ControlKind;
use gaze_supervisor::config::SAFE_STATE_EXIT;
use gaze_supervisor::driver::{self, Ended};
use gaze_supervisor::{config, control, notify, units};
use std::path::{Path, PathBuf};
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
    /// Runs a process set until Ctrl-C, SIGTERM or `ctl shutdown`; after a safe state it exits with
    /// status 3.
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
    /// Writes the systemd unit that runs the set (gaze-<instance>.service) into DIR.
    InstallSystemd {
        #[arg(long, default_value = "config/robot.toml")]
        config: PathBuf,
        #[arg(long, default_value = "/etc/systemd/system")]
        out: PathBuf,
        /// Run the set as this user (`User=`); default root.
        #[arg(long)]
        user: Option<String>,
    },
    /// Removes what dead processes of the instance left in shared memory and the iceoryx2 root; a live
    /// node's resources are never touched.
    Clean {
        /// Every instance of this user.
        #[arg(long)]
        all: bool,
    },
    /// Runs the set's safe-state command once (the bus process's command with `--safe-state`), with the
    /// set not running; exits with its status.
    SafeState {
        #[arg(long, default_value = "config/robot.toml")]
        config: PathBuf,
        /// As systemd's ExecStopPost: nothing to do after a clean stop ($SERVICE_RESULT = success).
        #[arg(long)]
        after_stop: bool,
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
        /// Needed for a process its set marks `stop_request = "with-force"` (the critical path).
        #[arg(long)]
        force: bool,
    },
    Restart {
        name: String,
        /// Needed for a process its set marks `stop_request = "with-force"` (the critical path).
        #[arg(long)]
        force: bool,
    },
    /// Hot-swaps the tracker to an algorithm of the set's `[swap.algos]`.
    Swap {
        #[arg(long)]
        algo: String,
    },
    /// Stops every process (in reverse start order) and the supervisor.
    Shutdown,
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Run { config } => {
            // Before any thread: it takes the systemd variables out of the environment children inherit.
            let notifier = notify::Notifier::from_env();
            let instance = Instance::from_env()?;
            let set = config::load(&config)?;
            let ctx = driver::context_for(&config, instance);
            if let Ended::SafeState(report) = driver::run(set, ctx, notifier)? {
                let confirmed = match &report.confirmed {
                    Ok(()) => "confirmed by the drives".to_string(),
                    Err(why) => format!("NOT confirmed: {why}"),
                };
                eprintln!(
                    "gaze-supervisor: SAFE STATE after {}: drives `{}` {confirmed}",
                    report.reason,
                    report.drives.name()
                );
                std::process::exit(SAFE_STATE_EXIT);
            }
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
        Cmd::Ctl { req, timeout } => ctl(req, timeout)?,
        Cmd::Clean { all } => {
            let instances = match all {
                true => gaze_common::cleanup::instances(),
                false => vec![Instance::from_env()?],
            };
            for i in &instances {
                println!("{}", gaze_common::cleanup::clean(i)?);
            }
        }
        Cmd::InstallSystemd { config, out, user } => install_systemd(&config, &out, user)?,
        Cmd::SafeState { config, after_stop } => {
            let result = std::env::var("SERVICE_RESULT").unwrap_or_default();
            if after_stop && result == "success" {
                return Ok(());
            }
            let set = config::load(&config)?;
            let ctx = driver::context_for(&config, Instance::from_env()?);
            let code = driver::safe_state_once(set, ctx)?;
            std::process::exit(code);
        }
    }
    Ok(())
}

fn ctl(req: Ctl, timeout: f64) -> anyhow::Result<()> {
    let instance = Instance::from_env()?;
    let timeout = Duration::from_secs_f64(timeout.max(0.1));
    let request = match &req {
        Ctl::Status { .. } => control::request(ControlKind::Status, ""),
        Ctl::Start { name } => control::request(ControlKind::Start, name),
        Ctl::Stop { name, force } | Ctl::Restart { name, force } => {
            let kind = match req {
                Ctl::Stop { .. } => ControlKind::Stop,
                _ => ControlKind::Restart,
            };
            if *force {
                control::forced(kind, name)
            } else {
                control::request(kind, name)
            }
        }
        Ctl::Swap { algo } => control::request(ControlKind::SwapTracker, algo),
        Ctl::Shutdown => control::request(ControlKind::Shutdown, ""),
    };
    let resp = control::call(&instance, request, timeout)
        .with_context(|| format!("instance {}", instance.name()))?;
    let rows = control::rows(resp.processes());
    if matches!(req, Ctl::Status { json: true }) {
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
    Ok(())
}

fn install_systemd(config: &Path, out: &Path, user: Option<String>) -> anyhow::Result<()> {
    let set = config::load(config)?;
    let absolute = |p: &Path, what: &str| {
        p.canonicalize()
            .with_context(|| format!("{what} {}", p.display()))
    };
    let paths = units::UnitPaths {
        supervisor: absolute(&std::env::current_exe()?, "the supervisor binary")?,
        config: absolute(config, "the set file")?,
        work_dir: absolute(&std::env::current_dir()?, "the working directory")?,
        instance: Instance::from_env()?.name().to_string(),
        user,
    };
    for p in [&paths.supervisor, &paths.config, &paths.work_dir] {
        if p.to_string_lossy().contains(char::is_whitespace) {
            bail!(
                "{}: a path in a unit file may not contain whitespace here",
                p.display()
            );
        }
    }
    let file = out.join(units::unit_name(&paths.instance));
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(&file, units::service_unit(&set, &paths))
        .with_context(|| format!("writing {}", file.display()))?;
    println!("{}", file.display());
    let name = units::unit_name(&paths.instance);
    println!("next: systemctl daemon-reload && systemctl enable --now {name}");
    Ok(())
}
