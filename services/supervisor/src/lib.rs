//! gaze-supervisor: starts a process set (`config/sim.toml`, `config/robot.toml`), pins and prioritises
//! each process before it runs, watches heartbeats, reaps and restarts by policy, answers control requests,
//! hot-swaps the tracker, and stops the set in reverse dependency order.
//!
//! # Contract with the other processes
//! - **Instance.** Every child gets `GAZE_INSTANCE` (the supervisor's own, default `gaze`) and `GAZE_RUN_DIR`.
//! - **Readiness and hangs.** A child is *running* when its first `Health` message arrives on `HEALTH`
//!   (matched by pid; by `Health::name` == process name when the pid is unknown, e.g. under a wrapper
//!   script). A running child whose last heartbeat is older than `supervisor.heartbeat_timeout_ms`, or a
//!   started one without any heartbeat after `ready_timeout_ms`, is *hung*: stopped (SIGTERM, SIGKILL
//!   after `stop_timeout_ms`) and restarted by its policy.
//! - **Signals.** Each child runs in its own process group (Ctrl-C reaches only the supervisor) and gets
//!   SIGTERM if the supervisor dies (`PR_SET_PDEATHSIG`). Stopping signals the whole group.
//! - **Active tracker (for gaze-fusion).** The supervisor publishes the tracker id whose `TargetObs`
//!   fusion must use on `topics::ACTIVE_TRACKER` with every heartbeat (100 ms) and at once on a swap
//!   (`active_tracker`). The topic allows one publisher and the supervisor takes it before it starts any
//!   process (it refuses to run if another process has); its heartbeat carries the same id as the counter
//!   `heartbeat::ACTIVE_TRACKER`, for observers. Every start of the swappable
//!   process gets its id as `${TRACKER_ID}` in its command (pass it as `--id ${TRACKER_ID}`) and in the
//!   environment as [`TRACKER_ID_ENV`]; the first tracker is id 1 and each swap takes the next id.
//!   Fusion accepts observations only from the active id; until it has heard from the topic (a set run
//!   without a supervisor) it accepts any id.
//! - **Hot swap, make before break.** `swap` starts the new tracker beside the old one, waits for its first
//!   heartbeat and its first `TargetObs` carrying its id (or only the heartbeat when no tracker has
//!   published for a second: no camera, nothing to join), then publishes the new active id at once (an
//!   extra heartbeat), lets the old tracker publish for two more heartbeat periods so fusion has switched,
//!   and only then stops it. During the overlap both publish on `TARGET`; fusion follows the active id. If
//!   the new one exits or does not publish within `swap.timeout_ms`, it is stopped and the old one stays.
//! - **Control requests** (`control`) carry a kind, a force flag and a name, never a command line: a swap
//!   names an algorithm of the set's `[swap.algos]`; a stop or restart of a process marked
//!   `stop_request = "with-force"` needs the flag, of one marked `"refused"` is never done.
//! - **Safe state** (`[safe_state]`). When a `when_failed` process is failed, or `eye_command` is silent for
//!   `command_silence_ms`, the set is stopped as far as the bus process, whose command then runs once with
//!   `--safe-state hold|disable` appended; then the rest, and the supervisor exits with
//!   `config::SAFE_STATE_EXIT`.
//! - **systemd.** Under a unit from `units` it sends `READY=1`, `WATCHDOG=1` and `STOPPING=1` (`notify`).
//! - **Shutdown.** After the last child is reaped, dead nodes' resources are removed, the instance is checked
//!   for leftover iceoryx2 files (`gaze_common::bus::leftover_resources`), and the domain segment is
//!   removed when nothing is left; anything left is logged.

pub mod active_tracker;
pub mod config;
pub mod control;
pub mod driver;
pub mod engine;
pub mod notify;
pub mod policy;
pub mod proc_stats;
pub mod spawn;
pub mod units;
pub mod wake;

/// Environment variable with the tracker id of a swappable process.
pub const TRACKER_ID_ENV: &str = "GAZE_TRACKER_ID";
