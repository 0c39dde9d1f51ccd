//! A scripted V4L2 driver for the tests. It keeps the buffer queue as videobuf2 does (a buffer is ours, or
//! queued, or filled; QBUF of a buffer that is not ours is refused and logged as a violation), makes frames
//! on a camera's schedule on a fake clock, and does what real drivers do when the test switches it on: a
//! slow first frame, signals during poll (EINTR), spurious wake-ups (EAGAIN after poll), silences
//! (timeouts), ENOSPC at STREAMON, unplugs (ENODEV) and replugs (perhaps another camera at the path), queue
//! errors (EIO until STREAMOFF), a format other than the one asked, padded rows, metadata nodes, JPEG and
//! YU12 cameras, refused enumeration, and the ways drivers stamp their buffers. Time moves only when the
//! capture waits in `poll` or the test's pause sleeps.

use super::{Caps, Dequeued, FrameInterval, FrameSize, PixFormat, V4l2, cap};
use crate::buffer::flags;
use crate::exposure::{EXPOSURE_ABSOLUTE, EXPOSURE_AUTO, EXPOSURE_AUTO_PRIORITY, EXPOSURE_MANUAL};
use crate::negotiate::Interval;
use std::cell::Cell;
use std::collections::{BTreeMap, VecDeque};
use std::io;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Duration;

pub const MS: u64 = 1_000_000;

/// The fake CLOCK_MONOTONIC, ns, shared by the driver, the test's pause and the service.
#[derive(Debug, Clone, Default)]
pub struct Clock(Rc<Cell<u64>>);

impl Clock {
    pub fn now(&self) -> u64 {
        self.0.get()
    }

    pub fn set(&self, t: u64) {
        self.0.set(t);
    }
}

/// What a driver stamps a buffer with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stamping {
    /// uvcvideo: the first packet's arrival, flagged start of exposure.
    Uvc,
    /// uvcvideo with its `hwtimestamps` option on: the start of the exposure from the camera's clock.
    UvcHardware,
    /// The start of the exposure, flagged so.
    StartOfExposure,
    /// The end of the frame (its last byte), flagged so.
    EndOfFrame,
}

/// The exposure controls of a camera (`EXPOSURE_ABSOLUTE` units, 100 µs).
#[derive(Debug, Clone, Copy)]
pub struct ExposureControls {
    pub min: i32,
    pub max: i32,
    /// What auto-exposure picks.
    pub auto: i32,
}

/// One device node as a driver presents it.
#[derive(Debug, Clone)]
pub struct Camera {
    pub driver: &'static str,
    pub card: &'static str,
    pub bus_info: String,
    pub caps: u32,
    /// (fourcc, width, height) it serves.
    pub formats: Vec<([u8; 4], u32, u32)>,
    /// The frame intervals it serves (the first is its default).
    pub intervals: Vec<Interval>,
    /// False: `ENUM_FRAMESIZES` and `_FRAMEINTERVALS` are refused (ENOTTY).
    pub lists_sizes: bool,
    /// S_FMT grants this fourcc whatever is asked.
    pub switches_to: Option<[u8; 4]>,
    /// Bytes added to every row.
    pub row_padding: u32,
    /// None: no exposure controls (EINVAL), the camera exposes `OWN_EXPOSURE_UNITS`.
    pub exposure: Option<ExposureControls>,
    pub stamping: Stamping,
    /// From STREAMON to the first frame.
    pub first_frame_ns: u64,
    /// From the end of the exposure to the first packet.
    pub latency_ns: u64,
    /// From the first packet to the last (the buffer is filled then).
    pub transfer_ns: u64,
    /// The frames it sends in MJPG or JPEG, in turn.
    pub jpegs: Vec<Vec<u8>>,
}

/// The exposure of a camera without exposure controls.
pub const OWN_EXPOSURE_UNITS: i32 = 200;

const UVC_CAPS: u32 = cap::VIDEO_CAPTURE | cap::STREAMING;

impl Camera {
    /// A UVC webcam: YUYV and MJPG at 32×16, 15 and 30 fps, SOE-flagged first-packet stamps.
    pub fn uvc(bus_info: &str) -> Self {
        Self {
            driver: "uvcvideo",
            card: "Fake UVC Camera",
            bus_info: bus_info.into(),
            caps: UVC_CAPS,
            formats: vec![(*b"YUYV", 32, 16), (*b"MJPG", 32, 16), (*b"YUYV", 64, 32)],
            intervals: vec![iv(1, 30), iv(1, 15)],
            lists_sizes: true,
            switches_to: None,
            row_padding: 0,
            exposure: Some(ExposureControls {
                min: 3,
                max: 2047,
                auto: 333,
            }),
            stamping: Stamping::Uvc,
            first_frame_ns: 120 * MS,
            latency_ns: 2 * MS,
            transfer_ns: 10 * MS,
            jpegs: Vec::new(),
        }
    }

    /// The UVC camera's metadata node, beside its video node.
    pub fn uvc_metadata(bus_info: &str) -> Self {
        Self {
            caps: cap::META_CAPTURE | cap::STREAMING,
            formats: Vec::new(),
            ..Self::uvc(bus_info)
        }
    }

    /// A QuickCam Pro 4000 on pwc: YU12 only, no exposure controls of the V4L2 camera class.
    pub fn pwc(bus_info: &str) -> Self {
        Self {
            driver: "pwc",
            card: "Logitech QuickCam Pro 4000",
            formats: vec![(*b"YU12", 32, 16)],
            exposure: None,
            stamping: Stamping::EndOfFrame,
            ..Self::uvc(bus_info)
        }
    }

    /// A gspca webcam: JPEG only, and it will not list sizes.
    pub fn gspca(bus_info: &str, jpegs: Vec<Vec<u8>>) -> Self {
        Self {
            driver: "gspca_zc3xx",
            card: "Fake gspca Camera",
            formats: vec![(*b"JPEG", 32, 16)],
            lists_sizes: false,
            exposure: None,
            stamping: Stamping::EndOfFrame,
            jpegs,
            ..Self::uvc(bus_info)
        }
    }

    fn fourccs(&self) -> Vec<[u8; 4]> {
        let mut out: Vec<[u8; 4]> = Vec::new();
        for (f, _, _) in &self.formats {
            if !out.contains(f) {
                out.push(*f);
            }
        }
        out
    }

    fn sizes(&self, fourcc: [u8; 4]) -> Vec<(u32, u32)> {
        self.formats
            .iter()
            .filter(|(f, _, _)| *f == fourcc)
            .map(|&(_, w, h)| (w, h))
            .collect()
    }
}

fn iv(numerator: u32, denominator: u32) -> Interval {
    Interval {
        numerator,
        denominator,
    }
}

fn err<T>(errno: i32) -> io::Result<T> {
    Err(io::Error::from_raw_os_error(errno))
}

/// The calls a fault can be put on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Call {
    SetFormat,
    SetControl,
    Queue,
    Dequeue,
    StreamOn,
}

/// The next `times` calls of `call` from `from_ns` on fail with `errno`.
#[derive(Debug, Clone, Copy)]
struct Fault {
    call: Call,
    errno: i32,
    from_ns: u64,
    times: u32,
}

/// A byte of a raw test frame: frame `seq`, plane row `row`, byte `byte` of the row.
pub fn pattern(seq: u32, row: usize, byte: usize) -> u8 {
    (seq as usize * 7 + row * 3 + byte) as u8
}

/// Row offsets of the Cb and Cr planes in `pattern`.
pub const CB_ROWS: usize = 1000;
pub const CR_ROWS: usize = 2000;

/// The truth about a frame the camera sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sent {
    pub sequence: u32,
    /// The middle of its exposure.
    pub mid_ns: u64,
    /// A buffer was queued for it (else the driver dropped it).
    pub captured: bool,
}

/// What the driver saw.
#[derive(Debug, Default)]
pub struct Log {
    /// Every open attempt: when, and which path.
    pub opens: Vec<(u64, PathBuf)>,
    /// When each STREAMON succeeded.
    pub stream_ons: Vec<u64>,
    pub formats_asked: Vec<PixFormat>,
    /// Every control set, in order.
    pub controls_set: Vec<(u32, i32)>,
    pub sent: Vec<Sent>,
    /// Calls a real driver would refuse because the caller broke the protocol.
    pub violations: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BufState {
    Ours,
    Queued,
    Filled,
}

struct Buf {
    state: BufState,
    mapped: bool,
    mem: Vec<u8>,
}

/// The open node.
struct Node {
    path: PathBuf,
    cam: Camera,
    gone: bool,
    format: PixFormat,
    period_ns: u64,
    exposure_mode: i32,
    exposure_units: i32,
    bufs: Vec<Buf>,
    queued: VecDeque<u32>,
    filled: VecDeque<Dequeued>,
    streaming: bool,
    queue_error: bool,
    next_frame_ns: u64,
    sequence: u32,
}

impl Node {
    fn exposure_ns(&self) -> u64 {
        let units = match self.cam.exposure {
            Some(c) if self.exposure_mode != EXPOSURE_MANUAL => c.auto,
            Some(_) => self.exposure_units,
            None => OWN_EXPOSURE_UNITS,
        };
        units as u64 * 100_000
    }
}

/// The driver: which camera is plugged in at which path, what is scripted to happen, the open node.
#[derive(Default)]
pub struct FakeV4l2 {
    clock: Clock,
    plugged: BTreeMap<PathBuf, Camera>,
    /// At this time this path holds this camera (None: unplugged), in time order.
    changes: VecDeque<(u64, PathBuf, Option<Camera>)>,
    faults: Vec<Fault>,
    signals: VecDeque<u64>,
    wakeups: VecDeque<u64>,
    silences: Vec<(u64, u64)>,
    queue_errors: VecDeque<u64>,
    /// Frames (by sequence) the driver hands over flagged corrupt, and with fewer bytes than a frame.
    corrupt: Vec<u32>,
    short: Vec<u32>,
    node: Option<Node>,
    /// Kernel module parameters, by (module, name).
    module_params: BTreeMap<(String, String), String>,
    pub log: Log,
}

impl FakeV4l2 {
    pub fn new(clock: &Clock) -> Self {
        Self {
            clock: clock.clone(),
            ..Self::default()
        }
    }

    /// What `/sys/module/MODULE/parameters/NAME` reads from now on.
    pub fn set_module_param(&mut self, module: &str, name: &str, value: &str) {
        self.module_params
            .insert((module.into(), name.into()), value.into());
    }

    pub fn plug(&mut self, path: &str, cam: Camera) {
        self.plugged.insert(path.into(), cam);
    }

    /// At `t_ns` the path holds `cam` (None: the camera is unplugged).
    pub fn change_at(&mut self, t_ns: u64, path: &str, cam: Option<Camera>) {
        self.changes.push_back((t_ns, path.into(), cam));
    }

    /// The next `times` calls of `call` from `from_ns` on fail with `errno`.
    pub fn fail(&mut self, call: Call, errno: i32, from_ns: u64, times: u32) {
        self.faults.push(Fault {
            call,
            errno,
            from_ns,
            times,
        });
    }

    /// A signal arrives at `t_ns`: a poll then returns EINTR.
    pub fn signal_at(&mut self, t_ns: u64) {
        self.signals.push_back(t_ns);
    }

    /// A poll wakes at `t_ns` with nothing to dequeue.
    pub fn wakeup_at(&mut self, t_ns: u64) {
        self.wakeups.push_back(t_ns);
    }

    /// The camera sends nothing from `from_ns` to `to_ns`.
    pub fn silence(&mut self, from_ns: u64, to_ns: u64) {
        self.silences.push((from_ns, to_ns));
    }

    /// Frame `sequence` comes flagged corrupt (`V4L2_BUF_FLAG_ERROR`: a lost USB packet).
    pub fn corrupt(&mut self, sequence: u32) {
        self.corrupt.push(sequence);
    }

    /// Frame `sequence` comes with half its bytes.
    pub fn short(&mut self, sequence: u32) {
        self.short.push(sequence);
    }

    /// At `t_ns` the driver puts its queue in error (DQBUF: EIO until STREAMOFF).
    pub fn queue_error_at(&mut self, t_ns: u64) {
        self.queue_errors.push_back(t_ns);
    }

    fn fault(&mut self, call: Call) -> io::Result<()> {
        let now = self.clock.now();
        match self
            .faults
            .iter_mut()
            .find(|f| f.call == call && f.from_ns <= now && f.times > 0)
        {
            Some(f) => {
                f.times -= 1;
                err(f.errno)
            }
            None => Ok(()),
        }
    }

    fn violation(&mut self, what: String) {
        self.log.violations.push(what);
    }

    /// The open node if it is still there; ENODEV once unplugged, EBADF if nothing is open.
    fn node(&mut self) -> io::Result<&mut Node> {
        self.settle();
        match &mut self.node {
            None => {
                self.log.violations.push("a call with nothing open".into());
                err(libc::EBADF)
            }
            Some(n) if n.gone => err(libc::ENODEV),
            Some(n) => Ok(n),
        }
    }

    /// Brings the world up to the clock: plugs and unplugs, queue errors, frames.
    fn settle(&mut self) {
        let now = self.clock.now();
        while self.changes.front().is_some_and(|c| c.0 <= now) {
            let (_, path, cam) = self.changes.pop_front().unwrap();
            if let Some(n) = &mut self.node
                && n.path == path
            {
                // The node this descriptor is on went away (whatever is plugged in after is another).
                n.gone = true;
            }
            match cam {
                Some(c) => self.plugged.insert(path, c),
                None => self.plugged.remove(&path),
            };
        }
        let Some(n) = &mut self.node else { return };
        while self.queue_errors.front().is_some_and(|&t| t <= now) {
            self.queue_errors.pop_front();
            n.queue_error |= n.streaming;
        }
        while n.streaming && !n.gone && n.next_frame_ns <= now {
            let done = n.next_frame_ns;
            n.next_frame_ns += n.period_ns;
            if self.silences.iter().any(|&(a, b)| done >= a && done < b) {
                continue;
            }
            let sent = Self::make_frame(n, done);
            if let Some(d) = n.filled.back_mut().filter(|d| d.sequence == sent.sequence) {
                if self.corrupt.contains(&d.sequence) {
                    d.flags |= flags::ERROR;
                }
                if self.short.contains(&d.sequence) {
                    d.bytesused /= 2;
                }
            }
            self.log.sent.push(sent);
        }
    }

    /// The camera sends a frame whose last byte arrives at `done`: into the oldest queued buffer, if any.
    fn make_frame(n: &mut Node, done: u64) -> Sent {
        let seq = n.sequence;
        n.sequence += 1;
        let first_packet = done - n.cam.transfer_ns;
        let exposure_end = first_packet - n.cam.latency_ns;
        let exposure = n.exposure_ns();
        let (stamp, source) = match n.cam.stamping {
            Stamping::Uvc => (first_packet, flags::TSTAMP_SRC_SOE),
            Stamping::StartOfExposure | Stamping::UvcHardware => {
                (exposure_end - exposure, flags::TSTAMP_SRC_SOE)
            }
            Stamping::EndOfFrame => (done, 0),
        };
        let sent = Sent {
            sequence: seq,
            mid_ns: exposure_end - exposure / 2,
            captured: !n.queued.is_empty(),
        };
        let Some(index) = n.queued.pop_front() else {
            return sent;
        };
        let f = n.format;
        let buf = &mut n.bufs[index as usize];
        let bytesused = fill(&mut buf.mem, &f, seq, &n.cam.jpegs);
        buf.state = BufState::Filled;
        n.filled.push_back(Dequeued {
            index,
            bytesused,
            flags: flags::TIMESTAMP_MONOTONIC | source,
            sequence: seq,
            sec: (stamp / 1_000_000_000) as i64,
            usec: (stamp % 1_000_000_000 / 1000) as i64,
        });
        sent
    }

    /// When the next thing a poll would wake for happens (a frame, a plug change, a queue error, a
    /// signal, a wake-up), if anything is scheduled.
    fn next_event(&self) -> Option<u64> {
        let frame = self
            .node
            .as_ref()
            .filter(|n| n.streaming && !n.gone)
            .map(|n| n.next_frame_ns);
        [
            frame,
            self.changes.front().map(|c| c.0),
            self.queue_errors.front().copied(),
            self.signals.front().copied(),
            self.wakeups.front().copied(),
        ]
        .into_iter()
        .flatten()
        .min()
    }
}

/// Writes frame `seq` in format `f` into `mem`; returns its bytes.
fn fill(mem: &mut [u8], f: &PixFormat, seq: u32, jpegs: &[Vec<u8>]) -> u32 {
    let (w, h, stride) = (f.width as usize, f.height as usize, f.bytesperline as usize);
    let mut plane = |at: usize, rows: usize, row0: usize, row_bytes: usize, stride: usize| {
        for r in 0..rows {
            let line = &mut mem[at + r * stride..at + (r + 1) * stride];
            for (b, x) in line.iter_mut().enumerate() {
                *x = if b < row_bytes {
                    pattern(seq, row0 + r, b)
                } else {
                    0xEE
                };
            }
        }
        at + rows * stride
    };
    match &f.fourcc {
        b"YUYV" => plane(0, h, 0, 2 * w, stride) as u32,
        b"YU12" => {
            let (cw, ch, cs) = (w / 2, h.div_ceil(2), stride / 2);
            let cb = plane(0, h, 0, w, stride);
            let cr = plane(cb, ch, CB_ROWS, cw, cs);
            plane(cr, ch, CR_ROWS, cw, cs) as u32
        }
        _ => {
            let j = &jpegs[seq as usize % jpegs.len()];
            mem[..j.len()].copy_from_slice(j);
            j.len() as u32
        }
    }
}

/// What the driver makes of a format request.
fn grant(cam: &Camera, want: &PixFormat) -> PixFormat {
    let fourcc = cam
        .switches_to
        .unwrap_or(if cam.fourccs().contains(&want.fourcc) {
            want.fourcc
        } else {
            cam.formats[0].0
        });
    let sizes = cam.sizes(fourcc);
    let (width, height) = if sizes.contains(&(want.width, want.height)) {
        (want.width, want.height)
    } else {
        sizes[0]
    };
    let pad = cam.row_padding;
    let (bytesperline, sizeimage) = match &fourcc {
        b"YUYV" => (2 * width + pad, (2 * width + pad) * height),
        b"YU12" => {
            let s = width + pad;
            (s, s * height + 2 * (s / 2) * height.div_ceil(2))
        }
        _ => (0, 2 * width * height),
    };
    PixFormat {
        fourcc,
        width,
        height,
        bytesperline,
        sizeimage,
    }
}

impl V4l2 for FakeV4l2 {
    fn open(&mut self, path: &Path) -> io::Result<()> {
        self.close();
        self.settle();
        self.log.opens.push((self.clock.now(), path.into()));
        let cam = self
            .plugged
            .get(path)
            .cloned()
            .ok_or_else(|| io::Error::from_raw_os_error(libc::ENOENT))?;
        // The driver's default mode (a metadata node has none).
        let format = match cam.formats.first() {
            Some(&(fourcc, width, height)) => grant(
                &cam,
                &PixFormat {
                    fourcc,
                    width,
                    height,
                    bytesperline: 0,
                    sizeimage: 0,
                },
            ),
            None => PixFormat {
                fourcc: [0; 4],
                width: 0,
                height: 0,
                bytesperline: 0,
                sizeimage: 0,
            },
        };
        let period_ns =
            1_000_000_000 * cam.intervals[0].numerator as u64 / cam.intervals[0].denominator as u64;
        self.node = Some(Node {
            path: path.into(),
            exposure_mode: 3,
            exposure_units: cam.exposure.map_or(0, |c| c.auto),
            cam,
            gone: false,
            format,
            period_ns,
            bufs: Vec::new(),
            queued: VecDeque::new(),
            filled: VecDeque::new(),
            streaming: false,
            queue_error: false,
            next_frame_ns: 0,
            sequence: 0,
        });
        Ok(())
    }

    fn close(&mut self) {
        self.node = None;
    }

    fn query_cap(&mut self) -> io::Result<Caps> {
        let n = self.node()?;
        Ok(Caps {
            driver: n.cam.driver.into(),
            card: n.cam.card.into(),
            bus_info: n.cam.bus_info.clone(),
            caps: n.cam.caps,
        })
    }

    fn enum_format(&mut self, index: u32) -> io::Result<[u8; 4]> {
        let n = self.node()?;
        n.cam
            .fourccs()
            .get(index as usize)
            .copied()
            .ok_or_else(|| io::Error::from_raw_os_error(libc::EINVAL))
    }

    fn enum_frame_size(&mut self, fourcc: [u8; 4], index: u32) -> io::Result<FrameSize> {
        let n = self.node()?;
        if !n.cam.lists_sizes {
            return err(libc::ENOTTY);
        }
        match n.cam.sizes(fourcc).get(index as usize) {
            Some(&(width, height)) => Ok(FrameSize::Discrete { width, height }),
            None => err(libc::EINVAL),
        }
    }

    fn enum_frame_interval(
        &mut self,
        fourcc: [u8; 4],
        width: u32,
        height: u32,
        index: u32,
    ) -> io::Result<FrameInterval> {
        let n = self.node()?;
        if !n.cam.lists_sizes {
            return err(libc::ENOTTY);
        }
        if !n.cam.sizes(fourcc).contains(&(width, height)) {
            return err(libc::EINVAL);
        }
        match n.cam.intervals.get(index as usize) {
            Some(&i) => Ok(FrameInterval::Discrete(i)),
            None => err(libc::EINVAL),
        }
    }

    fn set_format(&mut self, want: &PixFormat) -> io::Result<PixFormat> {
        self.node()?;
        self.fault(Call::SetFormat)?;
        self.log.formats_asked.push(*want);
        let n = self.node()?;
        if n.streaming || !n.bufs.is_empty() {
            return err(libc::EBUSY);
        }
        n.format = grant(&n.cam, want);
        Ok(n.format)
    }

    fn set_interval(&mut self, want: Interval) -> io::Result<Interval> {
        let n = self.node()?;
        let got = *n
            .cam
            .intervals
            .iter()
            .min_by(|a, b| {
                (a.fps() - want.fps())
                    .abs()
                    .total_cmp(&(b.fps() - want.fps()).abs())
            })
            .unwrap();
        n.period_ns = 1_000_000_000 * got.numerator as u64 / got.denominator as u64;
        Ok(got)
    }

    fn set_control(&mut self, id: u32, value: i32) -> io::Result<()> {
        self.node()?;
        self.fault(Call::SetControl)?;
        self.log.controls_set.push((id, value));
        let n = self.node()?;
        let Some(c) = n.cam.exposure else {
            return err(libc::EINVAL);
        };
        match id {
            EXPOSURE_AUTO if value == EXPOSURE_MANUAL || value == 3 => n.exposure_mode = value,
            EXPOSURE_AUTO => return err(libc::EINVAL),
            EXPOSURE_AUTO_PRIORITY => {}
            // Taken only in manual mode (in an auto mode the camera's own value stands).
            EXPOSURE_ABSOLUTE if n.exposure_mode == EXPOSURE_MANUAL => {
                n.exposure_units = value.clamp(c.min, c.max)
            }
            EXPOSURE_ABSOLUTE => {}
            _ => return err(libc::EINVAL),
        }
        Ok(())
    }

    fn get_control(&mut self, id: u32) -> io::Result<i32> {
        let n = self.node()?;
        if n.cam.exposure.is_none() {
            return err(libc::EINVAL);
        }
        match id {
            EXPOSURE_AUTO => Ok(n.exposure_mode),
            EXPOSURE_ABSOLUTE => Ok((n.exposure_ns() / 100_000) as i32),
            _ => err(libc::EINVAL),
        }
    }

    fn request_buffers(&mut self, count: u32) -> io::Result<u32> {
        let n = self.node()?;
        if n.streaming {
            return err(libc::EBUSY);
        }
        let count = count.clamp(2, 8);
        let len = (n.format.sizeimage as usize).div_ceil(4096) * 4096;
        n.bufs = (0..count)
            .map(|_| Buf {
                state: BufState::Ours,
                mapped: false,
                mem: vec![0; len],
            })
            .collect();
        Ok(count)
    }

    fn map_buffer(&mut self, index: u32) -> io::Result<()> {
        let n = self.node()?;
        match n.bufs.get_mut(index as usize) {
            Some(b) => {
                b.mapped = true;
                Ok(())
            }
            None => err(libc::EINVAL),
        }
    }

    fn buffer(&self, index: u32) -> &[u8] {
        match self.node.as_ref().and_then(|n| n.bufs.get(index as usize)) {
            Some(b) if b.mapped => &b.mem,
            _ => &[],
        }
    }

    fn queue(&mut self, index: u32) -> io::Result<()> {
        self.node()?;
        self.fault(Call::Queue)?;
        let n = self.node()?;
        let state = n.bufs.get(index as usize).map(|b| (b.state, b.mapped));
        match state {
            Some((BufState::Ours, true)) => {
                n.bufs[index as usize].state = BufState::Queued;
                n.queued.push_back(index);
                Ok(())
            }
            other => {
                self.violation(format!("QBUF of buffer {index} in state {other:?}"));
                err(libc::EINVAL)
            }
        }
    }

    fn dequeue(&mut self) -> io::Result<Dequeued> {
        self.node()?;
        self.fault(Call::Dequeue)?;
        let n = self.node()?;
        if !n.streaming {
            self.violation("DQBUF while not streaming".into());
            return err(libc::EINVAL);
        }
        if n.queue_error {
            return err(libc::EIO);
        }
        match n.filled.pop_front() {
            Some(d) => {
                n.bufs[d.index as usize].state = BufState::Ours;
                Ok(d)
            }
            None => err(libc::EAGAIN),
        }
    }

    fn stream_on(&mut self) -> io::Result<()> {
        self.node()?;
        self.fault(Call::StreamOn)?;
        let now = self.clock.now();
        let n = self.node()?;
        if !n.streaming {
            n.streaming = true;
            n.next_frame_ns = now + n.cam.first_frame_ns;
        }
        self.log.stream_ons.push(now);
        Ok(())
    }

    fn stream_off(&mut self) -> io::Result<()> {
        let n = self.node()?;
        n.streaming = false;
        n.queue_error = false;
        n.queued.clear();
        n.filled.clear();
        for b in &mut n.bufs {
            b.state = BufState::Ours;
        }
        Ok(())
    }

    fn module_param(&self, module: &str, name: &str) -> Option<String> {
        self.module_params
            .get(&(module.to_string(), name.to_string()))
            .cloned()
    }

    fn poll(&mut self, timeout: Duration) -> io::Result<bool> {
        let end = self.clock.now() + timeout.as_nanos() as u64;
        // Signals and wake-ups that came while nobody polled interrupted nothing.
        let now = self.clock.now();
        self.signals.retain(|&t| t >= now);
        self.wakeups.retain(|&t| t >= now);
        loop {
            self.settle();
            let ready = match &self.node {
                None => return err(libc::EBADF),
                // An error, a hang-up, or a buffer: the next DQBUF says which.
                Some(n) => n.gone || n.queue_error || !n.streaming || !n.filled.is_empty(),
            };
            if ready {
                return Ok(true);
            }
            let now = self.clock.now();
            let t = self.next_event().map_or(end, |t| t.clamp(now, end));
            self.clock.set(t);
            if self.signals.front() == Some(&t) {
                self.signals.pop_front();
                return err(libc::EINTR);
            }
            if self.wakeups.front() == Some(&t) {
                self.wakeups.pop_front();
                return Ok(true);
            }
            if t == end {
                self.settle();
                let n = self.node.as_ref().unwrap();
                return Ok(n.gone || n.queue_error || !n.filled.is_empty());
            }
        }
    }
}
