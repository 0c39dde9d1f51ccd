//! soak.json: the report of a run, and the invariants that decide the soak's exit status.

use crate::checks::StaleKind;
use crate::deaths::UnscheduledDeath;
use crate::rss::RssGrowth;
use gaze_eval::percentiles::Percentiles;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// The report (soak.json). docs/faults.md and README.md say what its figures mean.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub instance: String,
    pub run_dir: PathBuf,
    pub duration_s: f64,
    pub minutes: f64,
    pub kill_every_s: f64,
    /// Eye cycles the motor reported.
    pub cycles: u64,
    pub eye_commands: u64,
    pub kills: u32,
    pub kills_by_process: BTreeMap<String, u32>,
    /// Injected faults by kind.
    pub faults: BTreeMap<&'static str, u32>,
    pub faults_skipped: BTreeMap<&'static str, u32>,
    pub restarts: u32,
    pub restarts_by_process: BTreeMap<String, u32>,
    /// Per injected kill or restart request: until the first heartbeat of the new pid (for the bus, until
    /// the motor executed commands again), ms.
    pub restart_ms: Spread,
    pub not_restarted: Vec<String>,
    pub unscheduled_deaths: Vec<UnscheduledDeath>,
    pub freezes: Freezes,
    pub imu_gaps_at_fusion: u64,
    pub imu_gaps_outside_injected: u64,
    pub stale_commands_executed: u64,
    pub stale_started_stale: u64,
    pub stale_stalled_in_write: u64,
    pub stalled_in_write_ms: Spread,
    pub empty_cycles_late: u64,
    /// The first stale commands executed, with the fault schedule beside them.
    pub stale_examples: Vec<StaleExample>,
    /// (s from the start, the fault; " skipped" after it when it was not injected).
    pub fault_log: Vec<(f64, String)>,
    pub nan_commands: u64,
    pub deadline_ms: f64,
    pub iceoryx2_resources: Resources,
    pub rss_growth: BTreeMap<String, RssGrowth>,
    pub deadline_misses: u64,
    pub processes_left: Vec<u32>,
    /// CLOCK_MONOTONIC ns when the faults started (`at_s` and `t_s` count from it).
    pub started_ns: u64,
}

/// {p50, p99, max} of a set of values ([`Percentiles`], nearest rank) and how many; zeros when empty.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Spread {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub count: usize,
}

impl Spread {
    pub fn of(values: &[f64]) -> Self {
        Percentiles::of(values).map_or_else(Spread::default, |p| Spread {
            p50: p.p50,
            p99: p.p99,
            max: p.max,
            count: p.count,
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Freezes {
    pub injected: u32,
    /// Went on with the same pid.
    pub survived: u32,
    /// Those that did not.
    pub ended: Vec<String>,
}

/// A stale command executed: when it was written (s from the start), how old it was when its write
/// started and ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StaleExample {
    pub at_s: f64,
    pub kind: StaleKind,
    pub age_ms: f64,
    pub age_at_start_ms: f64,
    pub write_ms: f64,
    pub command_bytes: u32,
}

/// The instance's iceoryx2 resources before the run and after it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Resources {
    pub before: usize,
    pub after: usize,
    pub left: Vec<PathBuf>,
}

impl Report {
    /// The invariants the run broke, each in a sentence; none: the soak passed (exit status 0).
    pub fn broken(&self) -> Vec<String> {
        let mut broken = Vec::new();
        // A command that went out late is stale however it came to be: both kinds break the invariant.
        if self.stale_commands_executed > 0 {
            broken.push(format!(
                "{} stale commands executed ({} started stale: the motor's check let them through; {} \
                 stalled in the write: the machine held a write that started fresh)",
                self.stale_commands_executed, self.stale_started_stale, self.stale_stalled_in_write
            ));
        }
        if self.nan_commands > 0 {
            broken.push(format!(
                "{} non-finite commands published",
                self.nan_commands
            ));
        }
        if !self.not_restarted.is_empty() {
            broken.push(format!("not restarted: {:?}", self.not_restarted));
        }
        if !self.freezes.ended.is_empty() {
            broken.push(format!(
                "did not survive a freeze: {:?}",
                self.freezes.ended
            ));
        }
        if !self.processes_left.is_empty() {
            broken.push(format!("processes left running: {:?}", self.processes_left));
        }
        if !self.iceoryx2_resources.left.is_empty() {
            broken.push(format!(
                "iceoryx2 resources left behind: {:?}",
                self.iceoryx2_resources.left
            ));
        }
        broken
    }

    /// soak.json's text: pretty JSON with every object's keys sorted, as the file has always had them
    /// (serde_json's `Value` keeps its keys sorted).
    pub fn to_json(&self) -> serde_json::Result<String> {
        serde_json::to_string_pretty(&serde_json::to_value(self)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observations::Seen;
    use crate::observations::tests::{MS, executed};
    use crate::soak::{Ending, Plan, Process, Soak};
    use gaze_common::msg::EyeCommand;
    use serde_json::Value;

    /// The report of a soak of one process (imu, up with 2 restarts) that saw `seen`.
    fn report(seen: Vec<Seen>, ending: Ending) -> Report {
        let plan = Plan {
            instance: "soak1".into(),
            run_dir: "/tmp/gaze-soak1".into(),
            minutes: 1.5,
            kill_every_s: 8.0,
            deadline_ns: 50 * MS,
            nodes: vec![4],
        };
        let up = vec![Process {
            name: "imu".into(),
            pid: 10,
            restarts: 2,
        }];
        let mut soak = Soak::new(plan, up, 0);
        soak.observe_all(seen);
        soak.finish(ending)
    }

    /// A command acquired at 1 s whose write started `start_ms` and ended `end_ms` after it.
    fn state(start_ms: u64, end_ms: u64) -> Seen {
        Seen::State(Box::new(executed(1000, 1000 + start_ms, 1000 + end_ms)))
    }

    #[test]
    fn spread_is_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = Spread::of(&v);
        assert_eq!((s.p50, s.p99, s.max, s.count), (50.0, 99.0, 100.0, 100));
        assert_eq!(Spread::of(&[]), Spread::default());
        assert_eq!(Spread::of(&[3.0]).p99, 3.0);
    }

    #[test]
    fn a_clean_run_breaks_no_invariant() {
        let fresh = (0..10).map(|i| {
            Seen::State(Box::new(executed(
                1000 + 17 * i,
                1001 + 17 * i,
                1010 + 17 * i,
            )))
        });
        let r = report(fresh.collect(), Ending::default());
        assert_eq!((r.cycles, r.stale_commands_executed), (10, 0));
        assert!(r.broken().is_empty());
    }

    #[test]
    fn a_write_held_past_the_deadline_fails_the_soak_although_it_started_fresh() {
        let r = report(vec![state(10, 116)], Ending::default());
        assert_eq!((r.stale_started_stale, r.stale_stalled_in_write), (0, 1));
        assert_eq!(r.stale_commands_executed, 1);
        assert_eq!(r.stalled_in_write_ms.max, 106.0);
        assert_eq!(r.broken().len(), 1);
        assert!(
            r.broken()[0].contains("1 stalled in the write"),
            "{:?}",
            r.broken()
        );
    }

    #[test]
    fn a_command_whose_write_started_stale_fails_the_soak() {
        let r = report(vec![state(60, 70)], Ending::default());
        assert_eq!((r.stale_started_stale, r.stale_stalled_in_write), (1, 0));
        assert!(
            r.broken()[0].contains("1 started stale"),
            "{:?}",
            r.broken()
        );
        assert_eq!(r.stale_examples[0].kind, StaleKind::StartedStale);
        assert_eq!(r.stale_examples[0].age_at_start_ms, 60.0);
    }

    #[test]
    fn non_finite_commands_and_processes_and_files_left_fail_the_soak() {
        let mut nan = EyeCommand::default();
        nan.eyes[0].rates[0] = f64::NAN;
        let r = report(vec![Seen::Command(nan)], Ending::default());
        assert_eq!(r.broken(), ["1 non-finite commands published"]);
        let left = Ending {
            processes_left: vec![42],
            ..Ending::default()
        };
        assert_eq!(
            report(Vec::new(), left).broken(),
            ["processes left running: [42]"]
        );
        let files = Ending {
            resources_left: vec!["/dev/shm/x.data".into()],
            ..Ending::default()
        };
        assert_eq!(
            report(Vec::new(), files).broken(),
            ["iceoryx2 resources left behind: [\"/dev/shm/x.data\"]"]
        );
    }

    #[test]
    fn restarts_are_the_soaks_own_and_the_bus_counts_its_lives_after_the_first() {
        let ending = Ending {
            status: Some(vec![Process {
                name: "imu".into(),
                pid: 14,
                restarts: 5,
            }]),
            bus_lives: 3,
            ..Ending::default()
        };
        let r = report(Vec::new(), ending);
        assert_eq!(
            r.restarts_by_process,
            BTreeMap::from([("bus".to_string(), 2), ("imu".to_string(), 3)])
        );
        assert_eq!(r.restarts, 5);
    }

    /// The keys of a JSON object.
    fn keys(v: &Value) -> Vec<&str> {
        v.as_object()
            .expect("an object")
            .keys()
            .map(String::as_str)
            .collect()
    }

    #[test]
    fn soak_json_has_its_keys_sorted() {
        let ending = Ending {
            resources_left: vec!["/tmp/iceoryx2/x".into()],
            ..Ending::default()
        };
        let text = report(vec![state(10, 116)], ending).to_json().unwrap();
        let v: Value = serde_json::from_str(&text).unwrap();
        // soak.json's keys as they have always been, and sorted in the file.
        let mut top = [
            "instance",
            "run_dir",
            "duration_s",
            "minutes",
            "kill_every_s",
            "cycles",
            "eye_commands",
            "kills",
            "kills_by_process",
            "faults",
            "faults_skipped",
            "restarts",
            "restarts_by_process",
            "restart_ms",
            "not_restarted",
            "unscheduled_deaths",
            "freezes",
            "imu_gaps_at_fusion",
            "imu_gaps_outside_injected",
            "stale_commands_executed",
            "stale_started_stale",
            "stale_stalled_in_write",
            "stalled_in_write_ms",
            "empty_cycles_late",
            "stale_examples",
            "fault_log",
            "nan_commands",
            "deadline_ms",
            "iceoryx2_resources",
            "rss_growth",
            "deadline_misses",
            "processes_left",
            "started_ns",
        ];
        top.sort();
        assert_eq!(keys(&v), top);
        // In the file's text too.
        let at: Vec<usize> = top
            .iter()
            .map(|k| text.find(&format!("\n  \"{k}\":")).expect(k))
            .collect();
        assert!(at.is_sorted(), "{text}");
        assert_eq!(keys(&v["freezes"]), ["ended", "injected", "survived"]);
        assert_eq!(keys(&v["iceoryx2_resources"]), ["after", "before", "left"]);
        assert_eq!(v["iceoryx2_resources"]["after"], 1);
        assert_eq!(keys(&v["restart_ms"]), ["count", "max", "p50", "p99"]);
        assert_eq!(
            keys(&v["stale_examples"][0]),
            [
                "age_at_start_ms",
                "age_ms",
                "at_s",
                "command_bytes",
                "kind",
                "write_ms"
            ]
        );
        assert_eq!(v["stale_examples"][0]["kind"], "stalled_in_write");
        assert_eq!(
            (v["minutes"].as_f64(), v["kill_every_s"].as_f64()),
            (Some(1.5), Some(8.0))
        );
        assert_eq!(v["run_dir"], "/tmp/gaze-soak1");
    }

    #[test]
    fn an_unscheduled_death_has_its_keys_and_nulls_for_what_is_unknown() {
        let death = UnscheduledDeath {
            process: "imu".into(),
            t_s: 5.0,
            old_pid: None,
            new_pid: Some(12),
            exit: None,
            back_after_ms: None,
        };
        let v = serde_json::to_value(&death).unwrap();
        assert_eq!(
            keys(&v),
            [
                "back_after_ms",
                "exit",
                "new_pid",
                "old_pid",
                "process",
                "t_s"
            ]
        );
        assert!(v["old_pid"].is_null() && v["exit"].is_null());
        assert_eq!(v["new_pid"], 12);
    }
}
