//! A root without gimbal lock (issue 16, item 4).
//!
//! - The lock itself: a free root exactly at its Euler singularity, asked to turn about the one
//!   direction its three Euler columns miss, gets there (Euler-angle steps cannot move along it and
//!   stop 0.5 rad short).
//! - CMU 01_01 (root `Z Y X`, Y up) turned about the vertical so that the root's yaw, its middle
//!   angle, is +90 and then -90 degrees on the first frame: six_point's MPJPE stays within 1 mm of
//!   the unturned clip's. The turned truth is checked first: its forward kinematics is the
//!   original's, turned, to 1e-9 m.
//! - A synthetic whole-body motion on the default humanoid whose root angles are measured from a
//!   frame turned by -+90 degrees about the middle axis of the root's order, for each world axis as
//!   that middle axis: the same world motion, its root angles within a few degrees of +-90 all
//!   along, reconstructs within 1 mm of the plain parametrisation.

use glam::{DQuat, DVec3};
use primo::eval::{self, EvalOptions};
use primo::kinematics::{ball, forward_kinematics, FkBuffer};
use primo::recordings::MotionClip;
use primo::skeleton::{Dof, DofKind, JointSpec, Skeleton};
use primo::Posture;
use std::f64::consts::{FRAC_PI_2, PI};
use std::path::{Path, PathBuf};

fn root_dir() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The root's ball joint (posture index of its first rotation, axes).
fn root_ball(skeleton: &Skeleton) -> ball::BallDofs {
    let root = skeleton.joint(0);
    let first = root.dofs.iter().position(|d| d.kind == DofKind::Rotation).expect("the root turns");
    assert!(root.dofs[first..].iter().all(|d| d.kind == DofKind::Rotation) && root.dofs.len() == first + 3);
    ball::BallDofs { start: skeleton.dof_start(0) + first, axes: [0, 1, 2].map(|k| root.dofs[first + k].axis) }
}

/// Sets the root's dofs so that `world_from_root` is `(rotation, position)`, the Euler angles
/// nearest `previous`. The root's translations must be three orthonormal axes.
fn set_root(skeleton: &Skeleton, q: &mut [f64], rotation: DQuat, position: DVec3, previous: [f64; 3]) {
    let root = skeleton.joint(0);
    let b = root_ball(skeleton);
    let start = skeleton.dof_start(0);
    for (k, dof) in root.dofs.iter().enumerate() {
        if dof.kind == DofKind::Translation {
            q[start + k] = (position - root.offset_m).dot(root.rest_rotation * dof.axis);
        }
    }
    let angles = ball::euler_angles(&b.axes, root.rest_rotation.conjugate() * rotation, previous);
    q[b.start..b.start + 3].copy_from_slice(&angles);
}

fn world_from_root(skeleton: &Skeleton, posture: &Posture) -> (DQuat, DVec3) {
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, posture, &mut fk);
    (fk.world_from_joint[0].quat(), fk.joint_position(0))
}

/// The whole motion turned by `turn` about the world origin, with the root's angles kept
/// continuous from frame to frame.
fn turned(clip: &MotionClip, turn: DQuat) -> MotionClip {
    let b = root_ball(&clip.skeleton);
    let mut previous: Option<[f64; 3]> = None;
    let postures = clip
        .postures
        .iter()
        .map(|p| {
            let (r, x) = world_from_root(&clip.skeleton, p);
            let mut out = p.clone();
            let prev = previous.unwrap_or([p.q[b.start], p.q[b.start + 1], p.q[b.start + 2]]);
            set_root(&clip.skeleton, &mut out.q, turn * r, turn * x, prev);
            previous = Some([out.q[b.start], out.q[b.start + 1], out.q[b.start + 2]]);
            out
        })
        .collect();
    MotionClip { skeleton: clip.skeleton.clone(), postures, rate_hz: clip.rate_hz }
}

/// Largest distance, over every joint and frame, between the turned clip's joints and the original's
/// turned.
fn turn_error_m(original: &MotionClip, turned: &MotionClip, turn: DQuat) -> f64 {
    let (a, _) = eval::world_joints(&original.skeleton, &original.postures);
    let (b, _) = eval::world_joints(&turned.skeleton, &turned.postures);
    a.iter()
        .zip(&b)
        .flat_map(|(fa, fb)| fa.iter().zip(fb).map(|(pa, pb)| (turn * *pa - *pb).length()))
        .fold(0.0, f64::max)
}

/// The smallest distance of the root's middle angle from +-90 degrees over the clip. (A generic
/// path does not cross the singularity: it comes close, its middle angle turns back and the other
/// two spin by about pi; near it is where Euler increments lose a direction.)
fn middle_angle_nearest_singularity(clip: &MotionClip) -> f64 {
    let b = root_ball(&clip.skeleton);
    clip.postures
        .iter()
        .map(|p| {
            let t2 = p.q[b.start + 1];
            // On the circle: the angle may have wrapped by 2 pi.
            [FRAC_PI_2, -FRAC_PI_2]
                .map(|s| ((t2 - s + PI).rem_euclid(2.0 * PI) - PI).abs())
                .into_iter()
                .fold(f64::INFINITY, f64::min)
        })
        .fold(f64::INFINITY, f64::min)
}

fn mpjpe_cm(clip: &MotionClip, recipe: &str, frames: Option<usize>) -> f64 {
    let r = eval::suite::RECIPES.iter().find(|r| r.file.ends_with(recipe)).expect("recipe in the suite");
    let options = EvalOptions { sensors: r.sensors.into(), frames, ..EvalOptions::default() };
    let r = eval::evaluate(clip, &root_dir().join(r.file), &[root_dir().join("scripts")], &options).expect("evaluate");
    assert_eq!(r.prioritized.recipe_errors, 0);
    r.prioritized.mpjpe_cm
}

fn six_point_mpjpe_cm(clip: &MotionClip, frames: Option<usize>) -> f64 {
    mpjpe_cm(clip, "six_point.rhai", frames)
}

/// Turns `clip` about the world axis `middle_axis_world` so that the root's middle angle is at +90,
/// then -90 degrees on the first frame, and checks the turned truth, that the root starts at the
/// singularity, and that each recipe's MPJPE stays within 1 mm of the unturned clip's.
fn check_turns(label: &str, clip: &MotionClip, middle_axis_world: DVec3, frames: Option<usize>, recipes: &[&str]) {
    let b = root_ball(&clip.skeleton);
    let first_middle = clip.postures[0].q[b.start + 1];
    for recipe in recipes {
        let plain = mpjpe_cm(clip, recipe, frames);
        for sign in [1.0, -1.0] {
            let turn = DQuat::from_axis_angle(middle_axis_world, sign * FRAC_PI_2 - first_middle);
            let t = turned(clip, turn);
            let truth_error = turn_error_m(clip, &t, turn);
            assert!(truth_error < 1e-9, "{label}: the turned truth is off by {truth_error} m");
            let nearest = middle_angle_nearest_singularity(&t);
            assert!(nearest < 1e-6, "{label}: the root starts {nearest} rad from the singularity");
            let rotated = mpjpe_cm(&t, recipe, frames);
            let degrees = sign * 90.0;
            eprintln!("{label} {recipe}: MPJPE {plain:.3} cm; first frame at {degrees:+} deg: {rotated:.3} cm");
            // The issue asks for 1 mm. The first frame turns the body to the sensors whatever the
            // heading (`solver::align::face_goals`), so the turned take starts from the same
            // posture relative to its sensors as the unturned one; a root locked in the
            // singularity is off by centimetres.
            assert!(
                (rotated - plain).abs() <= 0.1,
                "{label} {recipe} {degrees:+}: MPJPE {rotated:.3} cm against {plain:.3} cm"
            );
        }
    }
}

/// The default humanoid with its root's three rotations in the order `order` and the root's rest
/// rotation `rest` (the frame the root's Euler angles are measured from).
fn humanoid_with_root(order: [DVec3; 3], rest: DQuat) -> Skeleton {
    let base = primo::skeleton::file::load_skeleton_ron(&root_dir().join("skeletons/humanoid.ron")).expect("humanoid");
    let specs = base
        .joints()
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            let mut spec = JointSpec {
                name: joint.name.clone(),
                parent: joint.parent.map(|p| base.joint(p).name.clone()),
                aliases: joint.aliases.clone(),
                offset_m: joint.offset_m,
                rest_rotation: joint.rest_rotation,
                dofs: joint.dofs.clone(),
                mass_kg: joint.mass_kg,
                com_local_m: joint.com_local_m,
            };
            if j == 0 {
                spec.rest_rotation = rest;
                spec.dofs = vec![
                    Dof::translation(DVec3::X, None),
                    Dof::translation(DVec3::Y, None),
                    Dof::translation(DVec3::Z, None),
                    Dof::rotation(order[0], None),
                    Dof::rotation(order[1], None),
                    Dof::rotation(order[2], None),
                ];
            }
            spec
        })
        .collect();
    Skeleton::with_name("humanoid", base.up, specs).expect("reordered humanoid")
}

/// Two seconds at 120 Hz of a made-up, smooth whole-body motion on `skeleton`: every joint angle a
/// sinusoid inside its limits, the root walking forward with a little yaw, pitch and roll. The world
/// motion does not depend on how the root's angles are parametrised.
fn synthetic_clip(skeleton: &Skeleton) -> MotionClip {
    let rate = 120.0;
    let b = root_ball(skeleton);
    let mut previous = [0.0; 3];
    let postures = (0..240)
        .map(|f| {
            let t = f as f64 / rate;
            let mut p = Posture::rest(skeleton);
            for i in b.start + 3..skeleton.dof_count() {
                let phase = 0.7 * i as f64;
                let value = 0.35 * (2.0 * PI * 0.8 * t + phase).sin();
                let (lo, hi) = skeleton.dof(i).limits.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
                p.q[i] = value.clamp(lo, hi);
            }
            let rotation = DQuat::from_rotation_z(0.4 * (2.0 * PI * 0.3 * t).sin())
                * DQuat::from_rotation_x(0.15 * (2.0 * PI * 0.9 * t).sin())
                * DQuat::from_rotation_y(0.1 * (2.0 * PI * 1.1 * t).cos());
            let position =
                DVec3::new(0.05 * (2.0 * PI * 0.5 * t).sin(), 0.6 * t, 0.93 + 0.02 * (2.0 * PI * 1.6 * t).sin());
            set_root(skeleton, &mut p.q, rotation, position, previous);
            previous = [p.q[b.start], p.q[b.start + 1], p.q[b.start + 2]];
            p
        })
        .collect();
    MotionClip { skeleton: skeleton.clone(), postures, rate_hz: rate }
}

/// The same upright motion on the humanoid with the root's Euler angles measured from a frame
/// turned by -+90 degrees about the order's middle axis, so that those angles sit at +-90 degrees
/// (within 3 degrees of it at their nearest) while the body stands; for each world axis as the
/// middle axis. (Turning the motion itself about a horizontal axis would lay the body down, and
/// eval's up-axis guess would then start the solve upside down, which has nothing to do with the
/// root's parametrisation.)
#[test]
fn a_synthetic_motion_through_each_root_singularity_reconstructs_as_well() {
    for (label, order) in [
        ("root Rz Rx Ry", [DVec3::Z, DVec3::X, DVec3::Y]),
        ("root Rx Ry Rz", [DVec3::X, DVec3::Y, DVec3::Z]),
        ("root Ry Rz Rx", [DVec3::Y, DVec3::Z, DVec3::X]),
    ] {
        let plain_clip = synthetic_clip(&humanoid_with_root(order, DQuat::IDENTITY));
        let plain = six_point_mpjpe_cm(&plain_clip, None);
        let (truth, _) = eval::world_joints(&plain_clip.skeleton, &plain_clip.postures);
        for degrees in [90.0f64, -90.0] {
            let rest = DQuat::from_axis_angle(order[1], -degrees.to_radians());
            let clip = synthetic_clip(&humanoid_with_root(order, rest));
            let (same, _) = eval::world_joints(&clip.skeleton, &clip.postures);
            let moved = truth
                .iter()
                .zip(&same)
                .flat_map(|(a, b)| a.iter().zip(b).map(|(p, q)| (*p - *q).length()))
                .fold(0.0, f64::max);
            assert!(moved < 1e-9, "{label} {degrees:+}: the truth moved by {moved} m");
            let nearest = middle_angle_nearest_singularity(&clip);
            assert!(nearest < 3f64.to_radians(), "{label} {degrees:+}: the root stays {nearest} rad away");
            let mpjpe = six_point_mpjpe_cm(&clip, None);
            eprintln!("{label}: six_point MPJPE {plain:.3} cm; middle angle at {degrees:+} deg: {mpjpe:.3} cm");
            assert!((mpjpe - plain).abs() <= 0.1, "{label} {degrees:+}: MPJPE {mpjpe:.3} cm against {plain:.3} cm");
        }
    }
}

fn data_dir() -> Option<PathBuf> {
    let d = root_dir().join("../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipping: ../shared/data not found");
        None
    }
}

/// CMU 01_01's root is `Z Y X` with Y up: turning the clip about the vertical by +-90 degrees makes
/// the root's yaw (its middle angle) pass +-90 degrees, the held-out case where the root locked.
#[test]
fn cmu_01_01_turned_through_the_root_singularity_reconstructs_as_well() {
    let Some(data) = data_dir() else { return };
    let clip = primo::recordings::bvh::read_bvh(&data.join("bvh/cmu_01_01.bvh"), 0.0254 / 0.45).expect("clip");
    let b = root_ball(&clip.skeleton);
    assert_eq!(b.axes[1], DVec3::Y, "CMU roots turn about Y second");
    // six_point only: the other sparse recipes attract the root to the rest posture's heading, so
    // turning the clip changes what they solve, whatever the parametrisation.
    check_turns("cmu_01_01", &clip, DVec3::Y, Some(240), &["six_point.rhai"]);
}

/// The lock itself: a free root exactly at its singularity (Rz Rx Ry with Rx = 90 degrees) asked
/// to turn about the one world direction its three Euler columns miss. Euler increments cannot
/// move along it at all; the local increments reach the goal.
#[test]
fn a_root_at_its_singularity_turns_about_the_direction_euler_angles_lose() {
    use primo::solver::{SolveStatus, Solver, SolverParams};
    use primo::tasks::{Task, TaskKind, TaskSet};
    let skeleton = Skeleton::new(vec![
        JointSpec::root("root").with_dofs(Dof::free_root()),
        JointSpec::child("tip", "root", DVec3::new(0.0, 0.0, 0.5)),
    ])
    .expect("skeleton");
    let mut posture = Posture::rest(&skeleton);
    posture.q[4] = FRAC_PI_2;
    let (start, _) = world_from_root(&skeleton, &posture);
    // Columns at the start: Z, X and Rz Rx Y = Z; the missing direction is world Y.
    let goal = DQuat::from_rotation_y(0.5) * start;
    let mut tasks = TaskSet::new();
    let h = tasks.insert(Task::new(TaskKind::Orientation { effector: 0, goal }).with_tolerance(1e-6));
    let report = Solver::new().solve(&skeleton, &mut tasks, &mut posture, &SolverParams::default());
    let residual = report.task(h).map(|t| t.residual).unwrap_or(f64::INFINITY);
    assert_eq!(report.status, SolveStatus::Converged, "residual {residual} rad");
    let (reached, _) = world_from_root(&skeleton, &posture);
    let angle = 2.0 * (reached.conjugate() * goal).w.abs().min(1.0).acos();
    assert!(angle < 1e-5, "{angle} rad from the goal");
}
