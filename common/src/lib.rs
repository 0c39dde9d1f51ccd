//! gaze-common: what every gaze process shares — message types, topics, geometry, configuration, the clock
//! and real-time setup, the loop services run. Pure code except `bus` and `service_loop` (iceoryx2), `clock`
//! and `rt` (syscalls).

pub mod backoff;
pub mod bin_dir;
pub mod bus;
pub mod clock;
pub mod config;
pub mod geometry;
pub mod health;
pub mod logging;
pub mod msg;
pub mod rt;
pub mod service_loop;
pub mod topics;
