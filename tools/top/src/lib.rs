//! `gaze top`: a live terminal dashboard of a running set. Per process, the supervisor's status (pid, state,
//! restarts, CPU %, heartbeat age) with its resident memory and placement; the live figures of the last
//! seconds (fusion mode, wire to wire, gaze error and retinal slip where the simulator publishes truth, the
//! motor bus); keys that send the CLI's control requests (restart, swap).
//!
//! The pure parts — the set file as the dashboard reads it (`set`), the table (`table`), the figures
//! (`figures`), the keys (`keys`), when to hold ports (`follow`) and the screen (`view`) — are apart from
//! the IO: the ports (`link`), the control requests (`control`) and, for a set on another host, the bridge
//! the dashboard runs (`remote`, with the pure `RobotClock`). Where a process runs comes in its status row:
//! the supervisor reads it from `/proc`, so a remote set's table says it too.

pub mod control;
pub mod figures;
pub mod follow;
pub mod keys;
pub mod link;
pub mod remote;
pub mod set;
pub mod table;
pub mod tty;
pub mod view;
