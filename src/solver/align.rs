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

/// Where [`face_goals`] put the skeleton.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// The turn about the world's up axis, radians.
    pub yaw_rad: f64,
    /// How far the root moved, metres.
    pub moved_m: f64,
}

/// With joints held where the skeleton starts, turns below this are left to the solve (see
/// [`face_goals`]); larger ones are where a solve from a posture facing away from the sensors can
/// settle in a twisted body.
pub const HOLDING_MIN_YAW_RAD: f64 = std::f64::consts::FRAC_PI_4;

/// Turns the whole body about the world's up axis, and moves it, so that the effector points of the
/// active point goals (position, pose, a held fixed position) are as near their goals as a rigid
/// turn and shift can bring them: a least-squares fit of the heading on the floor (the 2-D
/// Procrustes rotation about `up`) and of the shift in 3-D. A session starting from a skeleton that
/// faces one way while the performer faces another (the default humanoid faces +Y, a clip may walk
/// along -Y) would otherwise need the iterative solve to turn the body half round, and it can end in
/// a local minimum instead (legs crossed, the trunk twisted) that later frames inherit. It is
/// applied whatever the turn, small ones included: the first solve then starts from the same
/// posture relative to the sensors whatever the performer's heading, and since the solve itself
/// does not depend on the heading, a take turned about the up axis reconstructs as the unturned
/// one does (with a threshold of 45 degrees, CMU 01_01 at its own heading and turned by 90 degrees
/// settled 1 to 3 mm of MPJPE apart). The exception is a recipe that holds joints
/// where the skeleton starts (`fix_position` with no goal), which is turned only beyond
/// [`HOLDING_MIN_YAW_RAD`]. Needs two goals or more spread on the floor; returns what it did.
pub fn face_goals(skeleton: &Skeleton, tasks: &TaskSet, posture: &mut Posture, world_up: UpAxis) -> Option<Placement> {
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, posture, &mut fk);
    let mut pairs: Vec<(glam::DVec3, glam::DVec3)> = Vec::new();
    for (_, task) in tasks.iter() {
        if !task.is_active() {
            continue;
        }
        let (effector, offset, goal) = match &task.kind {
            TaskKind::Position { effector, local_offset_m, goal_m }
            | TaskKind::Pose { effector, local_offset_m, goal_m, .. } => (*effector, *local_offset_m, *goal_m),
            TaskKind::FixPosition { effector, local_offset_m, held_m: Some(held) } => {
                (*effector, *local_offset_m, *held)
            }
            _ => continue,
        };
        let point = fk.point_world(effector, offset);
        if point.is_finite() && goal.is_finite() {
            pairs.push((point, goal));
        }
    }
    if pairs.len() < 2 {
        return None;
    }
    let up = world_up.vector();
    let n = pairs.len() as f64;
    let centre_point = pairs.iter().map(|p| p.0).sum::<glam::DVec3>() / n;
    let centre_goal = pairs.iter().map(|p| p.1).sum::<glam::DVec3>() / n;
    let flat = |v: glam::DVec3| v - up * v.dot(up);
    let (mut sin_sum, mut cos_sum, mut spread) = (0.0, 0.0, 0.0);
    for (p, g) in &pairs {
        let (a, b) = (flat(*p - centre_point), flat(*g - centre_goal));
        sin_sum += a.cross(b).dot(up);
        cos_sum += a.dot(b);
        spread += a.length() * b.length();
    }
    // Goals (or effectors) that all stand on one vertical line say nothing of the heading.
    if spread < 1e-4 * n {
        return None;
    }
    let yaw_rad = sin_sum.atan2(cos_sum);
    // A recipe that holds joints where the skeleton starts (a fixed position with no goal yet: feet
    // glued where they stand) says that the starting placement is the performer's: moving the body
    // would move the held joints with it. It is only turned when it faces away.
    let holds_start =
        tasks.iter().any(|(_, t)| t.is_active() && matches!(t.kind, TaskKind::FixPosition { held_m: None, .. }));
    if holds_start && yaw_rad.abs() < HOLDING_MIN_YAW_RAD {
        return None;
    }
    let turn = glam::DQuat::from_axis_angle(up, yaw_rad);
    let root_m = fk.joint_position(0);
    let goal_root_m = turn * (root_m - centre_point) + centre_goal;
    let goal = (turn * fk.world_from_joint[0].quat()).normalize();
    let mut place = TaskSet::new();
    let root_only = Recruiting::Joints(vec![0]);
    place.insert(
        Task::new(TaskKind::position(0, glam::DVec3::ZERO, goal_root_m))
            .with_recruiting(root_only.clone())
            .with_tolerance(1e-6)
            .with_max_step(1e3),
    );
    place.insert(
        Task::new(TaskKind::Orientation { effector: 0, goal })
            .with_recruiting(root_only)
            .with_tolerance(1e-9)
            .with_max_step(0.5),
    );
    let params = SolverParams { max_iterations: 100, up: world_up, ..SolverParams::default() };
    super::Solver::new().solve(skeleton, &mut place, posture, &params);
    Some(Placement { yaw_rad, moved_m: root_m.distance(goal_root_m) })
}
