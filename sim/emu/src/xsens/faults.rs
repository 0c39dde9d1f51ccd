//! Faults the emulator puts on the line on demand, deterministically: for each measurement slot, whether the
//! frame goes out clean, after garbage, with a bad checksum, cut short, or not at all.

use super::wire::PREAMBLE;

/// A fault the emulator can put on the line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Fault {
    /// Bytes without a preamble before a good frame.
    Garbage,
    /// A frame with a wrong checksum (its sample is lost).
    BadChecksum,
    /// A frame cut in the middle of its data, the next frame following at once (its sample is lost).
    Truncate,
    /// Nothing for `silence_slots` periods (those samples are lost; the counter runs on).
    Silence,
}

/// What goes out in one measurement slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    Good,
    GoodAfterGarbage,
    BadChecksum,
    Truncated,
    Silent,
}

impl Slot {
    /// The host gets this slot's sample.
    pub fn delivers(self) -> bool {
        matches!(self, Slot::Good | Slot::GoodAfterGarbage)
    }
}

/// Deterministic faults: slot k (counted over the host's measurement sessions) gets the next fault of
/// `kinds` in turn when k is a positive multiple of `every`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FaultPlan {
    pub every: u64,
    pub kinds: Vec<Fault>,
    pub silence_slots: u64,
}

impl FaultPlan {
    fn fault_at(&self, k: u64) -> Option<Fault> {
        if self.every == 0 || self.kinds.is_empty() || k == 0 || !k.is_multiple_of(self.every) {
            return None;
        }
        Some(self.kinds[((k / self.every - 1) % self.kinds.len() as u64) as usize])
    }

    /// What slot `k` carries.
    pub fn slot(&self, k: u64) -> Slot {
        // A silence that started at or before k and still lasts.
        let silenced = (0..self.silence_slots.min(self.every))
            .any(|back| k >= back && self.fault_at(k - back) == Some(Fault::Silence));
        if silenced {
            return Slot::Silent;
        }
        match self.fault_at(k) {
            None => Slot::Good,
            Some(Fault::Garbage) => Slot::GoodAfterGarbage,
            Some(Fault::BadChecksum) => Slot::BadChecksum,
            Some(Fault::Truncate) => Slot::Truncated,
            Some(Fault::Silence) => Slot::Silent,
        }
    }
}

/// Garbage for slot `k`: 5–20 bytes, never a preamble, different each time.
pub fn garbage(k: u64) -> Vec<u8> {
    let mut x = k.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let n = 5 + (k % 16) as usize;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            match (x >> 24) as u8 {
                PREAMBLE => 0x00,
                b => b,
            }
        })
        .collect()
}

/// Applies a slot's fault to its frame: the bytes to write.
pub fn corrupt(slot: Slot, k: u64, frame: Vec<u8>) -> Vec<u8> {
    match slot {
        Slot::Good => frame,
        Slot::GoodAfterGarbage => [garbage(k), frame].concat(),
        Slot::BadChecksum => {
            let mut f = frame;
            *f.last_mut().expect("a frame") ^= 0x5A;
            f
        }
        // Header and half the data: the next frame's preamble lands inside the announced length.
        Slot::Truncated => {
            let header = if frame[3] == 0xFF { 6 } else { 4 };
            let data = frame.len() - header - 1;
            frame[..header + data / 2].to_vec()
        }
        Slot::Silent => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_plan_rotates_and_silences_spans() {
        let plan = FaultPlan {
            every: 10,
            kinds: vec![
                Fault::Garbage,
                Fault::BadChecksum,
                Fault::Truncate,
                Fault::Silence,
            ],
            silence_slots: 3,
        };
        let slots: Vec<Slot> = (0..45).map(|k| plan.slot(k)).collect();
        assert_eq!(slots[0], Slot::Good);
        assert_eq!(slots[10], Slot::GoodAfterGarbage);
        assert_eq!(slots[20], Slot::BadChecksum);
        assert_eq!(slots[30], Slot::Truncated);
        assert_eq!(
            &slots[39..44],
            &[
                Slot::Good,
                Slot::Silent,
                Slot::Silent,
                Slot::Silent,
                Slot::Good
            ]
        );
        assert!(garbage(7).iter().all(|b| *b != PREAMBLE));
    }

    #[test]
    fn corrupted_frames_are_what_they_say() {
        let frame = super::super::wire::message(0x32, &[1, 2, 3, 4, 5, 6]);
        assert_eq!(corrupt(Slot::Good, 3, frame.clone()), frame);
        assert_eq!(
            corrupt(Slot::GoodAfterGarbage, 3, frame.clone()),
            [garbage(3), frame.clone()].concat()
        );
        let bad = corrupt(Slot::BadChecksum, 3, frame.clone());
        assert_eq!(bad.len(), frame.len());
        assert_ne!(bad.last(), frame.last());
        assert_eq!(corrupt(Slot::Truncated, 3, frame.clone()), &frame[..4 + 3]);
        assert!(corrupt(Slot::Silent, 3, frame).is_empty());
    }
}
