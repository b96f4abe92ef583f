//! Where a constraint's goal and effector are now, as points in the world: what the viewer draws
//! and the CSV sink writes beside the joints. It lives with the tasks because it reads nothing but a
//! task and the forward kinematics of the posture it was solved for, so every output can use it.

use super::{floor_basis, support, ComTarget, Task, TaskKind, TaskSet};
use crate::kinematics::FkBuffer;
use crate::skeleton::UpAxis;
use glam::DVec3;

/// The point of the floor below `p` (the floor is the plane through the origin normal to `up`).
pub fn floor_point(p: DVec3, up: UpAxis) -> DVec3 {
    let u = up.vector();
    p - u * p.dot(u)
}

/// The support polygon of these joints: the convex hull of their floor projections, as 3-D points
/// on the floor.
pub fn support_polygon(fk: &FkBuffer, joints: &[usize], up: UpAxis) -> Vec<DVec3> {
    let (a, b) = floor_basis(up);
    let mut points: Vec<[f64; 2]> = joints
        .iter()
        .filter(|&&j| j < fk.world_from_joint.len())
        .map(|&j| {
            let p = fk.joint_position(j);
            [p.dot(a), p.dot(b)]
        })
        .collect();
    let mut hull = Vec::new();
    support::convex_hull(&mut points, &mut hull);
    hull.iter().map(|p| a * p[0] + b * p[1]).collect()
}

/// The goal point and the effector point of a constraint now, for the kinds that have them.
pub fn constraint_points(task: &Task, fk: &FkBuffer, up: UpAxis) -> (Option<DVec3>, Option<DVec3>) {
    match &task.kind {
        TaskKind::Position { effector, local_offset_m, goal_m }
        | TaskKind::Pose { effector, local_offset_m, goal_m, .. } => {
            (Some(*goal_m), Some(fk.point_world(*effector, *local_offset_m)))
        }
        TaskKind::FixPosition { effector, local_offset_m, held_m } => {
            (*held_m, Some(fk.point_world(*effector, *local_offset_m)))
        }
        TaskKind::LookAt { effector, target_m, .. } => (Some(*target_m), Some(fk.joint_position(*effector))),
        TaskKind::CenterOfMass(ComTarget::Point { goal_m, horizontal_only }) => {
            if *horizontal_only {
                (Some(floor_point(*goal_m, up)), Some(floor_point(fk.com_world, up)))
            } else {
                (Some(*goal_m), Some(fk.com_world))
            }
        }
        TaskKind::CenterOfMass(ComTarget::Support { joints, margin_m }) => {
            let (a, b) = floor_basis(up);
            let hull: Vec<[f64; 2]> = support_polygon(fk, joints, up).iter().map(|p| [p.dot(a), p.dot(b)]).collect();
            let com = floor_point(fk.com_world, up);
            if hull.is_empty() {
                return (None, Some(com));
            }
            let mut shrunk = Vec::new();
            support::shrink_polygon(&hull, *margin_m, &mut shrunk);
            let target = support::nearest_inside(&shrunk, [com.dot(a), com.dot(b)]);
            (Some(a * target[0] + b * target[1]), Some(com))
        }
        TaskKind::Orientation { .. }
        | TaskKind::Upright { .. }
        | TaskKind::JointTarget { .. }
        | TaskKind::Posture { .. } => (None, None),
    }
}

/// The support joints of the first centre-of-mass constraint with a support polygon, if any.
pub fn support_joints(tasks: &TaskSet) -> Option<Vec<usize>> {
    tasks.iter().find_map(|(_, t)| match &t.kind {
        TaskKind::CenterOfMass(ComTarget::Support { joints, .. }) => Some(joints.clone()),
        _ => None,
    })
}
