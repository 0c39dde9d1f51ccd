//! What `gaze top` takes from the set file the supervisor runs: where each process is meant to run (its
//! `cpus` and `fifo_priority`), whether a request may restart it (`stop_request`), the algorithms a swap
//! may start (`[swap.algos]`) and gaze-motor's control period (from the file its `--config` names).

use gaze_common::bus::Instance;
use gaze_supervisor::config::{self, ProcessSet, StopRequest};
use gaze_supervisor::control::RunsOn;
use gaze_supervisor::driver;
use std::path::{Path, PathBuf};

/// The set as the dashboard needs it.
#[derive(Debug, Clone)]
pub struct SetView {
    pub file: PathBuf,
    processes: Vec<ProcessView>,
    pub swap: Option<SwapView>,
    /// gaze-motor's control period, ms, or why it is unknown.
    pub motor_period_ms: Result<f64, String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ProcessView {
    pub name: String,
    pub placement: Placement,
    pub stop_request: StopRequest,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SwapView {
    /// The swappable process (`tracker`).
    pub process: String,
    /// `[swap.algos]` names, in the file's (sorted) order.
    pub algos: Vec<String>,
}

/// Where a process is meant to run, as its set says.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Placement {
    pub cpus: Option<Vec<usize>>,
    pub fifo_priority: Option<i32>,
}

/// A supervisor shows a swap's new tracker as `<process>.next` until it takes over.
const CANDIDATE_SUFFIX: &str = ".next";

impl SetView {
    /// Reads the set `file` (and the motor configuration it names) as `scripts/gaze up` would run it.
    pub fn load(file: &Path, instance: &Instance) -> anyhow::Result<Self> {
        let set = config::load(file)?;
        let config_dir = driver::context_for(file, instance.clone()).config_dir;
        let motor_period_ms = match motor_config(&set, &config_dir) {
            Some(motors) => gaze_common::config::load::<gaze_motor::config::MotorConfig>(&motors)
                .map(|m| m.period_ns() as f64 / 1e6)
                .map_err(|e| e.to_string()),
            None => Err(format!(
                "{} runs no gaze-motor --config FILE",
                file.display()
            )),
        };
        Ok(Self::new(file, &set, motor_period_ms))
    }

    pub fn new(file: &Path, set: &ProcessSet, motor_period_ms: Result<f64, String>) -> Self {
        Self {
            file: file.to_path_buf(),
            processes: set
                .process
                .iter()
                .map(|p| ProcessView {
                    name: p.name.clone(),
                    placement: Placement {
                        cpus: p.cpus.clone(),
                        fifo_priority: p.fifo_priority,
                    },
                    stop_request: p.stop_request,
                })
                .collect(),
            swap: set.swap.as_ref().map(|s| SwapView {
                process: s.process.clone(),
                algos: s.algos.keys().cloned().collect(),
            }),
            motor_period_ms,
        }
    }

    /// The process a status row names; a swap's candidate is its swappable process.
    pub fn process(&self, name: &str) -> Option<&ProcessView> {
        let name = name.strip_suffix(CANDIDATE_SUFFIX).unwrap_or(name);
        self.processes.iter().find(|p| p.name == name)
    }
}

/// The file gaze-motor's `--config` names in the set, `${CONFIG_DIR}` resolved; `None` if the set runs no
/// gaze-motor with one, or names it through another variable.
pub fn motor_config(set: &ProcessSet, config_dir: &Path) -> Option<PathBuf> {
    let cmd = set.process.iter().map(|p| &p.cmd).find(|cmd| {
        cmd.first()
            .and_then(|program| Path::new(program).file_name())
            .is_some_and(|f| f == "gaze-motor")
    })?;
    let file = cmd.windows(2).find(|w| w[0] == "--config")?[1].as_str();
    let dir = config_dir.to_string_lossy();
    config::substitute(file, &|v| (v == "CONFIG_DIR").then(|| dir.to_string()))
        .ok()
        .map(PathBuf::from)
}

impl Placement {
    /// `cpu 1 fifo 31`, `cpus 0-1`, `any cpu`.
    pub fn label(&self) -> String {
        let cpus = match self.cpus.as_deref() {
            None => "any cpu".to_string(),
            Some([one]) => format!("cpu {one}"),
            Some(many) => format!("cpus {}", cpu_list(many)),
        };
        match self.fifo_priority {
            Some(p) => format!("{cpus} fifo {p}"),
            None => cpus,
        }
    }

    /// Whether the process runs where its set means it to; what the set leaves open always agrees.
    pub fn agrees(&self, actual: &RunsOn) -> bool {
        let cpus = self
            .cpus
            .as_deref()
            .is_none_or(|c| cpu_list(c) == actual.cpus_allowed);
        let fifo = match self.fifo_priority {
            Some(p) => actual.fifo_priority == u32::try_from(p).ok(),
            None => actual.fifo_priority.is_none(),
        };
        cpus && fifo
    }
}

/// CPUs as the kernel lists them: sorted, every run of consecutive CPUs as a range (`0-1`, `0,2`, `0-3,6`).
pub fn cpu_list(cpus: &[usize]) -> String {
    let mut sorted = cpus.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let start = sorted[i];
        while i + 1 < sorted.len() && sorted[i + 1] == sorted[i] + 1 {
            i += 1;
        }
        parts.push(match sorted[i] {
            end if end == start => start.to_string(),
            end => format!("{start}-{end}"),
        });
        i += 1;
    }
    parts.join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim_set() -> ProcessSet {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim.toml");
        config::load(&file).expect("config/sim.toml loads")
    }

    #[test]
    fn the_sim_set_s_placement_requests_and_algorithms() {
        let set = SetView::new(Path::new("sim.toml"), &sim_set(), Ok(16.667));
        let motor = set.process("motor").unwrap();
        assert_eq!(motor.placement.label(), "cpu 1 fifo 32");
        assert_eq!(motor.stop_request, StopRequest::WithForce);
        let recorder = set.process("recorder").unwrap();
        assert_eq!(recorder.placement.label(), "cpu 0");
        assert_eq!(recorder.stop_request, StopRequest::Allowed);
        // A swap's candidate is shown with the swappable process's placement.
        assert_eq!(set.process("tracker.next"), set.process("tracker"));
        assert!(set.process("nothing").is_none());
        let swap = set.swap.as_ref().unwrap();
        assert_eq!(swap.process, "tracker");
        assert_eq!(swap.algos, ["centroid", "triangle"]);
    }

    #[test]
    fn the_motor_config_is_the_one_its_command_names() {
        let file = motor_config(&sim_set(), Path::new("/etc/gaze")).unwrap();
        assert_eq!(file, Path::new("/etc/gaze/devices/motors.toml"));
        let mut set = sim_set();
        set.process.retain(|p| p.name != "motor");
        assert_eq!(motor_config(&set, Path::new("/etc/gaze")), None);
    }

    #[test]
    fn loading_resolves_the_motor_period_from_the_repository_s_files() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim.toml");
        let set = SetView::load(&file, &Instance::new("toptest").unwrap()).unwrap();
        let period = set.motor_period_ms.unwrap();
        assert!((period - 1e3 / 60.0).abs() < 1e-3, "{period}");
    }

    #[test]
    fn cpu_lists_read_as_the_kernel_writes_them() {
        assert_eq!(cpu_list(&[1]), "1");
        assert_eq!(cpu_list(&[1, 0]), "0-1");
        assert_eq!(cpu_list(&[0, 2]), "0,2");
        assert_eq!(cpu_list(&[6, 0, 1, 2, 3, 3]), "0-3,6");
        let p = Placement {
            cpus: Some(vec![0, 1]),
            fifo_priority: None,
        };
        assert_eq!(p.label(), "cpus 0-1");
        assert_eq!(Placement::default().label(), "any cpu");
    }

    #[test]
    fn placement_agrees_only_with_what_the_set_asked() {
        let meant = Placement {
            cpus: Some(vec![1]),
            fifo_priority: Some(31),
        };
        let runs = |cpus: &str, fifo| RunsOn {
            cpus_allowed: cpus.into(),
            fifo_priority: fifo,
        };
        assert!(meant.agrees(&runs("1", Some(31))));
        // Without CAP_SYS_NICE the supervisor runs it unprioritised; unpinned, anywhere.
        assert!(!meant.agrees(&runs("1", None)));
        assert!(!meant.agrees(&runs("0-1", Some(31))));
        assert_eq!(runs("1", None).label(), "runs cpus 1 other");
        // What the set leaves open agrees with anything but a priority it did not ask for.
        assert!(Placement::default().agrees(&runs("0-1", None)));
        assert!(!Placement::default().agrees(&runs("0-1", Some(10))));
    }
}
