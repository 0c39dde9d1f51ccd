//! The systemd notification protocol (`sd_notify(3)`), the few lines of it the supervisor needs: one
//! datagram of `KEY=VALUE` lines to the unix socket in `NOTIFY_SOCKET` (a path, or `@name` in the
//! abstract namespace). `READY=1` once the set is being started, `WATCHDOG=1` at half the period systemd
//! asks for in `WATCHDOG_USEC` (from the main loop: a supervisor whose loop stops is restarted),
//! `STATUS=...` for `systemctl status`, `STOPPING=1` on the way out. Without `NOTIFY_SOCKET` it does nothing.

use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};

const SOCKET_ENV: &str = "NOTIFY_SOCKET";
const WATCHDOG_USEC_ENV: &str = "WATCHDOG_USEC";
const WATCHDOG_PID_ENV: &str = "WATCHDOG_PID";

/// What systemd asked for, read from the environment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    /// The socket: a path, or `@name` for the abstract namespace.
    pub socket: String,
    /// Send `WATCHDOG=1` this often, ns (half of `WATCHDOG_USEC`); None: no watchdog for this process.
    pub ping_ns: Option<u64>,
}

impl Request {
    /// From `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID` as `var` gives them, for process `pid`
    /// (the watchdog is ours only if `WATCHDOG_PID` is absent or names us).
    pub fn from_vars(var: impl Fn(&str) -> Option<String>, pid: u32) -> Option<Self> {
        let socket = var(SOCKET_ENV).filter(|s| !s.is_empty())?;
        let ours = var(WATCHDOG_PID_ENV).is_none_or(|p| p.trim().parse() == Ok(pid));
        let ping_ns = var(WATCHDOG_USEC_ENV)
            .and_then(|u| u.trim().parse::<u64>().ok())
            .filter(|&us| us > 0 && ours)
            .map(|us| us * 1_000 / 2);
        Some(Self { socket, ping_ns })
    }
}

pub struct Notifier {
    socket: UnixDatagram,
    addr: SocketAddr,
    ping_ns: Option<u64>,
    next_ping_ns: u64,
}

impl Notifier {
    /// From this process's environment; the variables are removed so that no child inherits them (systemd
    /// would ignore a child's messages, and a child's pings must not keep a hung supervisor alive).
    pub fn from_env() -> Option<Self> {
        let req = Request::from_vars(|k| std::env::var(k).ok(), std::process::id());
        for k in [SOCKET_ENV, WATCHDOG_USEC_ENV, WATCHDOG_PID_ENV] {
            // SAFETY: called from `main` before the supervisor starts any thread.
            unsafe { std::env::remove_var(k) };
        }
        let req = req?;
        match Self::open(&req) {
            Ok(n) => Some(n),
            Err(e) => {
                tracing::warn!(socket = req.socket, "systemd notification socket: {e}");
                None
            }
        }
    }

    pub fn open(req: &Request) -> std::io::Result<Self> {
        let addr = match req.socket.strip_prefix('@') {
            Some(name) => SocketAddr::from_abstract_name(name)?,
            None => SocketAddr::from_pathname(&req.socket)?,
        };
        Ok(Self {
            socket: UnixDatagram::unbound()?,
            addr,
            ping_ns: req.ping_ns,
            next_ping_ns: 0,
        })
    }

    /// Sends one message (`KEY=VALUE` lines); a failure is logged, never fatal.
    pub fn send(&self, message: &str) {
        if let Err(e) = self.socket.send_to_addr(message.as_bytes(), &self.addr) {
            tracing::warn!("systemd notification {message:?}: {e}");
        }
    }

    /// `WATCHDOG=1` if one is due at `now_ns`.
    pub fn ping_if_due(&mut self, now_ns: u64) {
        let Some(period) = self.ping_ns else { return };
        if now_ns >= self.next_ping_ns {
            self.send("WATCHDOG=1");
            self.next_ping_ns = now_ns + period;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vars<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            pairs
                .iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn the_watchdog_is_pinged_at_half_its_period_and_only_for_its_process() {
        let r = Request::from_vars(
            vars(&[("NOTIFY_SOCKET", "/run/n"), ("WATCHDOG_USEC", "10000000")]),
            7,
        );
        assert_eq!(
            r,
            Some(Request {
                socket: "/run/n".into(),
                ping_ns: Some(5_000_000_000)
            })
        );
        let other = vars(&[
            ("NOTIFY_SOCKET", "@n"),
            ("WATCHDOG_USEC", "10"),
            ("WATCHDOG_PID", "8"),
        ]);
        assert_eq!(Request::from_vars(other, 7).unwrap().ping_ns, None);
        let ours = vars(&[
            ("NOTIFY_SOCKET", "@n"),
            ("WATCHDOG_USEC", "10"),
            ("WATCHDOG_PID", "7"),
        ]);
        assert_eq!(Request::from_vars(ours, 7).unwrap().ping_ns, Some(5_000));
        assert_eq!(
            Request::from_vars(vars(&[("WATCHDOG_USEC", "10")]), 7),
            None
        );
        assert_eq!(Request::from_vars(vars(&[("NOTIFY_SOCKET", "")]), 7), None);
    }

    #[test]
    fn messages_reach_a_path_socket_and_an_abstract_one() {
        let dir = std::env::temp_dir().join(format!("gaze-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let systemd = UnixDatagram::bind(&path).unwrap();
        let mut n = Notifier::open(&Request {
            socket: path.display().to_string(),
            ping_ns: Some(1_000),
        })
        .unwrap();
        n.send("READY=1");
        n.ping_if_due(0);
        n.ping_if_due(999);
        n.ping_if_due(1_000);
        let mut buf = [0u8; 64];
        let mut got = Vec::new();
        systemd.set_nonblocking(true).unwrap();
        while let Ok(k) = systemd.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..k]).into_owned());
        }
        assert_eq!(got, ["READY=1", "WATCHDOG=1", "WATCHDOG=1"]);
        std::fs::remove_dir_all(&dir).unwrap();

        let name = format!("gaze-notify-test-{}", std::process::id());
        let abs = SocketAddr::from_abstract_name(&name).unwrap();
        let systemd = UnixDatagram::bind_addr(&abs).unwrap();
        let n = Notifier::open(&Request {
            socket: format!("@{name}"),
            ping_ns: None,
        })
        .unwrap();
        n.send("STOPPING=1");
        let k = systemd.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"STOPPING=1");
    }
}
