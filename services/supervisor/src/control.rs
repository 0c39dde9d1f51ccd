//! The control protocol seen from a client: building requests, waiting for the answer, printing status.

use gaze_common::bus::{Bus, BusError, Instance};
use gaze_common::msg::{
    ControlKind, ControlRequest, ControlResponse, MAX_PROCESSES, Name32, ProcState, ProcessStatus,
    read_text, write_text,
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

pub fn request(kind: ControlKind, name: &str, arg: &str) -> ControlRequest {
    let mut r = ControlRequest {
        kind: kind as u32,
        name: Name32::new(name),
        ..ControlRequest::default()
    };
    write_text(&mut r.arg, arg);
    r
}

/// Sends one request to the supervisor of `instance` and waits up to `timeout` for its answer.
pub fn call(
    instance: &Instance,
    req: ControlRequest,
    timeout: Duration,
) -> Result<ControlResponse, ControlError> {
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
    /// None until the first heartbeat.
    pub heartbeat_age_ms: Option<f64>,
}

pub fn rows(resp: &ControlResponse) -> Vec<StatusRow> {
    resp.processes[..(resp.n_processes as usize).min(MAX_PROCESSES)]
        .iter()
        .map(row)
        .collect()
}

fn row(p: &ProcessStatus) -> StatusRow {
    StatusRow {
        name: p.name.as_str().to_string(),
        pid: p.pid,
        state: ProcState::from_u32(p.state).map_or("unknown", ProcState::name),
        restarts: p.restarts,
        cpu_percent: (p.cpu_percent * 10.0).round() / 10.0,
        heartbeat_age_ms: (p.heartbeat_age_ms >= 0.0).then_some(p.heartbeat_age_ms.round()),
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
        "{:<16} {:>8} {:<9} {:>8} {:>6} {:>10}\n",
        "NAME", "PID", "STATE", "RESTARTS", "CPU%", "HB_AGE_MS"
    );
    for r in rows {
        let age = r
            .heartbeat_age_ms
            .map_or("-".to_string(), |a| format!("{a:.0}"));
        s.push_str(&format!(
            "{:<16} {:>8} {:<9} {:>8} {:>6.1} {:>10}\n",
            r.name, r.pid, r.state, r.restarts, r.cpu_percent, age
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
            heartbeat_age_ms: 37.4,
            ..ProcessStatus::default()
        };
        resp.processes[1] = ProcessStatus {
            name: Name32::new("motor"),
            state: ProcState::Failed as u32,
            heartbeat_age_ms: -1.0,
            ..ProcessStatus::default()
        };
        let r = rows(&resp);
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
            "heartbeat_age_ms",
        ] {
            assert!(keys.contains(&k), "{k} missing: {keys:?}");
        }
        assert_eq!(a[0]["state"], "running");
        assert_eq!(a[0]["cpu_percent"], 1.3);
        assert_eq!(a[1]["state"], "failed");
        assert!(a[1]["heartbeat_age_ms"].is_null());
        assert!(to_table(&r).contains("motor"));
    }

    #[test]
    fn request_carries_name_and_command() {
        let r = request(
            ControlKind::SwapTracker,
            "triangle",
            "gaze-tracker --algo triangle",
        );
        assert_eq!(r.kind, ControlKind::SwapTracker as u32);
        assert_eq!(r.name.as_str(), "triangle");
        assert_eq!(read_text(&r.arg), "gaze-tracker --algo triangle");
    }
}
