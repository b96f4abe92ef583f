//! The solver: strict-priority inverse kinematics (Baerlocher & Boulic 2004).
//!
//! - [`priority`]: one step of the prioritized solver with the joint-limit clamping loop.
//! - [`solve`]: the iteration over steps for one frame, with its stopping rules and report.
//! - [`align`]: turning a skeleton's up axis onto the world's by a solve on the root.

pub mod align;
pub mod eigen;
pub mod linalg;
pub mod priority;
pub mod solve;

/// The solver's input: the tasks linearised level by level. It is written by the tasks
/// ([`crate::tasks::stack`], its owner) and named here because every step takes one.
pub use crate::tasks::TaskStack;
pub use align::align_up;
pub use priority::{Damping, PrioritySolver, StepInfo, StepParams};
pub use solve::{LevelResidual, SolveReport, SolveStatus, Solver, SolverMode, SolverParams, TaskResidual};
