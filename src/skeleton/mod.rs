//! The skeleton: the immutable model of a body.
//!
//! A [`Skeleton`] is a tree of joints stored in topological order (a parent always comes before its
//! children). Each joint carries
//! - a fixed `offset_m` from its parent's frame origin, expressed in the parent's frame, in metres;
//! - a fixed `rest_rotation` from the parent's frame to the joint's frame before any degree of freedom
//!   acts (identity for BVH-style skeletons, the ASF `axis` rotation for ASF skeletons);
//! - an ordered list of degrees of freedom ([`Dof`]), each a rotation about, or (for a root) a
//!   translation along, a unit axis of the joint's local frame, with optional limits;
//! - the mass of the segment that the joint moves and that segment's centre of mass in the joint's
//!   frame, for the whole-body centre of mass;
//! - a name and aliases, looked up case-insensitively.
//!
//! The local transform of joint `j` is
//! `parent_from_joint = T(offset_m) * R(rest_rotation) * D_1(q_1) * D_2(q_2) * ...`,
//! i.e. the degrees of freedom compose in the order listed, which is the BVH convention: a joint with
//! channels `Zrotation Xrotation Yrotation` has `R = Rz * Rx * Ry`.
//!
//! The skeleton never holds per-frame values: those live in a [`crate::Posture`]. A joint with no
//! degree of freedom and no child is an effector point (a BVH `End Site`, a fingertip, a toe tip).
//!
//! ```
//! use primo::skeleton::{Skeleton, JointSpec, Dof};
//! use glam::DVec3;
//! let skeleton = Skeleton::new(vec![
//!     JointSpec::root("pelvis").with_dofs(Dof::free_root()),
//!     JointSpec::child("knee", "pelvis", DVec3::new(0.0, 0.0, -0.5)).with_dofs(vec![Dof::rot_x(Some((0.0, 2.5)))]),
//! ]).unwrap();
//! assert_eq!(skeleton.dof_count(), 7);
//! assert_eq!(skeleton.joint_index("KNEE"), Some(1));
//! ```

pub mod aliases;
pub mod automap;
pub mod file;

use glam::{DQuat, DVec3};
use std::collections::HashMap;
use thiserror::Error;

/// What a degree of freedom does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum DofKind {
    /// A rotation about `axis` (radians).
    Rotation,
    /// A translation along `axis` (metres); only meaningful on a root joint, but allowed anywhere.
    Translation,
}

/// Where the limits of a degree of freedom come from (`primo inspect` lists it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LimitSource {
    /// Given with the skeleton: a skeleton file, or code that built it.
    #[default]
    Given,
    /// The `limits` of an ASF file.
    Asf,
    /// The default humanoid's anatomical range, mapped onto this joint (see [`crate::rig::limits`]).
    Humanoid,
}

impl LimitSource {
    pub fn describe(self) -> &'static str {
        match self {
            LimitSource::Given => "file",
            LimitSource::Asf => "ASF",
            LimitSource::Humanoid => "mapped from humanoid",
        }
    }
}

/// One degree of freedom of a joint.
///
/// Besides its axis and limits, a degree of freedom carries its value in the skeleton's neutral
/// standing pose and whether it is locked there by default. Both live here, next to the limits,
/// rather than in side tables of [`Skeleton`], so that every way of deriving a skeleton from another
/// (scaling, calibration, file round trips) keeps them without knowing about them.
#[derive(Debug, Clone, PartialEq)]
pub struct Dof {
    pub kind: DofKind,
    /// Unit axis in the joint's local frame (after `rest_rotation`).
    pub axis: DVec3,
    /// Lower and upper bound: radians for rotations, metres for translations. `None` is unbounded.
    pub limits: Option<(f64, f64)>,
    /// Where `limits` come from (meaningless when `limits` is `None`).
    pub limit_source: LimitSource,
    /// Value in the neutral standing pose (radians or metres); see [`Skeleton::neutral`].
    pub neutral: f64,
    /// Frozen at `neutral` unless a recipe unlocks its joint (helper bones: twist, jaw, eyes, ...).
    pub locked: bool,
}

impl Dof {
    pub fn rotation(axis: DVec3, limits: Option<(f64, f64)>) -> Self {
        Dof {
            kind: DofKind::Rotation,
            axis: axis.normalize(),
            limits,
            limit_source: LimitSource::Given,
            neutral: 0.0,
            locked: false,
        }
    }
    pub fn translation(axis: DVec3, limits: Option<(f64, f64)>) -> Self {
        Dof { kind: DofKind::Translation, ..Self::rotation(axis, limits) }
    }
    pub fn rot_x(limits: Option<(f64, f64)>) -> Self {
        Self::rotation(DVec3::X, limits)
    }
    pub fn rot_y(limits: Option<(f64, f64)>) -> Self {
        Self::rotation(DVec3::Y, limits)
    }
    pub fn rot_z(limits: Option<(f64, f64)>) -> Self {
        Self::rotation(DVec3::Z, limits)
    }
    /// The six degrees of freedom of a free-floating root: translations X, Y, Z then rotations Z, X, Y.
    pub fn free_root() -> Vec<Dof> {
        vec![
            Self::translation(DVec3::X, None),
            Self::translation(DVec3::Y, None),
            Self::translation(DVec3::Z, None),
            Self::rot_z(None),
            Self::rot_x(None),
            Self::rot_y(None),
        ]
    }
}

/// One joint of a skeleton, as built (see the module docs for the meaning of each field).
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    pub aliases: Vec<String>,
    pub parent: Option<usize>,
    pub offset_m: DVec3,
    pub rest_rotation: DQuat,
    pub dofs: Vec<Dof>,
    pub mass_kg: f64,
    /// Centre of mass of the segment moved by this joint, in the joint's frame, metres.
    pub com_local_m: DVec3,
}

/// A joint description used to build a [`Skeleton`]: parents are named, not indexed, and may be given
/// in any order as long as every parent exists.
#[derive(Debug, Clone)]
pub struct JointSpec {
    pub name: String,
    pub parent: Option<String>,
    pub aliases: Vec<String>,
    pub offset_m: DVec3,
    pub rest_rotation: DQuat,
    pub dofs: Vec<Dof>,
    pub mass_kg: f64,
    pub com_local_m: DVec3,
}

impl JointSpec {
    pub fn root(name: &str) -> Self {
        JointSpec {
            name: name.to_string(),
            parent: None,
            aliases: Vec::new(),
            offset_m: DVec3::ZERO,
            rest_rotation: DQuat::IDENTITY,
            dofs: Vec::new(),
            mass_kg: 0.0,
            com_local_m: DVec3::ZERO,
        }
    }
    pub fn child(name: &str, parent: &str, offset_m: DVec3) -> Self {
        JointSpec { parent: Some(parent.to_string()), offset_m, ..Self::root(name) }
    }
    pub fn with_dofs(mut self, dofs: Vec<Dof>) -> Self {
        self.dofs = dofs;
        self
    }
    pub fn with_mass(mut self, mass_kg: f64, com_local_m: DVec3) -> Self {
        self.mass_kg = mass_kg;
        self.com_local_m = com_local_m;
        self
    }
    pub fn with_aliases(mut self, aliases: &[&str]) -> Self {
        self.aliases = aliases.iter().map(|a| a.to_string()).collect();
        self
    }
    pub fn with_rest_rotation(mut self, rest_rotation: DQuat) -> Self {
        self.rest_rotation = rest_rotation;
        self
    }
}

/// Errors found while building a skeleton.
#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum SkeletonError {
    #[error("skeleton has no joint")]
    Empty,
    #[error("joint '{0}' is defined twice (names and aliases are case-insensitive)")]
    DuplicateName(String),
    #[error("joint '{joint}' names parent '{parent}', which does not exist")]
    MissingParent { joint: String, parent: String },
    #[error("joints form a cycle or have several roots (joint '{0}')")]
    NotATree(String),
    #[error("joint '{joint}': {what}")]
    Invalid { joint: String, what: String },
}

/// Which world axis points up (against gravity). The support polygon and the floor are defined from it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum UpAxis {
    X,
    Y,
    #[default]
    Z,
}

impl UpAxis {
    pub fn vector(self) -> DVec3 {
        match self {
            UpAxis::X => DVec3::X,
            UpAxis::Y => DVec3::Y,
            UpAxis::Z => DVec3::Z,
        }
    }
}

/// How a skeleton's neutral pose was obtained (`primo inspect` says it).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum NeutralOrigin {
    /// Every value zero: the skeleton's zero pose is its standing pose (the default humanoid), or no
    /// one said otherwise.
    #[default]
    Zero,
    /// Given by a skeleton file.
    File,
    /// Derived on import from a calibration frame of the clip (0-based frame index and what it was:
    /// "T-pose" or "A-pose"), then re-posed (see [`crate::rig::neutral`]).
    CalibrationFrame { frame: usize, kind: &'static str },
    /// Derived on import by posing the skeleton's alias-mapped chains (see [`crate::rig::neutral`]).
    Posed,
}

/// The immutable body model. See the module documentation.
#[derive(Debug, Clone)]
pub struct Skeleton {
    pub name: String,
    /// The axis that points up in this skeleton's neutral pose (for skeletons whose zero pose is their
    /// standing pose, the same as in the zero pose).
    pub up: UpAxis,
    /// Where the neutral pose (the `neutral` of every degree of freedom) comes from.
    pub neutral_origin: NeutralOrigin,
    joints: Vec<Joint>,
    /// `dof_start[j]` is the index of joint j's first degree of freedom in a posture vector.
    dof_start: Vec<usize>,
    /// For every degree of freedom, the joint it belongs to.
    dof_joint: Vec<usize>,
    dof_count: usize,
    /// Lower-cased names and aliases to joint index.
    lookup: HashMap<String, usize>,
    children: Vec<Vec<usize>>,
    total_mass_kg: f64,
    /// See [`Skeleton::id`].
    id: u64,
}

/// The next [`Skeleton::id`].
static NEXT_SKELETON_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

impl Skeleton {
    /// Identifies this skeleton's kinematic data (joints, offsets, degrees of freedom, masses): every
    /// skeleton built gets a new one and a clone shares it, since none of that data changes after
    /// construction. Caches of forward kinematics key on it.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Builds a skeleton from joint descriptions; sorts them topologically (keeping the given order
    /// where it is already valid) and checks names, parents and axes.
    pub fn new(specs: Vec<JointSpec>) -> Result<Self, SkeletonError> {
        Self::with_name("skeleton", UpAxis::Z, specs)
    }

    pub fn with_name(name: &str, up: UpAxis, specs: Vec<JointSpec>) -> Result<Self, SkeletonError> {
        if specs.is_empty() {
            return Err(SkeletonError::Empty);
        }
        let mut by_name: HashMap<String, usize> = HashMap::new();
        for (i, s) in specs.iter().enumerate() {
            if by_name.insert(s.name.to_lowercase(), i).is_some() {
                return Err(SkeletonError::DuplicateName(s.name.clone()));
            }
        }
        // Topological order by depth-first insertion; stable for already ordered input.
        let mut order: Vec<usize> = Vec::with_capacity(specs.len());
        let mut placed = vec![false; specs.len()];
        let mut roots = 0;
        for s in &specs {
            if s.parent.is_none() {
                roots += 1;
            }
        }
        if roots != 1 {
            return Err(SkeletonError::NotATree(
                specs.iter().find(|s| s.parent.is_none()).map(|s| s.name.clone()).unwrap_or_default(),
            ));
        }
        let mut parent_of = vec![None; specs.len()];
        for (i, s) in specs.iter().enumerate() {
            if let Some(p) = &s.parent {
                let pi = *by_name
                    .get(&p.to_lowercase())
                    .ok_or_else(|| SkeletonError::MissingParent { joint: s.name.clone(), parent: p.clone() })?;
                parent_of[i] = Some(pi);
            }
        }
        // Repeatedly place joints whose parent is placed.
        let mut progress = true;
        while order.len() < specs.len() && progress {
            progress = false;
            for i in 0..specs.len() {
                if placed[i] {
                    continue;
                }
                let ready = match parent_of[i] {
                    None => true,
                    Some(p) => placed[p],
                };
                if ready {
                    placed[i] = true;
                    order.push(i);
                    progress = true;
                }
            }
        }
        if order.len() < specs.len() {
            let stuck = (0..specs.len()).find(|&i| !placed[i]).unwrap_or(0);
            return Err(SkeletonError::NotATree(specs[stuck].name.clone()));
        }
        let mut new_index = vec![0usize; specs.len()];
        for (new, &old) in order.iter().enumerate() {
            new_index[old] = new;
        }
        let mut joints = Vec::with_capacity(specs.len());
        for &old in &order {
            let s = &specs[old];
            for d in &s.dofs {
                if !d.axis.is_finite() || (d.axis.length() - 1.0).abs() > 1e-9 {
                    return Err(SkeletonError::Invalid {
                        joint: s.name.clone(),
                        what: "degree of freedom axis is not a unit vector".into(),
                    });
                }
                if let Some((lo, hi)) = d.limits {
                    if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                        return Err(SkeletonError::Invalid {
                            joint: s.name.clone(),
                            what: format!("limits ({lo}, {hi}) are not an interval"),
                        });
                    }
                }
            }
            if !s.offset_m.is_finite() || !s.com_local_m.is_finite() || !s.mass_kg.is_finite() || s.mass_kg < 0.0 {
                return Err(SkeletonError::Invalid {
                    joint: s.name.clone(),
                    what: "offset, mass or centre of mass is not finite (or mass < 0)".into(),
                });
            }
            if !s.rest_rotation.is_finite() || (s.rest_rotation.length() - 1.0).abs() > 1e-6 {
                return Err(SkeletonError::Invalid {
                    joint: s.name.clone(),
                    what: "rest rotation is not a unit quaternion".into(),
                });
            }
            joints.push(Joint {
                name: s.name.clone(),
                aliases: s.aliases.clone(),
                parent: parent_of[old].map(|p| new_index[p]),
                offset_m: s.offset_m,
                rest_rotation: s.rest_rotation.normalize(),
                dofs: s.dofs.clone(),
                mass_kg: s.mass_kg,
                com_local_m: s.com_local_m,
            });
        }
        let mut lookup = HashMap::new();
        for (i, j) in joints.iter().enumerate() {
            lookup.insert(j.name.to_lowercase(), i);
        }
        for (i, j) in joints.iter().enumerate() {
            for a in &j.aliases {
                let key = a.to_lowercase();
                match lookup.get(&key) {
                    Some(&other) if other != i => return Err(SkeletonError::DuplicateName(a.clone())),
                    _ => {
                        lookup.insert(key, i);
                    }
                }
            }
        }
        let mut dof_start = Vec::with_capacity(joints.len());
        let mut dof_joint = Vec::new();
        let mut n = 0;
        for (i, j) in joints.iter().enumerate() {
            dof_start.push(n);
            n += j.dofs.len();
            dof_joint.extend(std::iter::repeat_n(i, j.dofs.len()));
        }
        let mut children = vec![Vec::new(); joints.len()];
        for (i, j) in joints.iter().enumerate() {
            if let Some(p) = j.parent {
                children[p].push(i);
            }
        }
        let total_mass_kg = joints.iter().map(|j| j.mass_kg).sum();
        Ok(Skeleton {
            id: NEXT_SKELETON_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            name: name.to_string(),
            up,
            neutral_origin: NeutralOrigin::Zero,
            joints,
            dof_start,
            dof_joint,
            dof_count: n,
            lookup,
            children,
            total_mass_kg,
        })
    }

    /// Adds aliases after construction (for example from an alias table). An alias that already names
    /// another joint is an error; an alias whose target is missing is ignored and returned.
    pub fn add_aliases(&mut self, pairs: &[(String, String)]) -> Result<Vec<String>, SkeletonError> {
        let mut unknown = Vec::new();
        for (alias, target) in pairs {
            let Some(idx) = self.joint_index(target) else {
                unknown.push(target.clone());
                continue;
            };
            let key = alias.to_lowercase();
            match self.lookup.get(&key) {
                Some(&other) if other != idx => continue, // a real name or earlier alias wins
                Some(_) => {}
                None => {
                    self.lookup.insert(key, idx);
                    self.joints[idx].aliases.push(alias.clone());
                }
            }
        }
        Ok(unknown)
    }

    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }
    pub fn joint(&self, index: usize) -> &Joint {
        &self.joints[index]
    }
    pub fn joint_count(&self) -> usize {
        self.joints.len()
    }
    pub fn dof_count(&self) -> usize {
        self.dof_count
    }
    /// Index of the first degree of freedom of joint `index` in a posture vector.
    pub fn dof_start(&self, index: usize) -> usize {
        self.dof_start[index]
    }
    /// Range of posture indices of joint `index`.
    pub fn dof_range(&self, index: usize) -> std::ops::Range<usize> {
        let s = self.dof_start[index];
        s..s + self.joints[index].dofs.len()
    }
    /// The joint a degree of freedom belongs to.
    pub fn dof_joint(&self, dof: usize) -> usize {
        self.dof_joint[dof]
    }
    /// The degree of freedom with posture index `dof`.
    pub fn dof(&self, dof: usize) -> &Dof {
        let j = self.dof_joint[dof];
        &self.joints[j].dofs[dof - self.dof_start[j]]
    }
    /// The degree of freedom with posture index `dof`, for the import policy (which changes only
    /// neutral values, locks and limits, never what forward kinematics reads).
    pub(crate) fn dof_mut(&mut self, dof: usize) -> &mut Dof {
        let j = self.dof_joint[dof];
        &mut self.joints[j].dofs[dof - self.dof_start[j]]
    }
    pub fn children(&self, index: usize) -> &[usize] {
        &self.children[index]
    }
    pub fn total_mass_kg(&self) -> f64 {
        self.total_mass_kg
    }
    /// Case-insensitive lookup by name or alias.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.lookup.get(&name.to_lowercase()).copied()
    }
    /// True when `ancestor` is `joint` or one of its ancestors.
    pub fn is_ancestor_or_self(&self, ancestor: usize, joint: usize) -> bool {
        let mut j = Some(joint);
        while let Some(k) = j {
            if k == ancestor {
                return true;
            }
            if k < ancestor {
                return false; // topological order: ancestors have smaller indices
            }
            j = self.joints[k].parent;
        }
        false
    }
    /// The chain from `joint` up to the root, `joint` first.
    pub fn chain_to_root(&self, joint: usize) -> Vec<usize> {
        let mut out = Vec::new();
        let mut j = Some(joint);
        while let Some(k) = j {
            out.push(k);
            j = self.joints[k].parent;
        }
        out
    }
    /// Lower and upper limit of every degree of freedom (infinite where unbounded).
    pub fn limits(&self) -> (Vec<f64>, Vec<f64>) {
        let mut lo = Vec::with_capacity(self.dof_count);
        let mut hi = Vec::with_capacity(self.dof_count);
        for j in &self.joints {
            for d in &j.dofs {
                let (a, b) = d.limits.unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
                lo.push(a);
                hi.push(b);
            }
        }
        (lo, hi)
    }
    /// Index of the root joint (always 0).
    pub fn root(&self) -> usize {
        0
    }

    /// The neutral standing pose, one value per degree of freedom (radians or metres). It is the
    /// target of `posture("neutral")` and the value of locked joints; distinct from the zero pose,
    /// which on rigs exported from animation packages (joint frames along the bones) is no pose a
    /// body takes.
    pub fn neutral(&self) -> Vec<f64> {
        self.joints.iter().flat_map(|j| j.dofs.iter().map(|d| d.neutral)).collect()
    }

    /// Replaces the neutral pose (one value per degree of freedom).
    pub fn set_neutral(&mut self, q: &[f64], origin: NeutralOrigin) -> Result<(), SkeletonError> {
        if q.len() != self.dof_count {
            return Err(SkeletonError::Invalid {
                joint: self.name.clone(),
                what: format!("neutral pose has {} values for {} degrees of freedom", q.len(), self.dof_count),
            });
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(SkeletonError::Invalid {
                joint: self.joints[self.dof_joint[i]].name.clone(),
                what: "neutral value is not finite".into(),
            });
        }
        let mut k = 0;
        for j in &mut self.joints {
            for d in &mut j.dofs {
                d.neutral = q[k];
                k += 1;
            }
        }
        self.neutral_origin = origin;
        Ok(())
    }

    /// Locks or unlocks every degree of freedom of a joint by default (a session freezes locked
    /// joints at their neutral values; a recipe may override it).
    pub fn set_locked(&mut self, joint: usize, locked: bool) {
        for d in &mut self.joints[joint].dofs {
            d.locked = locked;
        }
    }

    /// True when the joint has degrees of freedom and they are locked by default.
    pub fn is_locked(&self, joint: usize) -> bool {
        let dofs = &self.joints[joint].dofs;
        !dofs.is_empty() && dofs.iter().all(|d| d.locked)
    }

    /// The joints locked by default, in skeleton order.
    pub fn locked_joints(&self) -> Vec<usize> {
        (0..self.joints.len()).filter(|&j| self.is_locked(j)).collect()
    }

    /// Sets the limits of one degree of freedom (posture index) and says where they come from.
    /// Limits that are not an interval are refused.
    pub fn set_dof_limits(
        &mut self,
        dof: usize,
        limits: Option<(f64, f64)>,
        source: LimitSource,
    ) -> Result<(), SkeletonError> {
        let j = self.dof_joint[dof];
        if let Some((lo, hi)) = limits {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(SkeletonError::Invalid {
                    joint: self.joints[j].name.clone(),
                    what: format!("limits ({lo}, {hi}) are not an interval"),
                });
            }
        }
        let d = &mut self.joints[j].dofs[dof - self.dof_start[j]];
        d.limits = limits;
        d.limit_source = source;
        Ok(())
    }
}
