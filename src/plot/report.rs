//! The JSON report written by `primo run --report` (see [`crate::sinks::ReportJson`]), read back
//! tolerantly for plotting: unknown fields are ignored, missing ones take defaults, a `null` residual
//! (a value that was not finite) stays `None`, and a file cut short by a crash is closed in memory the
//! way [`crate::sinks::repair_report`] would close it on disk (the user's file is never rewritten).

use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use crate::sinks::{LevelSummary, RunSummary};

/// A whole report: every frame, and the summary when the run finished.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Report {
    /// `"primo-report-1"` for the reports this crate writes.
    #[serde(default)]
    pub format: Option<String>,
    pub frames: Vec<FrameRecord>,
    /// The run's own summary; `None` for an unfinished or repaired report (see [`Report::summary`]).
    #[serde(default)]
    pub summary: Option<RunSummary>,
    /// True when the file was repaired, on disk by `primo` or in memory by [`Report::from_json_str`].
    #[serde(default)]
    pub repaired: bool,
    /// The file the report was read from (not part of the JSON).
    #[serde(skip)]
    pub source: Option<PathBuf>,
}

/// One solved frame.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct FrameRecord {
    pub frame: u64,
    pub time_s: f64,
    /// `converged`, `stable`, `capped`, `budget`, `non_finite` or `no_tasks`.
    pub status: String,
    pub iterations: usize,
    pub time_us: f64,
    /// Recipe generation (bumped by every hot reload).
    pub generation: u64,
    /// How many degrees of freedom were clamped to their limits.
    pub clamped_dofs: usize,
    pub constraints: Vec<ConstraintRecord>,
}

/// One constraint's outcome in one frame.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct ConstraintRecord {
    pub id: u64,
    pub name: Option<String>,
    pub kind: Option<String>,
    /// Priority level, 1 is the highest.
    pub level: u32,
    /// Error norm after the solve, metres or radians (see [`unit_of_kind`]); `None` when not finite.
    pub residual: Option<f64>,
    pub active: bool,
    pub within_tolerance: bool,
    /// World goal point after the solve, metres (rounded to 1 µm); `None` for kinds without one and
    /// in reports written before these points were added.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal_m: Option<[f64; 3]>,
    /// World effector point after the solve, metres: the other end of the viewer's error line.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub effector_m: Option<[f64; 3]>,
}

/// What a residual of this constraint kind is measured in: `"m"` or `"rad"` (a `pose` mixes both).
pub fn unit_of_kind(kind: Option<&str>) -> &'static str {
    match kind.unwrap_or("") {
        "orientation" | "look_at" | "joint_target" | "posture" => "rad",
        "pose" => "m+rad",
        _ => "m",
    }
}

impl ConstraintRecord {
    /// The constraint's name, or `<kind> #<id>` for an unnamed one.
    pub fn label(&self) -> String {
        match &self.name {
            Some(n) if !n.is_empty() => n.clone(),
            _ => format!("{} #{}", self.kind.as_deref().unwrap_or("constraint"), self.id),
        }
    }
}

impl Report {
    /// Reads a report file. A file that is not valid JSON is taken to be a report cut short by a crash
    /// and closed in memory after its last complete frame; the file itself is left as it is.
    pub fn from_path(path: &Path) -> anyhow::Result<Report> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading report {}", path.display()))?;
        let mut report = Report::from_json_str(&text).with_context(|| format!("report {}", path.display()))?;
        report.source = Some(path.to_path_buf());
        Ok(report)
    }

    /// Parses report text (see [`Report::from_path`]).
    pub fn from_json_str(text: &str) -> anyhow::Result<Report> {
        // Parsed straight into the typed report (no intermediate JSON tree: reports of long sessions
        // are large). A syntax error or a premature end is taken for a crash and closed in memory.
        let report = match serde_json::from_str::<Report>(text) {
            Ok(r) => r,
            Err(e) if e.is_data() => anyhow::bail!("not a primo report: {e}"),
            Err(first) => {
                let mut r = serde_json::from_str::<Report>(&close_unfinished(text)).map_err(|_| {
                    anyhow::anyhow!("not valid JSON ({first}), and not an unfinished primo report that can be closed")
                })?;
                r.repaired = true;
                r
            }
        };
        if let Some(f) = report.format.as_deref() {
            if !f.starts_with("primo-report") {
                anyhow::bail!("not a primo report: format is \"{f}\"");
            }
        }
        Ok(report)
    }

    /// The run's summary when the file has one, else one computed from the frames (the same
    /// definitions as [`crate::sinks::RunSummary`]).
    pub fn summary(&self) -> RunSummary {
        match &self.summary {
            Some(s) => s.clone(),
            None => self.computed_summary(),
        }
    }

    /// A summary computed from the frames alone.
    pub fn computed_summary(&self) -> RunSummary {
        let mut s = RunSummary { frames: self.frames.len(), ..Default::default() };
        let mut within: BTreeMap<u32, usize> = BTreeMap::new();
        for f in &self.frames {
            s.iterations_total += f.iterations;
            s.iterations_max = s.iterations_max.max(f.iterations);
            s.solve_time_us_mean += f.time_us;
            if f.clamped_dofs > 0 {
                s.clamped_frames += 1;
            }
            if f.status == "non_finite" {
                s.non_finite_frames += 1;
            }
            *s.status_counts.entry(f.status.clone()).or_default() += 1;
            for (level, residual, met) in frame_levels(f) {
                let idx = match s.levels.iter().position(|l| l.priority == level) {
                    Some(i) => i,
                    None => {
                        s.levels.push(LevelSummary { priority: level, ..Default::default() });
                        s.levels.len() - 1
                    }
                };
                let l = &mut s.levels[idx];
                l.frames += 1;
                l.residual_mean += residual;
                l.residual_max = l.residual_max.max(residual);
                if met {
                    *within.entry(level).or_default() += 1;
                }
            }
        }
        if s.frames > 0 {
            s.iterations_mean = s.iterations_total as f64 / s.frames as f64;
            s.solve_time_us_mean /= s.frames as f64;
        }
        for l in &mut s.levels {
            if l.frames > 0 {
                l.residual_mean /= l.frames as f64;
                l.within_tolerance_share = within.get(&l.priority).copied().unwrap_or(0) as f64 / l.frames as f64;
            }
        }
        s.levels.sort_by_key(|l| l.priority);
        s
    }

    /// Every priority level that occurs among the constraints, highest (smallest number) first.
    pub fn levels(&self) -> Vec<u32> {
        let mut v: Vec<u32> = self.frames.iter().flat_map(|f| f.constraints.iter().map(|c| c.level)).collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// The capture rate implied by the time stamps (frames per second), when they span some time.
    pub fn frame_rate_hz(&self) -> Option<f64> {
        let first = self.frames.first()?;
        let last = self.frames.last()?;
        let span = last.time_s - first.time_s;
        if self.frames.len() < 2 || !(span.is_finite() && span > 0.0) {
            return None;
        }
        Some((self.frames.len() - 1) as f64 / span)
    }

    /// A name for titles: the file name, or "report".
    pub fn display_name(&self) -> String {
        self.source
            .as_ref()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "report".to_string())
    }
}

/// For one frame, each level that had an active constraint: (level, root of the sum of squared
/// residuals of its active constraints, whether all of them were within tolerance).
pub(crate) fn frame_levels(f: &FrameRecord) -> Vec<(u32, f64, bool)> {
    let mut out: Vec<(u32, f64, bool)> = Vec::new();
    for c in f.constraints.iter().filter(|c| c.active) {
        let r = c.residual.filter(|r| r.is_finite()).unwrap_or(0.0);
        match out.iter_mut().find(|(l, _, _)| *l == c.level) {
            Some(e) => {
                e.1 = (e.1 * e.1 + r * r).sqrt();
                e.2 &= c.within_tolerance;
            }
            None => out.push((c.level, r.abs(), c.within_tolerance)),
        }
    }
    out
}

/// The in-memory equivalent of [`crate::sinks::repair_report`] (the user's file is not rewritten).
fn close_unfinished(text: &str) -> String {
    crate::sinks::close_unfinished_report(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_FRAMES: &str = "{\"format\": \"primo-report-1\",\n\"frames\": [\n\
        {\"frame\":0,\"time_s\":0.0,\"status\":\"converged\",\"iterations\":3,\"time_us\":40.0,\"generation\":0,\"clamped_dofs\":0,\"constraints\":[{\"id\":1,\"name\":\"hand\",\"kind\":\"position\",\"level\":1,\"residual\":0.001,\"active\":true,\"within_tolerance\":true},{\"id\":2,\"name\":\"look\",\"kind\":\"look_at\",\"level\":2,\"residual\":null,\"active\":true,\"within_tolerance\":false}]},\n\
        {\"frame\":1,\"time_s\":0.01,\"status\":\"capped\",\"iterations\":9,\"time_us\":60.0,\"generation\":0,\"clamped_dofs\":2,\"constraints\":[{\"id\":1,\"name\":\"hand\",\"kind\":\"position\",\"level\":1,\"residual\":0.003,\"active\":true,\"within_tolerance\":false},{\"id\":2,\"name\":\"look\",\"kind\":\"look_at\",\"level\":2,\"residual\":0.2,\"active\":true,\"within_tolerance\":false}]}";

    #[test]
    fn unfinished_report_is_closed_in_memory() {
        // Cut inside a third frame, as a crash would.
        let text = format!("{TWO_FRAMES},\n{{\"frame\":2,\"time_s\":0.02,\"stat");
        let r = Report::from_json_str(&text).unwrap();
        assert!(r.repaired);
        assert!(r.summary.is_none());
        assert_eq!(r.frames.len(), 2);
        assert_eq!(r.frames[0].constraints[1].residual, None);
        let s = r.summary();
        assert_eq!(s.frames, 2);
        assert_eq!(s.levels.len(), 2);
        assert!((s.levels[0].residual_mean - 0.002).abs() < 1e-12);
        assert!((s.levels[0].residual_max - 0.003).abs() < 1e-12);
        assert!((s.levels[0].within_tolerance_share - 0.5).abs() < 1e-12);
        assert_eq!(s.status_counts.get("capped"), Some(&1));
        assert_eq!(s.clamped_frames, 1);
        assert!((s.iterations_mean - 6.0).abs() < 1e-12);
        assert!((r.frame_rate_hz().unwrap() - 100.0).abs() < 1e-9);
    }

    #[test]
    fn complete_report_keeps_its_summary() {
        let text = format!("{TWO_FRAMES}\n],\n\"summary\": {{\"frames\": 7, \"levels\": []}}\n}}\n");
        let r = Report::from_json_str(&text).unwrap();
        assert!(!r.repaired);
        assert_eq!(r.summary().frames, 7);
        assert_eq!(r.levels(), vec![1, 2]);
    }

    #[test]
    fn malformed_input_is_an_error_not_a_panic() {
        for bad in ["", "[1,2]", "{\"frames\": 3}", "{\"format\":\"other\",\"frames\":[]}", "garbage {", "{\"x\":1}"] {
            assert!(Report::from_json_str(bad).is_err(), "{bad:?} should not parse");
        }
        assert!(Report::from_json_str("{\"frames\": []}").unwrap().frames.is_empty());
    }

    #[test]
    fn units_by_kind() {
        assert_eq!(unit_of_kind(Some("position")), "m");
        assert_eq!(unit_of_kind(Some("center_of_mass")), "m");
        assert_eq!(unit_of_kind(Some("orientation")), "rad");
        assert_eq!(unit_of_kind(None), "m");
    }
}
