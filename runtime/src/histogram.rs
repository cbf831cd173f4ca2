//! Latency histograms: construction, percentile summaries, the `.hgrm`
//! percentile-distribution text and a binary codec for shipping histograms
//! between processes.

use std::io;

use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};

/// Lowest discernible value, ns.
pub const LOWEST_NS: u64 = 1;
/// Highest trackable value, ns (10 s; larger values saturate).
pub const HIGHEST_NS: u64 = 10_000_000_000;
/// Significant decimal digits.
pub const SIGFIG: u8 = 3;

/// A fixed-size ns histogram (1 ns..=10 s, 3 digits). Recording with
/// `saturating_record` never allocates.
pub fn new_histogram() -> Histogram<u64> {
    match Histogram::new_with_bounds(LOWEST_NS, HIGHEST_NS, SIGFIG) {
        Ok(h) => h,
        // The bounds are constants that hdrhistogram accepts.
        Err(e) => unreachable!("constant histogram bounds rejected: {e}"),
    }
}

/// Summary percentiles in µs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percentiles {
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
}

/// p50/p99/p99.9/max of a ns histogram, in µs (zeros when empty).
pub fn percentiles(h: &Histogram<u64>) -> Percentiles {
    if h.is_empty() {
        return Percentiles::default();
    }
    let us = |ns: u64| ns as f64 / 1000.0;
    Percentiles {
        p50_us: us(h.value_at_quantile(0.5)),
        p99_us: us(h.value_at_quantile(0.99)),
        p999_us: us(h.value_at_quantile(0.999)),
        max_us: us(h.max()),
    }
}

/// Writes `h` (ns) as HdrHistogram percentile-distribution text (`.hgrm`, as
/// `HistogramLogProcessor`/`outputPercentileDistribution` print it) with
/// values in µs (scaling ratio 1000) and 5 ticks per half distance.
pub fn write_hgrm<W: io::Write>(h: &Histogram<u64>, out: &mut W) -> io::Result<()> {
    const SCALE: f64 = 1000.0;
    writeln!(
        out,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    )?;
    let mut total = 0u64;
    if !h.is_empty() {
        for v in h.iter_quantiles(5) {
            total += v.count_since_last_iteration();
            let q = v.quantile_iterated_to();
            let value = h.highest_equivalent(v.value_iterated_to()) as f64 / SCALE;
            if q < 1.0 {
                writeln!(
                    out,
                    "{value:12.3} {q:2.12} {total:10} {:14.2}",
                    1.0 / (1.0 - q)
                )?;
            } else {
                writeln!(out, "{value:12.3} {q:2.12} {total:10}")?;
            }
        }
    }
    let (mean, stdev, max) = if h.is_empty() {
        (0.0, 0.0, 0.0)
    } else {
        (h.mean() / SCALE, h.stdev() / SCALE, h.max() as f64 / SCALE)
    };
    writeln!(
        out,
        "#[Mean    = {mean:12.3}, StdDeviation   = {stdev:12.3}]"
    )?;
    writeln!(
        out,
        "#[Max     = {max:12.3}, Total count    = {:12}]",
        h.len()
    )?;
    writeln!(
        out,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.buckets(),
        h.distinct_values()
    )
}

/// A histogram could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum HistogramCodecError {
    /// V2 serialisation failed.
    #[error("cannot serialise histogram: {0:?}")]
    Serialize(hdrhistogram::serialization::V2SerializeError),
    /// The bytes are not a V2 histogram.
    #[error("cannot deserialise histogram: {0:?}")]
    Deserialize(hdrhistogram::serialization::DeserializeError),
}

/// Encodes a histogram in HdrHistogram's V2 binary format (portable; what a
/// child process ships to its supervisor). Allocates: not for the hot path.
pub fn serialize_histogram(h: &Histogram<u64>) -> Result<Vec<u8>, HistogramCodecError> {
    let mut buf = Vec::new();
    V2Serializer::new()
        .serialize(h, &mut buf)
        .map_err(HistogramCodecError::Serialize)?;
    Ok(buf)
}

/// Decodes bytes written by [`serialize_histogram`] (or any V2 / V2-deflate encoder).
pub fn deserialize_histogram(mut bytes: &[u8]) -> Result<Histogram<u64>, HistogramCodecError> {
    Deserializer::new()
        .deserialize(&mut bytes)
        .map_err(HistogramCodecError::Deserialize)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Histogram<u64> {
        let mut h = new_histogram();
        for i in 1..=10_000u64 {
            h.saturating_record(i * 997 % 50_000 + 1_000);
        }
        h.saturating_record(3_000_000);
        h.saturating_record(u64::MAX); // saturates at 10 s
        h
    }

    #[test]
    fn hgrm_output_parses_and_is_monotone() {
        let h = sample();
        let mut out = Vec::new();
        write_hgrm(&h, &mut out).expect("write to a Vec");
        let text = String::from_utf8(out).expect("utf-8");
        let mut lines = text.lines();
        let header: Vec<&str> = lines
            .next()
            .unwrap_or_default()
            .split_whitespace()
            .collect();
        assert_eq!(
            header,
            ["Value", "Percentile", "TotalCount", "1/(1-Percentile)"]
        );
        let (mut last_q, mut last_v, mut last_n, mut rows) = (0.0f64, 0.0f64, 0u64, 0);
        for line in lines.filter(|l| !l.is_empty() && !l.starts_with('#')) {
            let cols: Vec<&str> = line.split_whitespace().collect();
            assert!(cols.len() == 4 || cols.len() == 3, "bad row {line:?}");
            let v: f64 = cols[0].parse().expect("value");
            let q: f64 = cols[1].parse().expect("percentile");
            let n: u64 = cols[2].parse().expect("count");
            assert!(
                v >= last_v && q >= last_q && n >= last_n,
                "not monotone at {line:?}"
            );
            (last_v, last_q, last_n) = (v, q, n);
            rows += 1;
        }
        assert!(rows > 10);
        assert_eq!(last_q, 1.0);
        assert_eq!(last_n, h.len());
        assert!(text.contains("#[Max     ="));
    }

    #[test]
    fn serialise_roundtrip() {
        let h = sample();
        let bytes = serialize_histogram(&h).expect("serialise");
        let back = deserialize_histogram(&bytes).expect("deserialise");
        assert_eq!(back, h);
        let mut merged = new_histogram();
        merged.add(&back).expect("same bounds");
        merged.add(&h).expect("same bounds");
        assert_eq!(merged.len(), 2 * h.len());
        assert!(deserialize_histogram(&[1, 2, 3]).is_err());
    }

    #[test]
    fn percentiles_in_us() {
        let mut h = new_histogram();
        for v in 1..=1000u64 {
            h.saturating_record(v * 1000);
        }
        let p = percentiles(&h);
        assert!((p.p50_us - 500.0).abs() < 1.0, "{p:?}");
        assert!((p.max_us - 1000.0).abs() < 1.0, "{p:?}");
        assert_eq!(percentiles(&new_histogram()), Percentiles::default());
    }
}
