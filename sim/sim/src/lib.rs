//! gaze-sim: the simulated robot in real time and the stub producer. `cycle` is the simulator's real-time
//! cycle (pure: time and drive shafts in, publications out), `devices` sets up the emulated devices behind
//! the plant, `fault_pipe` takes the drives' faults typed while the set runs, `ports` publishes the cycle's output on the bus; `stubs` and `stub` make and publish any
//! service's messages with faults on demand (the gaze-stub binary).

pub mod cycle;
pub mod devices;
pub mod fault_pipe;
pub mod ports;
pub mod stub;
pub mod stubs;
