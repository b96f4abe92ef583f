//! `primo prior build`: a prior from motion clips, for the clips' own skeleton or, retargeted by
//! primo's own solver, for any other.
//!
//! Retargeting matches joint positions through the H-Anim names both skeletons resolve (the built-in
//! alias tables, or the automatic mapping): on every frame the target skeleton's matched joints aim at
//! the source's, scaled by the ratio of the two bodies' sizes (root to head plus root to ankle in the
//! neutral pose) and turned from the source's up axis to the target's, on one level, with the
//! target's joint limits and a weak attraction to its neutral pose below. Twist about a limb's own
//! axis is not seen by joint positions; it is left to the neutral attraction.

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
                    let (postures, matched) =
                        retarget(&clip, target).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                    (target.clone(), postures, format!("retargeted ({matched} joints matched)"))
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

/// Retargets a clip onto `target` (see the module documentation); returns the postures and how many
/// joints were matched.
pub fn retarget(clip: &MotionClip, target: &Skeleton) -> Result<(Vec<Posture>, usize), String> {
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
    let handles: Vec<_> = pairs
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
    let mut out = Vec::with_capacity(clip.postures.len());
    for (f, p) in clip.postures.iter().enumerate() {
        forward_kinematics(&source, p, &mut fk);
        for (&(s, _), &h) in pairs.iter().zip(&handles) {
            if let Some(TaskKind::Position { goal_m, .. }) = tasks.get_mut(h).map(|t| &mut t.kind) {
                *goal_m = turn * (fk.joint_position(s) * scale);
            }
        }
        let params =
            SolverParams { max_iterations: if f == 0 { 200 } else { 20 }, up: target.up, ..SolverParams::default() };
        solver.solve(&target, &mut tasks, &mut posture, &params);
        out.push(posture.clone());
    }
    Ok((out, pairs.len()))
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
