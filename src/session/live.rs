//! What a live run measures: the latency from a frame's arrival to its posture going out, the stream's
//! frame period, and the one-line status printed every second. Kept in constant memory (a fixed
//! histogram), however long the performance lasts.

use super::{Session, StageCounters};
use std::time::Instant;

/// The stream's mean frame interval, from the arrival clock (the device's own clock need not run at
/// wall-clock speed: an emulator may replay a 100 Hz take at 240 Hz). Known after 64 frames.
#[derive(Default)]
pub struct PeriodEstimate {
    first: Option<Instant>,
    last: Option<Instant>,
    frames: u64,
}

impl PeriodEstimate {
    pub fn add(&mut self, arrival: Instant) {
        self.first.get_or_insert(arrival);
        self.last = Some(arrival);
        self.frames += 1;
    }
    pub fn seconds(&self) -> Option<f64> {
        match (self.first, self.last) {
            (Some(first), Some(last)) if self.frames >= 64 => {
                Some(last.saturating_duration_since(first).as_secs_f64() / (self.frames - 1) as f64)
            }
            _ => None,
        }
    }
}

/// The live status line: counters since the previous line, so the figures are for the last second.
#[derive(Default)]
pub struct StatusLine {
    frames: usize,
    stages: StageCounters,
    latencies: LatencyHistogram,
}

impl StatusLine {
    pub fn line(&mut self, session: &Session, latencies: &LatencyHistogram, seconds: f64, late: u64) -> String {
        let n = latencies.count() as usize;
        let new = n.saturating_sub(self.frames).max(1) as f64;
        let st = &session.stages;
        let old = &self.stages;
        let p99 = latencies.since(&self.latencies).percentile(0.99);
        let line = format!(
            "{n} frames  {:.0} fps  latency p99 {:.0} us  per frame: acquire {:.0} recipe {:.0} solve {:.0} sinks {:.0} us  late {late}  recipe generation {}{}{}",
            (n - self.frames.min(n)) as f64 / seconds.max(1e-9),
            if p99.is_finite() { p99 } else { 0.0 },
            (st.acquire_us - old.acquire_us) / new,
            (st.recipe_us - old.recipe_us) / new,
            (st.solve_us - old.solve_us) / new,
            (st.sinks_us - old.sinks_us) / new,
            session.recipe.generation(),
            if session.errors.is_empty() { String::new() } else { format!("  errors {}", session.errors.len()) },
            suspended_text(session),
        );
        self.frames = n;
        self.stages = st.clone();
        self.latencies.clone_from(latencies);
        line
    }
}

/// "  suspended: on_frame" while a recipe callback is suspended for overrunning its budget.
fn suspended_text(session: &Session) -> String {
    let suspended = session.recipe.suspended_callbacks();
    if suspended.is_empty() {
        return String::new();
    }
    let names: Vec<&str> = suspended.iter().map(|c| c.name()).collect();
    format!("  suspended: {} (until the recipe is reloaded)", names.join(", "))
}

/// Latencies in 1 µs bins up to 20 ms, then 1 ms bins up to 2 s (longer ones share the last bin):
/// percentiles at 1 µs resolution where it matters, in constant memory however long the
/// performance lasts.
#[derive(Clone)]
pub struct LatencyHistogram {
    bins: Vec<u32>,
    pub max_us: f64,
}

const FINE_BINS: usize = 20_000;
const LATENCY_BINS: usize = FINE_BINS + 1_980;

/// The bin of a latency in microseconds, and the upper edge of a bin.
fn latency_bin(us: f64) -> usize {
    if !(us.is_finite() && us > 0.0) {
        0
    } else if us < FINE_BINS as f64 {
        us as usize
    } else {
        (FINE_BINS + ((us - FINE_BINS as f64) / 1000.0) as usize).min(LATENCY_BINS - 1)
    }
}

fn latency_bin_top_us(bin: usize) -> f64 {
    if bin < FINE_BINS {
        (bin + 1) as f64
    } else {
        (FINE_BINS + (bin - FINE_BINS + 1) * 1000) as f64
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram { bins: vec![0; LATENCY_BINS], max_us: f64::NAN }
    }
}

impl LatencyHistogram {
    pub fn add(&mut self, us: f64) {
        let bin = latency_bin(us);
        self.bins[bin] = self.bins[bin].saturating_add(1);
        self.max_us = if self.max_us.is_nan() { us } else { self.max_us.max(us) };
    }
    pub fn count(&self) -> u64 {
        self.bins.iter().map(|&c| u64::from(c)).sum()
    }
    /// The value below which a share `p` of the latencies lie (the upper edge of its bin).
    pub fn percentile(&self, p: f64) -> f64 {
        let total = self.count();
        if total == 0 {
            return f64::NAN;
        }
        let rank = ((total - 1) as f64 * p).round() as u64;
        let mut seen = 0u64;
        for (us, &c) in self.bins.iter().enumerate() {
            seen += u64::from(c);
            if seen > rank {
                return if us == LATENCY_BINS - 1 { self.max_us } else { latency_bin_top_us(us).min(self.max_us) };
            }
        }
        self.max_us
    }
    /// The latencies added since `earlier` (a copy of this histogram taken then).
    pub fn since(&self, earlier: &LatencyHistogram) -> LatencyHistogram {
        let bins = self.bins.iter().zip(&earlier.bins).map(|(a, b)| a.saturating_sub(*b)).collect();
        LatencyHistogram { bins, max_us: self.max_us }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_percentiles_from_the_histogram() {
        let mut h = LatencyHistogram::default();
        // 1..=1000 µs once each, and ten frames of 50 ms.
        for us in 1..=1000 {
            h.add(us as f64 + 0.5);
        }
        for _ in 0..10 {
            h.add(50_000.0);
        }
        assert_eq!(h.count(), 1010);
        // Rank round(1009 * 0.5) = 505 (0-based) is the 506th value, 506.5 µs, in the bin [506, 507).
        assert_eq!(h.percentile(0.5), 507.0);
        // The 1 % above 1 ms are the 50 ms frames: p99 lands in their 1 ms bin, capped by the max.
        assert_eq!(h.percentile(0.995), 50_000.0);
        assert_eq!(h.max_us, 50_000.0);
        let earlier = h.clone();
        h.add(10.0);
        assert_eq!(h.since(&earlier).count(), 1);
        assert_eq!(h.since(&earlier).percentile(0.99), 11.0);
    }
}
