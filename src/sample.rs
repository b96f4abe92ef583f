//! The bundled sample recording: a procedural clarinet performance.
//!
//! `recordings/clarinet_synthetic.c3d` is made by [`generate_clarinet`] (re-run it with
//! `primo sample --out recordings/`): the default humanoid stands with its feet on the floor and plays
//! a clarinet for 90 s at 100 Hz (the length of the offline benchmark of Peinado et al.), observed by
//! the paper's six markers, all on the performer's right side or on the instrument:
//!
//! | marker      | where                                                                 |
//! |-------------|-----------------------------------------------------------------------|
//! | `CLAR_TOP`  | the clarinet's upper end (mouthpiece), at the mouth                    |
//! | `CLAR_BELL` | the clarinet's lower end (bell), 0.66 m further along the instrument  |
//! | `HEAD`      | right temple: [`MARKER_OFFSETS`] on `skullbase`                        |
//! | `RSHO`      | right acromion, on `r_shoulder`                                        |
//! | `RHIP`      | right greater trochanter, on `r_hip`                                   |
//! | `RKNE`      | right lateral femoral epicondyle, on `r_knee`                          |
//!
//! The motion is generated with primo's own solver, many iterations per frame so it is fully
//! converged: feet fixed and the centre of mass over them (level 1); both wrists on the clarinet,
//! which hangs from the mouth at an angle that rises and falls with slow "musical phrases", and the
//! head at the paper's angle to it (level 2); a pelvis sway that follows the phrases (level 3); and an attraction to a playing posture (knees and elbows
//! flexed, arms away from the torso). Marker noise is Gaussian (0.5 mm per axis) and a few
//! occlusions (0.2 to 0.8 s) are cut into the markers, deterministically from a seed. The generating
//! postures are returned, so tests can measure reconstruction error against them; generation is
//! sequential and deterministic, so any prefix of the 90 s can be regenerated exactly.

use crate::frame::Sample;
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::recordings::Recording;
use crate::skeleton::Skeleton;
use crate::solver::{SolveReport, Solver, SolverParams};
use crate::tasks::{Recruiting, Task, TaskHandle, TaskKind, TaskSet};
use glam::{DQuat, DVec3};

/// Marker names in file order.
pub const MARKERS: [&str; 6] = ["CLAR_TOP", "CLAR_BELL", "HEAD", "RSHO", "RHIP", "RKNE"];

/// Body markers: (marker, joint, offset in the joint's frame in metres). The humanoid's frames are
/// aligned with the world at rest (+X to the performer's right, +Y forward, +Z up).
pub const MARKER_OFFSETS: [(&str, &str, [f64; 3]); 4] = [
    ("HEAD", "skullbase", [0.075, 0.03, 0.06]),
    ("RSHO", "r_shoulder", [0.0, 0.0, 0.04]),
    ("RHIP", "r_hip", [0.06, 0.0, 0.0]),
    ("RKNE", "r_knee", [0.05, 0.0, 0.0]),
];

/// The clarinet's length between its two markers, metres (a B-flat clarinet is about 0.66 m).
pub const CLARINET_LENGTH_M: f64 = 0.66;
/// The mouthpiece, in the `skullbase` frame: in front of the mouth.
pub const MOUTHPIECE_IN_HEAD_M: [f64; 3] = [0.0, 0.11, -0.02];
/// Where each wrist holds the instrument, as a fraction of its length from the mouthpiece, and the
/// wrist's offset from the instrument's axis (towards the body and outwards), world frame at rest.
pub const LEFT_HAND_AT: f64 = 0.30;
pub const RIGHT_HAND_AT: f64 = 0.58;
pub const HAND_OFFSET_M: [f64; 3] = [0.045, -0.05, 0.0];

/// The head's forward axis is pitched down by this angle minus the instrument's angle from the vertical
/// (the paper's "head at 160 degrees to the clarinet in the sagittal plane": 180 - 160 + 50).
pub const HEAD_TO_CLARINET_DEG: f64 = 70.0;

/// Where the wrists hold an instrument whose upper end is `top` and lower end `bell` (world, metres):
/// points at [`LEFT_HAND_AT`] and [`RIGHT_HAND_AT`] of its length, offset by [`HAND_OFFSET_M`] turned
/// with the instrument's heading (mirrored for the left hand). The recipes compute the same thing.
pub fn hand_goals(top: DVec3, bell: DVec3) -> (DVec3, DVec3) {
    let d = bell - top;
    let yaw = (-d.x).atan2(d.y);
    let side = DQuat::from_rotation_z(yaw) * DVec3::from_array(HAND_OFFSET_M);
    let mirrored = DQuat::from_rotation_z(yaw) * DVec3::new(-HAND_OFFSET_M[0], HAND_OFFSET_M[1], HAND_OFFSET_M[2]);
    (top + d * LEFT_HAND_AT + mirrored, top + d * RIGHT_HAND_AT + side)
}

/// The generated sample with the postures that made it.
pub struct ClarinetSample {
    pub recording: Recording,
    pub truth: Vec<Posture>,
    /// Largest residual of the generating solve over all frames per level 1..3 (metres/radians), to
    /// show the truth satisfies its own constraints.
    pub max_residual_by_level: [f64; 3],
}

/// A small deterministic generator (xorshift64*) so the sample does not depend on a crate's RNG.
struct Rng(u64);
impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn gaussian(&mut self) -> f64 {
        let u1 = self.next_f64().max(1e-300);
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Smooth "phrase" signal in [-1, 1]: a sum of slow sines (periods 4 to 11 s).
fn phrase(t: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    0.55 * (tau * t / 8.0).sin() + 0.3 * (tau * t / 4.3 + 1.0).sin() + 0.15 * (tau * t / 11.0 + 2.0).sin()
}

/// Why [`generate_clarinet`] cannot play on a skeleton.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum SampleError {
    /// The performance is written for the default humanoid's H-Anim names; this one is missing.
    #[error("skeleton '{skeleton}' has no joint '{joint}' (the sample needs the default humanoid's names)")]
    MissingJoint { skeleton: String, joint: String },
}

fn joint(skeleton: &Skeleton, name: &str) -> Result<usize, SampleError> {
    skeleton
        .joint_index(name)
        .ok_or_else(|| SampleError::MissingJoint { skeleton: skeleton.name.clone(), joint: name.to_string() })
}

/// The playing posture the body is attracted to: knees and elbows flexed, arms away from the torso.
pub fn playing_reference(skeleton: &Skeleton) -> Vec<f64> {
    let mut q = Posture::rest(skeleton).q;
    let mut set = |name: &str, k: usize, v: f64| {
        if let Some(j) = skeleton.joint_index(name) {
            let r = skeleton.dof_range(j);
            if k < r.len() {
                q[r.start + k] = v;
            }
        }
    };
    // Signs of skeletons/humanoid.ron: +Rx swings a hanging segment forward (hip and elbow flexion,
    // shoulder flexion), knee flexion is negative Rx, +Ry swings to the performer's left (left-arm
    // abduction, right-arm adduction).
    for (side, out) in [("l_", 1.0), ("r_", -1.0)] {
        set(&format!("{side}knee"), 0, -0.2);
        set(&format!("{side}hip"), 0, 0.1);
        set(&format!("{side}elbow"), 0, 1.6);
        set(&format!("{side}shoulder"), 0, 0.5);
        set(&format!("{side}shoulder"), 1, 0.3 * out);
    }
    let mut p = Posture { q };
    p.clamp_to_limits(skeleton);
    p.q
}

/// Generates `seconds` of the clarinet performance at `rate_hz`. Fails, naming the joint, on a
/// skeleton without the default humanoid's H-Anim names.
pub fn generate_clarinet(
    skeleton: &Skeleton,
    seconds: f64,
    rate_hz: f64,
    seed: u64,
) -> Result<ClarinetSample, SampleError> {
    let frames = (seconds * rate_hz).round() as usize;
    let head = joint(skeleton, "skullbase")?;
    let l_wrist = joint(skeleton, "l_wrist")?;
    let r_wrist = joint(skeleton, "r_wrist")?;
    let pelvis = 0;
    let mut tasks = TaskSet::new();
    for foot in ["l_ankle", "r_ankle"] {
        let f = joint(skeleton, foot)?;
        tasks.insert(
            Task::new(TaskKind::FixPosition { effector: f, local_offset_m: DVec3::ZERO, held_m: None })
                .with_priority(1),
        );
    }
    // Balance: the centre of mass over the feet with a 3 cm margin (the recipes ask for 2 cm, so the
    // truth always satisfies them).
    let support: Vec<usize> = ["l_heel", "r_heel", "l_toe_tip", "r_toe_tip"]
        .iter()
        .map(|n| joint(skeleton, n))
        .collect::<Result<_, SampleError>>()?;
    tasks.insert(
        Task::new(TaskKind::CenterOfMass(crate::tasks::ComTarget::Support { joints: support, margin_m: 0.03 }))
            .with_priority(1),
    );
    let root_task = tasks.insert(
        Task::new(TaskKind::position(pelvis, DVec3::ZERO, DVec3::ZERO))
            .with_priority(3)
            .with_recruiting(Recruiting::All),
    );
    let head_task = tasks.insert(
        Task::new(TaskKind::Orientation { effector: head, goal: DQuat::IDENTITY })
            .with_priority(2)
            .with_tolerance(1e-4),
    );
    let left_task = tasks.insert(Task::new(TaskKind::position(l_wrist, DVec3::ZERO, DVec3::ZERO)).with_priority(2));
    let right_task = tasks.insert(Task::new(TaskKind::position(r_wrist, DVec3::ZERO, DVec3::ZERO)).with_priority(2));
    tasks.insert(Task::new(TaskKind::Posture { reference: playing_reference(skeleton), gain: 0.1 }).with_priority(100));
    for (_, t) in tasks.iter_mut() {
        t.tolerance = t.tolerance.min(1e-4);
    }

    // Start from the rest pose: the feet are glued where the skeleton's rest pose puts them, which is
    // where a recipe that fixes the feet on its first frame (from the rest pose) glues them too.
    let mut posture = Posture::rest(skeleton);
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, &posture, &mut fk);
    let root_rest = fk.joint_position(pelvis);
    let mut solver = Solver::new();
    let params = SolverParams { max_iterations: 400, stall_ratio: 1e-9, ..SolverParams::default() };
    let names: Vec<String> = MARKERS.iter().map(|s| s.to_string()).collect();
    let mut recording = Recording::new(names, 0, rate_hz);
    recording.source_units = "m".into();
    recording.metadata.insert("generator".into(), format!("primo synthetic clarinet, seed {seed}"));
    let mut truth = Vec::with_capacity(frames);
    let mut rng = Rng(seed.max(1));
    let mut max_res = [0.0f64; 3];
    let mut report = SolveReport::default();
    let body: Vec<(usize, DVec3)> = MARKER_OFFSETS
        .iter()
        .map(|(_, j, o)| Ok((joint(skeleton, j)?, DVec3::from_array(*o))))
        .collect::<Result<_, SampleError>>()?;
    let mouth = DVec3::from_array(MOUTHPIECE_IN_HEAD_M);

    // One second of warm-up before the recording starts, so the body has settled from the rest pose
    // into the playing posture when the first frame is recorded.
    let warm_up = rate_hz.round() as usize;
    for step in 0..frames + warm_up {
        let recorded = step >= warm_up;
        let t = (step as f64 - warm_up as f64) / rate_hz;
        let s = phrase(t);
        // Pelvis sway (weight shift) and a small dip of the knees with the phrase.
        let sway = DVec3::new(0.025 * (std::f64::consts::TAU * t / 6.0).sin(), 0.01 * s, -0.02 - 0.015 * s.abs());
        let yaw = 0.08 * (std::f64::consts::TAU * t / 9.0).sin();
        // The clarinet hangs from the mouthpiece in the sagittal plane turned by the yaw; its angle
        // from the vertical rises and falls with the phrase (37 to 53 degrees). The head keeps the
        // paper's relation to the instrument: its forward axis at 160 degrees to the instrument's axis
        // (bell to mouthpiece), i.e. pitched down by 70 degrees minus the instrument's angle.
        let tilt = (45.0 + 8.0 * s).to_radians();
        let pitch_down = HEAD_TO_CLARINET_DEG.to_radians() - tilt;
        let head_goal = DQuat::from_rotation_z(yaw) * DQuat::from_rotation_x(-pitch_down);
        set_goal(&mut tasks, root_task, Goal::Point(root_rest + sway));
        set_goal(&mut tasks, head_task, Goal::Rot(head_goal));
        // The instrument is in the mouth and in both hands: its hand points depend on where the head
        // ends up, so the goals are recomputed from the solved head and solved again until the
        // mouthpiece stops moving (a fixed point, reached in a few passes).
        let dir = DQuat::from_rotation_z(yaw) * DVec3::new(0.0, tilt.sin(), -tilt.cos());
        for _pass in 0..6 {
            forward_kinematics(skeleton, &posture, &mut fk);
            let mouthpiece = fk.point_world(head, mouth);
            let (left_goal, right_goal) = hand_goals(mouthpiece, mouthpiece + dir * CLARINET_LENGTH_M);
            set_goal(&mut tasks, left_task, Goal::Point(left_goal));
            set_goal(&mut tasks, right_task, Goal::Point(right_goal));
            solver.solve_into(skeleton, &mut tasks, &mut posture, &params, &mut report);
            forward_kinematics(skeleton, &posture, &mut fk);
            if (fk.point_world(head, mouth) - mouthpiece).length() < 1e-5 {
                break;
            }
        }
        if !recorded {
            continue;
        }
        for r in &report.tasks {
            let level = r.priority as usize;
            if (1..=3).contains(&level) {
                max_res[level - 1] = max_res[level - 1].max(r.residual);
            }
        }
        forward_kinematics(skeleton, &posture, &mut fk);
        let mouthpiece = fk.point_world(head, mouth);
        let bell = mouthpiece + dir * CLARINET_LENGTH_M;
        let mut samples = [Sample::MISSING; 6];
        samples[0] = Sample::at(mouthpiece);
        samples[1] = Sample::at(bell);
        for (k, (j, o)) in body.iter().enumerate() {
            samples[2 + k] = Sample::at(fk.point_world(*j, *o));
        }
        for s in samples.iter_mut() {
            s.position += DVec3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.0005;
        }
        recording.push_frame(&samples);
        truth.push(posture.clone());
    }
    // Occlusions: for each marker, a gap of 0.2 to 0.8 s starting every 15 to 40 s.
    let n = recording.frame_count();
    for m in 0..MARKERS.len() {
        let mut start = (rate_hz * (5.0 + 20.0 * rng.next_f64())) as usize;
        while start < n {
            let len = (rate_hz * (0.2 + 0.6 * rng.next_f64())) as usize;
            for f in start..(start + len).min(n) {
                recording.set_sample(f, m, Sample::MISSING);
            }
            start += len + (rate_hz * (15.0 + 25.0 * rng.next_f64())) as usize;
        }
    }
    Ok(ClarinetSample { recording, truth, max_residual_by_level: max_res })
}

enum Goal {
    Point(DVec3),
    Rot(DQuat),
}

fn set_goal(tasks: &mut TaskSet, h: TaskHandle, goal: Goal) {
    if let Some(t) = tasks.goal_mut(h) {
        match (&mut t.kind, goal) {
            (TaskKind::Position { goal_m, .. }, Goal::Point(p)) => *goal_m = p,
            (TaskKind::Orientation { goal, .. }, Goal::Rot(q)) => *goal = q,
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::JointSpec;

    #[test]
    fn a_skeleton_without_the_humanoid_names_is_refused_by_name() {
        let specs = vec![JointSpec::root("hips"), JointSpec::child("head", "hips", DVec3::Z)];
        let skeleton = Skeleton::with_name("stub", Default::default(), specs).expect("two joints");
        let e = generate_clarinet(&skeleton, 1.0, 10.0, 1).err().expect("no skullbase");
        assert_eq!(e, SampleError::MissingJoint { skeleton: "stub".into(), joint: "skullbase".into() });
    }
}
