//! The capture state machine against the scripted driver (`crate::device::fake`), one real-driver
//! behaviour per test, on a fake clock: no device, no sleeps. Every run also checks that the capture never
//! broke the buffer protocol (a QBUF of a buffer already queued, a DQBUF while not streaming, …).

use super::*;
use crate::device::fake::{
    CB_ROWS, CR_ROWS, Call, Camera as Cam, Clock, ExposureControls, FakeV4l2, MS, Sent, Stamping,
    pattern,
};
use crate::exposure::{EXPOSURE_ABSOLUTE, EXPOSURE_AUTO, EXPOSURE_AUTO_PRIORITY};
use crate::negotiate::FormatChoice;
use gaze_common::bus::BusError;
use gaze_common::msg::{FOURCC_YUYV, FrameHeader};

const PATH: &str = "/dev/v4l/by-path/pci-0000:00:14.0-usb-0:1:1.0-video-index0";
const BUS: &str = "usb-0000:00:14.0-1";
/// The other eye's camera.
const OTHER_BUS: &str = "usb-0000:00:14.0-2";
const T0: u64 = 1_000 * MS;
const REOPEN: ReopenConfig = ReopenConfig {
    min_backoff_ms: 100,
    max_backoff_ms: 5000,
    after_silence_ms: 3000,
};

fn config() -> CameraConfig {
    CameraConfig {
        device: PATH.into(),
        bus_info: None,
        width: 32,
        height: 16,
        fps: 15.0,
        format: FormatChoice::Auto,
        buffers: 4,
        exposure_s: 0.01,
        timeout_ms: 500,
    }
}

/// Frames as published, with the fake time they were sent at; one publish may stall the service.
struct Sink {
    clock: Clock,
    got: Vec<(u64, FrameHeader, Vec<u8>)>,
    /// After publishing this many frames, the service stalls this long (a host too busy to run it).
    stall: Option<(usize, u64)>,
}

impl FrameSink for Sink {
    fn send_with(
        &mut self,
        header: FrameHeader,
        fill: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), BusError> {
        let mut px = vec![0; header.bytes_used as usize];
        fill(&mut px);
        self.got.push((self.clock.now(), header, px));
        if let Some((n, ns)) = self.stall
            && self.got.len() == n
        {
            self.clock.set(self.clock.now() + ns);
        }
        Ok(())
    }
}

/// Heartbeats with the fake time they were sent at.
struct Beats {
    clock: Clock,
    got: Vec<(u64, Health)>,
}

impl Publish<Health> for Beats {
    fn publish(&mut self, h: Health) -> Result<(), BusError> {
        self.got.push((self.clock.now(), h));
        Ok(())
    }
}

/// The test's pause: sleeps on the fake clock; asks the service to stop from `until_ns` on.
struct Until {
    clock: Clock,
    until_ns: u64,
    calls: u64,
}

impl Pause for Until {
    fn pause(&mut self, d: Duration) -> bool {
        self.calls += 1;
        let now = self.clock.now();
        assert!(self.calls < 1_000_000, "the service spins at {now} ns");
        if now >= self.until_ns {
            return false;
        }
        self.clock.set(now + d.as_nanos() as u64);
        true
    }
}

struct Run {
    result: Result<()>,
    frames: Vec<(u64, FrameHeader, Vec<u8>)>,
    beats: Vec<(u64, Health)>,
    counters: Counters,
}

impl Run {
    /// The health state last reported at or before `t_ns`.
    fn state_at(&self, t_ns: u64) -> ProcState {
        let (_, h) = self
            .beats
            .iter()
            .rev()
            .find(|(t, _)| *t <= t_ns)
            .expect("a heartbeat by then");
        ProcState::from_u32(h.state).unwrap()
    }

    /// When the first frame was published.
    fn first_frame_ns(&self) -> u64 {
        self.frames.first().expect("a frame").0
    }
}

fn rig() -> (Clock, FakeV4l2) {
    let clock = Clock::default();
    clock.set(T0);
    let dev = FakeV4l2::new(&clock);
    (clock, dev)
}

fn run_with(
    dev: &mut FakeV4l2,
    clock: &Clock,
    cfg: &CameraConfig,
    for_ns: u64,
    stall: Option<(usize, u64)>,
) -> Run {
    let sink = Sink {
        clock: clock.clone(),
        got: Vec::new(),
        stall,
    };
    let beats = Beats {
        clock: clock.clone(),
        got: Vec::new(),
    };
    let c = clock.clone();
    let mut svc = CameraService::new(Eye::Left, sink, beats, move || c.now());
    let mut pause = Until {
        clock: clock.clone(),
        until_ns: clock.now() + for_ns,
        calls: 0,
    };
    let result = svc.capture(dev, cfg, &REOPEN, &mut pause);
    assert!(
        dev.log.violations.is_empty(),
        "protocol broken: {:?}",
        dev.log.violations
    );
    Run {
        result,
        frames: svc.frames.got,
        beats: svc.health.got,
        counters: svc.counters,
    }
}

fn run(dev: &mut FakeV4l2, clock: &Clock, for_ns: u64) -> Run {
    run_with(dev, clock, &config(), for_ns, None)
}

/// The frames the camera sent into a buffer, in order.
fn captured(dev: &FakeV4l2) -> Vec<Sent> {
    dev.log
        .sent
        .iter()
        .filter(|s| s.captured)
        .copied()
        .collect()
}

/// Gaps between successive open attempts, ms.
fn open_gaps_ms(dev: &FakeV4l2) -> Vec<u64> {
    let t: Vec<u64> = dev.log.opens.iter().map(|o| o.0).collect();
    t.windows(2).map(|w| (w[1] - w[0]) / MS).collect()
}

/// The time stamp a frame sent by a uvcvideo camera is published with: its first packet came `latency`
/// after the exposure ended.
fn published_as(sent: &Sent, cam: &Cam) -> u64 {
    sent.mid_ns + cam.latency_ns
}

/// Equal to the microsecond V4L2 time stamps are given in.
fn near(a: u64, b: u64) -> bool {
    a.abs_diff(b) < 1000
}

#[test]
fn a_slow_first_frame_is_waited_for_not_reopened() {
    let (clock, mut dev) = rig();
    dev.plug(
        PATH,
        Cam {
            first_frame_ns: 1600 * MS,
            ..Cam::uvc(BUS)
        },
    );
    let r = run(&mut dev, &clock, 3000 * MS);
    r.result.as_ref().unwrap();
    assert_eq!(dev.log.opens.len(), 1, "never reopened");
    assert_eq!(dev.log.stream_ons, [T0]);
    // 500, 1000 and 1500 ms without a frame: three timeouts, and the stream kept.
    assert_eq!((r.counters.timeouts, r.counters.reopens), (3, 0));
    assert_eq!(r.first_frame_ns(), T0 + 1600 * MS);
    assert_eq!(r.state_at(T0 + 1500 * MS), ProcState::Degraded);
    assert_eq!(r.state_at(T0 + 2900 * MS), ProcState::Running);
    // Every frame captured is published, the first one included.
    assert_eq!(r.frames.len(), captured(&dev).len());
    assert_eq!(r.frames[0].1.dropped, 0);
}

#[test]
fn signals_and_spurious_wake_ups_are_ridden_out_in_place() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    // Signals land in waits for a frame (the first frame comes 120 ms after STREAMON, then one every
    // 66.7 ms); wake-ups with nothing to take; interrupted DQBUFs and QBUFs.
    for ms in [50, 130, 300, 301, 700] {
        dev.signal_at(T0 + ms * MS);
    }
    for ms in [60, 400, 410] {
        dev.wakeup_at(T0 + ms * MS);
    }
    dev.fail(Call::Dequeue, libc::EINTR, T0 + 200 * MS, 3);
    dev.fail(Call::Queue, libc::EINTR, T0 + 500 * MS, 2);
    dev.fail(Call::StreamOn, libc::EINTR, T0, 1);
    let r = run(&mut dev, &clock, 1000 * MS);
    r.result.as_ref().unwrap();
    assert_eq!(dev.log.opens.len(), 1);
    let c = &r.counters;
    assert_eq!(
        (c.reopens, c.restarts, c.timeouts, c.bad_frames),
        (0, 0, 0, 0)
    );
    // Every frame the camera sent was captured and published, none dropped.
    assert!(dev.log.sent.iter().all(|s| s.captured));
    assert_eq!(r.frames.len(), captured(&dev).len());
    assert_eq!(r.frames.last().unwrap().1.dropped, 0);
    assert!(r.frames.len() >= 13, "{} frames", r.frames.len());
}

#[test]
fn a_silent_camera_counts_timeouts_and_keeps_its_stream() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    dev.silence(T0 + 1000 * MS, T0 + 3000 * MS);
    let r = run(&mut dev, &clock, 4000 * MS);
    r.result.as_ref().unwrap();
    assert_eq!((dev.log.opens.len(), dev.log.stream_ons.len()), (1, 1));
    // Two seconds without a frame: four timeouts of 500 ms.
    assert_eq!((r.counters.timeouts, r.counters.reopens), (4, 0));
    assert_eq!(r.state_at(T0 + 900 * MS), ProcState::Running);
    assert_eq!(r.state_at(T0 + 2000 * MS), ProcState::Degraded);
    assert_eq!(r.state_at(T0 + 3900 * MS), ProcState::Running);
    assert!(r.frames.iter().any(|f| f.0 > T0 + 3000 * MS));
}

#[test]
fn a_camera_silent_past_after_silence_ms_is_closed_and_reopened() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    // A hung firmware: nothing from 1 s on; it streams again once reopened after 4.5 s.
    dev.silence(T0 + 1000 * MS, T0 + 4500 * MS);
    let r = run(&mut dev, &clock, 7000 * MS);
    r.result.as_ref().unwrap();
    // Closed 3 s after its last frame, reopened after the backoff (still silent), then frames again.
    assert_eq!(r.counters.reopens, 1, "{:?}", r.counters);
    assert_eq!((dev.log.opens.len(), dev.log.stream_ons.len()), (2, 2));
    assert_eq!(r.state_at(T0 + 4200 * MS), ProcState::Degraded);
    assert_eq!(r.state_at(T0 + 6900 * MS), ProcState::Running);
    assert!(r.frames.iter().any(|f| f.0 > T0 + 4500 * MS));
}

#[test]
fn corrupt_and_short_buffers_are_counted_and_skipped() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    dev.corrupt(3);
    dev.short(5);
    let r = run(&mut dev, &clock, 1000 * MS);
    r.result.as_ref().unwrap();
    assert_eq!((r.counters.bad_frames, r.counters.reopens), (2, 0));
    // Neither published; the frames after them are, and count them as dropped.
    let published: Vec<u8> = r.frames.iter().map(|f| f.2[0]).collect();
    let want: Vec<u8> = captured(&dev)
        .iter()
        .filter(|s| s.sequence != 3 && s.sequence != 5)
        .map(|s| pattern(s.sequence, 0, 0))
        .take(published.len())
        .collect();
    assert_eq!(published, want);
    assert_eq!(r.frames.last().unwrap().1.dropped, 2);
}

#[test]
fn after_a_stall_the_newest_frame_is_published_and_older_ones_count_as_dropped() {
    let (clock, mut dev) = rig();
    let cam = Cam::uvc(BUS);
    dev.plug(PATH, cam.clone());
    // 30 fps, 4 buffers; the service stalls 250 ms after its fifth frame: the three queued buffers fill,
    // the camera's later frames find no buffer.
    let cfg = CameraConfig {
        fps: 30.0,
        ..config()
    };
    let r = run_with(&mut dev, &clock, &cfg, 1000 * MS, Some((5, 250 * MS)));
    r.result.as_ref().unwrap();
    let stall_end = r.frames[4].0 + 250 * MS;
    let sent = &dev.log.sent;
    // The frame after the stall is the newest of the filled ones, not the oldest.
    let (t, after, _) = &r.frames[5];
    assert_eq!(*t, stall_end);
    let newest = sent
        .iter()
        .rfind(|s| s.captured && published_as(s, &cam) < stall_end)
        .unwrap();
    assert!(near(after.t_ns, published_as(newest, &cam)));
    // Each frame's `dropped`: every frame sent before it that was not published (driver's and ours).
    for (_, h, _) in &r.frames {
        let unpublished = sent
            .iter()
            .filter(|s| published_as(s, &cam) + 1000 < h.t_ns)
            .filter(|s| {
                !r.frames
                    .iter()
                    .any(|f| near(f.1.t_ns, published_as(s, &cam)))
            })
            .count() as u64;
        assert_eq!(h.dropped, unpublished, "frame {}", h.seq);
    }
    assert!(after.dropped >= 2, "two filled buffers skipped at least");
    assert_eq!(r.counters.dropped, r.frames.last().unwrap().1.dropped);
}

#[test]
fn enospc_at_stream_start_backs_off_degraded_and_the_backoff_resets_after_a_frame() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    dev.fail(Call::StreamOn, libc::ENOSPC, T0, 4);
    // Later, an unplug for 50 ms.
    dev.change_at(T0 + 3000 * MS, PATH, None);
    dev.change_at(T0 + 3050 * MS, PATH, Some(Cam::uvc(BUS)));
    let r = run(&mut dev, &clock, 4000 * MS);
    r.result.as_ref().unwrap();
    // Four failed starts, waiting 100, 200, 400, 800 ms; then, once a frame has come, the unplug is
    // retried after 100 ms again (not 1.6 s).
    assert_eq!(open_gaps_ms(&dev)[..4], [100, 200, 400, 800]);
    let lost_at = T0 + 3000 * MS;
    let reopened = dev.log.opens.iter().find(|o| o.0 > lost_at).unwrap().0;
    assert_eq!(reopened - lost_at, 100 * MS);
    assert_eq!(dev.log.stream_ons.len(), 2);
    assert_eq!(r.state_at(T0 + 1400 * MS), ProcState::Degraded);
    let first = r.first_frame_ns();
    assert!(first > T0 + 1500 * MS);
    assert_eq!(r.state_at(first), ProcState::Running, "said at once");
    assert_eq!(r.state_at(lost_at + 50 * MS), ProcState::Degraded);
    assert_eq!(r.counters.reopens, 1);
}

#[test]
fn a_stream_lost_before_its_first_frame_keeps_backing_off() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    // The USB link drops right after each stream start (DQBUF: ENODEV), five times.
    dev.fail(Call::Dequeue, libc::ENODEV, T0, 5);
    let r = run(&mut dev, &clock, 5000 * MS);
    r.result.as_ref().unwrap();
    // Opened and streaming every time, yet no frame: the wait keeps doubling.
    assert_eq!(open_gaps_ms(&dev), [100, 200, 400, 800, 1600]);
    assert_eq!(dev.log.stream_ons.len(), 6);
    assert_eq!(r.counters.reopens, 5);
    assert_eq!(r.state_at(T0 + 2000 * MS), ProcState::Degraded);
    assert!(r.first_frame_ns() > T0 + 3100 * MS);
}

#[test]
fn an_unplugged_camera_is_reopened_with_backoff_degraded_meanwhile() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    let lost_at = T0 + 1000 * MS;
    dev.change_at(lost_at, PATH, None);
    dev.change_at(T0 + 2000 * MS, PATH, Some(Cam::uvc(BUS)));
    let r = run(&mut dev, &clock, 4000 * MS);
    r.result.as_ref().unwrap();
    // Opened, lost at once on the unplug (ENODEV), retried after 100, 200, 400, 800 ms: absent (ENOENT)
    // three times, back at the fourth.
    let t: Vec<u64> = dev.log.opens[1..]
        .iter()
        .map(|o| (o.0 - lost_at) / MS)
        .collect();
    assert_eq!(t, [100, 300, 700, 1500]);
    assert_eq!(dev.log.stream_ons.len(), 2);
    assert_eq!(r.counters.reopens, 1);
    for ms in [1100, 1800, 2400] {
        assert_eq!(r.state_at(T0 + ms * MS), ProcState::Degraded, "{ms} ms");
    }
    assert_eq!(r.state_at(T0 + 3900 * MS), ProcState::Running);
    // Frames before and after, none in between; the publisher's sequence runs on.
    assert!(
        r.frames
            .iter()
            .all(|f| f.0 <= lost_at || f.0 > lost_at + 1500 * MS)
    );
    let seqs: Vec<u64> = r.frames.iter().map(|f| f.1.seq).collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1));
}

#[test]
fn a_queue_error_restarts_the_stream_in_place_and_twice_reopens() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    dev.queue_error_at(T0 + 1000 * MS);
    let r = run(&mut dev, &clock, 2000 * MS);
    r.result.as_ref().unwrap();
    // EIO from DQBUF: STREAMOFF, all buffers queued again, STREAMON; the device stays open.
    assert_eq!((dev.log.opens.len(), dev.log.stream_ons.len()), (1, 2));
    assert_eq!((r.counters.restarts, r.counters.reopens), (1, 0));
    assert!(r.frames.iter().any(|f| f.0 > T0 + 1200 * MS));

    // Broken again before a frame came after the restart: the device is reopened.
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    dev.queue_error_at(T0 + 1000 * MS);
    dev.queue_error_at(T0 + 1050 * MS);
    let r = run(&mut dev, &clock, 2000 * MS);
    r.result.as_ref().unwrap();
    assert_eq!((r.counters.restarts, r.counters.reopens), (1, 1));
    assert_eq!(dev.log.opens.len(), 2);
}

/// The fixture's two frames, with or without their Huffman tables.
fn fixture(with_tables: bool) -> Vec<Vec<u8>> {
    let bytes: &[u8] = if with_tables {
        include_bytes!("../../tests/data/two-frames-32x16.mjpg")
    } else {
        include_bytes!("../../tests/data/two-frames-32x16-no-dht.mjpg")
    };
    crate::source::split_mjpeg(bytes)
        .unwrap()
        .into_iter()
        .map(|(a, b)| bytes[a..b].to_vec())
        .collect()
}

/// The fixture's red quadrant (Cr ≈ 208) is top left in its first frame, top right in its second.
fn red_left(px: &[u8]) -> bool {
    px[(2 * 32 + 4) * 2 + 3] > 190 && px[(2 * 32 + 24) * 2 + 3] < 140
}

#[test]
fn a_driver_that_grants_another_format_is_followed_where_the_config_allows() {
    let (clock, mut dev) = rig();
    let cam = Cam {
        switches_to: Some(*b"MJPG"),
        jpegs: fixture(true),
        ..Cam::uvc(BUS)
    };
    dev.plug(PATH, cam.clone());
    let r = run(&mut dev, &clock, 1000 * MS);
    r.result.as_ref().unwrap();
    // Asked YUYV, granted MJPG: decoded to YUYV, the fixture's frames in turn.
    assert_eq!(&dev.log.formats_asked[0].fourcc, b"YUYV");
    assert!(r.frames.len() > 5 && r.counters.decode_errors == 0);
    for (i, (_, h, px)) in r.frames.iter().enumerate() {
        assert_eq!((h.fourcc, h.stride, h.bytes_used), (FOURCC_YUYV, 64, 1024));
        assert_eq!(red_left(px), i % 2 == 0, "frame {i}");
    }

    // YUYV only: refused at the first open, saying what was asked and granted.
    let (clock, mut dev) = rig();
    dev.plug(PATH, cam);
    let cfg = CameraConfig {
        format: FormatChoice::Yuyv,
        ..config()
    };
    let e = run_with(&mut dev, &clock, &cfg, 1000 * MS, None)
        .result
        .unwrap_err()
        .to_string();
    assert!(e.contains(PATH) && e.contains("it chose MJPG 32×16"), "{e}");
    assert!(dev.log.stream_ons.is_empty());
}

#[test]
fn padded_rows_are_published_packed_from_a_fresh_format_request() {
    let (clock, mut dev) = rig();
    dev.plug(
        PATH,
        Cam {
            row_padding: 24,
            ..Cam::uvc(BUS)
        },
    );
    let r = run(&mut dev, &clock, 1000 * MS);
    r.result.as_ref().unwrap();
    // The format asked afresh: the driver computes stride and size for the mode.
    let asked = dev.log.formats_asked[0];
    assert_eq!((asked.bytesperline, asked.sizeimage), (0, 0));
    for ((_, h, px), s) in r.frames.iter().zip(captured(&dev)) {
        assert_eq!((h.stride, h.bytes_used), (64, 1024));
        let want: Vec<u8> = (0..16)
            .flat_map(|row| (0..64).map(move |b| pattern(s.sequence, row, b)))
            .collect();
        assert_eq!(*px, want, "frame {}", s.sequence);
    }
    assert!(!r.frames.is_empty());
}

#[test]
fn a_metadata_node_is_refused_at_the_first_open() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc_metadata(BUS));
    let e = run(&mut dev, &clock, 1000 * MS)
        .result
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("metadata node") && e.contains("video-index0"),
        "{e}"
    );
    assert_eq!(dev.log.opens.len(), 1);
    assert!(dev.log.stream_ons.is_empty());
}

#[test]
fn a_jpeg_camera_that_refuses_enumeration_and_sends_no_huffman_tables_is_decoded() {
    let (clock, mut dev) = rig();
    // gspca: fourcc JPEG, ENUM_FRAMESIZES refused (ENOTTY), frames as UVC cameras send them (no DHT).
    dev.plug(PATH, Cam::gspca(BUS, fixture(false)));
    let r = run(&mut dev, &clock, 1000 * MS);
    r.result.as_ref().unwrap();
    assert_eq!(&dev.log.formats_asked[0].fourcc, b"JPEG");
    assert_eq!((r.counters.decode_errors, r.counters.bad_frames), (0, 0));
    assert!(r.frames.len() > 5);
    for (i, (_, h, px)) in r.frames.iter().enumerate() {
        assert_eq!((h.fourcc, h.bytes_used), (FOURCC_YUYV, 1024));
        assert_eq!(red_left(px), i % 2 == 0, "frame {i}");
    }
}

#[test]
fn a_yu12_camera_with_padded_rows_is_interleaved_to_yuyv() {
    let (clock, mut dev) = rig();
    dev.plug(
        PATH,
        Cam {
            row_padding: 8,
            ..Cam::pwc(BUS)
        },
    );
    let r = run(&mut dev, &clock, 1000 * MS);
    r.result.as_ref().unwrap();
    assert_eq!(&dev.log.formats_asked[0].fourcc, b"YU12");
    assert!(!r.frames.is_empty());
    for ((_, h, px), s) in r.frames.iter().zip(captured(&dev)) {
        assert_eq!((h.fourcc, h.stride, h.bytes_used), (FOURCC_YUYV, 64, 1024));
        let q = |row, byte| pattern(s.sequence, row, byte);
        for row in 0..16 {
            for p in 0..16 {
                let at = (row * 32 + 2 * p) * 2;
                let want = [
                    q(row, 2 * p),
                    q(CB_ROWS + row / 2, p),
                    q(row, 2 * p + 1),
                    q(CR_ROWS + row / 2, p),
                ];
                assert_eq!(px[at..at + 4], want, "frame {} ({p}, {row})", s.sequence);
            }
        }
    }
}

#[test]
fn stamps_are_moved_to_mid_exposure_by_their_flags_and_driver() {
    // Exposure 10 ms; the first packet 2 ms after it ends, the last 10 ms after the first.
    for (stamping, late_ns) in [
        // Honest start-of-exposure stamps (a driver other than uvcvideo): exactly mid-exposure.
        (Stamping::StartOfExposure, 0),
        // uvcvideo's SOE-flagged first-packet stamps: late only by the camera's latency (read as the
        // flag says, they would be a whole exposure later still).
        (Stamping::Uvc, 2 * MS),
        // End-of-frame stamps: late by latency and transfer, which are not known.
        (Stamping::EndOfFrame, 12 * MS),
        // uvcvideo with `hwtimestamps=1`: the camera's own start-of-capture clock, honest SOE.
        (Stamping::UvcHardware, 0),
    ] {
        let (clock, mut dev) = rig();
        let driver = match stamping {
            Stamping::Uvc | Stamping::UvcHardware => "uvcvideo",
            _ => "fake_sensor",
        };
        let hw = if stamping == Stamping::UvcHardware {
            "Y\n"
        } else {
            "N\n"
        };
        dev.set_module_param("uvcvideo", "hwtimestamps", hw);
        dev.plug(
            PATH,
            Cam {
                stamping,
                driver,
                ..Cam::uvc(BUS)
            },
        );
        let r = run(&mut dev, &clock, 1000 * MS);
        r.result.as_ref().unwrap();
        assert!(!r.frames.is_empty());
        for ((_, h, _), s) in r.frames.iter().zip(captured(&dev)) {
            let want = s.mid_ns + late_ns;
            assert!(
                near(h.t_ns, want),
                "{stamping:?} frame {}: {} vs {want}",
                s.sequence,
                h.t_ns
            );
        }
    }
}

#[test]
fn manual_exposure_is_set_read_back_and_its_granted_value_used() {
    let (clock, mut dev) = rig();
    // The camera takes at most 8 ms (80 units): asked 10 ms, it grants 8.
    dev.plug(
        PATH,
        Cam {
            stamping: Stamping::StartOfExposure,
            driver: "fake_sensor",
            exposure: Some(ExposureControls {
                min: 3,
                max: 80,
                auto: 333,
            }),
            ..Cam::uvc(BUS)
        },
    );
    let r = run(&mut dev, &clock, 1000 * MS);
    r.result.as_ref().unwrap();
    // Manual first (the value is ignored in auto modes), priority off, then 100 × 100 µs.
    assert_eq!(
        dev.log.controls_set,
        [
            (EXPOSURE_AUTO, 1),
            (EXPOSURE_AUTO_PRIORITY, 0),
            (EXPOSURE_ABSOLUTE, 100)
        ]
    );
    // Stamped at the start of the granted 8 ms, published at its middle.
    for ((_, h, _), s) in r.frames.iter().zip(captured(&dev)) {
        assert!(near(h.t_ns, s.mid_ns), "{} vs {}", h.t_ns, s.mid_ns);
    }
    assert!(!r.frames.is_empty());
}

#[test]
fn a_camera_that_cannot_set_exposure_streams_with_the_configured_one_assumed() {
    // pwc: no camera-class exposure controls; a UVC camera whose control transfer fails (EIO).
    let mut failing = Cam::uvc(BUS);
    failing.stamping = Stamping::EndOfFrame;
    for (cam, fail) in [(Cam::pwc(BUS), false), (failing, true)] {
        let (clock, mut dev) = rig();
        dev.plug(PATH, cam.clone());
        if fail {
            dev.fail(Call::SetControl, libc::EIO, T0, 1);
        }
        let r = run(&mut dev, &clock, 1000 * MS);
        r.result.as_ref().unwrap();
        assert_eq!(r.counters.reopens, 0);
        assert!(!r.frames.is_empty());
        // End-of-frame stamps moved back by half the configured 10 ms.
        for ((_, h, _), s) in r.frames.iter().zip(captured(&dev)) {
            let stamp = s.mid_ns + dev_exposure_half(&cam) + cam.latency_ns + cam.transfer_ns;
            assert!(near(h.t_ns, stamp - 5 * MS), "{}", cam.driver);
        }
    }
}

/// Half the exposure a camera really uses when nothing set it: its own, or its auto-exposure's.
fn dev_exposure_half(cam: &Cam) -> u64 {
    let units = cam
        .exposure
        .map_or(crate::device::fake::OWN_EXPOSURE_UNITS, |c| c.auto);
    units as u64 * 100_000 / 2
}

#[test]
fn another_camera_at_the_path_is_refused_on_reopen_until_this_one_is_back() {
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    // Replugged: the other eye's camera now answers at this path; later this eye's is back.
    dev.change_at(T0 + 1000 * MS, PATH, Some(Cam::uvc(OTHER_BUS)));
    dev.change_at(T0 + 3000 * MS, PATH, Some(Cam::uvc(BUS)));
    let r = run(&mut dev, &clock, 5000 * MS);
    r.result.as_ref().unwrap();
    // The other camera is opened (to be identified) but never streamed from.
    assert!(dev.log.opens.len() > 3);
    assert_eq!(dev.log.stream_ons.len(), 2);
    assert!(dev.log.stream_ons[1] > T0 + 3000 * MS);
    assert_eq!(r.state_at(T0 + 2500 * MS), ProcState::Degraded);
    assert_eq!(r.state_at(T0 + 4900 * MS), ProcState::Running);
    assert!(
        r.frames
            .iter()
            .all(|f| f.0 <= T0 + 1000 * MS || f.0 > T0 + 3000 * MS)
    );

    // A configured bus_info refuses another camera at the first open already.
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(OTHER_BUS));
    let cfg = CameraConfig {
        bus_info: Some(BUS.into()),
        ..config()
    };
    let e = run_with(&mut dev, &clock, &cfg, 1000 * MS, None)
        .result
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(OTHER_BUS) && e.contains(BUS) && e.contains("eyes would swap"),
        "{e}"
    );
}

#[test]
fn a_camera_not_plugged_in_yet_or_busy_is_waited_for() {
    let (clock, mut dev) = rig();
    dev.change_at(T0 + 350 * MS, PATH, Some(Cam::uvc(BUS)));
    let r = run(&mut dev, &clock, 1500 * MS);
    r.result.as_ref().unwrap();
    // ENOENT at 0, 100, 300 ms; found at 700.
    assert_eq!(open_gaps_ms(&dev), [100, 200, 400]);
    assert_eq!(r.state_at(T0 + 500 * MS), ProcState::Degraded);
    assert!(r.first_frame_ns() > T0 + 700 * MS);
    assert_eq!(r.counters.reopens, 0);

    // Another program streams from it: S_FMT says EBUSY until it lets go.
    let (clock, mut dev) = rig();
    dev.plug(PATH, Cam::uvc(BUS));
    dev.fail(Call::SetFormat, libc::EBUSY, T0, 2);
    let r = run(&mut dev, &clock, 1000 * MS);
    r.result.as_ref().unwrap();
    assert_eq!(open_gaps_ms(&dev), [100, 200]);
    assert!(r.first_frame_ns() > T0 + 300 * MS);
}
