//! `primo prior build`: a prior from motion clips, for the clips' own skeleton or, retargeted by
//! primo's own solver, for any other.
//!
//! Retargeting matches joint positions through the H-Anim names both skeletons resolve (the built-in
//! alias tables, or the automatic mapping): on every frame the target skeleton's matched joints aim at
//! the source's, scaled by the ratio of the two bodies' sizes (root to head plus root to ankle in the
//! neutral pose) and turned from the source's up axis to the target's, on one level, with the
//! target's joint limits and a weak attraction to its neutral pose below. Twist about a limb's own
//! axis is not seen by joint positions; it is left to the neutral attraction.
//!
//! Two things keep that one-level solve on the right branch. The first frame starts from the
//! neutral pose placed and turned as the source's hips and trunk are ([`retarget`]'s seed), and a
//! frame that still misses by more than 15 cm (a cut in the clip, a bind-pose first
//! frame metres from the motion) is solved again from that seed. And a joint that the two rigs
//! place differently (further from its goal on the first frame than three times the median and
//! 8 cm) is left out of the matching, since it would bend every frame towards it; the file's clip
//! notes name it.

use super::file::{ClipInfo, PriorData};
use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::recordings::MotionClip;
use crate::skeleton::aliases::{apply_builtin_aliases, HANIM_NAMES};
use crate::skeleton::Skeleton;
use crate::solver::{Solver, SolverParams};
use crate::tasks::{Task, TaskKind, TaskSet};
use anyhow::Context;
use glam::{DQuat, DVec3};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// How to read and where to put the clips.
#[derive(Debug, Clone, Default)]
pub struct BuildOptions {
    /// Metres per file unit of BVH clips (AMC clips take the ASF's).
    pub units_m: Option<f64>,
    /// The ASF skeleton of AMC clips.
    pub asf: Option<PathBuf>,
    /// Retarget every clip onto this skeleton (`None`: the clips' own, which must all be the same).
    pub target: Option<Skeleton>,
    /// What goes into the file's provenance field (the command, the data's acknowledgement).
    pub provenance: String,
}

/// The CMU subject of a clip named `cmu_SS_TT...` or `SS_TT.amc`, when the name says.
pub fn clip_subject(path: &Path) -> Option<String> {
    let name = path.file_stem()?.to_str()?;
    let name = name.strip_prefix("cmu_").unwrap_or(name);
    let subject = name.split('_').next()?;
    (subject.len() >= 2 && subject.bytes().all(|b| b.is_ascii_digit()) && name.contains('_'))
        .then(|| subject.to_string())
}

/// Reads one clip: BVH (lengths times `units_m`, default 1) or AMC with `asf`.
pub fn read_clip(path: &Path, units_m: Option<f64>, asf: Option<&Path>) -> anyhow::Result<MotionClip> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        "bvh" => Ok(crate::recordings::bvh::read_bvh(path, units_m.unwrap_or(1.0))?),
        "amc" => {
            let asf =
                asf.with_context(|| format!("{}: an AMC clip needs its skeleton (--asf FILE)", path.display()))?;
            Ok(crate::recordings::asf::read_asf_amc_with(
                asf,
                path,
                units_m,
                crate::recordings::asf::AMC_DEFAULT_RATE_HZ,
            )?)
        }
        _ => anyhow::bail!("{}: a clip must be .bvh or .amc", path.display()),
    }
}

/// Builds a prior from `clips`; `progress(done, total)` is called after each clip.
pub fn build(
    clips: &[PathBuf],
    options: &BuildOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> anyhow::Result<PriorData> {
    if clips.is_empty() {
        anyhow::bail!("no clip given");
    }
    let done = std::sync::atomic::AtomicUsize::new(0);
    let read: Vec<anyhow::Result<(ClipInfo, Skeleton, Vec<Posture>)>> = clips
        .par_iter()
        .map(|path| {
            let clip = read_clip(path, options.units_m, options.asf.as_deref())
                .with_context(|| format!("reading the clip {}", path.display()))?;
            if clip.postures.is_empty() {
                anyhow::bail!("{}: the clip has no frame", path.display());
            }
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let (skeleton, postures, source) = match &options.target {
                None => (clip.skeleton.clone(), clip.postures.clone(), "own skeleton".to_string()),
                Some(target) => {
                    let (postures, matched, fit) =
                        retarget(&clip, target).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                    let left_out: Vec<String> =
                        fit.left_out.iter().map(|(n, e)| format!("{n} {:.1} cm off", e * 100.0)).collect();
                    let source = format!(
                        "retargeted ({matched} joints matched{}; worst joint {:.1} cm from its goal on average, {:.1} cm at most; {} frame(s) solved again from the body's placement)",
                        if left_out.is_empty() { String::new() } else { format!(", left out: {}", left_out.join(", ")) },
                        fit.mean_worst_m * 100.0,
                        fit.max_worst_m * 100.0,
                        fit.reseeded
                    );
                    (target.clone(), postures, source)
                }
            };
            let info =
                ClipInfo { name, subject: clip_subject(path), frames: postures.len(), rate_hz: clip.rate_hz, source };
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(n, clips.len());
            Ok((info, skeleton, postures))
        })
        .collect();
    let mut parts = Vec::with_capacity(read.len());
    let mut skeleton: Option<Skeleton> = None;
    for (path, r) in clips.iter().zip(read) {
        let (mut info, sk, mut postures) = r?;
        match &skeleton {
            None => skeleton = Some(sk),
            Some(first) => {
                let sig = super::file::SkeletonSignature::of(first);
                if let Err(e) = sig.check(&sk) {
                    // The same rig exported with other root bones: moved over by joint name.
                    let (moved, report) = transfer(&sk, &postures, first).map_err(|why| {
                        anyhow::anyhow!(
                            "{}: not the skeleton of the first clip ({e}), and {why}; give --skeleton to retarget \
                             every clip onto one",
                            path.display()
                        )
                    })?;
                    postures = moved;
                    info.source = report;
                }
            }
        }
        parts.push((info, postures));
    }
    let skeleton = skeleton.context("no clip")?;
    Ok(PriorData::from_clips(&skeleton, parts, &options.provenance))
}

/// Moves postures of one rig onto another version of the same rig (the same joints below the body
/// root, other bones above it, as exporters differ in whether a floor-level root bone carries the
/// motion): every joint below the body root (`humanoid_root`) takes the values of the joint of the same
/// name, and the bones from the skeleton's root down to the body root are solved so that the body
/// root has the source's world position and orientation. Checked: the matched joints must land within
/// [`TRANSFER_TOLERANCE_M`] of the source's on every frame, else it is an error (use retargeting).
/// Returns the postures and a description of what was moved.
pub fn transfer(source: &Skeleton, postures: &[Posture], target: &Skeleton) -> Result<(Vec<Posture>, String), String> {
    let mut src = source.clone();
    apply_builtin_aliases(&mut src);
    let mut dst = target.clone();
    apply_builtin_aliases(&mut dst);
    let body = |s: &Skeleton| s.joint_index("humanoid_root").unwrap_or(s.root());
    let (bs, bd) = (body(&src), body(&dst));
    let mut copied: Vec<(usize, usize)> = Vec::new();
    let mut wanted = 0usize;
    for j in 0..dst.joint_count() {
        if j == bd || !dst.is_ancestor_or_self(bd, j) || dst.joint(j).dofs.is_empty() {
            continue;
        }
        wanted += 1;
        let name = &dst.joint(j).name;
        if let Some(k) = (0..src.joint_count()).find(|&k| {
            src.joint(k).name.eq_ignore_ascii_case(name)
                && src.is_ancestor_or_self(bs, k)
                && src.joint(k).dofs.len() == dst.joint(j).dofs.len()
        }) {
            copied.push((k, j));
        }
    }
    if wanted == 0 || copied.len() * 10 < wanted * 9 {
        return Err(format!("only {} of its {wanted} joints below the body root match by name", copied.len()));
    }
    // Both are versions of one rig in the same world: no turn between them.
    let turn = DQuat::IDENTITY;
    let chain = dst.chain_to_root(bd);
    let mut tasks = TaskSet::new();
    let recruit = crate::tasks::Recruiting::Joints(chain.clone());
    let hp = tasks.insert(
        Task::new(TaskKind::position(bd, DVec3::ZERO, DVec3::ZERO))
            .with_recruiting(recruit.clone())
            .with_tolerance(1e-6),
    );
    let hr = tasks.insert(
        Task::new(TaskKind::Orientation { effector: bd, goal: DQuat::IDENTITY })
            .with_recruiting(recruit)
            .with_tolerance(1e-6)
            .with_max_step(0.5),
    );
    let mut solver = Solver::new();
    let mut q = Posture::neutral(&dst);
    let (mut fs, mut fd) = (FkBuffer::new(&src), FkBuffer::new(&dst));
    let mut out = Vec::with_capacity(postures.len());
    let (mut worst, mut worst_at): (f64, (usize, usize)) = (0.0, (0, 0));
    for (f, p) in postures.iter().enumerate() {
        forward_kinematics(&src, p, &mut fs);
        if let Some(TaskKind::Position { goal_m, .. }) = tasks.get_mut(hp).map(|t| &mut t.kind) {
            *goal_m = turn * fs.joint_position(bs);
        }
        if let Some(TaskKind::Orientation { goal, .. }) = tasks.get_mut(hr).map(|t| &mut t.kind) {
            *goal = turn * fs.world_from_joint[bs].quat();
        }
        let params =
            SolverParams { max_iterations: if f == 0 { 200 } else { 30 }, up: dst.up, ..SolverParams::default() };
        solver.solve(&dst, &mut tasks, &mut q, &params);
        // After the solve, which clamps every value to the target's limits: the copied values are the
        // source's as they are (the body root's placement does not depend on them).
        for &(k, j) in &copied {
            let (a, b) = (src.dof_range(k), dst.dof_range(j));
            q.q[b].copy_from_slice(&p.q[a]);
        }
        forward_kinematics(&dst, &q, &mut fd);
        for &(k, j) in &copied {
            let d = fd.joint_position(j).distance(turn * fs.joint_position(k));
            if d > worst {
                (worst, worst_at) = (d, (f, j));
            }
        }
        out.push(q.clone());
    }
    if worst > TRANSFER_TOLERANCE_M {
        return Err(format!(
            "moved by joint name (body roots '{}' and '{}') its joint '{}' lands {:.1} cm from the source's on frame {} \
             (the rigs differ in more than their root bones)",
            src.joint(bs).name,
            dst.joint(bd).name,
            dst.joint(worst_at.1).name,
            worst * 100.0,
            worst_at.0
        ));
    }
    Ok((out, format!("moved by joint name ({} joints; within {:.2} mm)", copied.len(), worst * 1e3)))
}

/// How far a joint moved over by [`transfer`] may land from the source's, metres.
pub const TRANSFER_TOLERANCE_M: f64 = 0.005;

/// The size of a body for retargeting: root to head plus root to the left ankle, neutral pose.
fn body_size(skeleton: &Skeleton) -> Option<f64> {
    let mut fk = FkBuffer::new(skeleton);
    forward_kinematics(skeleton, &Posture::neutral(skeleton), &mut fk);
    let root = fk.joint_position(skeleton.joint_index("humanoid_root").unwrap_or(skeleton.root()));
    let head = fk.joint_position(skeleton.joint_index("skullbase")?);
    let ankle = fk.joint_position(skeleton.joint_index("l_ankle")?);
    let size = root.distance(head) + root.distance(ankle);
    (size > 1e-6).then_some(size)
}

/// Retargets a clip onto `target` (see the module documentation); returns the postures, how many
/// joints were matched and how well.
pub fn retarget(clip: &MotionClip, target: &Skeleton) -> Result<(Vec<Posture>, usize, RetargetFit), String> {
    let mut source = clip.skeleton.clone();
    apply_builtin_aliases(&mut source);
    let mut target = target.clone();
    apply_builtin_aliases(&mut target);
    let pairs: Vec<(usize, usize)> = HANIM_NAMES
        .iter()
        .filter_map(|n| Some((source.joint_index(n)?, target.joint_index(n)?)))
        .filter(|(_, t)| !target.joint(*t).dofs.is_empty() || target.joint(*t).parent.is_some())
        .collect::<Vec<_>>();
    let mut pairs = pairs;
    pairs.sort();
    pairs.dedup_by_key(|p| p.1);
    if pairs.len() < 6 {
        return Err(format!(
            "only {} joints of the clip's skeleton and the target match by H-Anim name; map the names with --aliases",
            pairs.len()
        ));
    }
    let scale = match (body_size(&source), body_size(&target)) {
        (Some(s), Some(t)) => t / s,
        _ => return Err("the skeletons need humanoid_root, skullbase and l_ankle to be scaled onto each other".into()),
    };
    // The clip's motion up (not its skeleton's, which a turning root bone may make another axis) to
    // the target skeleton's up.
    let first = clip.postures.first().ok_or("the clip has no frame")?;
    let source_up = crate::rig::guess_up_axis(&source, first);
    let turn = DQuat::from_rotation_arc(source_up.vector(), target.up.vector());
    let mut tasks = TaskSet::new();
    let mut handles: Vec<_> = pairs
        .iter()
        .map(|&(_, t)| {
            tasks.insert(
                Task::new(TaskKind::position(t, DVec3::ZERO, DVec3::ZERO)).with_priority(1).with_tolerance(0.002),
            )
        })
        .collect();
    tasks.insert(Task::new(TaskKind::Posture { reference: target.neutral(), gain: 0.05 }).with_priority(2));
    let mut solver = Solver::new();
    let mut posture = Posture::neutral(&target);
    let mut fk = FkBuffer::new(&source);
    let mut fk_target = FkBuffer::new(&target);
    let mut out = Vec::with_capacity(clip.postures.len());
    let mut fit = RetargetFit::default();
    for (f, p) in clip.postures.iter().enumerate() {
        forward_kinematics(&source, p, &mut fk);
        let goal = |s: usize| turn * (fk.joint_position(s) * scale);
        for (&(s, _), &h) in pairs.iter().zip(&handles) {
            if let Some(TaskKind::Position { goal_m, .. }) = tasks.get_mut(h).map(|t| &mut t.kind) {
                *goal_m = goal(s);
            }
        }
        let params =
            SolverParams { max_iterations: if f == 0 { 200 } else { 20 }, up: target.up, ..SolverParams::default() };
        if f == 0 {
            seed_body(&source, &target, &fk, turn, scale, &mut posture);
            let seeded = posture.clone();
            solver.solve(&target, &mut tasks, &mut posture, &params);
            // Joints the two rigs place differently (a thoracic joint 20 cm up the spine in one of
            // them) would bend every frame towards them: they are left out, judged on this frame.
            forward_kinematics(&target, &posture, &mut fk_target);
            let errors: Vec<f64> = pairs.iter().map(|&(s, t)| fk_target.joint_position(t).distance(goal(s))).collect();
            let mut sorted = errors.clone();
            sorted.sort_by(f64::total_cmp);
            let median = sorted[sorted.len() / 2];
            let limit = (OUTLIER_FACTOR * median).max(OUTLIER_MIN_M);
            let mut kept = Vec::with_capacity(pairs.len());
            for ((pair, handle), e) in pairs.iter().zip(&handles).zip(&errors) {
                if *e > limit {
                    tasks.remove(*handle);
                    fit.left_out.push((target.joint(pair.1).name.clone(), *e));
                } else {
                    kept.push((*pair, *handle));
                }
            }
            if !fit.left_out.is_empty() {
                (pairs, handles) = kept.into_iter().unzip();
                posture = seeded;
            }
        }
        if f > 0 || !fit.left_out.is_empty() {
            solver.solve(&target, &mut tasks, &mut posture, &params);
        }
        let mut worst = matched_error(&target, &pairs, &posture, &mut fk_target, goal);
        // A frame the warm start cannot follow (a fast turn, a jump cut in the clip) starts again
        // from the source's body placement rather than stay on a wrong branch.
        if worst > RESEED_ERROR_M {
            let mut reseeded = posture.clone();
            seed_body(&source, &target, &fk, turn, scale, &mut reseeded);
            let params = SolverParams { max_iterations: 200, ..params };
            solver.solve(&target, &mut tasks, &mut reseeded, &params);
            let again = matched_error(&target, &pairs, &reseeded, &mut fk_target, goal);
            if again < worst {
                posture = reseeded;
                worst = again;
                fit.reseeded += 1;
            }
        }
        fit.add(worst);
        out.push(posture.clone());
    }
    Ok((out, pairs.len(), fit))
}

/// A retargeted frame whose worst matched joint is further than this from its goal is solved again
/// from the source's body placement ([`seed_body`]). Bodies of other proportions miss their goals
/// by a few centimetres; a warm start on the wrong branch misses by decimetres.
const RESEED_ERROR_M: f64 = 0.15;

/// A matched joint further from its goal on the first frame than this many times the median of the
/// matched joints, and than [`OUTLIER_MIN_M`], is left out of the matching.
const OUTLIER_FACTOR: f64 = 3.0;
const OUTLIER_MIN_M: f64 = 0.08;

/// How well a retargeting matched: the worst matched joint's distance to its goal, per frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RetargetFit {
    pub frames: usize,
    pub mean_worst_m: f64,
    pub max_worst_m: f64,
    /// Frames solved again from the source's body placement.
    pub reseeded: usize,
    /// Joints left out of the matching, with their distance to the goal on the first frame.
    pub left_out: Vec<(String, f64)>,
}

impl RetargetFit {
    fn add(&mut self, worst_m: f64) {
        self.frames += 1;
        self.mean_worst_m += (worst_m - self.mean_worst_m) / self.frames as f64;
        self.max_worst_m = self.max_worst_m.max(worst_m);
    }
}

/// The largest distance from a matched target joint to its goal.
fn matched_error(
    target: &Skeleton,
    pairs: &[(usize, usize)],
    posture: &Posture,
    fk: &mut FkBuffer,
    goal: impl Fn(usize) -> DVec3,
) -> f64 {
    forward_kinematics(target, posture, fk);
    pairs.iter().map(|&(s, t)| fk.joint_position(t).distance(goal(s))).fold(0.0, f64::max)
}

/// A body frame from the hips and the trunk: columns right (left hip to right hip), up (body root to
/// skull base, made orthogonal to right) and their cross product. `None` without those joints.
fn body_frame(skeleton: &Skeleton, fk: &FkBuffer, turn: DQuat, scale: f64) -> Option<(DVec3, glam::DMat3)> {
    let at = |name: &str| skeleton.joint_index(name).map(|j| turn * (fk.joint_position(j) * scale));
    let (root, head) = (at("humanoid_root")?, at("skullbase")?);
    let (left, right) = (at("l_hip")?, at("r_hip")?);
    let x = (right - left).try_normalize()?;
    let up = head - root;
    let y = (up - x * up.dot(x)).try_normalize()?;
    Some((root, glam::DMat3::from_cols(x, y, x.cross(y))))
}

/// Puts the target in its neutral pose with its body root where the source's is, turned as the
/// source's hips and trunk are, by solving the chain from the skeleton's root down to the body root
/// alone. The one-level solve of all matched joints from the neutral pose facing the target's own
/// front falls into a wrong branch when the performer faces elsewhere (a body bent forward and
/// twisted to reach joints behind it), and the warm start then keeps it for the whole clip.
fn seed_body(
    source: &Skeleton,
    target: &Skeleton,
    source_fk: &FkBuffer,
    turn: DQuat,
    scale: f64,
    posture: &mut Posture,
) {
    let neutral = Posture::neutral(target);
    let mut fk = FkBuffer::new(target);
    forward_kinematics(target, &neutral, &mut fk);
    let Some((goal_root_m, goal_frame)) = body_frame(source, source_fk, turn, scale) else { return };
    let Some((_, neutral_frame)) = body_frame(target, &fk, DQuat::IDENTITY, 1.0) else { return };
    let body = target.joint_index("humanoid_root").unwrap_or(target.root());
    let world_from_body_neutral = fk.world_from_joint[body].quat();
    let turn_body = DQuat::from_mat3(&(goal_frame * neutral_frame.transpose()));
    let mut tasks = TaskSet::new();
    let recruit = crate::tasks::Recruiting::Joints(target.chain_to_root(body));
    tasks.insert(
        Task::new(TaskKind::position(body, DVec3::ZERO, goal_root_m))
            .with_recruiting(recruit.clone())
            .with_tolerance(1e-4),
    );
    tasks.insert(
        Task::new(TaskKind::Orientation { effector: body, goal: (turn_body * world_from_body_neutral).normalize() })
            .with_recruiting(recruit)
            .with_tolerance(1e-4)
            .with_max_step(0.5),
    );
    let mut seeded = neutral;
    let params = SolverParams { max_iterations: 100, up: target.up, ..SolverParams::default() };
    Solver::new().solve(target, &mut tasks, &mut seeded, &params);
    *posture = seeded;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subjects_come_from_cmu_names() {
        assert_eq!(clip_subject(Path::new("x/cmu_05_12_ccrig.bvh")).as_deref(), Some("05"));
        assert_eq!(clip_subject(Path::new("01_02.amc")).as_deref(), Some("01"));
        assert_eq!(clip_subject(Path::new("walk.bvh")), None);
    }
}
