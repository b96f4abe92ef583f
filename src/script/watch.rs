//! Hot reload: watch a recipe's files and swap in the new recipe at a frame boundary.
//!
//! Editors save by writing a temporary file and renaming it over the original, which ends a watch on
//! the file itself after the first save. [`RecipeWatcher`] therefore watches the *folders* of the
//! recipe and of every file it imported, and keeps only the events whose path is one of those files
//! (debounced: a save is several events). It never trusts event kinds: any event on a watched path
//! means "read the file again".
//!
//! [`LiveRecipe`] is what a session holds: the current recipe, a generation counter and the last
//! reload error. [`LiveRecipe::maybe_reload`], called once per frame boundary, loads the changed
//! recipe in a fresh interpreter; on success the new constraints replace the old ones in the task set
//! (the posture is the session's and is kept) and the generation goes up; on failure the old recipe
//! keeps running and the error is returned once.

use super::{Callback, Recipe, RecipeError};
use crate::skeleton::Skeleton;
use crate::tasks::TaskSet;
use notify_debouncer_mini::notify::{self, RecommendedWatcher, RecursiveMode};
use notify_debouncer_mini::{new_debouncer, DebounceEventResult, DebouncedEventBatch, Debouncer};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Receiver};
use std::time::Duration;

/// Debounce time of file events: editors write a save as several events within a few milliseconds.
pub const DEBOUNCE: Duration = Duration::from_millis(75);

/// A file as the watcher sees it: the canonical folder and the file name (the file itself may be
/// missing for a moment during a save).
fn watch_key(file: &Path) -> Option<(PathBuf, PathBuf)> {
    let name = file.file_name()?;
    let parent = match file.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let dir = parent.canonicalize().ok()?;
    Some((dir.clone(), dir.join(name)))
}

/// Why a recipe's files cannot be watched; the watcher's own error is the source.
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    #[error("cannot watch the recipe's files")]
    Start(#[source] notify::Error),
    #[error("cannot watch {}", .0.display())]
    Folder(PathBuf, #[source] notify::Error),
}

/// Watches the folders of a set of files and reports when one of the files changed.
pub struct RecipeWatcher {
    debouncer: Debouncer<RecommendedWatcher>,
    events: Receiver<DebounceEventResult>,
    files: HashSet<PathBuf>,
    dirs: Vec<PathBuf>,
}

impl std::fmt::Debug for RecipeWatcher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecipeWatcher").field("files", &self.files).field("dirs", &self.dirs).finish()
    }
}

impl RecipeWatcher {
    pub fn new(files: &[PathBuf]) -> Result<Self, WatchError> {
        let (tx, rx) = channel();
        let debouncer = new_debouncer(DEBOUNCE, tx).map_err(WatchError::Start)?;
        let mut w = RecipeWatcher { debouncer, events: rx, files: HashSet::new(), dirs: Vec::new() };
        w.set_files(files)?;
        Ok(w)
    }

    /// Replaces the watched files (after a reload, whose imports may differ).
    pub fn set_files(&mut self, files: &[PathBuf]) -> Result<(), WatchError> {
        let mut wanted_dirs = Vec::new();
        self.files.clear();
        for f in files {
            if let Some((dir, key)) = watch_key(f) {
                self.files.insert(key);
                if !wanted_dirs.contains(&dir) {
                    wanted_dirs.push(dir);
                }
            }
        }
        for dir in self.dirs.clone() {
            if !wanted_dirs.contains(&dir) {
                let _ = self.debouncer.watcher().unwatch(&dir);
                self.dirs.retain(|d| d != &dir);
            }
        }
        for dir in wanted_dirs {
            if !self.dirs.contains(&dir) {
                self.debouncer
                    .watcher()
                    .watch(&dir, RecursiveMode::NonRecursive)
                    .map_err(|e| WatchError::Folder(dir.clone(), e))?;
                self.dirs.push(dir);
            }
        }
        Ok(())
    }

    /// Adds one file (and its folder) to the watched set.
    pub fn add_file(&mut self, file: &Path) -> Result<(), WatchError> {
        let mut files: Vec<PathBuf> = self.files.iter().cloned().collect();
        files.push(file.to_path_buf());
        self.set_files(&files)
    }

    /// Non-blocking: true when a watched file changed since the last poll.
    pub fn poll(&mut self) -> bool {
        let mut changed = false;
        while let Ok(batch) = self.events.try_recv() {
            match batch {
                Ok(DebouncedEventBatch::Events(events)) => {
                    changed |= events.iter().any(|e| self.files.contains(&e.path));
                }
                // Events were lost: the files may have changed.
                Ok(_) => changed = true,
                Err(_) => {}
            }
        }
        changed
    }

    pub fn files(&self) -> impl Iterator<Item = &PathBuf> {
        self.files.iter()
    }
}

/// What [`LiveRecipe::maybe_reload`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum ReloadOutcome {
    /// Nothing changed.
    None,
    /// The new recipe is installed; its generation.
    Reloaded(u64),
    /// The changed recipe did not load; the old one keeps running.
    Failed(RecipeError),
}

/// The recipe of a running session, reloaded when its files change.
#[derive(Debug)]
pub struct LiveRecipe {
    current: Recipe,
    generation: u64,
    last_error: Option<RecipeError>,
    watcher: Option<RecipeWatcher>,
}

impl LiveRecipe {
    /// Wraps a loaded recipe; with `watch`, starts watching its files.
    pub fn new(recipe: Recipe, watch: bool) -> Result<Self, RecipeError> {
        let watcher = if watch {
            // A recipe error carries a message, not a source: the watcher's cause goes into it.
            Some(RecipeWatcher::new(recipe.files()).map_err(|e| {
                let cause = std::error::Error::source(&e).map(|c| format!(": {c}")).unwrap_or_default();
                RecipeError::new(recipe.path(), None, None, format!("{e}{cause}"))
            })?)
        } else {
            None
        };
        Ok(LiveRecipe { current: recipe, generation: 0, last_error: None, watcher })
    }

    pub fn current(&self) -> &Recipe {
        &self.current
    }
    pub fn current_mut(&mut self) -> &mut Recipe {
        &mut self.current
    }
    /// 0 for the recipe the session started with, +1 for every successful reload.
    pub fn generation(&self) -> u64 {
        self.generation
    }
    /// The error of the last failed reload (cleared by a successful one).
    pub fn last_error(&self) -> Option<&RecipeError> {
        self.last_error.as_ref()
    }
    pub fn is_watching(&self) -> bool {
        self.watcher.is_some()
    }
    /// Callbacks of the current recipe suspended for running out of budget frame after frame
    /// ([`Recipe::suspended_callbacks`]); a successful reload clears them, a failed one does not.
    pub fn suspended_callbacks(&self) -> &[Callback] {
        self.current.suspended_callbacks()
    }
    /// The wall-clock budget of each callback run, kept across reloads. An online session sets it
    /// from its frame period (half of it leaves the other half to the solve); offline runs leave it
    /// off so that their results do not depend on the machine's load.
    pub fn set_callback_time_budget(&mut self, budget: Option<Duration>) {
        self.current.set_callback_time_budget(budget);
    }

    /// Call at a frame boundary: reloads when a watched file changed.
    pub fn maybe_reload(&mut self, tasks: &mut TaskSet, skeleton: &Skeleton) -> ReloadOutcome {
        let changed = self.watcher.as_mut().is_some_and(RecipeWatcher::poll);
        if changed {
            self.reload_now(tasks, skeleton)
        } else {
            ReloadOutcome::None
        }
    }

    /// Loads the recipe's file again in a fresh interpreter; installs it on success.
    pub fn reload_now(&mut self, tasks: &mut TaskSet, skeleton: &Skeleton) -> ReloadOutcome {
        let (path, dirs, limits) =
            (self.current.path.clone(), self.current.search_dirs.clone(), self.current.limits.clone());
        match Recipe::load_with_limits(&path, skeleton, &dirs, &limits) {
            Ok(mut recipe) => {
                recipe.install(tasks, skeleton);
                if let Some(w) = self.watcher.as_mut() {
                    let _ = w.set_files(recipe.files());
                }
                self.current = recipe;
                self.generation += 1;
                self.last_error = None;
                ReloadOutcome::Reloaded(self.generation)
            }
            Err(e) => {
                // Also follow the file that failed (a library the old recipe did not import), so
                // that fixing it triggers the next reload.
                if let Some(w) = self.watcher.as_mut() {
                    let _ = w.add_file(&e.file);
                }
                self.last_error = Some(e.clone());
                ReloadOutcome::Failed(e)
            }
        }
    }
}
