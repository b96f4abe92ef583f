//! primo: configurable motion capture with prioritized inverse kinematics.
//!
//! ```text
//! device or recording ─> SensorFrame ─> recipe (script) ─> goals ─> TaskSet ─> Solver ─> Posture ─> sinks
//! ```
//!
//! - [`skeleton`]: the immutable body model (joints, degrees of freedom, limits, masses, names).
//! - [`posture`]: the state, one value per degree of freedom.
//! - [`kinematics`]: forward kinematics and Jacobians as free functions.
//! - [`rig`]: the import policy that turns a skeleton read from a file into a usable rig.
//! - [`frame`]: the sensor [`frame::Sample`] and [`frame::SensorFrame`] that devices and recordings produce.
//! - [`tasks`]: the constraints and the [`tasks::TaskSet`] with generational handles.
//! - [`solver`]: the strict-priority solver of Baerlocher & Boulic (2004) and a one-level baseline.
//! - [`recordings`]: C3D, TRC, BVH, ASF/AMC and CSV readers and writers.
//! - [`sample`]: the bundled synthetic clarinet recording, generated with the solver.
//! - [`filter`]: sensor filters (One Euro online, zero-phase Butterworth offline).
//! - [`calibrate`]: marker offsets and segment scales from a calibration trial.
//!
//! `ARCHITECTURE.md` orders the modules by the data flow; `tests/layers.rs` keeps imports to that order.

pub mod bench;
pub mod calibrate;
pub mod devices;
pub mod eval;
pub mod filter;
pub mod frame;
pub mod kinematics;
pub mod plot;
pub mod posture;
pub mod prior;
pub mod recordings;
pub mod rig;
pub mod sample;
pub mod script;
pub mod session;
pub mod sinks;
pub mod skeleton;
pub mod solver;
pub mod tasks;
pub mod viewer;

pub use posture::Posture;
pub use skeleton::Skeleton;
