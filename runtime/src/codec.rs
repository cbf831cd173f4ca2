//! Binary encoding of a [`TaskMonitor`] (histograms in HdrHistogram V2,
//! counters and recorded misses), so a child process can ship its monitors
//! to the supervisor. Not for the hot path: allocates.

use crate::deadline::{Miss, MissCause, TaskMonitor};
use crate::histogram::{HistogramCodecError, deserialize_histogram, serialize_histogram};

/// A monitor could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum MonitorCodecError {
    /// A histogram inside the record is not valid V2.
    #[error(transparent)]
    Histogram(#[from] HistogramCodecError),
    /// The bytes end early (offset).
    #[error("truncated monitor record at byte {0}")]
    Truncated(usize),
    /// A field holds an impossible value.
    #[error("invalid monitor record: {0}")]
    Invalid(&'static str),
}

/// Appends `v` little-endian.
pub fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// Appends `b` with a u64 length prefix (read back by [`Reader::bytes`]).
pub fn put_bytes(out: &mut Vec<u8>, b: &[u8]) {
    put_u64(out, b.len() as u64);
    out.extend_from_slice(b);
}

/// Reads little-endian fields from a byte slice.
#[derive(Debug)]
pub struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    /// A reader at the start of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, at: 0 }
    }
    /// Whether everything was read.
    pub fn is_empty(&self) -> bool {
        self.at >= self.bytes.len()
    }
    /// The next `n` bytes.
    pub fn take(&mut self, n: usize) -> Result<&'a [u8], MonitorCodecError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        let end = end.ok_or(MonitorCodecError::Truncated(self.at))?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    /// The next u64.
    pub fn u64(&mut self) -> Result<u64, MonitorCodecError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    /// A length-prefixed byte string.
    pub fn bytes(&mut self) -> Result<&'a [u8], MonitorCodecError> {
        let n = self.u64()? as usize;
        self.take(n)
    }
}

/// A [`MissCause`] as a number (stable across versions of this crate).
pub fn cause_code(c: MissCause) -> u64 {
    match c {
        MissCause::LateWakeup => 0,
        MissCause::Descheduled => 1,
        MissCause::LateInputs => 2,
        MissCause::SlowExecution => 3,
        MissCause::Stalled => 4,
        MissCause::UpstreamPreempted => 5,
        MissCause::HostStall => 6,
        MissCause::CoreBusy => 7,
    }
}

/// The [`MissCause`] of [`cause_code`]'s number.
pub fn cause_from_code(code: u64) -> Option<MissCause> {
    cause_from(code).ok()
}

fn cause_from(code: u64) -> Result<MissCause, MonitorCodecError> {
    Ok(match code {
        0 => MissCause::LateWakeup,
        1 => MissCause::Descheduled,
        2 => MissCause::LateInputs,
        3 => MissCause::SlowExecution,
        4 => MissCause::Stalled,
        5 => MissCause::UpstreamPreempted,
        6 => MissCause::HostStall,
        7 => MissCause::CoreBusy,
        _ => return Err(MonitorCodecError::Invalid("miss cause")),
    })
}

impl TaskMonitor {
    /// Appends this monitor's encoding to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), HistogramCodecError> {
        put_bytes(out, self.name().as_bytes());
        for h in [
            &self.wakeup,
            &self.input_wait,
            &self.execution,
            &self.completion,
        ] {
            put_bytes(out, &serialize_histogram(h)?);
        }
        let (ticks, missed, preempted, overruns) = (
            self.ticks(),
            self.missed(),
            self.preempted(),
            self.overruns(),
        );
        for v in [ticks, missed, preempted, overruns] {
            put_u64(out, v);
        }
        put_u64(out, self.first_misses().len() as u64);
        for m in self.first_misses() {
            for v in [
                m.tick,
                cause_code(m.cause),
                m.lateness_ns,
                m.wakeup_ns,
                m.input_wait_ns,
                m.wall_ns,
                m.cpu_ns,
                m.involuntary_switches,
                m.stalled_ns,
                m.core_busy_ns,
            ] {
                put_u64(out, v);
            }
        }
        Ok(())
    }

    /// Decodes one monitor written by [`TaskMonitor::encode`].
    pub fn decode(r: &mut Reader<'_>) -> Result<Self, MonitorCodecError> {
        let name = std::str::from_utf8(r.bytes()?)
            .map_err(|_| MonitorCodecError::Invalid("task name"))?
            .to_owned();
        let mut m = TaskMonitor::new(&name);
        m.wakeup = deserialize_histogram(r.bytes()?)?;
        m.input_wait = deserialize_histogram(r.bytes()?)?;
        m.execution = deserialize_histogram(r.bytes()?)?;
        m.completion = deserialize_histogram(r.bytes()?)?;
        let (ticks, missed, preempted, overruns) = (r.u64()?, r.u64()?, r.u64()?, r.u64()?);
        let n = r.u64()? as usize;
        let mut misses = Vec::with_capacity(n.min(1024));
        for _ in 0..n {
            let tick = r.u64()?;
            let cause = cause_from(r.u64()?)?;
            misses.push(Miss {
                tick,
                class: cause.class(),
                cause,
                lateness_ns: r.u64()?,
                wakeup_ns: r.u64()?,
                input_wait_ns: r.u64()?,
                wall_ns: r.u64()?,
                cpu_ns: r.u64()?,
                involuntary_switches: r.u64()?,
                stalled_ns: r.u64()?,
                core_busy_ns: r.u64()?,
            });
        }
        m.restore_counters(ticks, missed, preempted, overruns, &misses);
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::deadline::TickTiming;

    #[test]
    fn monitor_roundtrips_with_misses() {
        let mut m = TaskMonitor::new("agent/3");
        for k in 0..100u64 {
            let late = if k % 10 == 0 { 2_000_000 } else { 0 };
            m.record(&TickTiming {
                tick: k,
                frame_start: k * 1_000_000,
                planned_start: k * 1_000_000,
                woke_at: k * 1_000_000 + 5_000 + late,
                inputs_ready_at: k * 1_000_000 + 9_000 + late,
                finished_at: k * 1_000_000 + 12_000 + late,
                deadline: k * 1_000_000 + 700_000,
                cpu_time: 7_000,
                involuntary_switches: 0,
                stalled_ns: 0,
                core_busy_ns: 0,
                core_busy_after_wake_ns: 0,
                finish_set_by_inputs: false,
            });
        }
        let mut bytes = Vec::new();
        m.encode(&mut bytes).unwrap();
        let d = TaskMonitor::decode(&mut Reader::new(&bytes)).unwrap();
        assert_eq!(d.name(), "agent/3");
        assert_eq!(
            (d.ticks(), d.missed(), d.preempted(), d.overruns()),
            (100, 10, 10, 0)
        );
        assert_eq!(d.first_misses(), m.first_misses());
        assert_eq!(d.wakeup, m.wakeup);
        assert_eq!(d.completion, m.completion);
        assert!(TaskMonitor::decode(&mut Reader::new(&bytes[..bytes.len() - 3])).is_err());
    }
}
