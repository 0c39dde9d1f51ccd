//! gaze-lab: experiments on the simulated robot. The offline runner (`runner`: plant and control law in one
//! process, event by event on simulated time), the cameras through pixels for it (`rendered_vision`), runs
//! through the live process set (`live`), every scheme of one experiment (`schemes`) on one stimulus
//! (`single`) or a frequency sweep (`sweep`), many drawn robots (`robustness`), the law's depth estimate against the truth (`depth`), and the
//! demo (`demo`). The
//! binaries gaze-experiment, gaze-robustness and gaze-demo parse arguments and call these.

pub mod demo;
pub mod depth;
pub mod error;
pub mod live;
pub mod rendered_vision;
pub mod robustness;
pub mod runner;
pub mod schemes;
pub mod single;
pub mod sweep;
