//! Pose priors learned from example motion: what no sensor sees, filled from how people move.
//!
//! A prior is a database of postures of one skeleton ([`file`]). In a session it is searched with
//! features of the sensed effectors, expressed so that where the performer stands and which way they
//! face do not matter ([`features`]); a model ([`model`]: k nearest neighbours, or ridge regression)
//! predicts a whole posture and whether each foot is planted; the session turns the prediction into
//! constraints *below* the sensors ([`runtime`]), so the sensors stay exact and the prior decides only
//! what they leave free (the strict-priority framework of Baerlocher & Boulic; compare the motion
//! constraint of Raunhardt & Boulic 2009). [`build`] makes a prior from clips, retargeting them when
//! they are not on the target skeleton. `docs/prior.md` has the file format, the measured figures and
//! the comparison of the two models.

pub mod build;
pub mod features;
pub mod file;
pub mod mirror;
pub mod model;
pub mod runtime;
pub mod search;

pub use file::{PriorData, PriorError};
pub use model::ModelKind;
pub use runtime::{PriorRequest, PriorRuntime};
