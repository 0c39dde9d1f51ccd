//! Latency histograms and their percentiles.

use anyhow::ensure;
use hdrhistogram::Histogram;
use serde::Serialize;

/// Latency percentiles in microseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub count: u64,
}

/// Latencies in ns; bounded and allocated up front so recording allocates nothing.
pub struct Latencies(Histogram<u64>);

const MAX_LATENCY_NS: u64 = 10_000_000_000;

impl Latencies {
    pub fn new() -> Self {
        Self(Histogram::new_with_bounds(1, MAX_LATENCY_NS, 3).expect("static bounds"))
    }

    pub fn record(&mut self, from_ns: u64, to_ns: u64) {
        self.0
            .saturating_record(to_ns.saturating_sub(from_ns).clamp(1, MAX_LATENCY_NS));
    }

    pub fn percentiles(&self) -> anyhow::Result<Percentiles> {
        ensure!(!self.0.is_empty(), "no samples");
        let us = |q: f64| (self.0.value_at_quantile(q) as f64 / 100.0).round() / 10.0;
        Ok(Percentiles {
            p50: us(0.5),
            p99: us(0.99),
            p999: us(0.999),
            max: (self.0.max() as f64 / 100.0).round() / 10.0,
            count: self.0.len(),
        })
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
    pub fn new() -> Self {
        Self {
            total: Latencies::new(),
            hops: [Latencies::new(), Latencies::new()],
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
