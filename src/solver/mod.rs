//! The solver: strict-priority inverse kinematics (Baerlocher & Boulic 2004).
//!
//! - [`stack`]: the linearised tasks of one iteration, level by level.
//! - [`priority`]: one step of the prioritized solver with the joint-limit clamping loop.
//! - [`solve`]: the iteration over steps for one frame, with its stopping rules and report.
//! - [`align`]: turning a skeleton's up axis onto the world's by a solve on the root.

pub mod align;
pub mod linalg;
pub mod priority;
pub mod solve;
pub mod stack;

pub use align::align_up;
pub use priority::{Damping, PrioritySolver, StepInfo, StepParams};
pub use solve::{LevelResidual, SolveReport, SolveStatus, Solver, SolverMode, SolverParams, TaskResidual};
pub use stack::TaskStack;
