//! What the solver asks of each task every iteration: its error (goal minus current, in the task's
//! own coordinates, scaled to a maximum step), its residual for the stopping rules, and its
//! Jacobian rows over the recruited degrees of freedom.

use super::{
    floor_basis, support, upright, ComTarget, GoalBlend, Recruiting, Task, TaskKind, TaskStack, SUPPORT_HOLD_BAND_M,
};
use crate::kinematics::{self, ball, Coordinates, FkBuffer};
use crate::skeleton::{Skeleton, UpAxis};
use glam::{DQuat, DVec3};
/// Scratch used while linearising tasks (support polygon points).
#[derive(Debug, Clone, Default)]
pub struct TaskScratch {
    points: Vec<[f64; 2]>,
    hull: Vec<[f64; 2]>,
    shrunk: Vec<[f64; 2]>,
    rows3: Vec<f64>,
    /// Outward normal (floor coordinates) of the edge a support constraint holds the centre of mass
    /// on, when it writes that single row.
    hold_normal: [f64; 2],
}

/// Fills the dof mask of a task from its recruiting and the solver scope.
pub fn recruit_mask(skeleton: &Skeleton, task: &Task, scope: &[bool], mask: &mut Vec<bool>) {
    let n = skeleton.dof_count();
    mask.clear();
    match &task.recruiting {
        Recruiting::All => mask.extend_from_slice(&scope[..n]),
        Recruiting::Joints(joints) => {
            mask.resize(n, false);
            for &j in joints {
                if j < skeleton.joint_count() {
                    for i in skeleton.dof_range(j) {
                        mask[i] = scope[i];
                    }
                }
            }
        }
        Recruiting::Chain(count) => {
            mask.resize(n, false);
            let mut left = *count;
            let mut j = task.kind.effector();
            while let (Some(k), true) = (j, left > 0) {
                let range = skeleton.dof_range(k);
                if !range.is_empty() {
                    for i in range {
                        mask[i] = scope[i];
                    }
                    left -= 1;
                }
                j = skeleton.joint(k).parent;
            }
        }
    }
    if matches!(task.kind, TaskKind::Posture { .. }) {
        for j in root_chain(skeleton) {
            for i in skeleton.dof_range(j) {
                mask[i] = false;
            }
        }
    }
}

/// The joints a posture attraction leaves out: the skeleton's root, which places and turns the whole
/// body. Pulling it towards reference values would pull the body towards the world origin or a fixed
/// heading, which no reference posture means. (On rigs with a floor-level reference bone as root, the
/// pelvis below it stays in the attraction: it only says how the pelvis sits on the reference bone,
/// which carries the heading.)
pub fn root_chain(skeleton: &Skeleton) -> Vec<usize> {
    vec![skeleton.root()]
}

/// The error of a task now, as a vector (metres or radians) with its row count; `None` for tasks that
/// write no rows now (inactive support constraint, posture). Also captures a fix-position's hold point.
pub fn task_error(
    skeleton: &Skeleton,
    fk: &FkBuffer,
    task: &mut Task,
    up: UpAxis,
    scratch: &mut TaskScratch,
) -> Option<([f64; 6], usize)> {
    let mut e = [0.0; 6];
    let blend = &mut task.blend;
    let point_goal = |blend: &mut Option<GoalBlend>, goal_m: DVec3, p: DVec3| match blend {
        Some(b) => b.point_goal(goal_m, p),
        None => goal_m,
    };
    let rotation_goal = |blend: &mut Option<GoalBlend>, goal: DQuat, r: DQuat| match blend {
        Some(b) => b.rotation_goal(goal, r),
        None => goal,
    };
    let rows = match &mut task.kind {
        TaskKind::Position { effector, local_offset_m, goal_m } => {
            let p = fk.point_world(*effector, *local_offset_m);
            put3(&mut e, 0, point_goal(blend, *goal_m, p) - p);
            3
        }
        TaskKind::Orientation { effector, goal } => {
            let r = fk.world_from_joint[*effector].quat();
            put3(&mut e, 0, kinematics::rotation_error(r, rotation_goal(blend, *goal, r)));
            3
        }
        TaskKind::Pose { effector, local_offset_m, goal_m, goal } => {
            let p = fk.point_world(*effector, *local_offset_m);
            let r = fk.world_from_joint[*effector].quat();
            put3(&mut e, 0, point_goal(blend, *goal_m, p) - p);
            put3(&mut e, 3, kinematics::rotation_error(r, rotation_goal(blend, *goal, r)));
            6
        }
        TaskKind::FixPosition { effector, local_offset_m, held_m } => {
            let p = fk.point_world(*effector, *local_offset_m);
            let held = *held_m.get_or_insert(p);
            put3(&mut e, 0, held - p);
            3
        }
        TaskKind::CenterOfMass(ComTarget::Point { goal_m, horizontal_only }) => {
            let d = point_goal(blend, *goal_m, fk.com_world) - fk.com_world;
            if *horizontal_only {
                let (a, b) = floor_basis(up);
                e[0] = d.dot(a);
                e[1] = d.dot(b);
                2
            } else {
                put3(&mut e, 0, d);
                3
            }
        }
        TaskKind::CenterOfMass(ComTarget::Support { joints, margin_m }) => {
            let (a, b) = floor_basis(up);
            scratch.points.clear();
            for &j in joints.iter() {
                let p = fk.joint_position(j);
                scratch.points.push([p.dot(a), p.dot(b)]);
            }
            if scratch.points.is_empty() {
                return None;
            }
            support::convex_hull(&mut scratch.points, &mut scratch.hull);
            support::shrink_polygon(&scratch.hull, *margin_m, &mut scratch.shrunk);
            let c = [fk.com_world.dot(a), fk.com_world.dot(b)];
            if let Some((depth, outward)) = support::depth_inside(&scratch.shrunk, c) {
                if depth >= SUPPORT_HOLD_BAND_M {
                    return None;
                }
                scratch.hold_normal = outward;
                return Some((e, 1));
            }
            let target = support::nearest_inside(&scratch.shrunk, c);
            let d = [target[0] - c[0], target[1] - c[1]];
            if d[0] == 0.0 && d[1] == 0.0 {
                // On a polygon without interior (one or two support points).
                return None;
            }
            e[0] = d[0];
            e[1] = d[1];
            2
        }
        TaskKind::LookAt { effector, local_axis, target_m } => {
            let rot = fk.joint_rotation(*effector);
            let axis = (rot * *local_axis).normalize_or_zero();
            let to_target = (*target_m - fk.joint_position(*effector)).normalize_or_zero();
            let (b1, b2) = perpendicular_basis(axis);
            let c = axis.cross(to_target);
            let s = c.length();
            let angle = s.atan2(axis.dot(to_target));
            let w = if s > 1e-12 {
                c * (angle / s)
            } else if axis.dot(to_target) < 0.0 {
                b1 * angle
            } else {
                DVec3::ZERO
            };
            e[0] = w.dot(b1);
            e[1] = w.dot(b2);
            2
        }
        TaskKind::Upright { effector, local_axis } => {
            let axis = (fk.joint_rotation(*effector) * *local_axis).normalize_or_zero();
            let [x, y] = upright::tilt_error(axis, up);
            e[0] = x;
            e[1] = y;
            2
        }
        TaskKind::JointTarget { joint, values } => {
            let range = skeleton.dof_range(*joint);
            let m = range.len().min(6);
            // q is not in the FK buffer; the caller fills joint errors (see `linearize`).
            let _ = values;
            m
        }
        TaskKind::Posture { .. } => return None,
    };
    if let Some(b) = &mut task.blend {
        b.captured = true;
    }
    Some((e, rows))
}

fn put3(e: &mut [f64; 6], at: usize, v: DVec3) {
    e[at] = v.x;
    e[at + 1] = v.y;
    e[at + 2] = v.z;
}

/// Two unit vectors perpendicular to `axis` and to each other.
fn perpendicular_basis(axis: DVec3) -> (DVec3, DVec3) {
    let helper = if axis.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let b1 = axis.cross(helper).normalize_or_zero();
    let b2 = axis.cross(b1);
    (b1, b2)
}

/// The residual norm of a task's error (what [`linearize`] returns, without writing rows). For joint
/// targets it needs `q`; a joint target with fewer values than the joint has dofs leaves the rest free.
pub fn task_residual(
    skeleton: &Skeleton,
    fk: &FkBuffer,
    q: &[f64],
    task: &mut Task,
    up: UpAxis,
    scratch: &mut TaskScratch,
) -> f64 {
    if let TaskKind::JointTarget { joint, values } = &task.kind {
        let mut sq = 0.0;
        let mut largest = 0.0f64;
        joint_target_error(skeleton, *joint, values, q, |_, _, d| {
            sq += d * d;
            largest = largest.max(d.abs());
        });
        return if sq.is_finite() { sq.sqrt() } else { largest * (sq / (largest * largest)).sqrt() };
    }
    match task_error(skeleton, fk, task, up, scratch) {
        Some((e, m)) => error_norm(&e[..m]),
        None => 0.0,
    }
}

/// The Euclidean norm of an error vector, finite for every finite vector: the sum of squares of a goal
/// about 1e154 m away overflows, and an infinite residual would clamp the task's step to nothing, so
/// the solver would drop the task without a word. Such a vector is scaled by its largest entry first;
/// below that the plain sum is used (the same bits as before for every reachable goal).
pub fn error_norm(e: &[f64]) -> f64 {
    let sq: f64 = e.iter().map(|v| v * v).sum();
    if sq.is_finite() {
        return sq.sqrt();
    }
    let largest = e.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    if !largest.is_finite() {
        return f64::INFINITY;
    }
    largest * e.iter().map(|v| (v / largest) * (v / largest)).sum::<f64>().sqrt()
}

/// Calls `visit(k, i, error)` for every degree of freedom `i` (the joint's `k`-th) of a joint target:
/// the target minus the value, or, on the rotations of a ball joint, the local increment that turns
/// the joint to the target (what the solver's unit column for that dof moves; see
/// [`crate::kinematics::ball`]). A missing value targets the current one.
fn joint_target_error(
    skeleton: &Skeleton,
    joint: usize,
    values: &[f64],
    q: &[f64],
    mut visit: impl FnMut(usize, usize, f64),
) {
    let range = skeleton.dof_range(joint);
    let target = |k: usize| values.get(k).copied().unwrap_or(q[range.start + k]);
    let ball = ball::ball_first_dof(skeleton.joint(joint));
    let ball_error = ball.map(|f| {
        let i = range.start + f;
        let axes = ball::ball_axes(skeleton.joint(joint), f);
        ball::ball_difference(&axes, [q[i], q[i + 1], q[i + 2]], [target(f), target(f + 1), target(f + 2)])
    });
    for (k, i) in range.clone().enumerate() {
        let d = match (ball, ball_error) {
            (Some(f), Some(e)) if (f..f + 3).contains(&k) => e[k - f],
            _ => target(k) - q[i],
        };
        visit(k, i, d);
    }
}

/// Writes one task's rows (Jacobian and clamped, weighted, activation-scaled error) onto the stack.
/// Returns the task's residual norm before the step (0 for a task that writes no rows).
#[allow(clippy::too_many_arguments)]
pub fn linearize(
    skeleton: &Skeleton,
    fk: &FkBuffer,
    q: &[f64],
    task: &mut Task,
    mask: &[bool],
    up: UpAxis,
    scratch: &mut TaskScratch,
    stack: &mut TaskStack,
) -> f64 {
    let n = skeleton.dof_count();
    let w = task.weight.max(0.0).sqrt();
    // A blending goal already makes the ramp; scaling the step too would slow it again online.
    let activation = if task.blend.is_some() { 1.0 } else { task.activation };
    let max_step = task.max_step;
    if let TaskKind::JointTarget { joint, values } = &task.kind {
        let m = skeleton.dof_range(*joint).len();
        let (jac, err) = stack.push_rows(m);
        let mut sq = 0.0;
        joint_target_error(skeleton, *joint, values, q, |k, i, d| {
            sq += d * d;
            if mask[i] {
                jac[k * n + i] = w;
            }
            err[k] = d;
        });
        let residual = if sq.is_finite() { sq.sqrt() } else { error_norm(err) };
        scale_error(err, residual, max_step, w * activation);
        return residual;
    }
    let Some((e, m)) = task_error(skeleton, fk, task, up, scratch) else {
        return 0.0;
    };
    let residual = error_norm(&e[..m]);
    let (jac, err) = stack.push_rows(m);
    err.copy_from_slice(&e[..m]);
    scale_error(err, residual, max_step, w * activation);
    match &task.kind {
        TaskKind::Position { effector, local_offset_m, .. }
        | TaskKind::FixPosition { effector, local_offset_m, .. } => {
            let p = fk.point_world(*effector, *local_offset_m);
            kinematics::point_jacobian_in(INCREMENTS, skeleton, fk, *effector, p, Some(mask), jac);
        }
        TaskKind::Orientation { effector, .. } => {
            kinematics::orientation_jacobian_in(INCREMENTS, skeleton, fk, *effector, Some(mask), jac);
        }
        TaskKind::Pose { effector, local_offset_m, .. } => {
            let p = fk.point_world(*effector, *local_offset_m);
            let (top, bottom) = jac.split_at_mut(3 * n);
            kinematics::point_jacobian_in(INCREMENTS, skeleton, fk, *effector, p, Some(mask), top);
            kinematics::orientation_jacobian_in(INCREMENTS, skeleton, fk, *effector, Some(mask), bottom);
        }
        TaskKind::CenterOfMass(ComTarget::Point { horizontal_only: false, .. }) => {
            kinematics::com_jacobian_in(INCREMENTS, skeleton, fk, Some(mask), jac);
        }
        TaskKind::CenterOfMass(_) => {
            scratch.rows3.resize(3 * n, 0.0);
            kinematics::com_jacobian_in(INCREMENTS, skeleton, fk, Some(mask), &mut scratch.rows3);
            let (a, b) = floor_basis(up);
            if m == 1 {
                let [x, y] = scratch.hold_normal;
                project_rows(&scratch.rows3, n, &[a * x + b * y], jac);
            } else {
                project_rows(&scratch.rows3, n, &[a, b], jac);
            }
        }
        TaskKind::LookAt { effector, local_axis, .. } => {
            scratch.rows3.resize(3 * n, 0.0);
            kinematics::orientation_jacobian_in(INCREMENTS, skeleton, fk, *effector, Some(mask), &mut scratch.rows3);
            let axis = (fk.joint_rotation(*effector) * *local_axis).normalize_or_zero();
            let (b1, b2) = perpendicular_basis(axis);
            project_rows(&scratch.rows3, n, &[b1, b2], jac);
        }
        TaskKind::Upright { effector, local_axis } => {
            scratch.rows3.resize(3 * n, 0.0);
            kinematics::orientation_jacobian_in(INCREMENTS, skeleton, fk, *effector, Some(mask), &mut scratch.rows3);
            let axis = (fk.joint_rotation(*effector) * *local_axis).normalize_or_zero();
            upright::tilt_rows(axis, up, &scratch.rows3, n, jac);
        }
        TaskKind::JointTarget { .. } | TaskKind::Posture { .. } => {}
    }
    if w != 1.0 {
        for v in jac.iter_mut() {
            *v *= w;
        }
    }
    residual
}

/// The solver steps ball joints in local rotation increments (see [`crate::kinematics::ball`]), so
/// every task row is written in those coordinates.
const INCREMENTS: Coordinates = Coordinates::Increments;

/// Scales an error step: norm-clamped to `max_step`, then multiplied by `factor`.
fn scale_error(err: &mut [f64], norm: f64, max_step: f64, factor: f64) {
    let clamp = if max_step > 0.0 && norm > max_step { max_step / norm } else { 1.0 };
    let s = clamp * factor;
    for v in err.iter_mut() {
        *v *= s;
    }
}

/// rows_out[k] = dirs[k]^T * rows3 (rows3 is 3 x n).
fn project_rows(rows3: &[f64], n: usize, dirs: &[DVec3], out: &mut [f64]) {
    for (k, d) in dirs.iter().enumerate() {
        for i in 0..n {
            out[k * n + i] = d.x * rows3[i] + d.y * rows3[n + i] + d.z * rows3[2 * n + i];
        }
    }
}
