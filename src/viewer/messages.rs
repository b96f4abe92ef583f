//! The messages of the viewer protocol (see `docs/viewer.md`): one `scene` message, then one `frame`
//! message per solved frame. Both are JSON; numbers that only feed the display are `f32` rounded to
//! 0.1 mm (positions) so that a frame of the default humanoid stays near 3 KB.

use crate::kinematics::FkBuffer;
use crate::skeleton::{Skeleton, UpAxis};
use crate::solver::SolveReport;
use crate::tasks::points::{constraint_points, floor_point};
use crate::tasks::{Task, TaskSet};
use glam::DVec3;
use serde::Serialize;

/// What the page draws once: the skeleton's structure, the sensors' and constraints' names, the
/// colours of the priority levels and the assets (props, segment meshes, reference video).
#[derive(Debug, Clone, Default, Serialize)]
pub struct SceneMsg {
    /// `"live"` (frames come over the WebSocket) or `"recorded"` (all frames from `/frames.json`).
    pub mode: String,
    /// A title for the page (the recording or result file).
    pub title: String,
    /// Frames per second of the source (0 when unknown).
    pub rate_hz: f64,
    /// The world's up axis as a unit vector (the floor is the plane through the origin normal to it).
    pub up: [f32; 3],
    pub skeleton_name: String,
    pub joints: Vec<JointInfo>,
    pub sensors: Vec<String>,
    pub constraints: Vec<ConstraintInfo>,
    /// Colour of each priority level, as in the plots and the HTML report.
    pub level_colors: Vec<LevelColor>,
    /// Frames in `/frames.json` (recorded mode; 0 live).
    pub frame_count: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct JointInfo {
    pub name: String,
    /// Index of the parent joint; `None` for the root.
    pub parent: Option<usize>,
    /// Radius of the capsule the page draws from the parent to this joint, metres (0 for the root;
    /// see [`super::body`]).
    pub radius_m: f32,
    /// No bone of nonzero length below this joint: the capsule ends at it ([`super::body::body_ends`]).
    pub end: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct ConstraintInfo {
    pub id: u64,
    pub name: String,
    pub kind: String,
    pub level: u32,
}

#[derive(Debug, Clone, Serialize)]
pub struct LevelColor {
    pub level: u32,
    pub color: String,
}

/// One solved frame.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FrameMsg {
    pub index: u64,
    pub time_s: f64,
    /// World position of every joint, 3 numbers per joint in skeleton order, metres.
    pub joints_m: Vec<f32>,
    /// World rotation of every joint as a quaternion (x, y, z, w), 4 numbers per joint; sent only
    /// when segment meshes are attached (empty otherwise).
    pub joint_quats: Vec<f32>,
    /// Sensor positions, 3 numbers per sensor in the order of the scene's `sensors`, metres (zeros
    /// where missing).
    pub sensors_m: Vec<f32>,
    /// 1 where the sensor was seen this frame, 0 where missing.
    pub sensor_valid: Vec<u8>,
    pub constraints: Vec<ConstraintMsg>,
    /// Centre of mass, metres.
    pub com_m: Option<[f32; 3]>,
    /// Its projection on the floor.
    pub com_floor_m: Option<[f32; 3]>,
    /// The support polygon on the floor (counter-clockwise), metres; empty when there is none.
    pub support_m: Vec<[f32; 3]>,
    pub iterations: usize,
    pub solve_us: f64,
    pub status: String,
    pub generation: u64,
    /// The last recipe error of the session, if any.
    pub recipe_error: Option<String>,
    /// The recipe generation that was current when that error happened: an error older than
    /// `generation` was followed by a successful reload.
    pub recipe_error_generation: Option<u64>,
    /// Recipe errors so far.
    pub recipe_errors: usize,
}

/// One constraint in one frame.
#[derive(Debug, Clone, Serialize)]
pub struct ConstraintMsg {
    pub id: u64,
    pub name: String,
    pub kind: String,
    pub level: u32,
    /// Error norm after the solve, metres or radians; `None` when not finite.
    pub residual: Option<f64>,
    pub active: bool,
    pub within: bool,
    /// Where the constraint wants its effector point, metres (`None` for kinds without a point goal:
    /// orientations, joint targets, the posture attraction).
    pub goal_m: Option<[f32; 3]>,
    /// Where the effector point is, metres.
    pub effector_m: Option<[f32; 3]>,
}

/// Rounds to 0.1 mm (or 1e-4 of any unit) so that the JSON stays short.
pub fn round4(v: f64) -> f32 {
    ((v * 1e4).round() / 1e4) as f32
}

pub fn point(v: DVec3) -> [f32; 3] {
    [round4(v.x), round4(v.y), round4(v.z)]
}

pub fn push_point(out: &mut Vec<f32>, v: DVec3) {
    out.extend_from_slice(&point(v));
}

/// A constraint's display name: its recipe name, or `<kind> #<id>`.
pub fn constraint_label(task: &Task, id: u64) -> String {
    match &task.name {
        Some(n) if !n.is_empty() => n.clone(),
        _ => format!("{} #{id}", task.kind.kind_name()),
    }
}

/// The scene fields known from the skeleton alone.
pub fn skeleton_scene(skeleton: &Skeleton, up: UpAxis, mode: &str, title: &str, rate_hz: f64) -> SceneMsg {
    SceneMsg {
        mode: mode.to_string(),
        title: title.to_string(),
        rate_hz,
        up: point(up.vector()),
        skeleton_name: skeleton.name.clone(),
        joints: skeleton
            .joints()
            .iter()
            .zip(super::body::segment_radii_m(skeleton).into_iter().zip(super::body::body_ends(skeleton)))
            .map(|(j, (radius_m, end))| JointInfo {
                name: j.name.clone(),
                parent: j.parent,
                radius_m: round4(radius_m),
                end,
            })
            .collect(),
        sensors: Vec::new(),
        constraints: Vec::new(),
        level_colors: (1..=8).map(|level| LevelColor { level, color: crate::plot::level_color_hex(level) }).collect(),
        frame_count: 0,
    }
}

/// The constraints of a task set, highest priority first.
pub fn constraint_infos(tasks: &TaskSet) -> Vec<ConstraintInfo> {
    let mut v: Vec<ConstraintInfo> = tasks
        .iter()
        .map(|(h, t)| {
            let id = h.to_bits();
            ConstraintInfo {
                id,
                name: constraint_label(t, id),
                kind: t.kind.kind_name().to_string(),
                level: t.priority,
            }
        })
        .collect();
    v.sort_by_key(|c| (c.level, c.id));
    v
}

/// The per-constraint part of a frame from a solve report and the task set it solved.
pub fn constraint_msgs(report: &SolveReport, tasks: &TaskSet, fk: &FkBuffer, up: UpAxis) -> Vec<ConstraintMsg> {
    report
        .tasks
        .iter()
        .map(|t| {
            let id = t.handle.to_bits();
            let task = tasks.get(t.handle);
            let (goal, effector) = task.map(|task| constraint_points(task, fk, up)).unwrap_or((None, None));
            ConstraintMsg {
                id,
                name: task.map(|x| constraint_label(x, id)).unwrap_or_else(|| format!("#{id}")),
                kind: task.map(|x| x.kind.kind_name()).unwrap_or("").to_string(),
                level: t.priority,
                residual: t.residual.is_finite().then_some(t.residual),
                active: t.active,
                within: t.within_tolerance,
                goal_m: goal.map(point),
                effector_m: effector.map(point),
            }
        })
        .collect()
}

/// Joint positions (and rotations when `with_rotations`), the centre of mass and its floor
/// projection, filled into `msg` from a forward-kinematics buffer.
pub fn fill_body(msg: &mut FrameMsg, fk: &FkBuffer, joint_count: usize, up: UpAxis, with_rotations: bool) {
    msg.joints_m.clear();
    msg.joint_quats.clear();
    for j in 0..joint_count {
        push_point(&mut msg.joints_m, fk.joint_position(j));
        if with_rotations {
            let q = fk.world_from_joint[j].quat();
            msg.joint_quats.extend_from_slice(&[q.x as f32, q.y as f32, q.z as f32, q.w as f32]);
        }
    }
    msg.com_m = Some(point(fk.com_world));
    msg.com_floor_m = Some(point(floor_point(fk.com_world, up)));
}
