//! Sinks: where solved postures go (files now; OSC and the viewer stream plug in the same way).
//!
//! Every file sink keeps its rows in memory and hands whole rows to the operating system at the
//! first frame that finds its last flush [`FLUSH_INTERVAL`] (0.1 s) of wall time old, and at least
//! once a second of data. A process killed with `kill -9` therefore leaves files holding every frame
//! up to at most 0.1 s before the kill (the kernel has the data; a power cut is another matter: only
//! the BVH is synced, at its end), as long as frames kept coming; `docs/outputs.md` says what each
//! file then holds:
//! - [`PositionsCsv`]: the `--positions` contract, one row per frame, whole rows only;
//! - [`ReportJson`]: per frame and per constraint residuals, then a summary by level at the end. The
//!   frames are written as they come, one line each; if the session dies before `finish`, the file
//!   lacks its closing summary and [`repair_report`] closes it (`primo repair`, and `primo plot` and
//!   `primo view` when they open such a file);
//! - [`BvhSink`]: the BVH writer of [`crate::recordings::bvh`], whose frame count is patched in place.
//!
//! These file sinks are [`RecordSink`]s: they read only a [`FrameRecord`], an owned copy of the
//! frame, so `primo run` runs them on a writer thread ([`WriterThread`]) while the next frame is
//! solved; [`Inline`] runs one on the session's own thread. Sinks that need the live task set or
//! must not lag the solve (OSC out, the viewer) are plain [`Sink`]s.

pub mod gltf;
pub mod osc;
pub mod writer;

use crate::kinematics::FkBuffer;
use crate::posture::Posture;
use crate::recordings::decimal::push_fixed;
use crate::skeleton::{Skeleton, UpAxis};
use crate::solver::{SolveReport, SolveStatus};
use crate::tasks::TaskSet;
use anyhow::Context;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
pub use writer::{ConstraintRecord, FrameRecord, WriterThread};

/// How long a row may wait in memory before it is written (see the module docs); the BVH writer uses
/// the same interval.
pub const FLUSH_INTERVAL: Duration = crate::recordings::bvh::COMMIT_INTERVAL;

/// Rows waiting to be written, handed to the file whole: at the first row after [`FLUSH_INTERVAL`]
/// of wall time, or when `flush_every` rows wait. A `BufWriter` would write whenever its buffer is
/// full, which can leave half a row at the end of a killed run's file.
struct PendingRows {
    path: PathBuf,
    file: File,
    text: Vec<u8>,
    rows: usize,
    flush_every: usize,
    last_flush: Instant,
}

impl PendingRows {
    fn new(path: &Path, rate_hz: f64) -> anyhow::Result<Self> {
        create_parent(path)?;
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Ok(PendingRows {
            path: path.to_path_buf(),
            file,
            text: Vec::new(),
            rows: 0,
            flush_every: rate_hz.max(1.0).round() as usize,
            last_flush: Instant::now(),
        })
    }

    /// Counts one complete row (already in `text`) and writes the rows if they are due.
    fn row_done(&mut self) -> anyhow::Result<()> {
        self.rows += 1;
        if self.rows >= self.flush_every || self.last_flush.elapsed() >= FLUSH_INTERVAL {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> anyhow::Result<()> {
        if !self.text.is_empty() {
            self.file.write_all(&self.text).with_context(|| format!("writing {}", self.path.display()))?;
            self.text.clear();
        }
        self.rows = 0;
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Writes what is left. No `sync_all`: these files were never synced, and on a slow disk it can
    /// cost more than the whole run of the main job.
    fn finish(&mut self) -> anyhow::Result<()> {
        self.flush()
    }
}

/// What a sink sees of one solved frame.
pub struct FrameOut<'a> {
    pub index: u64,
    pub time_s: f64,
    pub skeleton: &'a Skeleton,
    pub posture: &'a Posture,
    pub fk: &'a FkBuffer,
    pub report: &'a SolveReport,
    pub tasks: &'a TaskSet,
    /// Recipe generation (bumped on every successful hot reload).
    pub generation: u64,
    /// The sensor frame the posture was solved from (positions and validity), for sinks that show
    /// the input beside the output (the viewer).
    pub sensors: &'a crate::frame::SensorFrame,
    /// Recipe errors so far (`file:line:col: message`), newest last, as in `Session::errors`: the
    /// viewer shows the last one so that a failed hot reload is seen at once.
    pub recipe_errors: &'a [String],
}

/// A consumer of solved frames.
pub trait Sink {
    fn frame(&mut self, out: &FrameOut) -> anyhow::Result<()>;
    /// Completes the output (closing sections, final counts). Called once at the end of a session.
    fn finish(&mut self) -> anyhow::Result<()>;
    /// A short description for the end-of-run summary.
    fn describe(&self) -> String;
    /// The end-of-run summary's lines for this sink: one per output it writes.
    fn outputs(&self) -> Vec<String> {
        vec![self.describe()]
    }
}

/// A file sink: it reads only what a [`FrameRecord`] holds, so it can run on the writer thread
/// ([`writer::WriterThread`]) as well as on the session's own ([`Inline`]).
pub trait RecordSink {
    fn record(&mut self, frame: &FrameRecord) -> anyhow::Result<()>;
    /// Completes the output (closing sections, final counts). Called once at the end of a session.
    fn finish(&mut self) -> anyhow::Result<()>;
    /// A short description for the end-of-run summary.
    fn describe(&self) -> String;
    /// Whether the sink reads [`FrameRecord::constraints`] (the report does; motion files do not).
    fn wants_constraints(&self) -> bool {
        false
    }
    /// The up axis the constraints' points are to be taken in, when the sink was told it.
    fn up(&self) -> Option<UpAxis> {
        None
    }
    /// The up axis inferred at the first frame when [`RecordSink::up`] was `None`: kept, so that
    /// every frame's points are taken in the same world.
    fn learn_up(&mut self, _up: UpAxis) {}
}

impl<T: RecordSink + ?Sized> RecordSink for Box<T> {
    fn record(&mut self, frame: &FrameRecord) -> anyhow::Result<()> {
        (**self).record(frame)
    }
    fn finish(&mut self) -> anyhow::Result<()> {
        (**self).finish()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn wants_constraints(&self) -> bool {
        (**self).wants_constraints()
    }
    fn up(&self) -> Option<UpAxis> {
        (**self).up()
    }
    fn learn_up(&mut self, up: UpAxis) {
        (**self).learn_up(up)
    }
}

/// A file sink on the session's own thread (where [`writer::WriterThread`] would be in the way:
/// a test that reads the file between frames). Each frame is copied into one reused record.
pub struct Inline<S> {
    pub sink: S,
    record: FrameRecord,
}

impl<S: RecordSink> Inline<S> {
    pub fn new(sink: S) -> Self {
        Inline { sink, record: FrameRecord::default() }
    }
}

impl<S: RecordSink> Sink for Inline<S> {
    fn frame(&mut self, out: &FrameOut) -> anyhow::Result<()> {
        let up = if self.sink.wants_constraints() {
            let up = self.sink.up().unwrap_or_else(|| inferred_up(out.skeleton, out.fk));
            self.sink.learn_up(up);
            Some(up)
        } else {
            None
        };
        self.record.capture(out, up);
        self.sink.record(&self.record)
    }
    fn finish(&mut self) -> anyhow::Result<()> {
        self.sink.finish()
    }
    fn describe(&self) -> String {
        self.sink.describe()
    }
}

/// Decimals of the positions CSV (1 µm, and 1 µs for the time).
const POSITION_DECIMALS: usize = 6;

/// The `--positions OUT.csv` contract: header `frame,time_s,<joint>_x,<joint>_y,<joint>_z,...` for
/// every joint in skeleton order; world coordinates in metres, in the frame of the input recording.
pub struct PositionsCsv {
    out: PendingRows,
    line: String,
}

impl PositionsCsv {
    pub fn create(path: &Path, skeleton: &Skeleton, rate_hz: f64) -> anyhow::Result<Self> {
        let mut out = PendingRows::new(path, rate_hz)?;
        let mut header = String::from("frame,time_s");
        for j in skeleton.joints() {
            let name = csv_name(&j.name);
            header.push_str(&format!(",{name}_x,{name}_y,{name}_z"));
        }
        header.push('\n');
        out.text.extend_from_slice(header.as_bytes());
        out.flush()?;
        Ok(PositionsCsv { out, line: String::new() })
    }
}

/// Joint names with characters that would break a CSV header replaced by `_`.
pub fn csv_name(name: &str) -> String {
    name.chars().map(|c| if c == ',' || c == '"' || c.is_whitespace() { '_' } else { c }).collect()
}

impl RecordSink for PositionsCsv {
    fn record(&mut self, o: &FrameRecord) -> anyhow::Result<()> {
        self.line.clear();
        self.line.push_str(itoa::Buffer::new().format(o.index));
        self.line.push(',');
        push_fixed(&mut self.line, o.time_s, POSITION_DECIMALS);
        for p in &o.joint_position_m {
            for v in p.to_array() {
                self.line.push(',');
                push_fixed(&mut self.line, v, POSITION_DECIMALS);
            }
        }
        self.line.push('\n');
        self.out.text.extend_from_slice(self.line.as_bytes());
        self.out.row_done()
    }
    fn finish(&mut self) -> anyhow::Result<()> {
        self.out.finish()
    }
    fn describe(&self) -> String {
        format!("joint positions  {}", self.out.path.display())
    }
}

fn create_parent(path: &Path) -> anyhow::Result<()> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating folder {}", dir.display()))?;
        }
    }
    Ok(())
}

/// Running statistics of one priority level over a session: what the report's summary holds for
/// each level and what [`crate::plot`] reads back.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LevelSummary {
    pub priority: u32,
    /// Frames in which the level had at least one active constraint.
    pub frames: usize,
    /// Mean and maximum over those frames of the level's residual (root of the sum of squares of its
    /// active constraints' residuals).
    pub residual_mean: f64,
    pub residual_max: f64,
    /// Share of those frames in which every active constraint of the level was within tolerance.
    pub within_tolerance_share: f64,
    #[serde(skip)]
    pub(crate) within: usize,
}

/// Session totals shared by the report and the summary table: the one schema of the report's
/// `summary`, written here and read back by [`crate::plot::Report`] (fields missing from an older
/// file take their defaults).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RunSummary {
    pub frames: usize,
    pub iterations_total: usize,
    pub iterations_mean: f64,
    pub iterations_max: usize,
    pub solve_time_us_mean: f64,
    pub clamped_frames: usize,
    pub non_finite_frames: usize,
    pub levels: Vec<LevelSummary>,
    pub status_counts: std::collections::BTreeMap<String, usize>,
}

impl RunSummary {
    pub fn add(&mut self, report: &SolveReport) {
        self.frames += 1;
        self.iterations_total += report.iterations;
        self.iterations_max = self.iterations_max.max(report.iterations);
        self.iterations_mean = self.iterations_total as f64 / self.frames as f64;
        self.solve_time_us_mean += (report.time_us - self.solve_time_us_mean) / self.frames as f64;
        if !report.clamped_dofs.is_empty() {
            self.clamped_frames += 1;
        }
        if report.status == SolveStatus::NonFinite {
            self.non_finite_frames += 1;
        }
        *self.status_counts.entry(format!("{:?}", report.status).to_lowercase()).or_default() += 1;
        for level in &report.levels {
            if level.tasks == 0 {
                continue;
            }
            let idx = match self.levels.iter().position(|l| l.priority == level.priority) {
                Some(i) => i,
                None => {
                    self.levels.push(LevelSummary { priority: level.priority, ..Default::default() });
                    self.levels.sort_by_key(|l| l.priority);
                    self.levels.iter().position(|l| l.priority == level.priority).unwrap_or(0)
                }
            };
            let s = &mut self.levels[idx];
            s.frames += 1;
            s.residual_mean += (level.residual - s.residual_mean) / s.frames as f64;
            s.residual_max = s.residual_max.max(level.residual);
            let met =
                report.tasks.iter().filter(|t| t.priority == level.priority && t.active).all(|t| t.within_tolerance);
            if met {
                s.within += 1;
            }
            s.within_tolerance_share = s.within as f64 / s.frames as f64;
        }
    }
}

/// The `--report OUT.json` sink: `{"frames": [ {frame, time_s, status, iterations, time_us,
/// generation, constraints: [{id, name, kind, level, residual, active, within_tolerance, goal_m,
/// effector_m}]} ...], "summary": {...}}`. `goal_m` and `effector_m` are the constraint's world goal
/// point and effector point after the solve (metres, rounded to 1 µm), the points the live viewer draws
/// its error lines between (see [`crate::tasks::points::constraint_points`]); they are left out for
/// kinds without points, so readers that predate them are unaffected. Each frame stays one line, as
/// [`close_unfinished_report`] needs.
pub struct ReportJson {
    out: PendingRows,
    first: bool,
    summary: RunSummary,
    /// The world's up axis, which the centre-of-mass points depend on (floor projections, support
    /// polygon): given with [`ReportJson::with_up`], else inferred at the first frame.
    up: Option<UpAxis>,
}

impl ReportJson {
    pub fn create(path: &Path, rate_hz: f64) -> anyhow::Result<Self> {
        let mut out = PendingRows::new(path, rate_hz)?;
        out.text.extend_from_slice(b"{\"format\": \"primo-report-1\",\n\"frames\": [\n");
        out.flush()?;
        Ok(ReportJson { out, first: true, summary: RunSummary::default(), up: None })
    }

    /// Sets the world's up axis (the session's `SessionOptions::up`) instead of inferring it.
    pub fn with_up(mut self, up: UpAxis) -> Self {
        self.up = Some(up);
        self
    }
}

/// The world's up axis as the session set it up: the session turns the root so that the skeleton's
/// up axis points along the world's ([`crate::solver::align_up`]), so the root's rotation since the
/// rest pose carries `skeleton.up` to the world's up, give or take the performer's lean, which snapping
/// to the nearest axis removes. Used when the sink was not told the axis.
pub(crate) fn inferred_up(skeleton: &Skeleton, fk: &FkBuffer) -> UpAxis {
    if skeleton.joint_count() == 0 || fk.world_from_joint.is_empty() {
        return skeleton.up;
    }
    let mut rest = FkBuffer::new(skeleton);
    crate::kinematics::forward_kinematics(skeleton, &Posture::rest(skeleton), &mut rest);
    let turn = fk.world_from_joint[0].quat() * rest.world_from_joint[0].quat().inverse();
    let v = turn * skeleton.up.vector();
    if !v.is_finite() {
        skeleton.up
    } else if v.x.abs() >= v.y.abs() && v.x.abs() >= v.z.abs() {
        UpAxis::X
    } else if v.y.abs() >= v.z.abs() {
        UpAxis::Y
    } else {
        UpAxis::Z
    }
}

/// A point in metres rounded to 1 µm for the report (well below what capture resolves, and it keeps
/// each number to a few characters); `None` when not finite, so that the file stays valid JSON.
fn report_point(p: Option<glam::DVec3>) -> Option<[f64; 3]> {
    let p = p.filter(|p| p.is_finite())?;
    let r = |v: f64| (v * 1e6).round() / 1e6;
    Some([r(p.x), r(p.y), r(p.z)])
}

/// One frame line of the report. Fields are in the order `serde_json` gave the `json!` maps these
/// rows were first written as (sorted keys), so that reports stay byte-identical; serialising the
/// borrowed row directly saves building a map of owned values for every frame.
#[derive(serde::Serialize)]
struct FrameRow<'a> {
    clamped_dofs: usize,
    constraints: ConstraintRows<'a>,
    frame: u64,
    generation: u64,
    iterations: usize,
    status: SolveStatus,
    time_s: f64,
    time_us: f64,
}

/// The constraints of one frame, serialised from the record (no vector of rows).
struct ConstraintRows<'a> {
    frame: &'a FrameRecord,
}

/// One constraint of a frame line (see [`ReportJson`]); non-finite numbers are written as `null`.
#[derive(serde::Serialize)]
struct ConstraintRow<'a> {
    active: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    effector_m: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    goal_m: Option<[f64; 3]>,
    id: u64,
    kind: Option<&'static str>,
    level: u32,
    name: Option<&'a str>,
    residual: Option<f64>,
    within_tolerance: bool,
}

impl serde::Serialize for ConstraintRows<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let o = self.frame;
        let none = writer::ConstraintRecord::default();
        serializer.collect_seq(o.report.tasks.iter().enumerate().map(|(i, t)| {
            let c = o.constraints.get(i).unwrap_or(&none);
            ConstraintRow {
                active: t.active,
                effector_m: report_point(c.effector_m),
                goal_m: report_point(c.goal_m),
                id: t.handle.to_bits(),
                kind: c.kind,
                level: t.priority,
                name: c.name.as_deref(),
                residual: t.residual.is_finite().then_some(t.residual),
                within_tolerance: t.within_tolerance,
            }
        }))
    }
}

impl RecordSink for ReportJson {
    fn record(&mut self, o: &FrameRecord) -> anyhow::Result<()> {
        self.summary.add(&o.report);
        let frame = FrameRow {
            clamped_dofs: o.report.clamped_dofs.len(),
            constraints: ConstraintRows { frame: o },
            frame: o.index,
            generation: o.generation,
            iterations: o.report.iterations,
            status: o.report.status,
            time_s: o.time_s,
            time_us: o.report.time_us,
        };
        // The separator goes before each frame but the first, so that every complete line on disk is
        // a frame followed by nothing or by ",": what `close_unfinished_report` expects.
        if !self.first {
            self.out.text.extend_from_slice(b",\n");
        }
        self.first = false;
        serde_json::to_writer(&mut self.out.text, &frame)
            .with_context(|| format!("writing {}", self.out.path.display()))?;
        self.out.row_done()
    }
    fn finish(&mut self) -> anyhow::Result<()> {
        self.out.text.extend_from_slice(b"\n],\n\"summary\": ");
        serde_json::to_writer_pretty(&mut self.out.text, &self.summary)?;
        self.out.text.extend_from_slice(b"\n}\n");
        self.out.finish()
    }
    fn describe(&self) -> String {
        format!("report           {}", self.out.path.display())
    }
    fn wants_constraints(&self) -> bool {
        true
    }
    fn up(&self) -> Option<UpAxis> {
        self.up
    }
    fn learn_up(&mut self, up: UpAxis) {
        self.up.get_or_insert(up);
    }
}

/// The text of an unfinished report closed after its last complete frame line (each frame is one
/// line, as [`ReportJson`] writes them), with a `null` summary and `"repaired": true`.
pub fn close_unfinished_report(text: &str) -> String {
    let mut keep = String::new();
    for line in text.lines() {
        let trimmed = line.trim_end_matches(',');
        if line.starts_with('{')
            && !line.starts_with("{\"format\"")
            && serde_json::from_str::<serde_json::Value>(trimmed).is_err()
        {
            break;
        }
        if line.starts_with("],") {
            break;
        }
        keep.push_str(line);
        keep.push('\n');
    }
    let keep = keep.trim_end().trim_end_matches(',');
    format!("{keep}\n],\n\"summary\": null, \"repaired\": true\n}}\n")
}

/// Closes a report left unfinished by a crash (frames written, no summary): the frames array is
/// terminated after the last complete frame and an empty summary added. Returns true if it changed
/// the file.
pub fn repair_report(path: &Path) -> anyhow::Result<bool> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    if serde_json::from_str::<serde_json::Value>(&text).is_ok() {
        return Ok(false);
    }
    let fixed = close_unfinished_report(&text);
    serde_json::from_str::<serde_json::Value>(&fixed)
        .with_context(|| format!("{}: cannot be repaired", path.display()))?;
    std::fs::write(path, fixed).with_context(|| format!("writing {}", path.display()))?;
    Ok(true)
}

/// Solved postures as BVH, written as they come (see [`crate::recordings::bvh::BvhWriter`]).
pub struct BvhSink {
    path: PathBuf,
    writer: Option<crate::recordings::bvh::BvhWriter>,
}

impl BvhSink {
    pub fn create(path: &Path, skeleton: &Skeleton, rate_hz: f64) -> anyhow::Result<Self> {
        create_parent(path)?;
        let writer = crate::recordings::bvh::BvhWriter::create(path, skeleton, rate_hz)?;
        Ok(BvhSink { path: path.to_path_buf(), writer: Some(writer) })
    }
}

impl RecordSink for BvhSink {
    fn record(&mut self, o: &FrameRecord) -> anyhow::Result<()> {
        if let Some(w) = self.writer.as_mut() {
            w.write_frame(&o.posture)?;
        }
        Ok(())
    }
    fn finish(&mut self) -> anyhow::Result<()> {
        if let Some(w) = self.writer.take() {
            w.finish()?;
        }
        Ok(())
    }
    fn describe(&self) -> String {
        format!("motion (BVH)     {}", self.path.display())
    }
}
