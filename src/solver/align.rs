//! Turning a skeleton's up axis onto the world's, shared by the session (before its first frame)
//! and the calibration fit (before its pose fit), so neither has to import the other.

use super::SolverParams;
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{Skeleton, UpAxis};
use crate::tasks::{Recruiting, Task, TaskKind, TaskSet};

/// Turns the root so that the skeleton's up axis points along the world's, by solving an orientation
/// task on the root alone (works for any order of the root's rotation axes).
pub fn align_up(skeleton: &Skeleton, posture: &mut Posture, world_up: UpAxis) {
    if skeleton.up == world_up {
        return;
    }
    let rot = glam::DQuat::from_rotation_arc(skeleton.up.vector(), world_up.vector());
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, posture, &mut fk);
    let goal = rot * fk.world_from_joint[0].quat();
    let mut tasks = TaskSet::new();
    tasks.insert(
        Task::new(TaskKind::Orientation { effector: 0, goal })
            .with_recruiting(Recruiting::Joints(vec![0]))
            .with_tolerance(1e-9)
            .with_max_step(0.5),
    );
    let params = SolverParams { max_iterations: 100, ..SolverParams::default() };
    super::Solver::new().solve(skeleton, &mut tasks, posture, &params);
}
