//! The bus budget: does one control cycle fit the control period at the configured baud rate?
//!
//! A byte on an 8N1 line is 10 bits (start, 8 data, stop). The replies share the period with the commands
//! (a query's reply must be in before the next command goes out), so both directions are counted. A cycle is
//! at least every joint's target at its longest (`LA` at a limit), one broadcast `M` and one read (of a
//! position, or of a status register when one is due); the reads that fit in what is left are done
//! round-robin.

use crate::codec::{Cmd, Command};
use crate::config::{MotorConfig, NodeConfig};
use gaze_common::config::Invalid;

/// Nanoseconds one byte occupies on an 8N1 line at `baud`.
pub fn byte_ns(baud: u32) -> f64 {
    10.0 * 1e9 / baud as f64
}

/// Longest `LA` command for this node (its target at the limit with more digits).
fn worst_target_bytes(n: &NodeConfig) -> usize {
    let (lo, hi) = n.limit_counts();
    [lo, hi]
        .into_iter()
        .map(|c| Command::to(n.address, Cmd::La(c)).to_bytes().len())
        .max()
        .unwrap_or(0)
}

/// Longest `POS` query + reply for this node. The shaft can overshoot a limit a little, so the reply is
/// allowed one digit more than the limit has.
fn worst_read_bytes(n: &NodeConfig) -> usize {
    let (lo, hi) = n.limit_counts();
    let reply_digits = lo.to_string().len().max(hi.to_string().len()) + 1;
    Command::to(n.address, Cmd::Pos).to_bytes().len() + reply_digits + 2
}

/// Longest status read for this node: `OST` or `CST` (query + a bit field of up to 10 digits), or `TPOS`
/// (query + a target inside the limits).
fn worst_status_bytes(n: &NodeConfig) -> usize {
    let bits = [Cmd::Ost, Cmd::Cst]
        .map(|c| Command::to(n.address, c).to_bytes().len())
        .into_iter()
        .max()
        .unwrap_or(0)
        + STATUS_REPLY_DIGITS
        + 2;
    let (lo, hi) = n.limit_counts();
    let target_digits = lo.to_string().len().max(hi.to_string().len());
    let target = Command::to(n.address, Cmd::Tpos).to_bytes().len() + target_digits + 2;
    bits.max(target)
}

/// `u32::MAX` has 10 digits.
const STATUS_REPLY_DIGITS: usize = 10;

/// The byte budget of one control cycle, checked against the configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusBudget {
    /// Bytes the bus may carry per cycle (both directions).
    pub cycle_bytes: usize,
    /// All targets at their longest + the broadcast `M`.
    pub worst_write_bytes: usize,
    /// The longest position read (query + reply).
    pub worst_read_bytes: usize,
    /// The longest status read (query + reply).
    pub worst_status_bytes: usize,
    pub byte_ns: f64,
    /// `bus_budget` × control period, ns.
    pub cycle_ns: f64,
}

impl BusBudget {
    /// Refuses a configuration whose smallest useful cycle does not fit, with the figures.
    pub fn new(cfg: &MotorConfig) -> Result<Self, Invalid> {
        let byte_ns = byte_ns(cfg.baud);
        let cycle_ns = cfg.bus_budget * 1e9 / cfg.control_hz;
        let cycle_bytes = (cycle_ns / byte_ns).floor() as usize;
        let worst_write_bytes = cfg.nodes.iter().map(worst_target_bytes).sum::<usize>()
            + Command::broadcast(Cmd::M).to_bytes().len();
        let worst_read_bytes = cfg.nodes.iter().map(worst_read_bytes).max().unwrap_or(0);
        let worst_status_bytes = cfg.nodes.iter().map(worst_status_bytes).max().unwrap_or(0);
        let need = worst_write_bytes + worst_read_bytes.max(worst_status_bytes);
        if need > cycle_bytes {
            return Err(Invalid::new(
                "baud",
                format!(
                    "{} motors cannot fit the bus: a cycle needs {need} bytes (every target, the broadcast \
                     M and one position or status read) = {:.2} ms at {} baud, but the budget is {:.0}% of {:.2} ms \
                     = {:.2} ms ({cycle_bytes} bytes); raise baud, lower control_hz or use fewer motors",
                    cfg.nodes.len(),
                    need as f64 * byte_ns / 1e6,
                    cfg.baud,
                    cfg.bus_budget * 100.0,
                    1e3 / cfg.control_hz,
                    cycle_ns / 1e6,
                ),
            ));
        }
        Ok(Self {
            cycle_bytes,
            worst_write_bytes,
            worst_read_bytes,
            worst_status_bytes,
            byte_ns,
            cycle_ns,
        })
    }

    /// How many position reads fit after `written` bytes of commands and, if `status`, a status read
    /// (never more than `joints`).
    pub fn reads_after(&self, written: usize, status: bool, joints: usize) -> usize {
        let status_bytes = if status { self.worst_status_bytes } else { 0 };
        (self.cycle_bytes.saturating_sub(written + status_bytes) / self.worst_read_bytes.max(1))
            .min(joints)
    }

    /// Whether a status read fits after `written` bytes of commands.
    pub fn status_fits(&self, written: usize) -> bool {
        written + self.worst_status_bytes <= self.cycle_bytes
    }

    /// Wire time of `bytes`, ns.
    pub fn wire_ns(&self, bytes: usize) -> f64 {
        bytes as f64 * self.byte_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::tests::config;

    #[test]
    fn a_byte_is_ten_bits() {
        assert!((byte_ns(115200) - 86_805.6).abs() < 0.1);
        assert!((byte_ns(9600) - 1_041_666.7).abs() < 0.1);
    }

    #[test]
    fn nine_motor_budget_at_115200() {
        let c = config(9, 115200).unwrap();
        let b = BusBudget::new(&c).unwrap();
        // 0.8 × 16.667 ms / 86.8 µs = 153.6 → 153 bytes.
        assert_eq!(b.cycle_bytes, 153);
        // `1LA-44714\r` is 10 bytes × 9 + `M\r`.
        assert_eq!(b.worst_write_bytes, 92);
        // `1POS\r` + 7 digits (`-44714` + 1) + CR LF.
        assert_eq!(b.worst_read_bytes, 14);
        // `1OST\r` + 10 digits + CR LF.
        assert_eq!(b.worst_status_bytes, 17);
        assert_eq!(b.reads_after(92, false, 9), 4);
        // 153 − 92 − 17 = 44 → 3 reads of 14.
        assert_eq!(b.reads_after(92, true, 9), 3);
        assert!(b.status_fits(92));
        assert!(!b.status_fits(140));
        assert_eq!(b.reads_after(0, false, 9), 9);
        assert_eq!(b.reads_after(500, false, 9), 0);
    }

    #[test]
    fn the_smallest_bus_that_fits_is_accepted_and_one_less_is_not() {
        // At 19200 baud: 0.8 × 16.667 ms / 520.8 µs = 25 bytes: two motors (10 + 10 + 2) + a read (14) do
        // not fit, one (10 + 2 + 14 = 26) does not either; at 38400 (51 bytes) two fit, and three with a
        // status read (3 × 10 + 2 + 17 = 49).
        assert!(config(1, 19200).is_err());
        assert!(config(2, 38400).is_ok());
        assert!(config(3, 38400).is_ok());
        assert!(config(4, 38400).is_err());
    }
}
