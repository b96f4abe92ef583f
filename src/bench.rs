//! The solver benchmark behind `primo bench` and the criterion benches.
//!
//! The scenario is shaped like the clarinet case study of Peinado et al.: feet fixed at level 1; both
//! hands and the head orientation at level 2; the centre of mass (horizontal) at level 3; the head
//! position and three more positions (right shoulder, right hip, right knee) at level 4; and the
//! posture attraction below all. Goals come from reachable postures: a smooth trajectory of postures
//! near the rest pose is pushed through forward kinematics, so every goal set is exactly reachable.

use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{Dof, JointSpec, Skeleton};
use crate::solver::{SolveReport, SolveStatus, Solver, SolverParams};
use crate::tasks::{ComTarget, Task, TaskHandle, TaskKind, TaskSet};
use glam::DVec3;
use std::time::Instant;

/// The effectors of the clarinet-shaped set, by role.
#[derive(Debug, Clone)]
pub struct BenchEffectors {
    pub left_foot: usize,
    pub right_foot: usize,
    pub left_hand: usize,
    pub right_hand: usize,
    pub head: usize,
    pub shoulder: usize,
    pub hip: usize,
    pub knee: usize,
}

impl BenchEffectors {
    /// Finds the effectors by H-Anim name (or alias) on a humanoid, or picks spread-out joints of any
    /// other tree (deepest leaves first) so that any skeleton can be benchmarked.
    pub fn find(skeleton: &Skeleton) -> Self {
        let by = |names: &[&str]| names.iter().find_map(|n| skeleton.joint_index(n));
        let named = (|| {
            Some(BenchEffectors {
                left_foot: by(&["l_ankle", "LeftFoot", "lfoot"])?,
                right_foot: by(&["r_ankle", "RightFoot", "rfoot"])?,
                left_hand: by(&["l_wrist", "LeftHand", "lwrist"])?,
                right_hand: by(&["r_wrist", "RightHand", "rwrist"])?,
                head: by(&["skullbase", "Head", "head"])?,
                shoulder: by(&["r_shoulder", "RightArm", "rhumerus"])?,
                hip: by(&["r_hip", "RightUpLeg", "rfemur"])?,
                knee: by(&["r_knee", "RightLeg", "rtibia"])?,
            })
        })();
        named.unwrap_or_else(|| {
            // Leaves sorted by depth (deepest first), then evenly spread interior joints.
            let depth = |j: usize| skeleton.chain_to_root(j).len();
            let mut leaves: Vec<usize> =
                (0..skeleton.joint_count()).filter(|&j| skeleton.children(j).is_empty()).collect();
            leaves.sort_by_key(|&j| std::cmp::Reverse(depth(j)));
            let pick = |k: usize| leaves.get(k % leaves.len().max(1)).copied().unwrap_or(0);
            let mid = |k: usize| (skeleton.joint_count() * k / 8).min(skeleton.joint_count() - 1);
            BenchEffectors {
                left_foot: pick(0),
                right_foot: pick(1),
                left_hand: pick(2),
                right_hand: pick(3),
                head: pick(4),
                shoulder: mid(3),
                hip: mid(5),
                knee: mid(7),
            }
        })
    }
}

/// The clarinet-shaped task set with handles to update goals.
pub struct BenchScenario {
    pub skeleton: Skeleton,
    pub tasks: TaskSet,
    pub effectors: BenchEffectors,
    handles: Vec<(TaskHandle, Role)>,
}

#[derive(Debug, Clone, Copy)]
enum Role {
    Position(usize),
    Orientation(usize),
    Com,
}

impl BenchScenario {
    pub fn new(skeleton: Skeleton) -> Self {
        let e = BenchEffectors::find(&skeleton);
        let mut tasks = TaskSet::new();
        let mut handles = Vec::new();
        for foot in [e.left_foot, e.right_foot] {
            tasks.insert(
                Task::new(TaskKind::FixPosition { effector: foot, local_offset_m: DVec3::ZERO, held_m: None })
                    .with_priority(1),
            );
        }
        for hand in [e.left_hand, e.right_hand] {
            let h = tasks.insert(Task::new(TaskKind::position(hand, DVec3::ZERO, DVec3::ZERO)).with_priority(2));
            handles.push((h, Role::Position(hand)));
        }
        let h = tasks.insert(
            Task::new(TaskKind::Orientation { effector: e.head, goal: glam::DQuat::IDENTITY })
                .with_priority(2)
                .with_tolerance(0.01),
        );
        handles.push((h, Role::Orientation(e.head)));
        let h = tasks.insert(
            Task::new(TaskKind::CenterOfMass(ComTarget::Point { goal_m: DVec3::ZERO, horizontal_only: true }))
                .with_priority(3),
        );
        handles.push((h, Role::Com));
        for j in [e.head, e.shoulder, e.hip, e.knee] {
            let h = tasks.insert(Task::new(TaskKind::position(j, DVec3::ZERO, DVec3::ZERO)).with_priority(4));
            handles.push((h, Role::Position(j)));
        }
        let reference = bench_reference(&skeleton).q;
        tasks.insert(Task::new(TaskKind::Posture { reference, gain: 0.05 }).with_priority(100));
        BenchScenario { skeleton, tasks, effectors: e, handles }
    }

    /// Number of constraints (the posture attraction included).
    pub fn constraint_count(&self) -> usize {
        self.tasks.len()
    }

    /// Sets every goal from the forward kinematics of `truth` (so the goal set is reachable), and
    /// re-captures the fixed feet.
    pub fn set_goals_from(&mut self, truth: &Posture, fk: &mut FkBuffer) {
        forward_kinematics(&self.skeleton, truth, fk);
        for &(h, role) in &self.handles {
            let Some(task) = self.tasks.goal_mut(h) else { continue };
            match (&mut task.kind, role) {
                (TaskKind::Position { goal_m, .. }, Role::Position(j)) => *goal_m = fk.joint_position(j),
                (TaskKind::Orientation { goal, .. }, Role::Orientation(j)) => *goal = fk.world_from_joint[j].quat(),
                (TaskKind::CenterOfMass(ComTarget::Point { goal_m, .. }), Role::Com) => *goal_m = fk.com_world,
                _ => {}
            }
        }
        for (_, task) in self.tasks.iter_mut() {
            if let TaskKind::FixPosition { effector, local_offset_m, held_m } = &mut task.kind {
                *held_m = Some(fk.point_world(*effector, *local_offset_m));
            }
        }
    }

    /// Number of degrees of freedom and of priority levels (posture attraction excluded).
    pub fn levels(&self) -> usize {
        let mut p: Vec<u32> = self
            .tasks
            .iter()
            .filter(|(_, t)| !matches!(t.kind, TaskKind::Posture { .. }))
            .map(|(_, t)| t.priority)
            .collect();
        p.sort();
        p.dedup();
        p.len()
    }
}

/// The centre of the benchmark trajectory: the rest pose with every bounded degree of freedom kept at
/// least 10 % of its range away from its limits (so the humanoid's straight knees and elbows, which
/// rest on a limit, are slightly flexed, as in the clarinet case study).
pub fn bench_reference(skeleton: &Skeleton) -> Posture {
    let mut p = Posture::rest(skeleton);
    for (i, q) in p.q.iter_mut().enumerate() {
        if let Some((lo, hi)) = skeleton.dof(i).limits {
            let margin = 0.1 * (hi - lo);
            *q = q.clamp(lo + margin, hi - margin);
        }
    }
    p
}

/// A smooth trajectory of postures around [`bench_reference`]: every degree of freedom oscillates with
/// its own frequency and a small amplitude (0.25 rad, 3 cm for translations), clamped to the limits.
pub fn trajectory_posture(skeleton: &Skeleton, t: f64) -> Posture {
    let mut p = bench_reference(skeleton);
    for (i, q) in p.q.iter_mut().enumerate() {
        let f = 0.3 + 0.37 * ((i * 7919) % 13) as f64 / 13.0;
        let phase = (i * 104729 % 97) as f64 / 97.0 * std::f64::consts::TAU;
        let amp = match skeleton.dof(i).kind {
            crate::skeleton::DofKind::Rotation => 0.25,
            crate::skeleton::DofKind::Translation => 0.03,
        };
        *q += amp * (std::f64::consts::TAU * f * t + phase).sin();
    }
    p.clamp_to_limits(skeleton);
    p
}

/// A generated chain-tree skeleton of about `dofs` degrees of freedom: a 6-dof root, then 3-dof
/// joints (Z, X, Y rotations with ±120° limits) in five limbs of equal length, segments of 10 cm
/// and 1 kg each.
pub fn generated_skeleton(dofs: usize) -> Skeleton {
    let joints = (dofs.saturating_sub(6) / 3).max(5);
    let mut specs = vec![JointSpec::root("root").with_dofs(Dof::free_root()).with_mass(5.0, DVec3::ZERO)];
    let limbs = 5;
    let per = joints / limbs;
    let mut made = 0;
    for limb in 0..limbs {
        let dir = match limb {
            0 => DVec3::Z,
            1 => DVec3::new(0.5, 0.0, 0.8),
            2 => DVec3::new(-0.5, 0.0, 0.8),
            3 => DVec3::new(0.2, 0.0, -1.0),
            _ => DVec3::new(-0.2, 0.0, -1.0),
        }
        .normalize()
            * 0.1;
        let count = if limb == limbs - 1 { joints - made } else { per };
        let mut parent = "root".to_string();
        for k in 0..count {
            let name = format!("limb{limb}_j{k}");
            let lim = Some((-120f64.to_radians(), 120f64.to_radians()));
            specs.push(
                JointSpec::child(&name, &parent, if k == 0 { dir * 0.5 } else { dir })
                    .with_dofs(vec![Dof::rot_z(lim), Dof::rot_x(lim), Dof::rot_y(lim)])
                    .with_mass(1.0, dir * 0.5),
            );
            parent = name;
        }
        let tip = format!("limb{limb}_tip");
        specs.push(JointSpec::child(&tip, &parent, dir));
        made += count;
    }
    // Names and parents are generated consistently above, so this cannot fail.
    Skeleton::new(specs).expect("generated skeleton is valid")
}

/// The figures `primo bench` prints.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchFigures {
    pub skeleton: String,
    pub dofs: usize,
    pub constraints: usize,
    pub levels: usize,
    pub us_per_iteration_median: f64,
    pub us_per_iteration_p90: f64,
    pub iterations_to_converge_median: f64,
    pub converged_share: f64,
    pub frames_per_second_cap20: f64,
    /// Mean passes of the joint-limit clamping loop per iteration (1 = no limit bound).
    pub clamp_passes_per_iteration: f64,
    /// Median microseconds of the iterations that took a single clamping pass, and their share:
    /// the cost of one solve of the hierarchy with its linearisation, apart from the clamping loop.
    pub us_per_iteration_median_one_pass: f64,
    pub one_pass_share: f64,
    pub frames: usize,
    /// Solves timed per frame of the per-iteration figures (the fastest counts; see [`run_bench`]).
    pub repeat: usize,
}

/// Runs the benchmark: `frames` frames of a 100 Hz trajectory.
///
/// With `repeat > 1`, every frame of the per-iteration figures is solved `repeat` times from the same
/// posture and the fastest solve counts (each repeat gives the same result), which keeps a
/// machine's slow spells, interrupts and migrations out of the figures. The repeats after the first
/// recompute the forward kinematics that the first reuses from the previous frame, so this can only
/// overstate the cost.
pub fn run_bench(skeleton: Skeleton, frames: usize, repeat: usize) -> BenchFigures {
    let repeat = repeat.max(1);
    let name = skeleton.name.clone();
    let mut scenario = BenchScenario::new(skeleton);
    let skeleton = scenario.skeleton.clone();
    let mut fk = FkBuffer::new(&skeleton);
    let mut solver = Solver::new();
    let dt = 0.01;

    // 1. Time per iteration: one-iteration solves on a moving goal set.
    let one = SolverParams { max_iterations: 1, ..SolverParams::default() };
    let mut posture = trajectory_posture(&skeleton, 0.0);
    let mut per_iteration = Vec::with_capacity(frames);
    let mut one_pass = Vec::with_capacity(frames);
    let mut passes = 0;
    // One report reused across frames, as a session does (`Solver::solve_into`).
    let mut report = SolveReport::default();
    let mut start_q = posture.q.clone();
    for f in 0..frames {
        let truth = trajectory_posture(&skeleton, (f as f64 + 0.5) * dt * 7.0);
        scenario.set_goals_from(&truth, &mut fk);
        start_q.copy_from_slice(&posture.q);
        let mut us = f64::INFINITY;
        for r in 0..repeat {
            if r > 0 {
                posture.q.copy_from_slice(&start_q);
            }
            let start = Instant::now();
            solver.solve_into(&skeleton, &mut scenario.tasks, &mut posture, &one, &mut report);
            us = us.min(start.elapsed().as_secs_f64() * 1e6);
        }
        if report.iterations == 1 {
            per_iteration.push(us);
            passes += report.clamp_passes;
            if report.clamp_passes == 1 {
                one_pass.push(us);
            }
        }
    }

    // 2. Iterations to converge from a warm start, and 3. frames per second with a 20-iteration cap.
    let mut iterations = Vec::with_capacity(frames);
    let mut converged = 0;
    let capped = SolverParams { max_iterations: 20, ..SolverParams::default() };
    let mut posture = trajectory_posture(&skeleton, 0.0);
    let truth0 = trajectory_posture(&skeleton, 0.0);
    scenario.set_goals_from(&truth0, &mut fk);
    solver.solve(&skeleton, &mut scenario.tasks, &mut posture, &SolverParams { max_iterations: 200, ..capped.clone() });
    let start = Instant::now();
    for f in 1..=frames {
        let truth = trajectory_posture(&skeleton, f as f64 * dt);
        scenario.set_goals_from(&truth, &mut fk);
        solver.solve_into(&skeleton, &mut scenario.tasks, &mut posture, &capped, &mut report);
        iterations.push(report.iterations as f64);
        if report.status == SolveStatus::Converged {
            converged += 1;
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    let clamp_passes_per_iteration = passes as f64 / per_iteration.len().max(1) as f64;
    let one_pass_share = one_pass.len() as f64 / per_iteration.len().max(1) as f64;
    BenchFigures {
        skeleton: name,
        dofs: skeleton.dof_count(),
        constraints: scenario.constraint_count(),
        levels: scenario.levels(),
        us_per_iteration_median: percentile(&mut per_iteration, 0.5),
        us_per_iteration_p90: percentile(&mut per_iteration, 0.9),
        iterations_to_converge_median: percentile(&mut iterations, 0.5),
        converged_share: converged as f64 / frames.max(1) as f64,
        frames_per_second_cap20: frames as f64 / elapsed.max(1e-12),
        clamp_passes_per_iteration,
        us_per_iteration_median_one_pass: percentile(&mut one_pass, 0.5),
        one_pass_share,
        frames,
        repeat,
    }
}

/// The `p` quantile (0..1) of the values, by sorting (nearest rank).
pub fn percentile(values: &mut [f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(|a, b| a.total_cmp(b));
    let k = ((values.len() - 1) as f64 * p).round() as usize;
    values[k.min(values.len() - 1)]
}
