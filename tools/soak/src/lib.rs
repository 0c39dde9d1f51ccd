//! gaze-soak: runs the soak set (`config/soak.toml`) under a real supervisor on an instance of its own,
//! injects faults on a schedule (`kill -9` of each process in turn, garbage and silence on the serial line,
//! subscriber restarts under running publishers, stop and continue; the stubs add NaN, infinite and
//! wrong-size samples all the time), watches the bus, and writes `DIR/soak.json`. Exits non-zero when an
//! invariant is broken, and only then: a stale or NaN command executed, a process not back within
//! [`soak::RESTART_TIMEOUT`], a frozen process that did not go on, a process left behind.
//!
//! A process that dies outside the schedule (killed by something else, crashed; the emulated bus also when
//! its stdin closes) is listed in `unscheduled_deaths` and restarted as for any death: by the supervisor,
//! and the bus by gaze-soak, which runs it. The soak goes on. A fault whose target is down waits for it to
//! be back; one whose target died after it was found, or the bus's stdin closed, is counted in
//! `faults_skipped`.
//!
//! `restart_ms` is, per fault, kill (or restart request) → the first heartbeat of the new pid; for the bus,
//! kill → the motor executing commands again (gaze-motor may lose its line and be restarted on the way).
//! IMU gaps at fusion are the `imu_gaps` counters of every fusion lifetime; those from the kill of the IMU
//! stub or of fusion until 2 s after it is back are the injected ones.
//!
//! The pure part: [`soak::Soak`] (the run's state, driven by polls, messages seen and time), the fault
//! [`schedule`], the [`checks`] on what the bus carried, the [`deaths`] outside the schedule, [`rss`] growth
//! and the [`report`]. The IO part, [`io`], starts the set and the bus emulator, watches the bus, and
//! injects the faults.

pub mod checks;
pub mod deaths;
pub mod io;
pub mod observations;
pub mod report;
pub mod rss;
pub mod schedule;
pub mod soak;
