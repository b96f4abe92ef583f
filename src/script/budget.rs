//! What keeps a recipe from stalling a session: the wall-clock deadline of one callback run, and the
//! suspension of a callback that keeps running out of budget.
//!
//! The operation (Rhai) and instruction (Lua) budgets stop one endless loop, but a callback that
//! loops on every frame would still spend its whole budget on every frame: longer than an online
//! frame lasts, and many times the normal length of an offline run. [`Overruns`] therefore counts, per callback, the frames in a row on which it ran out
//! of budget, and suspends it after [`Limits::suspend_after_overruns`] of them, until the recipe is
//! reloaded (a reload builds a new [`Recipe`](super::Recipe), and with it a new count).
//!
//! [`Deadline`] is the time budget ([`Limits::callback_time_budget`]): the interpreters' progress
//! hooks read it at their regular checks, so that an online session can bound a callback by
//! its frame period whatever the speed of the machine.

use super::frame_view::SensorEvent;
use super::{Limits, RecipeError, RecipeErrorKind};
use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A recipe callback: the functions primo calls during a session (the top level is not one: it runs
/// once per load).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Callback {
    OnFrame,
    OnSensorLost,
    OnSensorFound,
}

impl Callback {
    pub const ALL: [Callback; 3] = [Callback::OnFrame, Callback::OnSensorLost, Callback::OnSensorFound];

    /// The function's name in the recipe.
    pub fn name(self) -> &'static str {
        match self {
            Callback::OnFrame => "on_frame",
            Callback::OnSensorLost => "on_sensor_lost",
            Callback::OnSensorFound => "on_sensor_found",
        }
    }

    pub(crate) fn of_event(event: &SensorEvent) -> Callback {
        match event {
            SensorEvent::Lost(_) => Callback::OnSensorLost,
            SensorEvent::Found(_) => Callback::OnSensorFound,
        }
    }

    fn index(self) -> usize {
        match self {
            Callback::OnFrame => 0,
            Callback::OnSensorLost => 1,
            Callback::OnSensorFound => 2,
        }
    }
}

impl fmt::Display for Callback {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Per callback, the frames in a row on which it ran out of budget, and which callbacks are
/// suspended.
///
/// A frame counts for a callback when the callback ran in it: an overrun if any of its runs ran out
/// of budget, a good frame (which ends the row) if every run finished within it. Frames on which a
/// callback did not run (no sensor was lost) leave its count alone, so that `on_sensor_lost` is
/// judged by its own runs.
#[derive(Debug, Clone, Default)]
pub(crate) struct Overruns {
    in_a_row: [u32; 3],
    /// This frame: `None` not run, `Some(true)` an overrun, `Some(false)` within budget.
    this_frame: [Option<bool>; 3],
    suspended: Vec<Callback>,
}

impl Overruns {
    pub(crate) fn is_suspended(&self, callback: Callback) -> bool {
        self.suspended.contains(&callback)
    }

    /// The suspended callbacks, in the order they were suspended.
    pub(crate) fn suspended(&self) -> &[Callback] {
        &self.suspended
    }

    /// Notes one run of `callback` in the current frame.
    pub(crate) fn record(&mut self, callback: Callback, result: &Result<(), RecipeError>) {
        let overrun = matches!(result, Err(e) if e.kind.is_budget());
        let slot = &mut self.this_frame[callback.index()];
        *slot = Some(slot.unwrap_or(false) || overrun);
    }

    /// Ends the frame: updates the counts and suspends a callback whose count reached the limit (0:
    /// never). On that frame the budget error in `result` becomes the one [`RecipeErrorKind::Suspended`]
    /// error that says so, at the place of the budget error.
    pub(crate) fn end_frame(&mut self, limits: &Limits, result: &mut Result<(), RecipeError>) {
        for callback in Callback::ALL {
            let i = callback.index();
            match self.this_frame[i].take() {
                None => {}
                Some(false) => self.in_a_row[i] = 0,
                Some(true) => {
                    self.in_a_row[i] += 1;
                    let n = limits.suspend_after_overruns;
                    if n > 0 && self.in_a_row[i] >= n && !self.is_suspended(callback) {
                        self.suspended.push(callback);
                        if let Err(e) = result {
                            if e.kind.is_budget() {
                                e.message = format!(
                                    "{callback} exceeded its budget on {n} consecutive frames; suspended until the \
                                     recipe is reloaded (last: {})",
                                    e.message
                                );
                                e.kind = RecipeErrorKind::Suspended;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The wall-clock end of the current callback run, shared between a recipe and its interpreter's
/// progress hook (which may run on any thread the recipe moves to, hence the atomic).
#[derive(Debug)]
pub(crate) struct Deadline {
    base: Instant,
    /// Nanoseconds after `base`; `u64::MAX`: no deadline.
    end_ns: AtomicU64,
}

impl Default for Deadline {
    fn default() -> Self {
        Deadline { base: Instant::now(), end_ns: AtomicU64::new(u64::MAX) }
    }
}

impl Deadline {
    /// Starts a run of at most `budget` (`None`: no time limit).
    pub(crate) fn arm(&self, budget: Option<Duration>) {
        let end = match budget {
            Some(b) => u64::try_from((self.base.elapsed() + b).as_nanos()).unwrap_or(u64::MAX - 1),
            None => u64::MAX,
        };
        self.end_ns.store(end, Ordering::Relaxed);
    }

    pub(crate) fn disarm(&self) {
        self.end_ns.store(u64::MAX, Ordering::Relaxed);
    }

    /// True once an armed run has passed its end. Unarmed, it does not read the clock.
    pub(crate) fn passed(&self) -> bool {
        let end = self.end_ns.load(Ordering::Relaxed);
        end != u64::MAX && u64::try_from(self.base.elapsed().as_nanos()).unwrap_or(u64::MAX) >= end
    }
}

/// The time budget as a message shows it (`0.5 ms`).
pub(crate) fn fmt_budget(budget: Option<Duration>) -> String {
    match budget {
        Some(b) => format!("{} ms", b.as_secs_f64() * 1e3),
        None => "no time budget".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn budget_error() -> Result<(), RecipeError> {
        let mut e = RecipeError::new(Path::new("r.rhai"), Some(3), None, "operation budget exceeded");
        e.kind = RecipeErrorKind::OperationBudget;
        Err(e)
    }

    #[test]
    fn three_overruns_in_a_row_suspend_and_say_so_once() {
        let limits = Limits { suspend_after_overruns: 3, ..Limits::default() };
        let mut o = Overruns::default();
        for frame in 1..=3 {
            let mut r = budget_error();
            o.record(Callback::OnFrame, &r);
            o.end_frame(&limits, &mut r);
            let e = r.unwrap_err();
            if frame < 3 {
                assert_eq!(e.kind, RecipeErrorKind::OperationBudget);
                assert!(!o.is_suspended(Callback::OnFrame));
            } else {
                assert_eq!(e.kind, RecipeErrorKind::Suspended);
                assert_eq!(e.line, Some(3));
                assert!(e.message.starts_with("on_frame exceeded its budget on 3 consecutive frames"), "{e}");
            }
        }
        assert_eq!(o.suspended(), &[Callback::OnFrame]);
    }

    #[test]
    fn a_good_frame_ends_the_row_and_frames_without_a_run_do_not() {
        let limits = Limits { suspend_after_overruns: 2, ..Limits::default() };
        let mut o = Overruns::default();
        let run = |o: &mut Overruns, cb: Callback, r: Result<(), RecipeError>| {
            let mut r = r;
            o.record(cb, &r);
            o.end_frame(&limits, &mut r);
        };
        run(&mut o, Callback::OnSensorLost, budget_error());
        run(&mut o, Callback::OnSensorLost, Ok(()));
        run(&mut o, Callback::OnSensorLost, budget_error());
        assert!(!o.is_suspended(Callback::OnSensorLost));
        // A frame in which on_sensor_lost did not run leaves its row of one as it is.
        run(&mut o, Callback::OnFrame, Ok(()));
        run(&mut o, Callback::OnSensorLost, budget_error());
        assert_eq!(o.suspended(), &[Callback::OnSensorLost]);
    }

    #[test]
    fn zero_never_suspends() {
        let limits = Limits { suspend_after_overruns: 0, ..Limits::default() };
        let mut o = Overruns::default();
        for _ in 0..10 {
            let mut r = budget_error();
            o.record(Callback::OnFrame, &r);
            o.end_frame(&limits, &mut r);
            assert_eq!(r.unwrap_err().kind, RecipeErrorKind::OperationBudget);
        }
        assert!(o.suspended().is_empty());
    }

    #[test]
    fn an_unarmed_deadline_never_passes_and_a_zero_budget_has() {
        let d = Deadline::default();
        assert!(!d.passed());
        d.arm(Some(Duration::ZERO));
        assert!(d.passed());
        d.arm(Some(Duration::from_secs(3600)));
        assert!(!d.passed());
        d.disarm();
        assert!(!d.passed());
    }
}
