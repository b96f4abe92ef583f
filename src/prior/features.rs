//! What the prior compares and what it predicts, both independent of where the performer stands and
//! which way they face.
//!
//! **The heading frame.** One sensed effector is the reference: the one nearest the root in the
//! skeleton's tree (the head for a VR headset and two controllers, the pelvis for a waist tracker, the
//! hip marker for the paper's right-side set). Its floor projection is the origin, and the floor
//! direction of one of its local axes (the one most horizontal in the neutral pose, so the same on
//! every frame) gives the heading: a rotation about the world up only. Features and predicted root
//! placement are expressed in this frame. The features' heights stay absolute (the floor is at zero
//! height, as motion capture systems calibrate it), because crouching and jumping live in them.
//!
//! **The body root is placed from the reference itself**, its height included
//! ([`FeatureLayout::root_anchor`]): the prediction is where the root is relative to the sensed
//! point, not how high it is. An absolute height comes from other performers' frames, which in a jump
//! higher than any of theirs asks for a body longer than the skeleton: on CMU 02_04 retargeted onto the
//! default humanoid (subject 02 left out of the prior), the root's goal stood up to 0.85 m below the
//! head, whose chain to the root is 0.65 m, and the solve stopped at a different place each frame
//! (docs/prior.md, "The body root placed from the reference sensor").
//!
//! **Features** of each sensed effector, in the heading frame: its position (the reference's height
//! only), its displacement over the last [`VELOCITY_LAG_S`] (so that the phase of a gait or a swing
//! tells apart poses that look alike), and for sensors that measure an orientation two columns of its
//! rotation matrix scaled by [`ORIENTATION_SCALE_M`] (one radian counts as 10 cm). Everything is in
//! metres, so one Euclidean distance weighs them together.
//!
//! **Targets**: every degree of freedom below the root as the cosine and sine of its angle (so that
//! averaging never jumps across ±180 degrees) or its length for translations; the root's position
//! (from the root anchor) and rotation in the heading frame; and whether each foot is planted.

use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::posture::Posture;
use crate::skeleton::{DofKind, Skeleton};
use glam::{DMat3, DQuat, DVec3};

/// Displacements are taken over this span, seconds.
pub const VELOCITY_LAG_S: f64 = 0.1;
/// Weight of a displacement feature (metres per metre of displacement).
pub const VELOCITY_WEIGHT: f64 = 1.0;
/// Metres per unit of a rotation-matrix column: one radian of orientation error counts like 10 cm.
pub const ORIENTATION_SCALE_M: f64 = 0.1;
/// A foot is planted while within this height of its lowest in the clip (metres)...
pub const PLANT_HEIGHT_M: f64 = 0.03;
/// ... and slower than this (m/s).
pub const PLANT_SPEED_M_S: f64 = 0.25;

/// A sensed point of the body: a joint, a point in its frame, and whether its orientation is known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Effector {
    pub joint: usize,
    pub offset_m: DVec3,
    pub orientation: bool,
}

/// Where a sensed effector is on one frame (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EffectorPose {
    pub position_m: DVec3,
    pub rotation: DQuat,
}

/// The features of one set of sensed effectors on one skeleton.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureLayout {
    pub effectors: Vec<Effector>,
    /// Index in `effectors` of the reference (see the module documentation).
    pub reference: usize,
    /// Whether the heading is the reference's sensed orientation's; else it is `heading_joint`'s in
    /// the posture (the last solved one, in a session).
    pub heading_from_sensor: bool,
    pub heading_joint: usize,
    /// The heading joint's local axis whose floor direction is the heading.
    heading_local: DVec3,
    up: DVec3,
    /// Floor axes (`floor_a`, `floor_b`, `up` is right-handed).
    floor_a: DVec3,
    floor_b: DVec3,
    /// The rotation taking x, y, z to `floor_a`, `floor_b`, `up`: coordinates in the heading frame are
    /// taken along these, so that a database recorded with Y up serves a session with Z up.
    basis: DQuat,
}

impl FeatureLayout {
    /// `None` without any effector.
    pub fn new(skeleton: &Skeleton, effectors: Vec<Effector>, up: DVec3) -> Option<Self> {
        let depth = |j: usize| skeleton.chain_to_root(j).len();
        let reference = (0..effectors.len()).min_by_key(|&k| (depth(effectors[k].joint), k))?;
        let mut fk = FkBuffer::new(skeleton);
        forward_kinematics(skeleton, &Posture::neutral(skeleton), &mut fk);
        // In the neutral pose (skeleton frame: its own up axis), the most horizontal local axis.
        let sk_up = skeleton.up.vector();
        // The heading comes from the reference's sensed orientation when it has one; otherwise from the
        // body root of the solved posture (a limb joint such as a hip marker's thigh turns with every
        // step and would swing the frame with it).
        let heading_from_sensor = effectors[reference].orientation;
        let heading_joint = if heading_from_sensor {
            effectors[reference].joint
        } else {
            skeleton.joint_index("humanoid_root").unwrap_or(skeleton.root())
        };
        let rot = fk.world_from_joint[heading_joint].quat();
        let heading_local = [DVec3::X, DVec3::Y, DVec3::Z]
            .into_iter()
            .min_by(|a, b| (rot * *a).dot(sk_up).abs().total_cmp(&(rot * *b).dot(sk_up).abs()))
            .unwrap_or(DVec3::X);
        let up = up.normalize_or(DVec3::Z);
        let floor_a = up.any_orthonormal_vector();
        let floor_b = up.cross(floor_a);
        let basis = DQuat::from_mat3(&DMat3::from_cols(floor_a, floor_b, up));
        Some(FeatureLayout {
            effectors,
            reference,
            heading_from_sensor,
            heading_joint,
            heading_local,
            up,
            floor_a,
            floor_b,
            basis,
        })
    }

    /// Number of features.
    pub fn dims(&self) -> usize {
        self.effectors.iter().map(|e| if e.orientation { 12 } else { 6 }).sum::<usize>() - 2
    }

    pub fn up(&self) -> DVec3 {
        self.up
    }

    /// The heading (a rotation about up taking `floor_a` to the heading joint's heading direction), or
    /// `None` when that axis points straight up or down.
    pub fn heading(&self, heading_joint_rotation: DQuat) -> Option<DQuat> {
        let a = heading_joint_rotation * self.heading_local;
        let h = a - self.up * a.dot(self.up);
        if h.length_squared() < 1e-6 {
            return None;
        }
        let angle = h.dot(self.floor_b).atan2(h.dot(self.floor_a));
        Some(DQuat::from_axis_angle(self.up, angle))
    }

    /// The floor projection of the reference effector.
    pub fn origin(&self, now: &[EffectorPose]) -> DVec3 {
        let p = now[self.reference].position_m;
        p - self.up * p.dot(self.up)
    }

    /// The point the body root's predicted position is relative to: the reference effector itself,
    /// so that the root's goal rises and falls with it (see the module documentation).
    pub fn root_anchor(&self, now: &[EffectorPose]) -> DVec3 {
        now[self.reference].position_m
    }

    /// Coordinates of a world vector in the heading frame (along `floor_a`, `floor_b`, `up` once the
    /// heading is undone).
    pub fn to_frame(&self, heading: DQuat, v: DVec3) -> DVec3 {
        self.basis.conjugate() * (heading.conjugate() * v)
    }

    /// The world vector of heading-frame coordinates `c` (inverse of [`Self::to_frame`]).
    pub fn from_frame(&self, heading: DQuat, c: DVec3) -> DVec3 {
        heading * (self.basis * c)
    }

    /// A world rotation in the heading frame, and back.
    pub fn rotation_to_frame(&self, heading: DQuat, r: DQuat) -> DQuat {
        let c = self.basis.conjugate() * heading.conjugate() * r;
        if c.w < 0.0 {
            -c
        } else {
            c
        }
    }

    pub fn rotation_from_frame(&self, heading: DQuat, c: DQuat) -> DQuat {
        heading * self.basis * c
    }

    /// Writes the features: `now` and `before` ([`VELOCITY_LAG_S`] earlier) in layout order.
    pub fn write(&self, now: &[EffectorPose], before: &[DVec3], heading: DQuat, out: &mut [f64]) {
        let o = self.origin(now);
        let mut k = 0;
        let mut put = |c: DVec3, out: &mut [f64], skip_floor: bool| {
            if !skip_floor {
                out[k] = c.x;
                out[k + 1] = c.y;
                k += 2;
            }
            out[k] = c.z;
            k += 1;
        };
        for (i, e) in self.effectors.iter().enumerate() {
            let p = now[i].position_m;
            put(self.to_frame(heading, p - o), out, i == self.reference);
            put(self.to_frame(heading, p - before[i]) * VELOCITY_WEIGHT, out, false);
            if e.orientation {
                let r = now[i].rotation;
                put(self.to_frame(heading, r * DVec3::X) * ORIENTATION_SCALE_M, out, false);
                put(self.to_frame(heading, r * DVec3::Y) * ORIENTATION_SCALE_M, out, false);
            }
        }
        debug_assert_eq!(k, self.dims());
    }

    /// Effector poses from a forward-kinematics buffer.
    pub fn poses(&self, fk: &FkBuffer, out: &mut Vec<EffectorPose>) {
        out.clear();
        out.extend(self.effectors.iter().map(|e| EffectorPose {
            position_m: fk.point_world(e.joint, e.offset_m),
            rotation: fk.world_from_joint[e.joint].quat(),
        }));
    }
}

/// How the predicted values are laid out (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct TargetLayout {
    /// The body root (`humanoid_root`, else the skeleton's root): its world placement is predicted in
    /// the heading frame; rigs that carry it under a floor-level root bone leave that bone free.
    pub body: usize,
    /// Every degree of freedom below the body root: (posture index, first slot, is an angle).
    pub dofs: Vec<(usize, usize, bool)>,
    /// First slot of the body root's position relative to the root anchor (3) then rotation (4, a
    /// quaternion x y z w), in the heading frame.
    pub root_slot: usize,
    /// Slots of the two feet's planted share (left, right), when the skeleton has ankles.
    pub contact_slot: usize,
    pub feet: [Option<usize>; 2],
    pub len: usize,
}

impl TargetLayout {
    pub fn new(skeleton: &Skeleton) -> Self {
        let body = skeleton.joint_index("humanoid_root").unwrap_or(skeleton.root());
        let mut dofs = Vec::new();
        let mut slot = 0;
        for j in 0..skeleton.joint_count() {
            if j == body || !skeleton.is_ancestor_or_self(body, j) {
                continue;
            }
            for i in skeleton.dof_range(j) {
                let angle = matches!(skeleton.dof(i).kind, DofKind::Rotation);
                dofs.push((i, slot, angle));
                slot += if angle { 2 } else { 1 };
            }
        }
        let root_slot = slot;
        let contact_slot = slot + 7;
        let feet = [skeleton.joint_index("l_ankle"), skeleton.joint_index("r_ankle")];
        TargetLayout { body, dofs, root_slot, contact_slot, feet, len: contact_slot + 2 }
    }

    /// Encodes one posture (whose forward kinematics is `fk`) in the heading frame of `layout`
    /// (`heading`), the body root's position relative to `root_anchor`
    /// ([`FeatureLayout::root_anchor`]); the planted slots are left to the caller.
    pub fn encode(
        &self,
        q: &[f64],
        fk: &FkBuffer,
        layout: &FeatureLayout,
        root_anchor: DVec3,
        heading: DQuat,
        out: &mut [f32],
    ) {
        for &(i, slot, angle) in &self.dofs {
            if angle {
                out[slot] = q[i].cos() as f32;
                out[slot + 1] = q[i].sin() as f32;
            } else {
                out[slot] = q[i] as f32;
            }
        }
        let p = layout.to_frame(heading, fk.joint_position(self.body) - root_anchor);
        let r = layout.rotation_to_frame(heading, fk.world_from_joint[self.body].quat());
        let s = self.root_slot;
        out[s..s + 7]
            .copy_from_slice(&[p.x as f32, p.y as f32, p.z as f32, r.x as f32, r.y as f32, r.z as f32, r.w as f32]);
    }
}

/// Planted feet on every frame of one clip (`[frame][foot]`): within [`PLANT_HEIGHT_M`] of the
/// foot's lowest in the clip and slower than [`PLANT_SPEED_M_S`]. `positions_m[frame][foot]` are
/// the ankles' world positions (NaN where the skeleton has no such foot: never planted).
pub fn planted(positions_m: &[[DVec3; 2]], up: DVec3, rate_hz: f64) -> Vec<[bool; 2]> {
    let n = positions_m.len();
    let mut out = vec![[false; 2]; n];
    for foot in 0..2 {
        let lowest = positions_m.iter().map(|p| p[foot].dot(up)).fold(f64::INFINITY, f64::min);
        if !lowest.is_finite() {
            continue;
        }
        for f in 0..n {
            let neighbour = if f > 0 { f - 1 } else { (f + 1).min(n - 1) };
            let speed = (positions_m[f][foot] - positions_m[neighbour][foot]).length() * rate_hz;
            out[f][foot] = positions_m[f][foot].dot(up) - lowest <= PLANT_HEIGHT_M && speed < PLANT_SPEED_M_S;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::limits::default_humanoid;

    fn layout() -> (Skeleton, FeatureLayout) {
        let sk = default_humanoid().expect("humanoid");
        let e = |name: &str, orientation| Effector {
            joint: sk.joint_index(name).expect("joint"),
            offset_m: DVec3::ZERO,
            orientation,
        };
        let effectors = vec![e("l_wrist", true), e("skullbase", true), e("r_wrist", false)];
        let up = sk.up.vector();
        let l = FeatureLayout::new(&sk, effectors, up).expect("layout");
        (sk, l)
    }

    #[test]
    fn the_reference_is_the_effector_nearest_the_root() {
        let (sk, l) = layout();
        assert_eq!(l.effectors[l.reference].joint, sk.joint_index("skullbase").expect("joint"));
        assert_eq!(l.dims(), 12 + 12 + 6 - 2);
    }

    #[test]
    fn features_do_not_change_when_the_performer_walks_or_turns() {
        let (sk, l) = layout();
        let mut fk = FkBuffer::new(&sk);
        let mut q = Posture::neutral(&sk);
        q.q[7] += 0.4;
        forward_kinematics(&sk, &q, &mut fk);
        let mut poses = Vec::new();
        l.poses(&fk, &mut poses);
        let before: Vec<DVec3> = poses.iter().map(|p| p.position_m - DVec3::new(0.05, 0.0, 0.0)).collect();
        let h = l.heading(poses[l.reference].rotation).expect("heading");
        let mut a = vec![0.0; l.dims()];
        l.write(&poses, &before, h, &mut a);
        // The same body moved 3 m along the floor and turned 130 degrees about the up axis.
        let turn = DQuat::from_axis_angle(l.up(), 130f64.to_radians());
        let shift = l.up().any_orthonormal_vector() * 3.0;
        let moved: Vec<EffectorPose> = poses
            .iter()
            .map(|p| EffectorPose { position_m: turn * p.position_m + shift, rotation: turn * p.rotation })
            .collect();
        let moved_before: Vec<DVec3> = before.iter().map(|p| turn * *p + shift).collect();
        let h2 = l.heading(moved[l.reference].rotation).expect("heading");
        let mut b = vec![0.0; l.dims()];
        l.write(&moved, &moved_before, h2, &mut b);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9, "{a:?} vs {b:?}");
        }
        // ... while raising the body by 10 cm changes the height features.
        let raised: Vec<EffectorPose> =
            poses.iter().map(|p| EffectorPose { position_m: p.position_m + l.up() * 0.1, ..*p }).collect();
        let mut c = vec![0.0; l.dims()];
        l.write(&raised, &before, h, &mut c);
        assert!(a.iter().zip(&c).any(|(x, y)| (x - y).abs() > 0.09));
    }

    #[test]
    fn a_foot_is_planted_only_low_and_still() {
        let up = DVec3::Z;
        let mut p = vec![[DVec3::ZERO, DVec3::ZERO]; 6];
        for (f, frame) in p.iter_mut().enumerate() {
            frame[1] = DVec3::new(f as f64 * 0.1, 0.0, 0.0); // right foot sliding at 10 m/s
        }
        p[3][0] = DVec3::new(0.0, 0.0, 0.2); // left foot lifted on frame 3
        let planted = planted(&p, up, 100.0);
        // Frame 3 is high, frame 4 comes down fast (speeds are backward differences).
        assert_eq!(planted.iter().map(|x| x[0]).collect::<Vec<_>>(), vec![true, true, true, false, false, true]);
        assert!(planted.iter().all(|x| !x[1]));
    }
}
