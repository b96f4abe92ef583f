//! The linearised task stack handed to the priority solver each iteration.
//!
//! It lives with the tasks, which write it ([`super::linearize`]); the solver only reads it. The
//! solver already depends on the task set (it iterates over it), so owning the stack there would
//! make the two modules import each other.
//!
//! Tasks write their Jacobian rows and desired error steps here, level by level, highest priority
//! first. Rows are already multiplied by the square root of the task's weight (so that within a level
//! the least-squares solution minimises `sum w_k |J_k dq - dx_k|^2`), and the error step is already
//! norm-clamped and scaled by the task's activation. The stack owns its memory and keeps it between
//! iterations: [`TaskStack::reset`] clears it without freeing, so the iteration loop never allocates
//! once the largest stack has been seen.

/// One priority level: a contiguous range of rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LevelRows {
    pub first_row: usize,
    pub row_count: usize,
    /// The user's priority number (1 is highest). Informational: the order in the stack is the order.
    pub priority: u32,
}

#[derive(Debug, Clone, Default)]
pub struct TaskStack {
    n: usize,
    rows: usize,
    /// Row-major, `rows x n`; may be longer than used.
    jacobian: Vec<f64>,
    /// Desired task-space step per row; may be longer than used.
    error: Vec<f64>,
    levels: Vec<LevelRows>,
}

impl TaskStack {
    pub fn new(n: usize) -> Self {
        TaskStack { n, ..Default::default() }
    }
    /// Empties the stack for `n` degrees of freedom, keeping the allocated memory.
    pub fn reset(&mut self, n: usize) {
        self.n = n;
        self.rows = 0;
        self.levels.clear();
    }
    /// Number of degrees of freedom (columns).
    pub fn n(&self) -> usize {
        self.n
    }
    /// Total number of rows over all levels.
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Starts a new level; rows pushed after this belong to it.
    pub fn begin_level(&mut self, priority: u32) {
        self.levels.push(LevelRows { first_row: self.rows, row_count: 0, priority });
    }
    /// Appends `m` rows to the current level (starting one if none is open) and returns them zeroed:
    /// the Jacobian block (`m x n`, row-major) and the error step (`m`).
    pub fn push_rows(&mut self, m: usize) -> (&mut [f64], &mut [f64]) {
        if self.levels.is_empty() {
            self.begin_level(1);
        }
        let n = self.n;
        let start = self.rows;
        let end = start + m;
        if self.jacobian.len() < end * n {
            self.jacobian.resize(end * n, 0.0);
        }
        if self.error.len() < end {
            self.error.resize(end, 0.0);
        }
        self.rows = end;
        if let Some(level) = self.levels.last_mut() {
            level.row_count += m;
        }
        let j = &mut self.jacobian[start * n..end * n];
        j.fill(0.0);
        let e = &mut self.error[start..end];
        e.fill(0.0);
        (j, e)
    }
    /// Removes the last `m` rows pushed (a task that turned out inactive after writing).
    pub fn pop_rows(&mut self, m: usize) {
        let m = m.min(self.rows);
        self.rows -= m;
        if let Some(level) = self.levels.last_mut() {
            level.row_count = level.row_count.saturating_sub(m);
        }
    }
    pub fn levels(&self) -> &[LevelRows] {
        &self.levels
    }
    /// Jacobian rows of a level (`row_count x n`, row-major).
    pub fn level_jacobian(&self, level: usize) -> &[f64] {
        let l = self.levels[level];
        &self.jacobian[l.first_row * self.n..(l.first_row + l.row_count) * self.n]
    }
    /// Error-step rows of a level.
    pub fn level_error(&self, level: usize) -> &[f64] {
        let l = self.levels[level];
        &self.error[l.first_row..l.first_row + l.row_count]
    }
    /// All used Jacobian rows.
    pub fn jacobian(&self) -> &[f64] {
        &self.jacobian[..self.rows * self.n]
    }
    /// All used error rows.
    pub fn error(&self) -> &[f64] {
        &self.error[..self.rows]
    }
    /// Keeps only the first `levels` levels (for a correction step that solves the higher levels alone).
    pub fn truncate_levels(&mut self, levels: usize) {
        if levels < self.levels.len() {
            self.levels.truncate(levels);
            self.rows = self.levels.last().map(|l| l.first_row + l.row_count).unwrap_or(0);
        }
    }
    /// Merges every level into one (for the one-level baseline), keeping the rows.
    pub fn flatten(&mut self) {
        if self.levels.len() > 1 {
            let priority = self.levels[0].priority;
            self.levels.clear();
            self.levels.push(LevelRows { first_row: 0, row_count: self.rows, priority });
        }
    }
}
