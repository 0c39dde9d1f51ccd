//! Two network namespaces joined by a veth pair, for the tests and benches that run part of a set as if on
//! another host (the remote tracker): the robot's side in one, the other host's in the other, only the veth
//! between them. The namespaces share this machine's shared memory, so the two sides must be different
//! instances. Needs root and `ip` (iproute2).

use crate::{ChildGuard, binary, spawn_logged};
use gaze_common::bus::Instance;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The robot's and the other host's address on the pair.
pub const ROBOT_IP: &str = "10.77.0.1";
pub const HOST_IP: &str = "10.77.0.2";

/// The two namespaces, removed (with the pair) when dropped, however the run ends.
pub struct Namespaces {
    pub robot: String,
    pub host: String,
    /// The robot's end of the pair, inside `robot`.
    robot_link: String,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        ))
    }
}

impl Namespaces {
    /// Named after this process. `Err` (why) where they cannot be made: not root, or no `ip`.
    pub fn create() -> Result<Self, String> {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            return Err("network namespaces need root".into());
        }
        if Command::new("ip").arg("-V").output().is_err() {
            return Err("`ip` (iproute2) is not installed: apt-get install iproute2".into());
        }
        let id = std::process::id();
        let ns = Self {
            robot: format!("gzrobot{id}"),
            host: format!("gzhost{id}"),
            robot_link: format!("gzr{id}"),
        };
        let host_link = format!("gzh{id}");
        let (r, h) = (ns.robot.as_str(), ns.host.as_str());
        let (robot_addr, host_addr) = (format!("{ROBOT_IP}/24"), format!("{HOST_IP}/24"));
        let steps: [&[&str]; 9] = [
            &["netns", "add", r],
            &["netns", "add", h],
            &[
                "link",
                "add",
                &ns.robot_link,
                "netns",
                r,
                "type",
                "veth",
                "peer",
                "name",
                &host_link,
                "netns",
                h,
            ],
            &["-n", r, "addr", "add", &robot_addr, "dev", &ns.robot_link],
            &["-n", h, "addr", "add", &host_addr, "dev", &host_link],
            &["-n", r, "link", "set", &ns.robot_link, "up"],
            &["-n", h, "link", "set", &host_link, "up"],
            &["-n", r, "link", "set", "lo", "up"],
            &["-n", h, "link", "set", "lo", "up"],
        ];
        for s in steps {
            // On failure the namespaces made so far go with `ns`.
            ip(s)?;
        }
        Ok(ns)
    }

    /// The robot's end of the link up or down (its routes go with it, so the robot sees the network
    /// unreachable at once, as a robot whose cable is pulled).
    pub fn set_link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.robot, "link", "set", &self.robot_link, state]).unwrap();
    }

    /// A folder with a `gaze-supervisor` that runs the real one inside the robot's namespace with `env`
    /// (for `gaze_lab::live`, which starts `<bin_dir>/gaze-supervisor`; the set's `${BIN_DIR}` stays the
    /// real one's, the supervisor's own folder).
    pub fn supervisor_dir(&self, dir: &Path, env: &[(&str, &str)]) -> PathBuf {
        let wrapper = dir.join("gaze-supervisor");
        let env: Vec<String> = env.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let script = format!(
            "#!/bin/sh\nexec env {} ip netns exec {} {} \"$@\"\n",
            env.join(" "),
            self.robot,
            binary("gaze-supervisor").display()
        );
        std::fs::write(&wrapper, script).unwrap();
        std::fs::set_permissions(&wrapper, std::fs::Permissions::from_mode(0o700)).unwrap();
        dir.to_path_buf()
    }

    /// The workspace's binary `bin` on the other host: in its namespace and `instance`, at the FIFO priority
    /// the shipped sets give their tracker (15), output to `log` and `log.err`.
    pub fn on_host(&self, instance: &Instance, bin: &str, args: &[&str], log: &Path) -> ChildGuard {
        run_in(&self.host, &["chrt", "-f", "15"], instance, bin, args, log)
    }

    /// The workspace's binary `bin` on the robot, beside its set: in its namespace and `instance`, output
    /// to `log` and `log.err`.
    pub fn on_robot(
        &self,
        instance: &Instance,
        bin: &str,
        args: &[&str],
        log: &Path,
    ) -> ChildGuard {
        run_in(&self.robot, &[], instance, bin, args, log)
    }

    /// The host's namespace, for a command line that runs in it: `ip netns exec <host>`.
    pub fn host_prefix(&self) -> String {
        format!("ip netns exec {}", self.host)
    }

    /// The tracker host's end of the remote tracker (config/bridge.toml `tracker-host`) on the other host:
    /// listening on `listen`, importing from the robot's instance `robot`, `extra` arguments after; output
    /// to `dir/host-bridge.log`.
    pub fn tracker_host_bridge(
        &self,
        instance: &Instance,
        listen: &str,
        robot: &Instance,
        extra: &[&str],
        dir: &Path,
    ) -> ChildGuard {
        let config = crate::live_set::config_file("bridge.toml");
        let mut args = vec![
            "--bridge",
            "tracker-host",
            "--config",
            config.to_str().expect("a UTF-8 path"),
            "--listen",
            listen,
            "--peer-instance",
            robot.name(),
        ];
        args.extend_from_slice(extra);
        self.on_host(instance, "gaze-bridge", &args, &dir.join("host-bridge.log"))
    }

    /// The triangle tracker on the other host, as the robot's set would run it (id 1, `config`), output to
    /// `dir/host-tracker.log`.
    pub fn tracker_on_host(&self, instance: &Instance, config: &Path, dir: &Path) -> ChildGuard {
        let config = config.to_str().expect("a UTF-8 path");
        self.on_host(
            instance,
            "gaze-tracker",
            &["--algo", "triangle", "--id", "1", "--config", config],
            &dir.join("host-tracker.log"),
        )
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        // Deleting a namespace removes its end of the pair, and so the pair.
        for n in [&self.robot, &self.host] {
            if let Err(e) = ip(&["netns", "del", n]) {
                eprintln!("{e}");
            }
        }
    }
}

/// `prefix bin args` in namespace `ns` on `instance`, stopped with SIGTERM (10 s grace) when dropped.
fn run_in(
    ns: &str,
    prefix: &[&str],
    instance: &Instance,
    bin: &str,
    args: &[&str],
    log: &Path,
) -> ChildGuard {
    let mut cmd = Command::new("ip");
    cmd.args(["netns", "exec", ns])
        .args(prefix)
        .arg(binary(bin))
        .args(args);
    spawn_logged(cmd, instance, log)
}
