//! The control protocol: building requests and reading them back strictly (`parse`: a request is a kind,
//! a force flag and a name, never a command line), waiting for the answer, printing status.

use crate::config::valid_name;
use gaze_common::bus::{Bus, BusError, Instance};
use gaze_common::msg::{
    CONTROL_FORCE, ControlKind, ControlRequest, ControlResponse, Name32, ProcState, ProcessStatus,
    read_text,
};
use serde::Serialize;
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(
        "no supervisor answers on instance {0:?} (is `scripts/gaze up` running with GAZE_INSTANCE={0}?)"
    )]
    NoSupervisor(String),
    #[error("no answer from the supervisor within {0:?}")]
    Timeout(Duration),
    #[error("control service: {0}")]
    Transport(String),
}

/// A request naming a process, an algorithm (swap), or nothing (`""`: status, shutdown).
pub fn request(kind: ControlKind, name: &str) -> ControlRequest {
    ControlRequest {
        kind: kind as u32,
        flags: 0,
        name: Name32::new(name),
    }
}

/// A stop or restart that may stop a process its set marks `stop_request = "with-force"`.
pub fn forced(kind: ControlKind, name: &str) -> ControlRequest {
    ControlRequest {
        flags: CONTROL_FORCE,
        ..request(kind, name)
    }
}

/// A request as the supervisor reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request<'a> {
    Status,
    Start(&'a str),
    Stop {
        name: &'a str,
        force: bool,
    },
    Restart {
        name: &'a str,
        force: bool,
    },
    /// An algorithm name of the set's `[swap.algos]`.
    Swap(&'a str),
    Shutdown,
}

const KINDS: &str = "0 status, 1 start, 2 stop, 3 restart, 4 swap, 5 shutdown";

/// Reads a request strictly: a known kind, no flag but force (and that only on stop and restart), and a
/// name that is NUL-padded, 1-31 of [A-Za-z0-9_-], present exactly where the kind takes one. Err: the
/// answer for the client.
pub fn parse(r: &ControlRequest) -> Result<Request<'_>, String> {
    let kind = ControlKind::from_u32(r.kind)
        .ok_or_else(|| format!("unknown request kind {} (known: {KINDS})", r.kind))?;
    if r.flags & !CONTROL_FORCE != 0 {
        return Err(format!(
            "unknown request flags {:#x} (known: {CONTROL_FORCE:#x} force)",
            r.flags
        ));
    }
    let force = r.flags & CONTROL_FORCE != 0;
    if force && !matches!(kind, ControlKind::Stop | ControlKind::Restart) {
        return Err("--force applies to stop and restart only".into());
    }
    let name = name_field(&r.name)?;
    let wants_name = !matches!(kind, ControlKind::Status | ControlKind::Shutdown);
    match (wants_name, name.is_empty()) {
        (true, true) => return Err(format!("{} needs a name", kind_name(kind))),
        (false, false) => return Err(format!("{} takes no name (got {name:?})", kind_name(kind))),
        _ => {}
    }
    Ok(match kind {
        ControlKind::Status => Request::Status,
        ControlKind::Start => Request::Start(name),
        ControlKind::Stop => Request::Stop { name, force },
        ControlKind::Restart => Request::Restart { name, force },
        ControlKind::SwapTracker => Request::Swap(name),
        ControlKind::Shutdown => Request::Shutdown,
    })
}

fn kind_name(kind: ControlKind) -> &'static str {
    match kind {
        ControlKind::Status => "status",
        ControlKind::Start => "start",
        ControlKind::Stop => "stop",
        ControlKind::Restart => "restart",
        ControlKind::SwapTracker => "swap",
        ControlKind::Shutdown => "shutdown",
    }
}

/// The name, or why the field is no name: nothing may follow its NUL padding, nor may it hold anything
/// but a name's characters (a path, a space, a command line).
fn name_field(field: &Name32) -> Result<&str, String> {
    let bytes = &field.bytes;
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    let text = std::str::from_utf8(&bytes[..end]).ok();
    match text {
        Some(t) if bytes[end..].iter().all(|&b| b == 0) && (t.is_empty() || valid_name(t)) => Ok(t),
        _ => Err(format!(
            "malformed name {:?}: a name is 1-31 of [A-Za-z0-9_-], NUL-padded",
            String::from_utf8_lossy(bytes).trim_end_matches('\0')
        )),
    }
}

/// Sends one request to the supervisor of `instance` and waits up to `timeout` for its answer.
pub fn call(
    instance: &Instance,
    req: ControlRequest,
    timeout: Duration,
) -> Result<ControlResponse, ControlError> {
    // Nothing lives on the instance: say so before a node of our own leaves files on it.
    if instance.live_nodes()? == 0 {
        return Err(ControlError::NoSupervisor(instance.name().to_string()));
    }
    let bus = Bus::open(instance, &format!("ctl{}", std::process::id()))?;
    let client = bus.control_client()?;
    let t = |e: &dyn std::fmt::Debug| ControlError::Transport(format!("{e:?}"));
    let start = Instant::now();
    let pending = client.send_copy(req).map_err(|e| t(&e))?;
    loop {
        if let Some(resp) = pending.receive().map_err(|e| t(&e))? {
            return Ok(*resp.payload());
        }
        // Without a server the request reaches no one; give discovery a moment before saying so.
        if pending.number_of_server_connections() == 0
            && start.elapsed() > Duration::from_millis(500)
        {
            return Err(ControlError::NoSupervisor(instance.name().to_string()));
        }
        if start.elapsed() > timeout {
            return Err(ControlError::Timeout(timeout));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// One process as `status --json` prints it (the keys are part of the user interface).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatusRow {
    pub name: String,
    pub pid: u32,
    pub state: &'static str,
    pub restarts: u32,
    pub cpu_percent: f64,
    /// Resident memory; None until it was read.
    pub rss_kib: Option<u64>,
    /// None until the first heartbeat.
    pub heartbeat_age_ms: Option<f64>,
    /// Where the kernel lets it run; None until it was read (or with no process running).
    pub runs_on: Option<RunsOn>,
}

/// Where a process runs, as `/proc` told the supervisor.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RunsOn {
    /// `Cpus_allowed_list`, as the kernel writes it (`1`, `0-1`).
    pub cpus_allowed: String,
    /// The real-time priority under SCHED_FIFO; `None` under any other policy.
    pub fifo_priority: Option<u32>,
}

impl RunsOn {
    /// `runs cpus 0-1 other`, `runs cpus 1 fifo 31`.
    pub fn label(&self) -> String {
        match self.fifo_priority {
            Some(p) => format!("runs cpus {} fifo {p}", self.cpus_allowed),
            None => format!("runs cpus {} other", self.cpus_allowed),
        }
    }
}

/// The rows of a status answer (`ControlResponse::processes`) or of a published table
/// (`SetStatus::processes`).
pub fn rows(processes: &[ProcessStatus]) -> Vec<StatusRow> {
    processes.iter().map(row).collect()
}

fn row(p: &ProcessStatus) -> StatusRow {
    StatusRow {
        name: p.name.as_str().to_string(),
        pid: p.pid,
        state: ProcState::from_u32(p.state).map_or("unknown", ProcState::name),
        restarts: p.restarts,
        cpu_percent: (p.cpu_percent * 10.0).round() / 10.0,
        rss_kib: (p.rss_kib > 0).then_some(u64::from(p.rss_kib)),
        heartbeat_age_ms: (p.heartbeat_age_ms >= 0.0).then_some(p.heartbeat_age_ms.round()),
        runs_on: (p.pid != 0 && !p.cpus_allowed.as_str().is_empty()).then(|| RunsOn {
            cpus_allowed: p.cpus_allowed.as_str().to_string(),
            fifo_priority: (p.fifo_priority > 0).then_some(p.fifo_priority),
        }),
    }
}

pub fn message(resp: &ControlResponse) -> &str {
    read_text(&resp.message)
}

pub fn to_json(rows: &[StatusRow]) -> String {
    serde_json::to_string_pretty(rows).unwrap_or_else(|_| "[]".into())
}

pub fn to_table(rows: &[StatusRow]) -> String {
    let mut s = format!(
        "{:<16} {:>8} {:<9} {:>8} {:>6} {:>8} {:>10} {:<8} {:>4}\n",
        "NAME", "PID", "STATE", "RESTARTS", "CPU%", "RSS_MIB", "HB_AGE_MS", "CPUS", "FIFO"
    );
    for r in rows {
        let dash = || "-".to_string();
        let age = r.heartbeat_age_ms.map_or_else(dash, |a| format!("{a:.0}"));
        let rss = r
            .rss_kib
            .map_or_else(dash, |k| format!("{:.1}", k as f64 / 1024.0));
        let cpus = r
            .runs_on
            .as_ref()
            .map_or_else(dash, |o| o.cpus_allowed.clone());
        let fifo = r
            .runs_on
            .as_ref()
            .and_then(|o| o.fifo_priority)
            .map_or_else(dash, |p| p.to_string());
        s.push_str(&format!(
            "{:<16} {:>8} {:<9} {:>8} {:>6.1} {:>8} {:>10} {:<8} {:>4}\n",
            r.name, r.pid, r.state, r.restarts, r.cpu_percent, rss, age, cpus, fifo
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_rows_to_json_use_the_issue_keys() {
        let mut resp = ControlResponse {
            ok: true,
            n_processes: 2,
            ..ControlResponse::default()
        };
        resp.processes[0] = ProcessStatus {
            name: Name32::new("imu"),
            pid: 42,
            state: ProcState::Running as u32,
            restarts: 1,
            cpu_percent: 1.26,
            rss_kib: 5120,
            cpus_allowed: Name32::new("1"),
            fifo_priority: 31,
            _pad: 0,
            heartbeat_age_ms: 37.4,
        };
        resp.processes[1] = ProcessStatus {
            name: Name32::new("motor"),
            state: ProcState::Failed as u32,
            heartbeat_age_ms: -1.0,
            ..ProcessStatus::default()
        };
        let r = rows(resp.processes());
        let v: serde_json::Value = serde_json::from_str(&to_json(&r)).unwrap();
        let a = v.as_array().unwrap();
        assert_eq!(a.len(), 2);
        let keys: Vec<&str> = a[0]
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        for k in [
            "name",
            "pid",
            "state",
            "restarts",
            "cpu_percent",
            "rss_kib",
            "heartbeat_age_ms",
            "runs_on",
        ] {
            assert!(keys.contains(&k), "{k} missing: {keys:?}");
        }
        assert_eq!(a[0]["runs_on"]["cpus_allowed"], "1");
        assert_eq!(a[0]["runs_on"]["fifo_priority"], 31);
        assert!(a[1]["runs_on"].is_null(), "no process, nowhere");
        assert_eq!(a[0]["state"], "running");
        assert_eq!(a[0]["cpu_percent"], 1.3);
        assert_eq!(a[0]["rss_kib"], 5120);
        assert_eq!(a[1]["state"], "failed");
        assert!(a[1]["rss_kib"].is_null(), "not read yet");
        assert!(a[1]["heartbeat_age_ms"].is_null());
        let table = to_table(&r);
        assert!(table.contains("motor"));
        let imu = table.lines().find(|l| l.starts_with("imu")).unwrap();
        assert!(imu.ends_with(" 1          31"), "{imu:?}");
    }

    #[test]
    fn requests_read_back_as_built() {
        let r = request(ControlKind::SwapTracker, "triangle");
        assert_eq!(parse(&r), Ok(Request::Swap("triangle")));
        assert_eq!(
            parse(&request(ControlKind::Status, "")),
            Ok(Request::Status)
        );
        let r = forced(ControlKind::Restart, "motor");
        assert_eq!(
            parse(&r),
            Ok(Request::Restart {
                name: "motor",
                force: true
            })
        );
        let r = request(ControlKind::Stop, "imu");
        assert_eq!(
            parse(&r),
            Ok(Request::Stop {
                name: "imu",
                force: false
            })
        );
    }

    fn refused(r: &ControlRequest) -> String {
        parse(r).expect_err("refused")
    }

    #[test]
    fn a_command_line_in_any_field_is_refused() {
        // As the name: a path and a space are no name's characters.
        let r = request(ControlKind::SwapTracker, "/bin/touch X");
        assert!(refused(&r).starts_with("malformed name \"/bin/touch X\""));
        // Behind a valid name's NUL padding.
        let mut r = request(ControlKind::SwapTracker, "centroid");
        r.name.bytes[9..21].copy_from_slice(b"/bin/touch X");
        assert_eq!(r.name.as_str(), "centroid", "what a lax reader would take");
        assert!(refused(&r).starts_with("malformed name"), "{}", refused(&r));
        // Raw bytes over the whole request: no kind, flags or name is left that would pass.
        let cmd = b"/bin/touch X /bin/touch X /bin/touch X /bin/touch X";
        let mut raw = ControlRequest {
            kind: u32::from_ne_bytes(cmd[..4].try_into().unwrap()),
            flags: u32::from_ne_bytes(cmd[4..8].try_into().unwrap()),
            name: Name32::default(),
        };
        raw.name.bytes.copy_from_slice(&cmd[8..40]);
        assert!(refused(&raw).starts_with("unknown request kind"));
        raw.kind = ControlKind::SwapTracker as u32;
        assert!(refused(&raw).starts_with("unknown request flags"));
        raw.flags = 0;
        assert!(refused(&raw).starts_with("malformed name"));
        // Not UTF-8.
        let mut r = request(ControlKind::Start, "");
        r.name.bytes[..3].copy_from_slice(&[0xff, 0xfe, b'a']);
        assert!(refused(&r).starts_with("malformed name"));
    }

    #[test]
    fn kinds_flags_and_names_are_checked_against_the_kind() {
        let mut r = request(ControlKind::Status, "");
        r.kind = 99;
        assert_eq!(
            refused(&r),
            "unknown request kind 99 (known: 0 status, 1 start, 2 stop, 3 restart, 4 swap, 5 shutdown)"
        );
        let mut r = request(ControlKind::Stop, "imu");
        r.flags = 0x4;
        assert_eq!(refused(&r), "unknown request flags 0x4 (known: 0x1 force)");
        for kind in [
            ControlKind::Start,
            ControlKind::SwapTracker,
            ControlKind::Status,
        ] {
            let r = forced(kind, if kind == ControlKind::Status { "" } else { "x" });
            assert_eq!(refused(&r), "--force applies to stop and restart only");
        }
        assert_eq!(
            refused(&request(ControlKind::Stop, "")),
            "stop needs a name"
        );
        assert_eq!(
            refused(&request(ControlKind::SwapTracker, "")),
            "swap needs a name"
        );
        assert_eq!(
            refused(&request(ControlKind::Shutdown, "motor")),
            "shutdown takes no name (got \"motor\")"
        );
    }
}
