//! Latencies and their percentiles (`gaze_eval::percentiles`, nearest rank), µs.

pub use gaze_eval::percentiles::Percentiles;
use serde::Serialize;

/// Latencies, recorded in ns and reported in µs. Room for the expected count is taken up front, so that
/// recording in a measuring loop does not allocate.
pub struct Latencies(Vec<f64>);

impl Latencies {
    pub fn with_capacity(samples: usize) -> Self {
        Self(Vec::with_capacity(samples))
    }

    pub fn record(&mut self, from_ns: u64, to_ns: u64) {
        self.0.push(to_ns.saturating_sub(from_ns) as f64 * 1e-3);
    }

    pub fn percentiles(&self) -> anyhow::Result<Percentiles> {
        Percentiles::of(&self.0).ok_or_else(|| anyhow::anyhow!("no samples"))
    }
}

/// One relay measurement: source → sink, and each hop (the relay stamps the probe when it receives it).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct HopCase {
    #[serde(flatten)]
    pub total: Percentiles,
    /// source → relay, relay → sink.
    pub hops_us: [Percentiles; 2],
}

/// Records a relayed message: sent by the source, received by the relay, received by the sink.
pub struct HopLatencies {
    total: Latencies,
    hops: [Latencies; 2],
}

impl HopLatencies {
    pub fn with_capacity(samples: usize) -> Self {
        Self {
            total: Latencies::with_capacity(samples),
            hops: [
                Latencies::with_capacity(samples),
                Latencies::with_capacity(samples),
            ],
        }
    }

    pub fn record(&mut self, sent_ns: u64, relayed_ns: u64, received_ns: u64) {
        self.total.record(sent_ns, received_ns);
        self.hops[0].record(sent_ns, relayed_ns);
        self.hops[1].record(relayed_ns, received_ns);
    }

    pub fn case(&self) -> anyhow::Result<HopCase> {
        Ok(HopCase {
            total: self.total.percentiles()?,
            hops_us: [self.hops[0].percentiles()?, self.hops[1].percentiles()?],
        })
    }
}
