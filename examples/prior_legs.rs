//! Where the legs' error of a pose prior comes from (docs/prior.md, "Where the legs' error comes
//! from"). For one truth clip and one prior, it takes the virtual head and hand trackers of
//! `vr_three_point` off the truth, asks the prior's model for its prediction on every frame (the
//! features the session would compute: the trackers are exact), solves the recipe in an ordinary
//! session, and scores postures that mix the truth, the prediction and the solve:
//!
//! - `model, true root`: the predicted angles below the body root, placed at the truth's body root;
//! - `model, its root`: the same angles with the body root where the model puts it (a k-NN on head and
//!   hands without any IK);
//! - `truth, model root`: the truth's angles with the model's body root (the root's error alone);
//! - `database legs (oracle)`: an oracle that sees the truth, the leg angles of the
//!   database frame whose leg joints (in the body root's frame) are nearest the truth's, on the
//!   truth's body (what choosing among the database's postures can give the legs at best);
//! - `solved`, `solved, true root`: the session's postures, and the same with the truth's body root;
//! - `solved root, model angles`: the solved body root with the predicted angles below it.
//!
//! It also prints the model's body-root error (vertical and along the floor) and the leg joints'
//! angle differences. The clip is read in centimetres (the corpus's unit). Environment: `K` (the
//! model's neighbours, default [`primo::prior::model::DEFAULT_K`]; the solve uses the recipe's),
//! `SMOOTH_HZ` (the smoothing of the model rows, default 4), `DETAIL=1` (per joint),
//! `SERIES=JOINT` (that joint's angles, truth, prediction and solve, every third frame).
//!
//! ```sh
//! cargo run --release --example prior_legs -- CLIP.bvh PRIOR [RECIPE]
//! ```

use glam::{DQuat, DVec3};
use primo::eval::suite::body_part_cm;
use primo::eval::{compare, parse_sensor_spec, virtual_sensors, world_joints, Metrics};
use primo::kinematics::{forward_kinematics, wrap_angle, FkBuffer};
use primo::posture::Posture;
use primo::prior::features::{Effector, FeatureLayout, TargetLayout, VELOCITY_LAG_S};
use primo::prior::model::Model;
use primo::prior::runtime::{database, moved_onto};
use primo::prior::{ModelKind, PriorData};
use primo::session::run_loop::{self, LoopObserver, LoopOptions};
use primo::session::{Mode, Session, SessionOptions};
use primo::skeleton::{aliases::apply_builtin_aliases, Skeleton};
use std::path::{Path, PathBuf};
use std::sync::Arc;

const SENSORS: &str = "head=skullbase,lhand=l_wrist,rhand=r_wrist";

fn is_leg(name: &str) -> bool {
    let n = name.to_ascii_lowercase();
    ["thigh", "leg", "calf", "knee", "foot", "toe", "ankle", "femur", "tibia"].iter().any(|k| n.contains(k))
}

/// World joint positions and rotations of `posture` with the body root (and everything below it)
/// moved rigidly to `world_from_body` (position, rotation).
fn placed(
    skeleton: &Skeleton,
    fk: &mut FkBuffer,
    posture: &Posture,
    body: usize,
    world_from_body: Option<(DVec3, DQuat)>,
) -> (Vec<DVec3>, Vec<DQuat>) {
    forward_kinematics(skeleton, posture, fk);
    let (p0, r0) = (fk.joint_position(body), fk.world_from_joint[body].quat());
    let (p1, r1) = world_from_body.unwrap_or((p0, r0));
    let delta = r1 * r0.conjugate();
    (0..skeleton.joint_count())
        .map(|j| {
            let (p, r) = (fk.joint_position(j), fk.world_from_joint[j].quat());
            if skeleton.is_ancestor_or_self(body, j) {
                (p1 + delta * (p - p0), delta * r)
            } else {
                (p, r)
            }
        })
        .unzip()
}

/// World joint positions and rotations of one frame.
type Joints = (Vec<DVec3>, Vec<DQuat>);

struct Keep(Vec<Posture>);
impl LoopObserver for Keep {
    fn after_frame(&mut self, s: &mut Session, _: &primo::frame::SensorFrame, _: f64) -> anyhow::Result<()> {
        self.0.push(s.posture.clone());
        Ok(())
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        anyhow::bail!("usage: prior_legs CLIP.bvh PRIOR [RECIPE]");
    }
    let recipe = PathBuf::from(args.get(3).map_or("scripts/vr_three_point.rhai", |s| s.as_str()));
    let mut clip = primo::recordings::bvh::read_bvh(Path::new(&args[1]), 0.01)?;
    apply_builtin_aliases(&mut clip.skeleton);
    let sk = clip.skeleton.clone();
    let rate = if clip.rate_hz > 0.0 { clip.rate_hz } else { 60.0 };
    let data = PriorData::load(Path::new(&args[2])).map_err(|e| anyhow::anyhow!("{e}"))?;
    let data = match data.header.skeleton.check(&sk) {
        Ok(()) => data,
        Err(_) => moved_onto(&data, &sk).map_err(|e| anyhow::anyhow!(e))?,
    };
    let up = primo::rig::guess_up_axis(&sk, &clip.postures[0]);
    let specs = parse_sensor_spec(SENSORS, &sk)?;
    let mut effectors: Vec<Effector> =
        specs.iter().map(|s| Effector { joint: s.joint, offset_m: s.offset_m, orientation: true }).collect();
    effectors.sort_by_key(|e| e.joint);
    let session_layout = FeatureLayout::new(&sk, effectors.clone(), up.vector()).ok_or(anyhow::anyhow!("layout"))?;
    let db_layout = FeatureLayout::new(&sk, effectors, data.header.up.vector()).ok_or(anyhow::anyhow!("layout"))?;
    let targets = TargetLayout::new(&sk);
    let (features, values) = database(&data, &sk, &db_layout, &targets);
    let k: usize = std::env::var("K").ok().and_then(|v| v.parse().ok()).unwrap_or(primo::prior::model::DEFAULT_K);
    let model = Model::fit(ModelKind::Knn { k }, &features, db_layout.dims(), values, targets.len)
        .map_err(|e| anyhow::anyhow!(e))?;

    // The model's prediction on every frame, raw and smoothed as the session does (4 Hz).
    let n = clip.postures.len();
    let lag = ((VELOCITY_LAG_S * rate).round() as usize).max(1);
    let mut fk = FkBuffer::new(&sk);
    let mut all_poses = Vec::with_capacity(n);
    let mut raw = vec![vec![0.0; targets.len]; n];
    let mut features_now = vec![0.0; session_layout.dims()];
    let mut heading = DQuat::IDENTITY;
    let mut query = primo::prior::search::Query::default();
    for f in 0..n {
        forward_kinematics(&sk, &clip.postures[f], &mut fk);
        let mut poses = Vec::new();
        session_layout.poses(&fk, &mut poses);
        if let Some(h) = session_layout.heading(poses[session_layout.reference].rotation) {
            heading = h;
        }
        all_poses.push((poses.clone(), heading));
        let earlier: &Vec<_> = if f >= lag { &all_poses[f - lag].0 } else { &all_poses[0].0 };
        let before: Vec<DVec3> = earlier.iter().map(|p| p.position_m).collect();
        session_layout.write(&poses, &before, heading, &mut features_now);
        model.predict(&features_now, &mut raw[f], &mut query);
    }
    let cutoff: f64 = std::env::var("SMOOTH_HZ").ok().and_then(|v| v.parse().ok()).unwrap_or(4.0);
    let alpha = if cutoff > 0.0 { 1.0 - (-std::f64::consts::TAU * cutoff / rate).exp() } else { 1.0 };
    let mut smoothed = raw.clone();
    for f in 1..n {
        let (a, b) = smoothed.split_at_mut(f);
        for (s, (p, r)) in b[0].iter_mut().zip(a[f - 1].iter().zip(&raw[f])) {
            *s = p + alpha * (r - p);
        }
    }

    // Decode: a posture (the truth's above the body root) and the model's body root placement.
    let body = targets.body;
    let decode = |y: &[f64], base: &Posture| -> Posture {
        let mut q = base.clone();
        for &(i, slot, angle) in &targets.dofs {
            q.q[i] = if angle { y[slot + 1].atan2(y[slot]) } else { y[slot] };
        }
        q
    };
    let root_of = |y: &[f64], f: usize| -> (DVec3, DQuat) {
        let (poses, heading) = &all_poses[f];
        let s = targets.root_slot;
        let anchor = session_layout.root_anchor(poses);
        let p = anchor + session_layout.from_frame(*heading, DVec3::new(y[s], y[s + 1], y[s + 2]));
        let c = DQuat::from_xyzw(y[s + 3], y[s + 4], y[s + 5], y[s + 6]).normalize();
        (p, session_layout.rotation_from_frame(*heading, c))
    };

    // The solve, in an ordinary session as `primo eval` runs it.
    let solved = {
        let rec = virtual_sensors(&clip, &specs, up);
        let r = primo::script::Recipe::load(&recipe, &sk, &[PathBuf::from("scripts")])?;
        let options =
            SessionOptions { mode: Mode::Offline { iterations: 20 }, up, watch: false, ..SessionOptions::default() };
        let mut session = Session::new(sk.clone(), r, options)?;
        session.set_prior(Arc::new(data.clone()))?;
        let mut dev = primo::devices::replay::ReplayDevice::unpaced("replay:truth", Arc::new(rec));
        let mut keep = Keep(Vec::with_capacity(n));
        run_loop::run(&mut session, &mut dev, &LoopOptions::default(), &mut keep)?;
        keep.0
    };

    let (truth_pos, truth_rot) = world_joints(&sk, &clip.postures);
    let score = |label: &str, make: &dyn Fn(usize, &mut FkBuffer) -> Joints| -> Metrics {
        let mut fk = FkBuffer::new(&sk);
        let (pos, rot): (Vec<_>, Vec<_>) = (0..n).map(|f| make(f, &mut fk)).unzip();
        let m = compare(&sk, &pos, &rot, &truth_pos, &truth_rot, rate, up);
        let (upper, legs) = body_part_cm(&m);
        let root_cm = (0..n).map(|f| pos[f][body].distance(truth_pos[f][body])).sum::<f64>() / n as f64 * 100.0;
        println!(
            "{label:<28} {:>7.2} {:>7.2} {:>7.2} {:>8.2} {:>8.1} {:>8.1} {:>7.3}",
            m.mpjpe_cm,
            upper,
            legs,
            root_cm,
            m.jitter_solved,
            m.jitter_truth,
            m.foot_skating_m_s.unwrap_or(f64::NAN)
        );
        m
    };
    println!(
        "{:<28} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>7}",
        "variant", "MPJPE", "upper", "legs", "root cm", "jitter", "truth", "skate"
    );
    for (name, pred) in [("raw", &raw), ("smoothed", &smoothed)] {
        score(&format!("model {name}, true root"), &|f, fk| {
            let q = decode(&pred[f], &clip.postures[f]);
            placed(&sk, fk, &q, body, None)
        });
        score(&format!("model {name}, its root"), &|f, fk| {
            let q = decode(&pred[f], &clip.postures[f]);
            placed(&sk, fk, &q, body, Some(root_of(&pred[f], f)))
        });
        score(&format!("truth, model {name} root"), &|f, fk| {
            placed(&sk, fk, &clip.postures[f], body, Some(root_of(&pred[f], f)))
        });
    }
    // An oracle that sees the truth: on each frame, the database frame whose leg joints, in the body
    // root's frame, are nearest the truth's (mean distance), its leg angles on the truth's body. It
    // bounds what choosing among the database's postures can give the legs, whatever the sensors.
    let leg_joints: Vec<usize> =
        (0..sk.joint_count()).filter(|&j| is_leg(&sk.joint(j).name) && !sk.joint(j).dofs.is_empty()).collect();
    let legs_in_body = |q: &Posture, fk: &mut FkBuffer, out: &mut Vec<DVec3>| {
        forward_kinematics(&sk, q, fk);
        let (p0, r0) = (fk.joint_position(body), fk.world_from_joint[body].quat().conjugate());
        out.clear();
        out.extend(leg_joints.iter().map(|&j| r0 * (fk.joint_position(j) - p0)));
    };
    let database_postures = data.postures(0..data.frame_count());
    let database_legs: Vec<Vec<DVec3>> = database_postures
        .iter()
        .map(|q| {
            let mut legs = Vec::new();
            legs_in_body(q, &mut fk, &mut legs);
            legs
        })
        .collect();
    let mut truth_legs = Vec::new();
    let nearest_legs: Vec<usize> = clip
        .postures
        .iter()
        .map(|truth| {
            legs_in_body(truth, &mut fk, &mut truth_legs);
            let distance = |legs: &[DVec3]| -> f64 { legs.iter().zip(&truth_legs).map(|(a, b)| a.distance(*b)).sum() };
            let candidates = database_legs.iter().enumerate();
            candidates.min_by(|a, b| distance(a.1).total_cmp(&distance(b.1))).map_or(0, |(d, _)| d)
        })
        .collect();
    score("database legs (oracle)", &|f, fk| {
        let mut q = clip.postures[f].clone();
        for i in leg_joints.iter().flat_map(|&j| sk.dof_range(j)) {
            q.q[i] = database_postures[nearest_legs[f]].q[i];
        }
        placed(&sk, fk, &q, body, None)
    });
    score("solved, true root", &|f, fk| {
        forward_kinematics(&sk, &clip.postures[f], fk);
        let truth_root = (fk.joint_position(body), fk.world_from_joint[body].quat());
        placed(&sk, fk, &solved[f], body, Some(truth_root))
    });
    let solved_m = score("solved", &|f, fk| placed(&sk, fk, &solved[f], body, None));
    let mixed_m = score("solved root, model angles", &|f, fk| {
        forward_kinematics(&sk, &solved[f], fk);
        let solved_root = (fk.joint_position(body), fk.world_from_joint[body].quat());
        let q = decode(&smoothed[f], &solved[f]);
        placed(&sk, fk, &q, body, Some(solved_root))
    });

    // Leg angles: how far the solve is from the (smoothed) prediction, and each from the truth.
    let leg_dofs: Vec<(usize, usize, bool)> =
        targets.dofs.iter().copied().filter(|&(i, _, a)| a && is_leg(&sk.joint(sk.dof_joint(i)).name)).collect();
    let (mut sp, mut pt, mut st, mut count) = (0.0, 0.0, 0.0, 0usize);
    for f in 0..n {
        for &(i, slot, _) in &leg_dofs {
            let p = smoothed[f][slot + 1].atan2(smoothed[f][slot]);
            let (s, t) = (solved[f].q[i], clip.postures[f].q[i]);
            sp += wrap_angle(s - p).abs();
            pt += wrap_angle(p - t).abs();
            st += wrap_angle(s - t).abs();
            count += 1;
        }
    }
    let deg = |x: f64| (x / count.max(1) as f64).to_degrees();
    println!(
        "leg dof angles (mean abs deg over {} dofs): solved-predicted {:.2}, predicted-truth {:.2}, solved-truth {:.2}",
        leg_dofs.len(),
        deg(sp),
        deg(pt),
        deg(st)
    );
    {
        // The model's body root against the truth's: along the up axis and along the floor.
        let upv = up.vector();
        let (mut v, mut h, mut vb) = (0.0, 0.0, 0.0);
        for (f, (truth, y)) in clip.postures.iter().zip(&smoothed).enumerate() {
            forward_kinematics(&sk, truth, &mut fk);
            let (p, _) = root_of(y, f);
            let d = p - fk.joint_position(body);
            v += d.dot(upv).abs();
            vb += d.dot(upv);
            h += (d - upv * d.dot(upv)).length();
        }
        let cm = |x: f64| x / n as f64 * 100.0;
        println!("model root error: vertical {:.2} cm (mean signed {:+.2}), horizontal {:.2} cm", cm(v), cm(vb), cm(h));
    }
    if let Ok(name) = std::env::var("SERIES") {
        let j = sk.joint_index(&name).ok_or(anyhow::anyhow!("no joint {name}"))?;
        for f in (0..n).step_by(3) {
            let mut line = format!("{f:4}");
            for &(i, slot, _) in targets.dofs.iter().filter(|d| sk.dof_joint(d.0) == j) {
                let p = smoothed[f][slot + 1].atan2(smoothed[f][slot]);
                line += &format!(
                    "  t {:7.1} p {:7.1} s {:7.1}",
                    clip.postures[f].q[i].to_degrees(),
                    p.to_degrees(),
                    solved[f].q[i].to_degrees()
                );
            }
            println!("{line}");
        }
    }
    if std::env::var("DETAIL").is_ok() {
        for (a, b) in solved_m.per_joint.iter().zip(&mixed_m.per_joint) {
            if is_leg(&a.name) {
                println!(
                    "{:<28} solved {:6.2} cm, solved root + model angles {:6.2} cm",
                    a.name, a.position_cm, b.position_cm
                );
            }
        }
        // Per leg joint: mean abs angle difference of its dofs, and whether it is locked.
        for j in (0..sk.joint_count()).filter(|&j| !sk.joint(j).dofs.is_empty()) {
            let (mut sp, mut pt, mut st, mut c) = (0.0, 0.0, 0.0, 0usize);
            for &(i, slot, angle) in targets.dofs.iter().filter(|d| sk.dof_joint(d.0) == j) {
                if !angle {
                    continue;
                }
                for f in 0..n {
                    let p = smoothed[f][slot + 1].atan2(smoothed[f][slot]);
                    let (s, t) = (solved[f].q[i], clip.postures[f].q[i]);
                    sp += wrap_angle(s - p).abs();
                    pt += wrap_angle(p - t).abs();
                    st += wrap_angle(s - t).abs();
                    c += 1;
                }
            }
            let d = |x: f64| (x / c.max(1) as f64).to_degrees();
            println!(
                "{:<28} locked {:<5} solved-pred {:6.2} pred-truth {:6.2} solved-truth {:6.2}",
                sk.joint(j).name,
                sk.is_locked(j),
                d(sp),
                d(pt),
                d(st)
            );
        }
    }
    Ok(())
}
