//! The processes of a measurement: this binary re-executed as `bench-pipeline role <ROLE>`, and what they
//! share (fresh instances, pinning, pacing, stream helpers).

use crate::{floors, frames};
use anyhow::{Context, ensure};
use clap::{Subcommand, ValueEnum};
use gaze_common::bus::Instance;
use gaze_common::clock::{now_ns, sleep_until_ns};
use gaze_common::rt::pin_to_cpus;
use gaze_test_support::{ChildGuard, ScratchInstance};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{ChildStdout, Command, Stdio};
use std::time::Duration;

#[derive(Subcommand, Clone)]
pub enum Role {
    IpcSource {
        #[arg(long)]
        instance: String,
        #[arg(long)]
        rate: f64,
        #[arg(long)]
        count: u64,
        #[arg(long)]
        cpu: Option<usize>,
    },
    IpcRelay {
        #[arg(long)]
        instance: String,
        #[arg(long)]
        cpu: Option<usize>,
    },
    UdsSource {
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        rate: f64,
        #[arg(long)]
        count: u64,
        #[arg(long)]
        cpu: Option<usize>,
    },
    UdsRelay {
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        cpu: Option<usize>,
    },
    FrameConsumer {
        #[arg(long)]
        transport: Transport,
        #[arg(long)]
        index: u32,
        /// iceoryx2 instance, or the directory of the producer's socket.
        #[arg(long)]
        at: String,
        #[arg(long)]
        cpu: Option<usize>,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    Iceoryx2,
    Uds,
}

impl Transport {
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Uds => "uds",
        }
    }
}

pub fn run(role: Role) -> anyhow::Result<()> {
    match role {
        Role::IpcSource {
            instance,
            rate,
            count,
            cpu,
        } => {
            pin(cpu)?;
            floors::ipc_source(&Instance::new(&instance)?, rate, count)
        }
        Role::IpcRelay { instance, cpu } => {
            pin(cpu)?;
            floors::ipc_relay(&Instance::new(&instance)?)
        }
        Role::UdsSource {
            dir,
            rate,
            count,
            cpu,
        } => {
            pin(cpu)?;
            floors::uds_source(&dir, rate, count)
        }
        Role::UdsRelay { dir, cpu } => {
            pin(cpu)?;
            floors::uds_relay(&dir)
        }
        Role::FrameConsumer {
            transport,
            index,
            at,
            cpu,
        } => {
            pin(cpu)?;
            match transport {
                Transport::Iceoryx2 => frames::consume_iceoryx2(&Instance::new(&at)?, index),
                Transport::Uds => frames::consume_uds(Path::new(&at)),
            }
        }
    }
}

/// A role process; SIGTERM then SIGKILL and reap on drop.
pub struct RoleProcess {
    child: ChildGuard,
    stdout: BufReader<ChildStdout>,
}

impl RoleProcess {
    /// Starts `bench-pipeline role <args>` and waits until it has printed `ready` (its ports exist).
    pub fn start(args: &[String]) -> anyhow::Result<Self> {
        let exe = std::env::current_exe()?;
        let mut child = Command::new(exe)
            .arg("role")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting a role process")?;
        let stdout = BufReader::new(child.stdout.take().expect("piped"));
        // SIGTERM first: an iceoryx2 role then removes its resources itself.
        let child = ChildGuard::with_grace(child, Duration::from_secs(3));
        let mut p = Self { child, stdout };
        let mut line = String::new();
        p.stdout.read_line(&mut line)?;
        ensure!(
            line.trim() == "ready",
            "role process did not get ready: {line:?}"
        );
        Ok(p)
    }

    pub fn wait(&mut self, timeout: Duration) -> anyhow::Result<()> {
        let status = self
            .child
            .wait_timeout(timeout)
            .with_context(|| format!("role process did not finish in {timeout:?}"))?;
        ensure!(status.success(), "role process failed: {status}");
        Ok(())
    }
}

/// Tells the parent the role's ports exist.
pub fn ready() {
    println!("ready");
    let _ = std::io::stdout().flush();
}

pub fn cpu_arg(cpu: Option<usize>) -> Vec<String> {
    cpu.map(|c| vec!["--cpu".to_string(), c.to_string()])
        .unwrap_or_default()
}

fn pin(cpu: Option<usize>) -> anyhow::Result<()> {
    if let Some(c) = cpu {
        pin_to_cpus(&[c]).with_context(|| format!("pinning to CPU {c}"))?;
    }
    Ok(())
}

/// Pins the calling (measuring) process to `cpu`, or back to every allowed CPU.
pub fn pin_self(cpu: Option<usize>, allowed: &[usize]) -> anyhow::Result<()> {
    match cpu {
        Some(c) => pin_to_cpus(&[c]),
        None => pin_to_cpus(allowed),
    }
    .context("pinning")
}

/// A unique iceoryx2 instance per measurement, so no state carries over between cases. Declare it before
/// the measurement's ports and processes: it is dropped after them and then removes the instance's domain
/// segment, so a bench run leaves nothing in /dev/shm.
pub fn fresh_instance() -> anyhow::Result<ScratchInstance> {
    Ok(ScratchInstance::new("bp")?)
}

pub fn fresh_dir() -> anyhow::Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("gaze-bench-{}-{}", std::process::id(), now_ns()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

/// Calls `f(seq)` for seq = 1..=count at `rate` Hz on an absolute grid (no drift).
pub fn paced(
    rate: f64,
    count: u64,
    mut f: impl FnMut(u64) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let period = (1e9 / rate) as u64;
    let mut next = now_ns() + period;
    for seq in 1..=count {
        sleep_until_ns(next);
        f(seq)?;
        next += period;
    }
    Ok(())
}

/// Fills `buf`; false on a clean end of stream before the first byte.
pub fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<bool> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) if got == 0 => return Ok(false),
            Ok(0) => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(true)
}

/// Connects to a socket the parent or a sibling is about to bind.
pub fn connect(path: &Path) -> anyhow::Result<UnixStream> {
    let deadline = now_ns() + 5_000_000_000;
    loop {
        match UnixStream::connect(path) {
            Ok(s) => return Ok(s),
            Err(_) if now_ns() < deadline => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => return Err(e).with_context(|| format!("connecting to {}", path.display())),
        }
    }
}

/// Little-endian u64 at `at` of a message.
pub fn u64_at(buf: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(buf[at..at + 8].try_into().expect("8 bytes"))
}
