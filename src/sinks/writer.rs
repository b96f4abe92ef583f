//! The file sinks on a thread of their own.
//!
//! Formatting a frame for the BVH, the positions CSV and the report costs about as much as solving
//! it, and none of it is needed before the next frame is solved. So the session hands each frame to
//! the files as a [`FrameRecord`] (the few numbers they read, copied out of the solver's buffers)
//! through a bounded channel, and a writer thread formats and writes while the next frame is
//! solved. The files are byte for byte what the same sinks write on the session's own thread: the
//! records hold the same values, and the sinks format them the same way ([`RecordSink`]).
//!
//! Why not simply buffer more: the bytes still have to be formatted on the solving thread, and a
//! live session's latency is the solve plus everything after it on that thread.
//!
//! What a crash leaves: each sink still hands whole rows to the operating system at least every
//! [`super::FLUSH_INTERVAL`] of its own wall time. The channel holds at most [`QUEUE_BATCHES`] batches
//! on top; the writer is faster than the solver, so in practice it is empty or nearly so. A writer
//! error (a full disk) ends the session at the next frame handed over, with the writer's error.
//!
//! Frames cross in batches of up to [`BATCH_FRAMES`], or whatever arrived within [`BATCH_WAIT`]:
//! waking the writer for every frame costs the solving thread more in system calls than the
//! formatting it hands over. A live stream below 200 Hz still sends every frame on its own. Records
//! go back to the session through a second channel once written, so that a long run allocates a
//! handful of records, not one per frame.

use super::{inferred_up, FrameOut, RecordSink, Sink};
use crate::posture::Posture;
use crate::skeleton::UpAxis;
use crate::solver::SolveReport;
use anyhow::Context;
use glam::DVec3;
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Batches that may wait for the writer before the session waits for it in turn.
pub const QUEUE_BATCHES: usize = 4;

/// Most frames in one batch.
pub const BATCH_FRAMES: usize = 32;

/// Longest a frame waits on the session's thread for its batch to fill.
pub const BATCH_WAIT: Duration = Duration::from_millis(5);

/// What the file sinks read of one solved frame, owned so that it can cross to the writer thread.
#[derive(Debug, Clone)]
pub struct FrameRecord {
    pub index: u64,
    pub time_s: f64,
    /// Recipe generation (bumped on every successful hot reload).
    pub generation: u64,
    pub posture: Posture,
    /// World position of every joint, in skeleton order (the units of the session's world, metres).
    pub joint_position_m: Vec<DVec3>,
    pub report: SolveReport,
    /// One per `report.tasks`, in the same order: what the report writes of each constraint. Empty
    /// when no sink asked for them ([`RecordSink::wants_constraints`]).
    pub constraints: Vec<ConstraintRecord>,
}

/// The report's view of one constraint in one frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ConstraintRecord {
    /// The task's kind (`position`, `orientation`, ...), `None` if the task was gone.
    pub kind: Option<&'static str>,
    pub name: Option<String>,
    /// World goal point and effector point after the solve
    /// ([`crate::tasks::points::constraint_points`]).
    pub goal_m: Option<DVec3>,
    pub effector_m: Option<DVec3>,
}

impl Default for FrameRecord {
    fn default() -> Self {
        FrameRecord {
            index: 0,
            time_s: 0.0,
            generation: 0,
            posture: Posture { q: Vec::new() },
            joint_position_m: Vec::new(),
            report: SolveReport::default(),
            constraints: Vec::new(),
        }
    }
}

impl FrameRecord {
    /// Copies the frame into `self`, reusing its buffers. The constraints' points are taken in the
    /// world whose up axis is `up` (their floor projections depend on it); `None` leaves them out.
    pub fn capture(&mut self, o: &FrameOut, up: Option<UpAxis>) {
        self.index = o.index;
        self.time_s = o.time_s;
        self.generation = o.generation;
        self.posture.q.clone_from(&o.posture.q);
        self.joint_position_m.clear();
        self.joint_position_m.extend((0..o.skeleton.joint_count()).map(|j| o.fk.joint_position(j)));
        self.report.clone_from(o.report);
        let Some(up) = up else {
            self.constraints.clear();
            return;
        };
        self.constraints.resize_with(o.report.tasks.len(), ConstraintRecord::default);
        for (record, residual) in self.constraints.iter_mut().zip(&o.report.tasks) {
            let task = o.tasks.get(residual.handle);
            let (goal_m, effector_m) =
                task.map(|t| crate::tasks::points::constraint_points(t, o.fk, up)).unwrap_or((None, None));
            record.kind = task.map(|t| t.kind.kind_name());
            match task.and_then(|t| t.name.as_deref()) {
                Some(name) if record.name.as_deref() != Some(name) => record.name = Some(name.to_string()),
                Some(_) => {}
                None => record.name = None,
            }
            record.goal_m = goal_m;
            record.effector_m = effector_m;
        }
    }

    /// A new record of the frame (see [`FrameRecord::capture`]).
    pub fn of(o: &FrameOut, up: Option<UpAxis>) -> Self {
        let mut record = FrameRecord::default();
        record.capture(o, up);
        record
    }
}

enum ToWriter {
    Frames(Vec<FrameRecord>),
    Finish,
}

/// A [`Sink`] that runs file sinks on a writer thread (see the module documentation).
pub struct WriterThread {
    to_writer: Option<SyncSender<ToWriter>>,
    /// Frames captured but not yet sent, and when the first of them was.
    batch: Vec<FrameRecord>,
    batch_started: Instant,
    last_frame: Instant,
    /// Written batches coming back, to be filled again.
    recycled: Receiver<Vec<FrameRecord>>,
    spare: Vec<FrameRecord>,
    writer: Option<JoinHandle<anyhow::Result<()>>>,
    descriptions: Vec<String>,
    wants_constraints: bool,
    /// The world's up axis for the constraints' points: given, or inferred at the first frame as
    /// [`super::ReportJson`] does.
    up: Option<UpAxis>,
}

impl WriterThread {
    /// Starts the thread with these sinks; `up` is the session's world up axis (`None`: inferred
    /// from the first frame).
    pub fn spawn(sinks: Vec<Box<dyn RecordSink + Send>>, up: Option<UpAxis>) -> anyhow::Result<Self> {
        let descriptions = sinks.iter().map(|s| s.describe()).collect();
        let wants_constraints = sinks.iter().any(|s| s.wants_constraints());
        let up = up.or_else(|| sinks.iter().find_map(|s| s.up()));
        let (to_writer, frames) = mpsc::sync_channel::<ToWriter>(QUEUE_BATCHES);
        let (give_back, recycled) = mpsc::channel::<Vec<FrameRecord>>();
        let writer = std::thread::Builder::new()
            .name("primo-writer".into())
            .spawn(move || write_frames(sinks, frames, give_back))
            .context("starting the output writer thread")?;
        Ok(WriterThread {
            to_writer: Some(to_writer),
            batch: Vec::with_capacity(BATCH_FRAMES),
            batch_started: Instant::now(),
            last_frame: Instant::now(),
            recycled,
            spare: Vec::new(),
            writer: Some(writer),
            descriptions,
            wants_constraints,
            up,
        })
    }

    /// Hands the batch to the writer (waiting while [`QUEUE_BATCHES`] are queued).
    fn send_batch(&mut self) -> anyhow::Result<()> {
        if self.batch.is_empty() {
            return Ok(());
        }
        let Some(to_writer) = self.to_writer.as_ref() else {
            anyhow::bail!("the output writer has already finished");
        };
        let next = self.recycled.try_recv().map(|mut v| {
            v.clear();
            v
        });
        let batch = std::mem::replace(&mut self.batch, next.unwrap_or_else(|_| Vec::with_capacity(BATCH_FRAMES)));
        let sent = match to_writer.try_send(ToWriter::Frames(batch)) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(message)) => to_writer.send(message).map_err(|_| ()),
            Err(TrySendError::Disconnected(_)) => Err(()),
        };
        match sent {
            Ok(()) => Ok(()),
            // The writer stopped on an error: that error is the one to report.
            Err(()) => Err(self.writer_result().err().unwrap_or_else(|| anyhow::anyhow!("the output writer stopped"))),
        }
    }

    /// A record to fill: one the writer is done with, else a new one.
    fn spare_record(&mut self) -> FrameRecord {
        if self.spare.is_empty() {
            if let Ok(written) = self.recycled.try_recv() {
                self.spare = written;
            }
        }
        self.spare.pop().unwrap_or_default()
    }

    /// The writer's own error once it has stopped (it stops only on an error or after `Finish`).
    fn writer_result(&mut self) -> anyhow::Result<()> {
        self.to_writer = None;
        match self.writer.take() {
            Some(handle) => match handle.join() {
                Ok(result) => result,
                Err(_) => Err(anyhow::anyhow!("the output writer thread panicked")),
            },
            None => Ok(()),
        }
    }
}

fn write_frames(
    mut sinks: Vec<Box<dyn RecordSink + Send>>,
    frames: Receiver<ToWriter>,
    give_back: mpsc::Sender<Vec<FrameRecord>>,
) -> anyhow::Result<()> {
    // A closed channel without `Finish` means the session was dropped mid-run (an error upstream):
    // the sinks are dropped as they would have been on the session's thread.
    while let Ok(message) = frames.recv() {
        match message {
            ToWriter::Frames(records) => {
                for record in &records {
                    for sink in &mut sinks {
                        sink.record(record)?;
                    }
                }
                // The session may be gone already; then the records are simply dropped.
                let _ = give_back.send(records);
            }
            ToWriter::Finish => {
                for sink in &mut sinks {
                    sink.finish()?;
                }
                return Ok(());
            }
        }
    }
    Ok(())
}

impl Sink for WriterThread {
    fn frame(&mut self, o: &FrameOut) -> anyhow::Result<()> {
        let up = if self.wants_constraints {
            Some(*self.up.get_or_insert_with(|| inferred_up(o.skeleton, o.fk)))
        } else {
            None
        };
        let mut record = self.spare_record();
        record.capture(o, up);
        let now = Instant::now();
        // Frames further apart than the wait (a live stream below 200 Hz) go one by one: a batch
        // would only hold them back.
        let slow = now.duration_since(self.last_frame) >= BATCH_WAIT;
        self.last_frame = now;
        if self.batch.is_empty() {
            self.batch_started = now;
        }
        self.batch.push(record);
        if slow || self.batch.len() >= BATCH_FRAMES || now.duration_since(self.batch_started) >= BATCH_WAIT {
            self.send_batch()?;
        }
        Ok(())
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        self.send_batch()?;
        if let Some(to_writer) = self.to_writer.as_ref() {
            // A failed send means the writer stopped on an error, which the join returns.
            let _ = to_writer.send(ToWriter::Finish);
        }
        self.writer_result()
    }

    fn describe(&self) -> String {
        self.descriptions.join(", ")
    }
    fn outputs(&self) -> Vec<String> {
        self.descriptions.clone()
    }
}

impl Drop for WriterThread {
    /// Closing the channel lets the writer write what it holds; joining keeps the process alive
    /// until it has. Frames still in the batch go first (a session dropped after an error).
    fn drop(&mut self) {
        let _ = self.send_batch();
        self.to_writer = None;
        if let Some(handle) = self.writer.take() {
            let _ = handle.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{forward_kinematics, FkBuffer};
    use crate::tasks::TaskSet;
    use std::sync::{Arc, Mutex};

    /// Records the frame indices it sees; fails at `fail_at`.
    struct Probe {
        seen: Arc<Mutex<Vec<u64>>>,
        fail_at: Option<u64>,
        finished: Arc<Mutex<bool>>,
    }

    impl RecordSink for Probe {
        fn record(&mut self, frame: &FrameRecord) -> anyhow::Result<()> {
            if self.fail_at == Some(frame.index) {
                anyhow::bail!("disk full at frame {}", frame.index);
            }
            self.seen.lock().map_err(|_| anyhow::anyhow!("poisoned"))?.push(frame.index);
            Ok(())
        }
        fn finish(&mut self) -> anyhow::Result<()> {
            *self.finished.lock().map_err(|_| anyhow::anyhow!("poisoned"))? = true;
            Ok(())
        }
        fn describe(&self) -> String {
            "probe".into()
        }
    }

    fn frames(count: u64, writer: &mut WriterThread) -> anyhow::Result<()> {
        let skeleton = crate::rig::limits::default_humanoid()?;
        let posture = Posture::rest(&skeleton);
        let mut fk = FkBuffer::new(&skeleton);
        forward_kinematics(&skeleton, &posture, &mut fk);
        let (report, tasks, sensors) = (
            SolveReport::default(),
            TaskSet::new(),
            crate::frame::SensorFrame {
                index: 0,
                time_s: 0.0,
                names: Arc::from(Vec::<String>::new()),
                samples: Vec::new(),
            },
        );
        for index in 0..count {
            let out = FrameOut {
                index,
                time_s: index as f64 * 0.01,
                skeleton: &skeleton,
                posture: &posture,
                fk: &fk,
                report: &report,
                tasks: &tasks,
                generation: 0,
                sensors: &sensors,
                recipe_errors: &[],
            };
            writer.frame(&out)?;
        }
        Ok(())
    }

    type Seen = Arc<Mutex<Vec<u64>>>;
    type Finished = Arc<Mutex<bool>>;

    fn probe(fail_at: Option<u64>) -> (WriterThread, Seen, Finished) {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let finished = Arc::new(Mutex::new(false));
        let sink = Probe { seen: seen.clone(), fail_at, finished: finished.clone() };
        let writer = WriterThread::spawn(vec![Box::new(sink)], None).expect("writer starts");
        (writer, seen, finished)
    }

    #[test]
    fn every_frame_reaches_the_sinks_in_order() {
        let (mut writer, seen, finished) = probe(None);
        let count = (BATCH_FRAMES * (QUEUE_BATCHES + 3) + 5) as u64;
        frames(count, &mut writer).expect("frames go out");
        writer.finish().expect("finish");
        assert_eq!(*seen.lock().expect("lock"), (0..count).collect::<Vec<_>>());
        assert!(*finished.lock().expect("lock"));
    }

    #[test]
    fn a_writer_error_ends_the_session_with_that_error() {
        let (mut writer, seen, finished) = probe(Some(40));
        // The error surfaces when a batch after the failing one is handed over, or at the end.
        let during = frames((BATCH_FRAMES * (QUEUE_BATCHES + 4)) as u64, &mut writer);
        let error = match during {
            Err(e) => e,
            Ok(()) => writer.finish().expect_err("finish reports the writer's error"),
        };
        assert!(format!("{error:#}").contains("disk full at frame 40"), "{error:#}");
        assert_eq!(*seen.lock().expect("lock"), (0..40).collect::<Vec<_>>());
        assert!(!*finished.lock().expect("lock"), "a failed writer does not complete its files");
    }

    #[test]
    fn a_dropped_writer_writes_what_it_was_given() {
        let (mut writer, seen, finished) = probe(None);
        frames(10, &mut writer).expect("frames go out");
        drop(writer);
        assert_eq!(seen.lock().expect("lock").len(), 10, "the unsent batch is written on drop");
        assert!(!*finished.lock().expect("lock"));
    }
}
