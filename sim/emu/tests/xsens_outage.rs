//! An IMU outage on the live path: the emulated MTx, whose source says it is silent over a window of its
//! clock, sends no MTData for that window and streams again after it, its sample counter having run on. The
//! frames are read off the pty as a host reads them; each carries the time it was measured at (the test's
//! source puts it in the first acceleration value), so what is checked is which samples came, not when the
//! machine got round to sending them.

use gaze_emu::xsens::device::mid;
use gaze_emu::xsens::wire::Reader;
use gaze_emu::xsens::{EmuOptions, ImuSource, Measurement, spawn};
use std::io::Read;
use std::time::{Duration, Instant};

/// The outage, on the emulator's clock, s.
const SILENT: std::ops::Range<f64> = 0.3..0.6;
/// Read until a sample measured this late has come, s.
const UNTIL: f64 = 0.9;

/// A sensor at rest whose x acceleration is the time it was measured at, silent over `SILENT`.
struct Clocked;

impl ImuSource for Clocked {
    fn measure(&mut self, t_s: f64) -> Measurement {
        Measurement {
            acc: [t_s, 0.0, 9.81],
            gyr: [0.0; 3],
            mag: [0.5, 0.0, -0.866],
            quat: [1.0, 0.0, 0.0, 0.0],
            temp_c: 25.0,
        }
    }

    fn silent(&self, t_s: f64) -> bool {
        SILENT.contains(&t_s)
    }
}

/// One MTData of the power-on output (calibrated acc, gyr, mag; quaternion; sample counter; floats): the
/// time it was measured at and its counter.
fn sample(data: &[u8]) -> (f64, u16) {
    assert_eq!(data.len(), 54, "{data:?}");
    let t = f32::from_be_bytes(data[0..4].try_into().unwrap()) as f64;
    (t, u16::from_be_bytes([data[52], data[53]]))
}

#[test]
fn no_mtdata_during_the_outage_then_the_stream_again_with_the_counter_run_on() {
    let dir = std::env::temp_dir().join(format!("gaze-xsens-outage-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("imu.tty");
    let emu = spawn(
        EmuOptions {
            link: link.clone(),
            faults: Default::default(),
            max_slots: None,
            reopen_after: None,
        },
        Box::new(Clocked),
    )
    .unwrap();
    // The device measures by itself from power-on (100 Hz, 115 200 baud): no configuration needed.
    let mut host = serialport::new(link.to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(50))
        .open_native()
        .unwrap();
    let mut reader = Reader::default();
    let mut samples = Vec::new();
    let mut buf = [0u8; 1024];
    // Only a guard against a hang: the samples wanted are measured 0.9 s after the start.
    let give_up = Instant::now() + Duration::from_secs(60);
    while samples.last().is_none_or(|(t, _)| *t < UNTIL) {
        assert!(Instant::now() < give_up, "got {samples:?}");
        match host.read(&mut buf) {
            Ok(n) => reader.push(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
            Err(e) => panic!("read: {e}"),
        }
        while let Some(m) = reader.next_message() {
            assert_eq!(m.mid, mid::MT_DATA, "{m:?}");
            samples.push(sample(&m.data));
        }
    }
    let stats = emu.stop().unwrap();
    let _ = std::fs::remove_dir_all(&dir);

    // (A sample measured on a window's edge reads as it in f32: a hair of margin.)
    let inside = |t: f64| t > SILENT.start + 1e-6 && t < SILENT.end - 1e-6;
    assert!(
        samples.iter().all(|(t, _)| !inside(*t)),
        "MTData measured in the outage: {samples:?}"
    );
    let last_before = samples.iter().rfind(|(t, _)| *t < SILENT.start);
    let first_after = samples.iter().find(|(t, _)| *t >= SILENT.end - 1e-6);
    let (Some(before), Some(after)) = (last_before, first_after) else {
        panic!("frames before and after the outage: {samples:?}")
    };
    assert!(
        samples.iter().filter(|(t, _)| *t >= SILENT.end).count() > 5,
        "the stream goes on after it: {samples:?}"
    );
    // Every silent slot was measured and counted: the counter jumps over them.
    assert!(stats.outage > 0, "{stats:?}");
    let jump = after.1.wrapping_sub(before.1) as u64;
    assert!(jump > stats.outage, "{before:?} → {after:?}: {stats:?}");
}
