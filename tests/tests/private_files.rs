//! Private files (issue 15, item 5): iceoryx2's root and the run directories in the per-user runtime
//! directory, no other user able to open a segment, a run directory or log planted by someone else refused,
//! nothing left after any end of a process, a read-only call that creates nothing, and `clean` removing what
//! a killed process tree left while sparing what a live process uses.
//!
//! Most tests give the processes they start a runtime directory of their own (`XDG_RUNTIME_DIR` = a fresh
//! private directory), so their iceoryx2 root is theirs alone; /dev/shm is the machine's, so files there are
//! told apart by the instance's prefix. Every wait is on a condition, bounded by seconds.

use gaze_common::bus::{Bus, Instance, SHM_DIR, leftover_resources, leftover_resources_in};
use gaze_common::msg::ImuSample;
use gaze_common::runtime_dir::{self, XDG_RUNTIME_DIR};
use gaze_common::topics::IMU;
use gaze_test_support::{ChildGuard, ScratchInstance, binary, unique_name};
use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A fresh private directory standing in for `XDG_RUNTIME_DIR`, removed on drop.
struct Runtime(PathBuf);

impl Runtime {
    fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("gaze-{}", unique_name(tag)));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::DirBuilder::new().mode(0o700).create(&dir).unwrap();
        Self(dir)
    }

    /// The iceoryx2 root processes given this runtime directory use.
    fn root(&self) -> PathBuf {
        self.0.join("gaze/iceoryx2")
    }

    fn command(&self, bin: &str, instance: &Instance) -> Command {
        let mut c = Command::new(binary(bin));
        c.env(XDG_RUNTIME_DIR, &self.0)
            .env(Instance::ENV, instance.name())
            .env("NO_COLOR", "1")
            .stdin(Stdio::null());
        c
    }

    /// A gaze-stub publishing IMU samples on `instance`.
    fn stub(&self, instance: &Instance) -> ChildGuard {
        let child = self
            .command("gaze-stub", instance)
            .args(["--name", "imu", "--publish", "imu@50"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        ChildGuard::with_grace(child, Duration::from_secs(10))
    }

    fn files(&self, instance: &Instance) -> Vec<PathBuf> {
        leftover_resources_in(&self.root(), instance)
    }
}

impl Drop for Runtime {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn wait_until(secs: u64, what: &str, mut f: impl FnMut() -> bool) {
    let end = Instant::now() + Duration::from_secs(secs);
    while !f() {
        assert!(Instant::now() < end, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A publisher of the instance has its data segment (its node, services and ports are made by then).
fn publishing(files: &[PathBuf]) -> bool {
    files
        .iter()
        .any(|f| f.starts_with(SHM_DIR) && f.to_string_lossy().ends_with(".data"))
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn instance(tag: &str) -> Instance {
    Instance::new(&unique_name(tag)).unwrap()
}

#[test]
fn a_status_call_on_a_dead_instance_creates_nothing() {
    let rt = Runtime::new("pfs");
    let inst = instance("pfs");
    let out = rt
        .command("gaze-supervisor", &inst)
        .args(["ctl", "status"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        text(&out).contains("no supervisor answers"),
        "{}",
        text(&out)
    );
    // Not even the runtime directory: the call read that nothing lives and stopped there.
    let made: Vec<_> = std::fs::read_dir(&rt.0).unwrap().flatten().collect();
    assert!(made.is_empty(), "{made:?}");
    assert_eq!(rt.files(&inst), Vec::<PathBuf>::new());
}

/// A gaze-stub publishing IMU samples on `instance` in this process's runtime directory, once this process
/// has received a sample of it: the stub is in its loop then, where SIGTERM is handled (iceoryx2 installs
/// its handler at the first look for a termination request; before it SIGTERM kills).
fn stub_here(instance: &Instance, samples: &gaze_common::bus::Sub<ImuSample>) -> ChildGuard {
    let child = Command::new(binary("gaze-stub"))
        .env(Instance::ENV, instance.name())
        .args(["--name", "imu", "--publish", "imu@50"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stub = ChildGuard::with_grace(child, Duration::from_secs(10));
    let first = samples.receive_timeout(Duration::from_secs(20)).unwrap();
    assert!(first.is_some(), "no sample from the stub");
    stub
}

#[test]
fn a_process_that_ends_leaves_nothing_and_one_killed_leaves_what_clean_removes() {
    let ends = ScratchInstance::new("pfe").unwrap();
    let bus = Bus::open(&ends, "observer").unwrap();
    let samples = bus.subscriber(&IMU).unwrap();
    let mut stub = stub_here(&ends, &samples);
    for f in leftover_resources(&ends) {
        let name = f.to_string_lossy();
        assert!(!name.ends_with(".global_mgmt"), "{name}");
        if f.starts_with(SHM_DIR) {
            let mode = std::fs::metadata(&f).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o600, "{name}");
        }
    }
    let status = stub.terminate(Duration::from_secs(10));
    assert!(status.is_some_and(|s| s.success()), "{status:?}");
    drop((samples, bus));
    assert_eq!(leftover_resources(&ends), Vec::<PathBuf>::new());

    let rt = Runtime::new("pfk");
    let killed = instance("pfk");
    let mut victim = rt.stub(&killed);
    wait_until(20, "the stub publishing", || publishing(&rt.files(&killed)));
    victim.signal(libc::SIGKILL);
    assert!(victim.wait_timeout(Duration::from_secs(10)).is_some());
    let left = rt.files(&killed);
    assert!(left.iter().any(|f| f.starts_with(SHM_DIR)), "{left:?}");
    assert!(left.iter().any(|f| f.starts_with(rt.root())), "{left:?}");
    let out = rt
        .command("gaze-supervisor", &killed)
        .arg("clean")
        .output()
        .unwrap();
    // Killed as soon as it published, the stub may have been making another service: iceoryx2 then cannot
    // clean its node up ("InternalError"), and `clean` removes the files itself.
    let said = text(&out);
    assert!(out.status.success(), "{said}");
    assert!(
        said.contains(&format!("instance {}:", killed.name())),
        "{said}"
    );
    assert_eq!(rt.files(&killed), Vec::<PathBuf>::new(), "{said}");
    let nodes: Vec<_> = std::fs::read_dir(rt.root().join("nodes"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert!(nodes.is_empty(), "{nodes:?}\n{said}");
}

/// The pids of the set's processes from `ctl status --json`, once every one runs.
fn running_pids(rt: &Runtime, inst: &Instance, names: &[&str]) -> Vec<u32> {
    let mut pids = Vec::new();
    wait_until(30, "the set running", || {
        let out = rt
            .command("gaze-supervisor", inst)
            .args(["ctl", "status", "--json"])
            .output()
            .unwrap();
        let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap_or_default();
        pids = names
            .iter()
            .filter_map(|n| {
                rows.iter()
                    .find(|r| r["name"] == *n && r["state"] == "running")
                    .and_then(|r| r["pid"].as_u64())
            })
            .map(|p| p as u32)
            .collect();
        pids.len() == names.len()
    });
    pids
}

#[test]
fn clean_all_removes_a_killed_trees_files_and_spares_every_live_process() {
    let rt = Runtime::new("pfa");
    let tree = instance("pft");
    // A live instance in this process's runtime directory: `clean` there sees its node alive; `clean
    // --all` in `rt` does not see its nodes (another root), but its segments are in use.
    let live = ScratchInstance::new("pfl").unwrap();
    let bus = Bus::open(&live, "observer").unwrap();
    let samples = bus.subscriber(&IMU).unwrap();
    let mut live_stub = stub_here(&live, &samples);

    let set = rt.0.join("set.toml");
    let stub = binary("gaze-stub");
    std::fs::write(
        &set,
        format!(
            r#"
[supervisor]
output = "files"
stop_timeout_ms = 1000
[[process]]
name = "imu"
cmd = ["{stub}", "--name", "imu", "--publish", "imu@50"]
[[process]]
name = "target"
cmd = ["{stub}", "--name", "target", "--publish", "target@10"]
"#,
            stub = stub.display()
        ),
    )
    .unwrap();
    let sup = rt
        .command("gaze-supervisor", &tree)
        .args(["run", "--config"])
        .arg(&set)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut sup = ChildGuard::new(sup);
    let pids = running_pids(&rt, &tree, &["imu", "target"]);
    // The default run directory is in the runtime directory.
    assert!(
        rt.0.join("gaze/run")
            .join(tree.name())
            .join("logs/imu.log")
            .exists()
    );

    // The whole tree killed at once: children first, so that none gets its parent-death SIGTERM and
    // cleans up after itself.
    for pid in pids {
        // SAFETY: kill(2) of a child of the supervisor this test started.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    }
    sup.signal(libc::SIGKILL);
    assert!(sup.wait_timeout(Duration::from_secs(10)).is_some());
    let left = rt.files(&tree);
    assert!(left.iter().any(|f| f.starts_with(SHM_DIR)), "{left:?}");
    assert!(
        left.iter().any(|f| f.starts_with(rt.root().join("nodes"))),
        "{left:?}"
    );
    let live_files = leftover_resources(&live);
    assert!(publishing(&live_files), "{live_files:?}");

    // `clean` of the live instance where its nodes are touches nothing.
    let out = Command::new(binary("gaze-supervisor"))
        .env(Instance::ENV, live.name())
        .arg("clean")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("nodes live"), "{}", text(&out));
    assert_eq!(leftover_resources(&live), live_files);

    let out = rt
        .command("gaze-supervisor", &tree)
        .args(["clean", "--all"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let said = text(&out);
    assert!(
        said.contains(&format!("instance {}:", tree.name())),
        "{said}"
    );
    assert!(
        said.contains(&format!("instance {}:", live.name())),
        "{said}"
    );
    assert_eq!(rt.files(&tree), Vec::<PathBuf>::new(), "{said}");
    assert_eq!(leftover_resources(&live), live_files, "{said}");

    // The live stub was left whole: it still publishes, and it still ends without a trace.
    while samples.receive().unwrap().is_some() {}
    let next = samples.receive_timeout(Duration::from_secs(20)).unwrap();
    assert!(
        next.is_some(),
        "the live stub stopped publishing after the clean"
    );
    let status = live_stub.terminate(Duration::from_secs(10));
    assert!(status.is_some_and(|s| s.success()), "{status:?}");
    drop((samples, bus));
    assert_eq!(leftover_resources(&live), Vec::<PathBuf>::new());
}

/// Runs `gaze-supervisor run` on a set whose run directory is `run_dir` until it exits; its output.
fn supervisor_refusing(rt: &Runtime, run_dir: &Path) -> Output {
    let set = rt.0.join("refused.toml");
    std::fs::write(
        &set,
        format!(
            "[supervisor]\nrun_dir = \"{}\"\n[[process]]\nname = \"imu\"\ncmd = [\"{}\", \"--name\", \"imu\"]\n",
            run_dir.display(),
            binary("gaze-stub").display()
        ),
    )
    .unwrap();
    let inst = instance("pfr");
    let child = rt
        .command("gaze-supervisor", &inst)
        .args(["run", "--config"])
        .arg(&set)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert_eq!(rt.files(&inst), Vec::<PathBuf>::new());
    out
}

#[test]
fn a_run_dir_that_is_a_symlink_or_another_users_stops_the_supervisor_with_the_reason() {
    let rt = Runtime::new("pfd");
    let target = rt.0.join("elsewhere");
    std::fs::create_dir(&target).unwrap();
    let link = rt.0.join("run");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let out = supervisor_refusing(&rt, &link);
    assert!(!out.status.success());
    assert!(text(&out).contains("is a symbolic link"), "{}", text(&out));
    assert!(text(&out).contains(&link.display().to_string()));
    assert_eq!(std::fs::read_dir(&target).unwrap().count(), 0);

    let theirs = rt.0.join("theirs");
    std::fs::DirBuilder::new()
        .mode(0o700)
        .create(&theirs)
        .unwrap();
    if std::os::unix::fs::chown(&theirs, Some(65534), Some(65534)).is_err() {
        eprintln!("skipped the other user's run directory: chown needs root");
        return;
    }
    let out = supervisor_refusing(&rt, &theirs);
    assert!(!out.status.success());
    assert!(text(&out).contains("owned by uid 65534"), "{}", text(&out));
}

#[test]
fn a_log_planted_as_a_symlink_in_the_run_dir_is_not_written_through() {
    let rt = Runtime::new("pfl");
    let inst = instance("pfg");
    let run = rt.0.join("run");
    std::fs::DirBuilder::new()
        .mode(0o700)
        .recursive(true)
        .create(run.join("logs"))
        .unwrap();
    let victim = rt.0.join("victim");
    std::fs::write(&victim, "keep").unwrap();
    std::os::unix::fs::symlink(&victim, run.join("logs/imu.log")).unwrap();
    let set = rt.0.join("set.toml");
    std::fs::write(
        &set,
        format!(
            "[supervisor]\nrun_dir = \"{}\"\noutput = \"files\"\n[[process]]\nname = \"imu\"\ncmd = [\"{}\", \"--name\", \"imu\"]\nrestart = \"never\"\n",
            run.display(),
            binary("gaze-stub").display()
        ),
    )
    .unwrap();
    let log = rt.0.join("supervisor.log");
    let child = rt
        .command("gaze-supervisor", &inst)
        .args(["run", "--config"])
        .arg(&set)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut sup = ChildGuard::with_grace(child, Duration::from_secs(10));
    let status = |rt: &Runtime| {
        let out = rt
            .command("gaze-supervisor", &inst)
            .args(["ctl", "status", "--json"])
            .output()
            .unwrap();
        serde_json::from_slice::<Vec<serde_json::Value>>(&out.stdout).unwrap_or_default()
    };
    wait_until(30, "imu failed to start", || {
        status(&rt)
            .iter()
            .any(|r| r["name"] == "imu" && r["state"] == "failed")
    });
    assert!(sup.terminate(Duration::from_secs(10)).is_some());
    let said = std::fs::read_to_string(&log).unwrap();
    assert!(said.contains("symbolic link"), "{said}");
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
    assert_eq!(rt.files(&inst), Vec::<PathBuf>::new(), "{said}");
}

/// How `nobody` fares opening each of `files` and listing and writing in `dir`: one line per success.
fn as_nobody(files: &[PathBuf], dir: &Path) -> Output {
    const PROBE: &str = r#"
id -u
for f in "$@"; do
  cat "$f" >/dev/null 2>&1 && echo "read $f"
  (echo x >> "$f") 2>/dev/null && echo "wrote $f"
done
ls "$DIR" >/dev/null 2>&1 && echo "listed $DIR"
touch "$DIR/planted" 2>/dev/null && echo "planted in $DIR"
exit 0
"#;
    Command::new("setpriv")
        .args([
            "--reuid=65534",
            "--regid=65534",
            "--clear-groups",
            "--",
            "sh",
            "-c",
            PROBE,
            "sh",
        ])
        .args(files)
        .env("DIR", dir)
        .output()
        .unwrap()
}

#[test]
fn another_user_cannot_open_the_segments_nor_enter_the_runtime_dir() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: running a probe as another user (nobody) needs root");
        return;
    }
    if Command::new("setpriv").arg("--help").output().is_err() {
        eprintln!("skipped: setpriv (util-linux) is not installed");
        return;
    }
    let inst = ScratchInstance::new("pfn").unwrap();
    let bus = Bus::open(&inst, "owner").unwrap();
    let publisher = bus.publisher(&IMU).unwrap();
    let subscriber = bus.subscriber(&IMU).unwrap();
    publisher
        .send(ImuSample {
            seq: 1,
            ..Default::default()
        })
        .unwrap();
    let files = leftover_resources(&inst);
    let shm: Vec<PathBuf> = files
        .iter()
        .filter(|f| f.starts_with(SHM_DIR))
        .cloned()
        .collect();
    assert!(publishing(&shm), "{files:?}");
    let base = runtime_dir::base();

    let out = as_nobody(&files, base);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(said.trim(), "65534", "nobody got in:\n{said}");
    // The same probe as the owner reads every segment: it can tell an open file from a refused one.
    let mut own = Command::new("sh");
    own.args([
        "-c",
        "for f; do cat \"$f\" >/dev/null && echo read; done",
        "sh",
    ])
    .args(&shm);
    let own = String::from_utf8_lossy(&own.output().unwrap().stdout).into_owned();
    assert_eq!(own.lines().count(), shm.len(), "{own}");
    assert_eq!(subscriber.receive().unwrap().map(|s| s.seq), Some(1));
    drop((publisher, subscriber, bus));
    assert_eq!(leftover_resources(&inst), Vec::<PathBuf>::new());
}
