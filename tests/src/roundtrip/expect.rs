//! The checker's expectations: per stream, the index of the next message, which must equal the generator's
//! output for that index (`crate`'s message functions).

use anyhow::{Result, ensure};

/// The next expected index of one stream.
pub struct Expect {
    pub next: u64,
    pub name: &'static str,
}

impl Expect {
    pub fn new(name: &'static str) -> Self {
        Self { next: 1, name }
    }

    /// Checks `got` against `want(next)` and moves on to the next index.
    pub fn check<T: PartialEq + std::fmt::Debug>(
        &mut self,
        got: &T,
        want: impl Fn(u64) -> T,
    ) -> Result<()> {
        let expected = want(self.next);
        ensure!(
            *got == expected,
            "{} #{}: got {got:?}, want {expected:?}",
            self.name,
            self.next
        );
        self.next += 1;
        Ok(())
    }
}

/// Every stream of a round: one message of each type, a frame from each camera, and a control request.
pub struct Streams {
    pub imu: Expect,
    pub target: Expect,
    pub eye: Expect,
    pub neck: Expect,
    pub motor: Expect,
    pub health: Expect,
    pub truth: Expect,
    /// Left, right.
    pub frames: [Expect; 2],
    pub control: Expect,
}

impl Streams {
    pub fn new() -> Self {
        Self {
            imu: Expect::new("imu"),
            target: Expect::new("target"),
            eye: Expect::new("eye_command"),
            neck: Expect::new("neck_command"),
            motor: Expect::new("motor_state"),
            health: Expect::new("health"),
            truth: Expect::new("truth"),
            frames: [Expect::new("camera/left"), Expect::new("camera/right")],
            control: Expect::new("control"),
        }
    }

    /// Rounds whose every message has arrived.
    pub fn rounds_done(&self) -> u64 {
        [
            &self.imu,
            &self.target,
            &self.eye,
            &self.neck,
            &self.motor,
            &self.health,
            &self.truth,
            &self.frames[0],
            &self.frames[1],
            &self.control,
        ]
        .iter()
        .map(|e| e.next - 1)
        .min()
        .unwrap_or(0)
    }

    /// Nothing has arrived from the sender yet (it may not have heard the checker is ready).
    pub fn nothing_heard(&self) -> bool {
        self.imu.next == 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_must_come_in_order_and_equal_the_generators() {
        let mut e = Expect::new("imu");
        assert!(e.check(&crate::imu(1), crate::imu).is_ok());
        assert!(e.check(&crate::imu(2), crate::imu).is_ok());
        let err = e.check(&crate::imu(4), crate::imu).unwrap_err();
        assert!(err.to_string().starts_with("imu #3: got"), "{err}");
        assert_eq!(e.next, 3, "a wrong message does not advance the stream");
        let mut changed = crate::imu(3);
        changed.gyr[1] += 1e-12;
        assert!(e.check(&changed, crate::imu).is_err(), "one field differs");
    }

    #[test]
    fn a_round_is_done_when_its_slowest_stream_has_arrived() {
        let mut s = Streams::new();
        assert_eq!(s.rounds_done(), 0);
        assert!(s.nothing_heard());
        for e in [
            &mut s.imu,
            &mut s.target,
            &mut s.eye,
            &mut s.neck,
            &mut s.motor,
            &mut s.health,
            &mut s.truth,
            &mut s.frames[0],
            &mut s.control,
        ] {
            e.next = 4;
        }
        assert_eq!(s.rounds_done(), 0, "no right frame yet");
        s.frames[1].next = 3;
        assert_eq!(s.rounds_done(), 2);
        assert!(!s.nothing_heard());
    }
}
