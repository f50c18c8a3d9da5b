//! What a live stream counts: packets in, dropped and why, frames out, and the latency from a
//! packet's arrival to its frame's send, in a fixed-size histogram (memory stays flat however
//! long the stream runs).

use std::collections::BTreeMap;
use std::fmt;
use std::time::Duration;

/// Latency histogram bucket width.
const BUCKET: Duration = Duration::from_micros(10);

/// Buckets: 10 µs each up to 1 s; slower frames land in the last.
const BUCKETS: usize = 100_000;

/// Latencies of frames, in 10 µs buckets up to one second.
#[derive(Clone)]
pub struct Latency {
    counts: Vec<u64>,
    total: u64,
    max: Duration,
}

impl Default for Latency {
    fn default() -> Self {
        Latency { counts: vec![0; BUCKETS], total: 0, max: Duration::ZERO }
    }
}

impl fmt::Debug for Latency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Latency({self})")
    }
}

impl Latency {
    /// Counts one frame's latency.
    pub fn record(&mut self, latency: Duration) {
        let bucket = (latency.as_nanos() / BUCKET.as_nanos()) as usize;
        self.counts[bucket.min(BUCKETS - 1)] += 1;
        self.total += 1;
        self.max = self.max.max(latency);
    }

    /// Frames counted.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// The latency `q` of the frames are at or under (`q` in `[0, 1]`), to the bucket's upper
    /// edge; zero before any frame.
    pub fn quantile(&self, q: f64) -> Duration {
        if self.total == 0 {
            return Duration::ZERO;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                // The last bucket holds everything slower: its edge is the slowest frame.
                if i == BUCKETS - 1 {
                    return self.max;
                }
                return (BUCKET * (i as u32 + 1)).min(self.max);
            }
        }
        self.max
    }

    /// The slowest frame.
    pub fn max(&self) -> Duration {
        self.max
    }
}

impl fmt::Display for Latency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        write!(
            f,
            "p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            ms(self.quantile(0.5)),
            ms(self.quantile(0.99)),
            ms(self.max)
        )
    }
}

/// A live stream's counts.
#[derive(Debug, Clone, Default)]
pub struct Stats {
    /// Datagrams received.
    pub packets_in: u64,
    /// Datagrams or frames dropped, by reason.
    pub dropped: BTreeMap<&'static str, u64>,
    /// Frames retargeted and sent.
    pub frames_out: u64,
    /// Arrival to send, per frame out.
    pub latency: Latency,
}

impl Stats {
    /// Counts one drop for `reason`.
    pub fn drop(&mut self, reason: &'static str) {
        *self.dropped.entry(reason).or_default() += 1;
    }

    /// All drops.
    pub fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }
}

impl fmt::Display for Stats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} packets in, {} dropped", self.packets_in, self.dropped_total())?;
        if !self.dropped.is_empty() {
            let why: Vec<String> = self.dropped.iter().map(|(r, n)| format!("{n} {r}")).collect();
            write!(f, " ({})", why.join(", "))?;
        }
        write!(f, ", {} frames out", self.frames_out)?;
        if self.latency.count() > 0 {
            write!(f, ", latency {}", self.latency)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_a_sorted_list() {
        let mut latency = Latency::default();
        let mut all: Vec<Duration> = (0..1000u64).map(|i| Duration::from_micros((i * 7919) % 5000)).collect();
        for &d in &all {
            latency.record(d);
        }
        all.sort();
        for q in [0.5, 0.9, 0.99] {
            let exact = all[(q * all.len() as f64).ceil() as usize - 1];
            let got = latency.quantile(q);
            assert!(got >= exact && got <= exact + BUCKET, "q {q}: {got:?} vs {exact:?}");
        }
        assert_eq!(latency.max(), *all.last().unwrap());
        latency.record(Duration::from_secs(5));
        assert_eq!(latency.quantile(1.0), Duration::from_secs(5));
    }
}
