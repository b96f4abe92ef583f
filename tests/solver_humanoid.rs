//! The solver on the default humanoid: the scenarios of the core issue that need a whole body.
//!
//! - `fig1_balance_above_gaze_above_reach`: the scenario of Fig. 1 of Peinado et al.
//! - `fixed_feet_hold_while_lower_levels_pull`: both feet fixed at level 1 stay within 0.1 mm.
//! - `unreachable_goal_settles_without_oscillation`.
//! - `identical_inputs_give_identical_outputs`.
//! - `deactivation_ramps_without_popping`, `support_polygon_inactive_inside`.

use glam::DVec3;
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::skeleton::file::load_skeleton_ron;
use primo::solver::{SolveStatus, Solver, SolverMode, SolverParams};
use primo::tasks::{ComTarget, Recruiting, Task, TaskHandle, TaskKind, TaskSet};
use primo::{Posture, Skeleton};
use std::path::Path;

fn humanoid() -> Skeleton {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("skeletons/humanoid.ron");
    load_skeleton_ron(&path).expect("the default humanoid loads")
}

fn j(s: &Skeleton, name: &str) -> usize {
    s.joint_index(name).unwrap_or_else(|| panic!("no joint {name}"))
}

fn fk_of(s: &Skeleton, p: &Posture) -> FkBuffer {
    let mut fk = FkBuffer::new(s);
    forward_kinematics(s, p, &mut fk);
    fk
}

fn feet_fixed(s: &Skeleton, tasks: &mut TaskSet) -> Vec<TaskHandle> {
    ["l_ankle", "r_ankle"]
        .iter()
        .map(|f| {
            tasks.insert(
                Task::new(TaskKind::FixPosition { effector: j(s, f), local_offset_m: DVec3::ZERO, held_m: None })
                    .with_priority(1)
                    .with_tolerance(1e-5),
            )
        })
        .collect()
}

/// Distance (metres, floor plane) from the centre of mass to the support polygon of the feet
/// (heels and toe tips); 0 when inside.
fn com_outside_support(s: &Skeleton, fk: &FkBuffer) -> f64 {
    let mut pts: Vec<[f64; 2]> = ["l_heel", "r_heel", "l_toe_tip", "r_toe_tip"]
        .iter()
        .map(|n| {
            let p = fk.joint_position(j(s, n));
            [p.x, p.y]
        })
        .collect();
    let mut hull = Vec::new();
    primo::tasks::support::convex_hull(&mut pts, &mut hull);
    let c = [fk.com_world.x, fk.com_world.y];
    let n = primo::tasks::support::nearest_inside(&hull, c);
    ((n[0] - c[0]).powi(2) + (n[1] - c[1]).powi(2)).sqrt()
}

/// Fig. 1 of the paper: balance (centre of mass over the feet) above gaze (look at a target) above a
/// reach that is too far. Balance and gaze are met within tolerance, the reach error is as small as the
/// higher levels allow (it stops improving), and the same goals on one level (the classical baseline)
/// pull the centre of mass out of the support polygon.
#[test]
fn fig1_balance_above_gaze_above_reach() {
    let s = humanoid();
    let support: Vec<usize> = ["l_heel", "r_heel", "l_toe_tip", "r_toe_tip"].iter().map(|n| j(&s, n)).collect();
    let build = |tasks: &mut TaskSet| {
        feet_fixed(&s, tasks);
        let balance = tasks.insert(
            Task::new(TaskKind::CenterOfMass(ComTarget::Support { joints: support.clone(), margin_m: 0.02 }))
                .with_priority(2)
                .with_tolerance(1e-4),
        );
        let gaze = tasks.insert(
            Task::new(TaskKind::LookAt {
                effector: j(&s, "skullbase"),
                local_axis: DVec3::Y,
                target_m: DVec3::new(-1.0, 2.0, 0.5),
            })
            .with_priority(3)
            .with_tolerance(1e-3),
        );
        // A point 1.6 m in front of the right shoulder at hip height: out of reach.
        let reach = tasks.insert(
            Task::new(TaskKind::position(j(&s, "r_hand_tip"), DVec3::ZERO, DVec3::new(0.6, 1.6, 0.9))).with_priority(4),
        );
        tasks.insert(Task::new(TaskKind::Posture { reference: Posture::rest(&s).q, gain: 0.02 }).with_priority(99));
        (balance, gaze, reach)
    };
    let mut tasks = TaskSet::new();
    let (balance, gaze, reach) = build(&mut tasks);
    let mut posture = Posture::rest(&s);
    let start = {
        let fk = fk_of(&s, &posture);
        (fk.joint_position(j(&s, "r_hand_tip")) - DVec3::new(0.6, 1.6, 0.9)).length()
    };
    let params = SolverParams { max_iterations: 4000, ..SolverParams::default() };
    let mut solver = Solver::new();
    let report = solver.solve(&s, &mut tasks, &mut posture, &params);
    let fk = fk_of(&s, &posture);
    assert!(com_outside_support(&s, &fk) < 1e-3, "balance broken: com {:?}", fk.com_world);
    let balance_res = report.task(balance).map(|t| t.residual).unwrap_or(1.0);
    assert!(
        balance_res <= 1e-4,
        "balance residual {balance_res} m, status {:?} after {} iterations",
        report.status,
        report.iterations
    );
    let gaze_res = report.task(gaze).map(|t| t.residual).unwrap_or(1.0);
    assert!(gaze_res < 1e-3, "gaze residual {gaze_res} rad");
    let reach_res = report.task(reach).map(|t| t.residual).expect("the reach is reported");
    assert!(reach_res < start * 0.8, "the reach did not improve: {start} -> {reach_res}");
    assert!(reach_res > 0.05, "the reach is meant to be out of range, residual {reach_res}");
    // Settled: more frames with the same goals keep balance and gaze, never make the reach worse,
    // and the reach's last improvement is small (it has found the least error the higher levels allow).
    let mut more = posture.clone();
    let mut last = reach_res;
    let mut last_change = f64::INFINITY;
    for _ in 0..6 {
        let r = solver.solve(&s, &mut tasks, &mut more, &params);
        let now = r.task(reach).map(|t| t.residual).expect("the reach is reported");
        // (It may give back a little when a higher level improves: that is the priority order.)
        assert!(now <= last + 1e-2, "the reach got worse: {last} -> {now}");
        assert!(r.task(gaze).map(|t| t.residual).unwrap_or(1.0) < 1e-3);
        assert!(com_outside_support(&s, &fk_of(&s, &more)) < 1e-3);
        last_change = (last - now).abs();
        last = now;
    }
    assert!(last_change < 1e-2, "the reach still changes by {last_change} m per solve");
    // The one-level baseline with the same goals breaks balance.
    let mut tasks_b = TaskSet::new();
    build(&mut tasks_b);
    let mut posture_b = Posture::rest(&s);
    let baseline = SolverParams { mode: SolverMode::Baseline, ..params.clone() };
    Solver::new().solve(&s, &mut tasks_b, &mut posture_b, &baseline);
    let fk_b = fk_of(&s, &posture_b);
    let out = com_outside_support(&s, &fk_b);
    assert!(out > 0.01, "the baseline kept balance (com {out} m outside); the scenario is not discriminating");
}

/// Both feet fixed at level 1 stay within 0.1 mm while lower levels pull the body around (hands and
/// head sent to targets that move far and fast).
#[test]
fn fixed_feet_hold_while_lower_levels_pull() {
    let s = humanoid();
    let mut tasks = TaskSet::new();
    feet_fixed(&s, &mut tasks);
    let lh = tasks.insert(Task::new(TaskKind::position(j(&s, "l_wrist"), DVec3::ZERO, DVec3::ZERO)).with_priority(2));
    let rh = tasks.insert(Task::new(TaskKind::position(j(&s, "r_wrist"), DVec3::ZERO, DVec3::ZERO)).with_priority(2));
    let head =
        tasks.insert(Task::new(TaskKind::position(j(&s, "skullbase"), DVec3::ZERO, DVec3::ZERO)).with_priority(3));
    let mut posture = Posture::rest(&s);
    let feet0: Vec<DVec3> = {
        let fk = fk_of(&s, &posture);
        vec![fk.joint_position(j(&s, "l_ankle")), fk.joint_position(j(&s, "r_ankle"))]
    };
    let mut solver = Solver::new();
    let params = SolverParams::default();
    let mut worst: f64 = 0.0;
    for f in 0..120 {
        let t = f as f64 * 0.05;
        let set = |tasks: &mut TaskSet, h, g: DVec3| {
            if let Some(TaskKind::Position { goal_m, .. }) = tasks.goal_mut(h).map(|t| &mut t.kind) {
                *goal_m = g;
            }
        };
        set(&mut tasks, lh, DVec3::new(-0.8 * t.sin() - 0.3, 0.9 * t.cos(), 1.0 + 0.8 * (2.0 * t).sin()));
        set(&mut tasks, rh, DVec3::new(0.8 * t.cos() + 0.3, -0.9 * t.sin(), 0.3 + 0.5 * t.cos()));
        set(&mut tasks, head, DVec3::new(0.5 * t.sin(), 0.6, 1.2 + 0.3 * t.sin()));
        let report = solver.solve(&s, &mut tasks, &mut posture, &params);
        assert_ne!(report.status, SolveStatus::NonFinite);
        let fk = fk_of(&s, &posture);
        for (k, foot) in ["l_ankle", "r_ankle"].iter().enumerate() {
            worst = worst.max((fk.joint_position(j(&s, foot)) - feet0[k]).length());
        }
    }
    assert!(worst <= 1e-4, "a fixed foot moved {worst} m");
}

/// A goal out of reach settles: the residual stops decreasing, does not oscillate, and the posture
/// stops moving.
#[test]
fn unreachable_goal_settles_without_oscillation() {
    let s = humanoid();
    let mut tasks = TaskSet::new();
    feet_fixed(&s, &mut tasks);
    let reach = tasks.insert(
        Task::new(TaskKind::position(j(&s, "r_wrist"), DVec3::ZERO, DVec3::new(2.5, 1.0, 1.5)))
            .with_priority(2)
            .with_recruiting(Recruiting::Chain(4)),
    );
    let mut posture = Posture::rest(&s);
    let mut solver = Solver::new();
    let one = SolverParams { max_iterations: 1, ..SolverParams::default() };
    let mut residuals = Vec::new();
    let mut moves = Vec::new();
    for _ in 0..300 {
        let before = posture.clone();
        let r = solver.solve(&s, &mut tasks, &mut posture, &one);
        residuals.push(r.task(reach).map(|t| t.residual).unwrap_or(f64::NAN));
        moves.push(before.q.iter().zip(&posture.q).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max));
    }
    // No oscillation: after the approach, the residual never rises by more than 1 µm.
    for w in residuals[50..].windows(2) {
        assert!(w[1] <= w[0] + 1e-6, "residual rose {} -> {}", w[0], w[1]);
    }
    let last = moves[moves.len() - 10..].iter().cloned().fold(0.0, f64::max);
    assert!(last < 1e-4, "the posture is still moving {last} rad per iteration");
    assert!(residuals[299] > 1.0, "goal was meant to be unreachable");
}

/// Identical inputs give bit-identical outputs (fresh solvers, same frames).
#[test]
fn identical_inputs_give_identical_outputs() {
    let s = humanoid();
    let run = || {
        let mut tasks = TaskSet::new();
        feet_fixed(&s, &mut tasks);
        let h =
            tasks.insert(Task::new(TaskKind::position(j(&s, "l_wrist"), DVec3::ZERO, DVec3::ZERO)).with_priority(2));
        tasks.insert(
            Task::new(TaskKind::CenterOfMass(ComTarget::Support {
                joints: ["l_heel", "r_heel", "l_toe_tip", "r_toe_tip"].iter().map(|n| j(&s, n)).collect(),
                margin_m: 0.03,
            }))
            .with_priority(1),
        );
        tasks.insert(Task::new(TaskKind::Posture { reference: Posture::rest(&s).q, gain: 0.1 }));
        let mut posture = Posture::rest(&s);
        let mut solver = Solver::new();
        let mut out = Vec::new();
        for f in 0..30 {
            if let Some(TaskKind::Position { goal_m, .. }) = tasks.goal_mut(h).map(|t| &mut t.kind) {
                *goal_m = DVec3::new(-0.4, 0.5 + 0.01 * f as f64, 1.3);
            }
            solver.solve(&s, &mut tasks, &mut posture, &SolverParams::default());
            out.push(posture.q.clone());
        }
        out
    };
    let a = run();
    let b = run();
    for (x, y) in a.iter().zip(&b) {
        for (u, v) in x.iter().zip(y) {
            assert_eq!(u.to_bits(), v.to_bits());
        }
    }
}

/// What a solver keeps from frame to frame (the forward kinematics of the posture it ended with,
/// which the next frame starts from, and whether the last frame was met at its start) only saves
/// work: every frame of a reused solver has the bits of a fresh solver given the same tasks and
/// posture. And a skeleton with other proportions at the very same joint values is not mistaken for
/// the last one.
#[test]
fn a_reused_solver_gives_the_bits_of_a_fresh_one() {
    let s = humanoid();
    let mut tasks = TaskSet::new();
    feet_fixed(&s, &mut tasks);
    let hand = tasks.insert(Task::new(TaskKind::position(j(&s, "r_wrist"), DVec3::ZERO, DVec3::ZERO)).with_priority(2));
    tasks.insert(Task::new(TaskKind::Posture { reference: Posture::rest(&s).q, gain: 0.1 }));
    let mut posture = Posture::rest(&s);
    let mut reused = Solver::new();
    let online = SolverParams { max_iterations: 1, ..SolverParams::default() };
    let mut met_at_start = 0;
    for f in 0..40 {
        // The goal moves for 20 frames, then holds still, so late frames are met at their start.
        let t = (f.min(20)) as f64 * 0.01;
        if let Some(TaskKind::Position { goal_m, .. }) = tasks.goal_mut(hand).map(|t| &mut t.kind) {
            *goal_m = DVec3::new(0.3 - t, 0.35, 1.1 + t);
        }
        let params = if f % 2 == 0 { &online } else { &SolverParams::default() };
        let (mut fresh_tasks, mut fresh_posture) = (tasks.clone(), posture.clone());
        let fresh_report = Solver::new().solve(&s, &mut fresh_tasks, &mut fresh_posture, params);
        let report = reused.solve(&s, &mut tasks, &mut posture, params);
        assert_eq!(report.iterations, fresh_report.iterations, "frame {f}");
        met_at_start += usize::from(report.iterations == 0);
        for (a, b) in posture.q.iter().zip(&fresh_posture.q) {
            assert_eq!(a.to_bits(), b.to_bits(), "frame {f}");
        }
        for (a, b) in report.tasks.iter().zip(&fresh_report.tasks) {
            assert_eq!(a.residual.to_bits(), b.residual.to_bits(), "frame {f}");
        }
    }
    assert!(met_at_start >= 5, "the still goal should be met at the start of later frames ({met_at_start})");

    // Longer shins, the same joint values: the reused solver must not keep the old kinematics.
    let ron = primo::skeleton::file::skeleton_to_ron(&s);
    let longer = ron.replace("-0.4426", "-0.5426");
    assert_ne!(ron, longer, "the shin offset is in the file");
    let tall = primo::skeleton::file::parse_skeleton_ron(&longer).expect("the edited skeleton parses");
    let (mut fresh_tasks, mut fresh_posture) = (tasks.clone(), posture.clone());
    let fresh_report = Solver::new().solve(&tall, &mut fresh_tasks, &mut fresh_posture, &SolverParams::default());
    let report = reused.solve(&tall, &mut tasks, &mut posture, &SolverParams::default());
    for (a, b) in report.tasks.iter().zip(&fresh_report.tasks) {
        assert_eq!(a.residual.to_bits(), b.residual.to_bits());
    }
    for (a, b) in posture.q.iter().zip(&fresh_posture.q) {
        assert_eq!(a.to_bits(), b.to_bits());
    }
}

/// Deactivating a task with a ramp makes its activation fall linearly over the ramp, and the body does
/// not jump: no joint moves more than a small step per frame while the task fades out.
#[test]
fn deactivation_ramps_without_popping() {
    let s = humanoid();
    let mut tasks = TaskSet::new();
    feet_fixed(&s, &mut tasks);
    let hand = tasks.insert(
        Task::new(TaskKind::position(j(&s, "r_wrist"), DVec3::ZERO, DVec3::new(0.4, 0.5, 1.4)))
            .with_priority(2)
            .with_ramp(0.5),
    );
    tasks.insert(Task::new(TaskKind::Posture { reference: Posture::rest(&s).q, gain: 0.05 }));
    let mut posture = Posture::rest(&s);
    let mut solver = Solver::new();
    let params = SolverParams::default();
    for _ in 0..30 {
        tasks.advance_ramps(0.01);
        solver.solve(&s, &mut tasks, &mut posture, &params);
    }
    assert!(tasks.deactivate(hand));
    let mut activations = Vec::new();
    let mut worst_jump: f64 = 0.0;
    for _ in 0..60 {
        tasks.advance_ramps(0.01);
        activations.push(tasks.get(hand).map(|t| t.activation).unwrap_or(-1.0));
        let before = posture.clone();
        solver.solve(&s, &mut tasks, &mut posture, &params);
        worst_jump = worst_jump.max(before.q.iter().zip(&posture.q).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max));
    }
    assert!((activations[0] - 0.98).abs() < 1e-9, "first ramp step {}", activations[0]);
    assert!((activations[24] - 0.5).abs() < 1e-9);
    assert_eq!(activations[49], 0.0);
    assert!(worst_jump < 0.05, "a joint jumped {worst_jump} rad in one frame");
}

/// The support-polygon constraint writes no rows while the centre of mass is inside: its residual is
/// exactly zero at rest, and it pulls the centre of mass back when a lower task drags it out.
#[test]
fn support_polygon_inactive_inside() {
    let s = humanoid();
    let support: Vec<usize> = ["l_heel", "r_heel", "l_toe_tip", "r_toe_tip"].iter().map(|n| j(&s, n)).collect();
    let mut tasks = TaskSet::new();
    feet_fixed(&s, &mut tasks);
    let balance = tasks.insert(
        Task::new(TaskKind::CenterOfMass(ComTarget::Support { joints: support, margin_m: 0.02 })).with_priority(2),
    );
    let mut posture = Posture::rest(&s);
    let r = Solver::new().solve(&s, &mut tasks, &mut posture, &SolverParams::default());
    assert_eq!(r.task(balance).map(|t| t.residual), Some(0.0));
    // Lean far forward with a low-priority reach: the centre of mass stays inside.
    tasks.insert(
        Task::new(TaskKind::position(j(&s, "skullbase"), DVec3::ZERO, DVec3::new(0.0, 1.2, 0.8))).with_priority(3),
    );
    let r = Solver::new().solve(
        &s,
        &mut tasks,
        &mut posture,
        &SolverParams { max_iterations: 200, ..SolverParams::default() },
    );
    let fk = fk_of(&s, &posture);
    assert!(com_outside_support(&s, &fk) < 1e-3);
    assert!(r.task(balance).map(|t| t.residual).unwrap_or(1.0) < 1e-3);
}
