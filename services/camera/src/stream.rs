//! The capture's ring of memory-mapped buffers, kept by us rather than trusted to a library: every buffer is
//! queued to the driver except the one we hold (dequeued, being read), and we know which that is. Each
//! `next` gives the held buffer back (QBUF), takes a filled one (DQBUF, non-blocking; poll only if none is
//! ready), and if several are filled, keeps the newest and gives the older ones back.
//!
//! Errors: a signal (EINTR) makes an ioctl again, or returns an idle wait from poll (so the service can see
//! a termination request); an unplug-class errno loses the stream (reopen); any other error of the buffer
//! calls (EIO: the driver put its queue in error; EINVAL: it and we disagree on a buffer) restarts the
//! stream in place — STREAMOFF, every buffer queued again, STREAMON — once; if it fails again before a
//! frame, the stream is lost.

use crate::device::{Dequeued, V4l2};
use crate::errno::{again, interrupted, not_ready, unplugged};
use std::io;
use std::time::Duration;

/// What `next` gave.
#[derive(Debug)]
pub enum Next {
    /// A filled buffer, now held; `skipped`: older filled buffers given back unread.
    Frame { buf: Dequeued, skipped: u32 },
    /// Nothing within the wait, or a signal cut it short.
    Idle,
    /// The stream broke (why) and was restarted in place.
    Restarted(io::Error),
}

/// The stream cannot go on on this device: which call, and its error.
#[derive(Debug)]
pub struct Lost {
    pub what: &'static str,
    pub source: io::Error,
}

fn lost(what: &'static str) -> impl FnOnce(io::Error) -> Lost {
    move |source| Lost { what, source }
}

#[derive(Debug)]
pub struct MmapStream {
    count: u32,
    held: Option<u32>,
    /// Restarted since the last frame: a second failure is not worth another restart.
    restarted: bool,
}

impl MmapStream {
    /// Starts streaming on a device whose `count` buffers are requested and mapped: all queued, STREAMON.
    pub fn start<D: V4l2>(dev: &mut D, count: u32) -> io::Result<Self> {
        let s = Self {
            count,
            held: None,
            restarted: false,
        };
        s.queue_all_and_start(dev)?;
        Ok(s)
    }

    fn queue_all_and_start<D: V4l2>(&self, dev: &mut D) -> io::Result<()> {
        for i in 0..self.count {
            again(|| dev.queue(i))?;
        }
        again(|| dev.stream_on())
    }

    /// Waits up to `wait` for the next frame (see the module comment).
    pub fn next<D: V4l2>(&mut self, dev: &mut D, wait: Duration) -> Result<Next, Lost> {
        // The caller is done with the last frame's buffer.
        if let Some(i) = self.held.take()
            && let Err(e) = again(|| dev.queue(i))
        {
            return self.broken(dev, "queue a buffer", e);
        }
        let first = match Self::take_filled(dev) {
            Ok(Some(b)) => b,
            Ok(None) => match dev.poll(wait) {
                Ok(true) => match Self::take_filled(dev) {
                    Ok(Some(b)) => b,
                    // Woken without a buffer (a spurious wake-up).
                    Ok(None) => return Ok(Next::Idle),
                    Err(e) => return self.broken(dev, "dequeue a buffer", e),
                },
                Ok(false) => return Ok(Next::Idle),
                Err(e) if interrupted(&e) => return Ok(Next::Idle),
                Err(e) => return Err(lost("poll the device")(e)),
            },
            Err(e) => return self.broken(dev, "dequeue a buffer", e),
        };
        // After a stall several may be filled: publish the newest, give the others back. (An error here is
        // met again by the next call's DQBUF, after this frame.)
        let mut newest = first;
        let mut skipped = 0;
        while let Ok(Some(newer)) = Self::take_filled(dev) {
            if let Err(e) = again(|| dev.queue(newest.index)) {
                return self.broken(dev, "queue a buffer", e);
            }
            newest = newer;
            skipped += 1;
        }
        self.held = Some(newest.index);
        self.restarted = false;
        Ok(Next::Frame {
            buf: newest,
            skipped,
        })
    }

    /// A filled buffer if there is one (None: EAGAIN, nothing filled yet).
    fn take_filled<D: V4l2>(dev: &mut D) -> io::Result<Option<Dequeued>> {
        match again(|| dev.dequeue()) {
            Ok(b) => Ok(Some(b)),
            Err(e) if not_ready(&e) => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// A buffer call failed: the stream is lost if the device is gone or a restart already failed, else
    /// it is restarted in place.
    fn broken<D: V4l2>(
        &mut self,
        dev: &mut D,
        what: &'static str,
        e: io::Error,
    ) -> Result<Next, Lost> {
        if unplugged(&e) || self.restarted {
            return Err(lost(what)(e));
        }
        // STREAMOFF gives every buffer back to us, the held one included.
        again(|| dev.stream_off()).map_err(lost("stop the stream"))?;
        self.held = None;
        self.queue_all_and_start(dev)
            .map_err(lost("restart the stream"))?;
        self.restarted = true;
        Ok(Next::Restarted(e))
    }
}
