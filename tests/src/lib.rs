//! Shared pieces of the end-to-end tests: deterministic messages that a sending process makes and a
//! receiving process checks field by field, so that a field lost or reordered in transit fails the test,
//! and the two sides of the round trip that exchanges them (`roundtrip`).

pub mod roundtrip;

use gaze_common::msg::*;

/// How many messages of each type a round trip sends.
pub const ROUND_TRIP_COUNT: u64 = 50;

/// Frame payload length in the round trip (small: this checks transport, not bandwidth).
pub fn frame_len(i: u64) -> usize {
    64 + (i as usize % 7) * 16
}

fn f(i: u64, k: u64) -> f64 {
    // Distinct, non-trivial values per (message, field), including negative and fractional parts.
    (i as f64) * 1.25 - (k as f64) * 0.37 + 1.0 / (k as f64 + 3.0)
}

pub fn imu(i: u64) -> ImuSample {
    ImuSample {
        seq: i,
        t_ns: 1_000_000 + i * 16_666_667,
        sensor_counter: (i as u32) * 3,
        flags: imu_flags::HAS_ORIENTATION | (i as u32 & 1),
        acc: [f(i, 1), f(i, 2), f(i, 3)],
        gyr: [f(i, 4), f(i, 5), f(i, 6)],
        mag: [f(i, 7), f(i, 8), f(i, 9)],
        quat: [f(i, 10), f(i, 11), f(i, 12), f(i, 13)],
    }
}

pub fn frame_header(eye: Eye, i: u64) -> FrameHeader {
    FrameHeader {
        seq: i,
        t_ns: 5 + i * 66_666_667,
        dropped: i / 10,
        camera: eye as u32,
        width: 8,
        height: (frame_len(i) / 16) as u32,
        stride: 16,
        fourcc: FOURCC_YUYV,
        bytes_used: frame_len(i) as u32,
    }
}

pub fn frame_byte(eye: Eye, i: u64, k: usize) -> u8 {
    (k as u64 * 31 + i * 7 + eye as u64 * 101) as u8
}

pub fn target(i: u64) -> TargetObs {
    TargetObs {
        seq: i,
        t_ns: 77 + i,
        frame_seq: i * 2,
        processing_ns: 1000 + i,
        camera: (i % 2) as u32,
        tracker_id: 3,
        found: !i.is_multiple_of(3),
        has_roll: i.is_multiple_of(2),
        _pad: [0; 6],
        pixel: [f(i, 1), f(i, 2)],
        direction: [f(i, 3), f(i, 4), f(i, 5)],
        confidence: f(i, 6),
        depth_m: f(i, 7),
    }
}

pub fn eye_command(i: u64) -> EyeCommand {
    let eye = |k| EyeAngles {
        angles: [f(i, k), f(i, k + 1), f(i, k + 2)],
        rates: [f(i, k + 3), f(i, k + 4), f(i, k + 5)],
    };
    EyeCommand {
        seq: i,
        t_ns: 9 + i * 16,
        origin_imu_seq: i + 100,
        published_ns: 10 + i * 16,
        mode: (i % 4) as u32,
        _pad: 0,
        eyes: [eye(1), eye(11)],
    }
}

pub fn neck_command(i: u64) -> NeckCommand {
    NeckCommand {
        seq: i,
        t_ns: 3 * i,
        angles: [f(i, 1), f(i, 2), f(i, 3)],
    }
}

pub fn motor_state(i: u64) -> MotorState {
    let mut m = MotorState {
        seq: i,
        t_ns: 11 * i,
        origin_imu_seq: i + 1,
        command_seq: i + 2,
        written_ns: 11 * i + 400,
        write_start_ns: 11 * i + 300,
        bytes_written: 80 + i as u32,
        command_bytes: 40 + i as u32,
        outcome: (i % 3) as u32,
        ..MotorState::default()
    };
    for (j, js) in m.joints.iter_mut().enumerate() {
        *js = JointState {
            angle: f(i, j as u64),
            target: f(i, j as u64 + 20),
            read_ns: i * 1000 + j as u64,
            status: joint_status::ENABLED | (j as u32 % 2) << 4,
            _pad: 0,
        };
    }
    m
}

pub fn health(i: u64) -> Health {
    let mut h = Health {
        seq: i,
        t_ns: 13 * i,
        name: Name32::new("roundtrip-sender"),
        pid: 4242,
        state: (i % 5) as u32,
        mode: (i % 4) as u32,
        n_counters: 3,
        ..Health::default()
    };
    for (k, c) in h.counters.iter_mut().take(3).enumerate() {
        *c = Counter {
            name: Name32::new(["frames", "errors", "gaps"][k]),
            value: i * 10 + k as u64,
        };
    }
    h
}

pub fn truth(i: u64) -> Truth {
    Truth {
        seq: i,
        t_ns: 17 * i,
        sim_time_s: f(i, 0),
        head_quat: [f(i, 1), f(i, 2), f(i, 3), f(i, 4)],
        head_pos: [f(i, 5), f(i, 6), f(i, 7)],
        head_rpy: [f(i, 8), f(i, 9), f(i, 10)],
        eye_quat: [
            [f(i, 11), f(i, 12), f(i, 13), f(i, 14)],
            [f(i, 15), f(i, 16), f(i, 17), f(i, 18)],
        ],
        eye_in_head: [
            [f(i, 19), f(i, 20), f(i, 21)],
            [f(i, 22), f(i, 23), f(i, 24)],
        ],
        target_pos: [f(i, 25), f(i, 26), f(i, 27)],
        gaze_error: [f(i, 28), f(i, 29)],
        gaze_error_ypr: [
            [f(i, 30), f(i, 31), f(i, 32)],
            [f(i, 33), f(i, 34), f(i, 35)],
        ],
        retinal_slip_px_s: [f(i, 36), f(i, 37)],
    }
}

pub fn control_request(i: u64) -> ControlRequest {
    ControlRequest {
        kind: (i % 6) as u32,
        flags: (i % 2) as u32,
        name: Name32::new(&format!("tracker-{i}")),
    }
}

/// The response a server gives to `control_request(i)`.
pub fn control_response(req: &ControlRequest) -> ControlResponse {
    let mut r = ControlResponse {
        ok: req.kind.is_multiple_of(2),
        n_processes: 2,
        ..ControlResponse::default()
    };
    r.processes[0] = ProcessStatus {
        name: req.name,
        pid: req.kind + 10,
        state: ProcState::Running as u32,
        restarts: req.kind,
        rss_kib: 4096,
        cpu_percent: 1.5,
        cpus_allowed: Name32::new("0-1"),
        fifo_priority: req.kind,
        _pad: 0,
        heartbeat_age_ms: 12.25,
    };
    write_text(&mut r.message, req.name.as_str());
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_messages_differ_between_indices() {
        assert_ne!(imu(1), imu(2));
        assert_ne!(motor_state(1), motor_state(2));
        assert_ne!(truth(3), truth(4));
        assert_ne!(
            control_response(&control_request(1)),
            control_response(&control_request(2))
        );
    }
}
