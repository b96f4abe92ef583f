//! Frames of a finished run for `primo view`: postures from the run's BVH through forward kinematics,
//! sensors from the recording, and the constraints' residuals, iterations and generations from the
//! report, with each constraint's goal and effector points, so that the page draws the same error
//! lines as in a live session (a report written before those points were added draws none; the
//! panel still lists every constraint by level with its residual).

use super::messages::{self, ConstraintInfo, FrameMsg, SceneMsg};
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::plot::Report;
use crate::posture::Posture;
use crate::recordings::Recording;
use crate::skeleton::{Skeleton, UpAxis};

/// What a finished run left behind.
pub struct RecordedRun<'a> {
    pub skeleton: &'a Skeleton,
    pub postures: &'a [Posture],
    pub rate_hz: f64,
    pub up: UpAxis,
    pub report: Option<&'a Report>,
    pub recording: Option<&'a Recording>,
    /// Joints whose floor projections make the support polygon (the feet).
    pub support_joints: Vec<usize>,
}

/// The feet joints of common skeletons, for the support polygon of a finished run: the heels and toe
/// tips of the default humanoid, else every joint named like a part of a foot (a BVH written by
/// primo keeps the ankles and the balls of the feet; its end sites are not joints).
pub fn default_support_joints(skeleton: &Skeleton) -> Vec<usize> {
    let named: Vec<usize> =
        ["l_heel", "r_heel", "l_toe_tip", "r_toe_tip"].iter().filter_map(|n| skeleton.joint_index(n)).collect();
    if named.len() >= 3 {
        return named;
    }
    const FOOT_WORDS: [&str; 5] = ["heel", "toe", "ankle", "metatars", "foot"];
    skeleton
        .joints()
        .iter()
        .enumerate()
        .filter(|(_, j)| {
            let n = j.name.to_ascii_lowercase();
            FOOT_WORDS.iter().any(|w| n.contains(w))
        })
        .map(|(i, _)| i)
        .collect()
}

/// The scene and every frame of a finished run.
pub fn recorded_frames(run: &RecordedRun, title: &str, with_rotations: bool) -> (SceneMsg, Vec<FrameMsg>) {
    let mut scene = messages::skeleton_scene(run.skeleton, run.up, "recorded", title, run.rate_hz);
    scene.frame_count = run.postures.len();
    if let Some(rec) = run.recording {
        scene.sensors = rec.sensor_names.clone();
    }
    if let Some(report) = run.report {
        let mut seen = std::collections::BTreeMap::new();
        for f in &report.frames {
            for c in &f.constraints {
                seen.entry(c.id).or_insert_with(|| ConstraintInfo {
                    id: c.id,
                    name: c.label(),
                    kind: c.kind.clone().unwrap_or_default(),
                    level: c.level,
                });
            }
        }
        scene.constraints = seen.into_values().collect();
        scene.constraints.sort_by_key(|c| (c.level, c.id));
    }
    let report_by_frame: std::collections::HashMap<u64, usize> =
        run.report.map(|r| r.frames.iter().enumerate().map(|(i, f)| (f.frame, i)).collect()).unwrap_or_default();
    let mut fk = FkBuffer::new(run.skeleton);
    let mut frames = Vec::with_capacity(run.postures.len());
    let dt = if run.rate_hz > 0.0 { 1.0 / run.rate_hz } else { 0.01 };
    for (i, posture) in run.postures.iter().enumerate() {
        forward_kinematics(run.skeleton, posture, &mut fk);
        let mut msg = FrameMsg { index: i as u64, time_s: i as f64 * dt, ..Default::default() };
        messages::fill_body(&mut msg, &fk, run.skeleton.joint_count(), run.up, with_rotations);
        msg.support_m = crate::tasks::points::support_polygon(&fk, &run.support_joints, run.up)
            .into_iter()
            .map(messages::point)
            .collect();
        if let Some(rec) = run.recording.filter(|r| i < r.frame_count()) {
            for s in rec.frame(i) {
                let p = if s.valid && s.position.is_finite() { s.position } else { glam::DVec3::ZERO };
                messages::push_point(&mut msg.sensors_m, p);
                msg.sensor_valid.push(u8::from(s.valid));
            }
        }
        if let Some(f) = run.report.and_then(|r| report_by_frame.get(&(i as u64)).map(|&k| &r.frames[k])) {
            msg.time_s = f.time_s;
            msg.iterations = f.iterations;
            msg.solve_us = f.time_us;
            msg.status = f.status.clone();
            msg.generation = f.generation;
            msg.constraints = f
                .constraints
                .iter()
                .map(|c| messages::ConstraintMsg {
                    id: c.id,
                    name: c.label(),
                    kind: c.kind.clone().unwrap_or_default(),
                    level: c.level,
                    residual: c.residual,
                    active: c.active,
                    within: c.within_tolerance,
                    goal_m: c.goal_m.map(|p| messages::point(glam::DVec3::from_array(p))),
                    effector_m: c.effector_m.map(|p| messages::point(glam::DVec3::from_array(p))),
                })
                .collect();
        }
        frames.push(msg);
    }
    (scene, frames)
}
