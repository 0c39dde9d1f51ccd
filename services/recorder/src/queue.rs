//! The bounded hand-off from the receiving thread to the writer thread.
//!
//! The receiving thread must keep up with the bus whatever the disk does, so it never waits here: when the
//! writer falls behind and the queue is full, the record is dropped (the caller counts it, per channel:
//! `crate::loss`). Only the recording loses data; the publishers never see the recorder (it is one more
//! subscriber with safe overflow).

use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};

/// The sending end, owned by the receiving thread.
#[derive(Debug)]
pub struct DropQueue<T> {
    tx: SyncSender<T>,
    writer_gone: bool,
}

/// Creates a queue of `capacity` records and its receiving end for the writer thread.
pub fn drop_queue<T>(capacity: usize) -> (DropQueue<T>, Receiver<T>) {
    let (tx, rx) = sync_channel(capacity);
    (
        DropQueue {
            tx,
            writer_gone: false,
        },
        rx,
    )
}

impl<T> DropQueue<T> {
    /// Queues `item` without waiting; returns false (the item is dropped) when full or when the writer is
    /// gone.
    pub fn push(&mut self, item: T) -> bool {
        match self.tx.try_send(item) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => false,
            Err(TrySendError::Disconnected(_)) => {
                self.writer_gone = true;
                false
            }
        }
    }

    /// The writer thread has ended (its error is logged there); everything pushed since is dropped.
    pub fn writer_gone(&self) -> bool {
        self.writer_gone
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn a_full_queue_drops_instead_of_blocking() {
        let (mut q, rx) = drop_queue(4);
        let start = Instant::now();
        let accepted: Vec<bool> = (0..10).map(|i| q.push(i)).collect();
        // Generous: a blocking push would never return at all (nobody reads yet).
        assert!(start.elapsed() < Duration::from_secs(5));
        assert_eq!(
            accepted,
            [
                true, true, true, true, false, false, false, false, false, false
            ]
        );
        assert!(!q.writer_gone());
        // The writer gets the oldest records, in order; once it catches up, pushes succeed again.
        let got: Vec<i32> = rx.try_iter().collect();
        assert_eq!(got, [0, 1, 2, 3]);
        assert!(q.push(10));
        assert_eq!(rx.recv().unwrap(), 10);
    }

    #[test]
    fn a_dead_writer_drops_and_says_so() {
        let (mut q, rx) = drop_queue(4);
        drop(rx);
        assert!(!q.push(1));
        assert!(q.writer_gone());
    }
}
