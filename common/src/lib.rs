//! gaze-common: what every gaze process shares — message types, topics, geometry, configuration, the clock
//! and real-time setup, the loop services run, private files and directories. Pure code except `bus`,
//! `cleanup` and `service_loop` (iceoryx2), `clock` and `rt` (syscalls), `private_files` and `runtime_dir`
//! (the file system).

pub mod backoff;
pub mod bin_dir;
pub mod bus;
pub mod child;
pub mod cleanup;
pub mod clock;
pub mod config;
pub mod geometry;
pub mod health;
pub mod logging;
pub mod msg;
pub mod private_files;
pub mod rt;
pub mod runtime_dir;
pub mod service_loop;
pub mod topics;
