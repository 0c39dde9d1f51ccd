//! The kernel path against a real V4L2 device: a camera, or the kernel's test driver vivid
//! (`sudo modprobe vivid`). Ignored by default and never run in CI (no device there); run it with
//!
//! ```text
//! GAZE_TEST_CAMERA=/dev/video0 [GAZE_TEST_MODE=640x360@30] \
//!     cargo test -p gaze-camera --test device -- --ignored --nocapture
//! ```
//!
//! (vivid's webcam input serves 640×360 at 30 fps; the default mode is the shipped 320×240 at 15.)

use gaze_camera::camera::Camera;
use gaze_camera::config::CamerasConfig;
use gaze_camera::device::kernel::KernelDevice;
use gaze_camera::publish::FramePublisher;
use gaze_camera::source::{FrameSource, Next};
use gaze_common::msg::Eye;
use std::path::Path;
use std::time::{Duration, Instant};

fn config() -> gaze_camera::config::CameraConfig {
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/cameras.toml"
    ));
    let mut cam = gaze_common::config::load::<CamerasConfig>(path)
        .unwrap()
        .left;
    cam.device = std::env::var("GAZE_TEST_CAMERA")
        .expect("GAZE_TEST_CAMERA=/dev/videoN")
        .into();
    if let Ok(mode) = std::env::var("GAZE_TEST_MODE") {
        let (size, fps) = mode.split_once('@').expect("WxH@FPS");
        let (w, h) = size.split_once('x').expect("WxH@FPS");
        (cam.width, cam.height) = (w.parse().unwrap(), h.parse().unwrap());
        cam.fps = fps.parse().unwrap();
    }
    cam
}

#[test]
#[ignore = "needs a V4L2 device: GAZE_TEST_CAMERA=/dev/videoN"]
fn a_real_device_opens_streams_and_reopens() {
    let cfg = config();
    let mut dev = KernelDevice::default();
    let bus_info = {
        let mut camera = Camera::open(&mut dev, &cfg, None).expect("open");
        let (caps, format) = (camera.caps().clone(), camera.format());
        println!(
            "{caps:?} {format:?} {:?} {:?}",
            camera.exposure(),
            camera.soe_stamp()
        );
        let mut publisher = FramePublisher::new(Eye::Left, format);
        let mut out = vec![0u8; format.published_bytes()];
        let (mut frames, mut last_t, mut idle) = (0, 0, 0);
        let deadline = Instant::now() + Duration::from_secs(10);
        while frames < 30 {
            assert!(Instant::now() < deadline, "{frames} frames in 10 s");
            match camera
                .next_frame(Duration::from_millis(100))
                .expect("stream")
            {
                Next::Frame(cap) => {
                    assert!(cap.t_ns > last_t, "time stamps count up");
                    last_t = cap.t_ns;
                    let (h, px) = publisher.prepare(&cap).expect("decodes");
                    px.write(h.width as usize, h.height as usize, &mut out);
                    frames += 1;
                }
                Next::Idle => idle += 1,
                Next::Restarted(e) => panic!("stream restarted: {e}"),
            }
        }
        println!(
            "30 frames, {idle} idle waits, {} dropped",
            publisher.dropped()
        );
        caps.bus_info
    };
    // Closed; opened again, as after an unplug, with its identity checked.
    let mut camera = Camera::open(&mut dev, &cfg, Some(&bus_info)).expect("reopen");
    let deadline = Instant::now() + Duration::from_secs(5);
    while !matches!(
        camera.next_frame(Duration::from_millis(100)),
        Ok(Next::Frame(_))
    ) {
        assert!(Instant::now() < deadline, "no frame after reopening");
    }
    drop(camera);
    let e = Camera::open(&mut dev, &cfg, Some("usb-not-this-one"))
        .err()
        .expect("refused");
    assert!(e.to_string().contains("eyes would swap"), "{e}");
}
