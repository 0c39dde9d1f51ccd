//! Across processes: the real gaze-camera binary replays a file of frames through its publishing path onto
//! the real frame service; a subscriber here reads them in place and checks pixels and headers.

use gaze_camera::service::process_name;
use gaze_common::bus::{Bus, Instance};
use gaze_common::msg::{Eye, FOURCC_YUYV, FrameHeader};
use gaze_common::topics::HEALTH;
use gaze_common::topics::heartbeat::camera;
use gaze_test_support::{ChildGuard, ScratchInstance};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// A temporary file removed on drop.
struct TempFile(PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn shipped_config() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/cameras.toml"
    ))
    .unwrap()
}

fn start_camera(inst: &Instance, config: &Path, file: &Path, format: &str) -> ChildGuard {
    ChildGuard::new(
        Command::new(env!("CARGO_BIN_EXE_gaze-camera"))
            .args(["--eye", "left", "--repeat", "--file-format", format])
            .arg("--config")
            .arg(config)
            .arg("--file")
            .arg(file)
            .env("GAZE_INSTANCE", inst.name())
            .spawn()
            .expect("start gaze-camera"),
    )
}

/// Collects `n` frames (header, pixels copied out for checking) within a generous deadline.
fn collect(bus: &Bus, n: usize) -> Vec<(FrameHeader, Vec<u8>)> {
    let sub = bus.frame_subscriber(Eye::Left).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut got = Vec::new();
    while got.len() < n {
        assert!(Instant::now() < deadline, "only {} frames", got.len());
        sub.drain(|h, px| got.push((*h, px.to_vec()))).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    got
}

fn stop(mut child: ChildGuard) {
    let s = child
        .terminate(Duration::from_secs(10))
        .expect("camera did not stop on SIGTERM");
    assert!(s.success(), "{s:?}");
}

#[test]
fn raw_yuyv_frames_arrive_intact_in_order_with_their_headers() {
    let inst = ScratchInstance::new("cam").unwrap();
    let name = inst.name().to_string();
    // Three 320×240 frames, each a different ramp, so order and content can be checked.
    let frame = |k: u8| -> Vec<u8> {
        (0..320 * 240 * 2)
            .map(|i| (i as u8).wrapping_mul(3).wrapping_add(k * 50))
            .collect()
    };
    let frames: Vec<Vec<u8>> = (0..3).map(frame).collect();
    let file = TempFile(std::env::temp_dir().join(format!("{name}.yuyv")));
    std::fs::write(&file.0, frames.concat()).unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/cameras.toml");
    let bus = Bus::open(&inst, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let child = start_camera(&inst, Path::new(config), &file.0, "yuyv");

    let got = collect(&bus, 8);
    let index = |px: &[u8]| {
        frames
            .iter()
            .position(|f| f.as_slice() == px)
            .expect("a frame of the file")
    };
    for w in got.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        // The file's frames in order (it repeats); a frame this slow reader missed shows as a gap in the
        // sequence, which then says which frame comes next. Exposure times count up.
        assert!(b.0.seq > a.0.seq);
        let step = (b.0.seq - a.0.seq) as usize;
        assert_eq!((index(&a.1) + step) % 3, index(&b.1));
        assert!(b.0.t_ns > a.0.t_ns);
    }
    let h = got[0].0;
    assert_eq!(
        (h.width, h.height, h.stride, h.fourcc, h.bytes_used),
        (320, 240, 640, FOURCC_YUYV, 153_600)
    );
    assert_eq!((h.camera, h.dropped), (0, 0));

    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(Instant::now() < deadline, "no heartbeat from camera-left");
        if let Some(b) = health.receive_timeout(Duration::from_millis(200)).unwrap()
            && b.name.as_str() == process_name(Eye::Left)
            && b.counter(camera::FRAMES).is_some_and(|f| f > 0)
        {
            break;
        }
    }
    stop(child);
}

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/two-frames-32x16.mjpg"
);

/// A config for the fixture's 32×16 frames, in a fresh file.
fn fixture_config(name: &str) -> TempFile {
    let cfg = TempFile(std::env::temp_dir().join(format!("{name}.toml")));
    std::fs::write(
        &cfg.0,
        shipped_config()
            .replace("width = 320", "width = 32")
            .replace("height = 240", "height = 16"),
    )
    .unwrap();
    cfg
}

/// The fixture's red dot (Cr ≈ 208) in the top-left or the top-right quadrant of a decoded frame.
fn red_left(px: &[u8]) -> bool {
    px[(2 * 32 + 4) * 2 + 3] > 190 && px[(2 * 32 + 24) * 2 + 3] < 140
}

fn red_right(px: &[u8]) -> bool {
    px[(2 * 32 + 24) * 2 + 3] > 190 && px[(2 * 32 + 4) * 2 + 3] < 140
}

#[test]
fn an_mjpg_stream_is_published_as_decoded_yuyv() {
    let inst = ScratchInstance::new("cam").unwrap();
    let name = inst.name().to_string();
    let cfg = fixture_config(&name);
    let bus = Bus::open(&inst, "test").unwrap();
    let child = start_camera(&inst, &cfg.0, Path::new(FIXTURE), "mjpg");

    let got = collect(&bus, 4);
    for (h, px) in &got {
        assert_eq!(
            (h.width, h.height, h.stride, h.fourcc, h.bytes_used),
            (32, 16, 64, FOURCC_YUYV, 1024)
        );
        assert_eq!(px.len(), 1024);
    }
    // Red alternates between the top-left and top-right quadrants: frame, mirrored frame, …
    for w in got.windows(2) {
        let ((ha, a), (hb, b)) = (&w[0], &w[1]);
        assert!(red_left(a) || red_right(a));
        let flipped = (hb.seq - ha.seq) % 2 == 1;
        assert_eq!(
            red_left(a) != red_left(b),
            flipped,
            "frames {} and {}",
            ha.seq,
            hb.seq
        );
    }
    stop(child);
}

#[test]
fn a_corrupt_jpeg_in_the_stream_is_counted_and_never_published() {
    let inst = ScratchInstance::new("cam").unwrap();
    let name = inst.name().to_string();
    let cfg = fixture_config(&name);
    // The fixture's two frames, then a JPEG that splits cleanly (SOI, a comment, SOS, data, EOI) but has no
    // tables and no frame header, so it cannot be decoded.
    let mut stream = std::fs::read(FIXTURE).unwrap();
    stream.extend_from_slice(&[
        0xFF, 0xD8, 0xFF, 0xFE, 0x00, 0x04, 0x12, 0x34, 0xFF, 0xDA, 0x00, 0x02, 0x56, 0xFF, 0xD9,
    ]);
    let file = TempFile(std::env::temp_dir().join(format!("{name}.mjpg")));
    std::fs::write(&file.0, stream).unwrap();
    let bus = Bus::open(&inst, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let child = start_camera(&inst, &cfg.0, &file.0, "mjpg");

    // Every frame published is a good one (the file repeats, so the bad one came by several times).
    for (h, px) in collect(&bus, 6) {
        assert_eq!((h.fourcc, h.bytes_used), (FOURCC_YUYV, 1024));
        assert!(red_left(&px) || red_right(&px), "frame {}", h.seq);
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(
            Instant::now() < deadline,
            "no heartbeat counting the bad JPEG"
        );
        if let Some(b) = health.receive_timeout(Duration::from_millis(200)).unwrap()
            && b.name.as_str() == process_name(Eye::Left)
            && b.counter(camera::DECODE_ERRORS).is_some_and(|n| n > 0)
        {
            assert!(b.counter(camera::FRAMES).is_some_and(|n| n >= 2), "{b:?}");
            break;
        }
    }
    stop(child);
}
