//! The RON skeleton file format (`.ron`).
//!
//! A skeleton file is one `Skeleton(...)` value. Lengths are metres, masses kilograms, rotation limits
//! **degrees** (easier to read and to check against anatomy tables), translation limits metres.
//! Joints may come in any order; each names its parent. Example:
//!
//! ```
//! let text = r#"
//! Skeleton(
//!     name: "two-link",
//!     up: Z,
//!     joints: [
//!         (name: "pelvis", dofs: [Tx(), Ty(), Tz(), Rz(), Rx(), Ry()], mass: 10.0, com: (0.0, 0.0, 0.1)),
//!         (name: "l_knee", parent: "pelvis", offset: (0.1, 0.0, -0.45), aliases: ["LeftLeg"],
//!          dofs: [Rx(min: 0.0, max: 150.0)], mass: 3.5, com: (0.0, 0.0, -0.2)),
//!         (name: "l_ankle", parent: "l_knee", offset: (0.0, 0.0, -0.42)),
//!     ],
//! )
//! "#;
//! let skeleton = primo::skeleton::file::parse_skeleton_ron(text).unwrap();
//! assert_eq!(skeleton.dof_count(), 7);
//! let knee = skeleton.joint_index("leftleg").unwrap();
//! let (lo, hi) = skeleton.limits();
//! assert!((hi[skeleton.dof_start(knee)] - 150f64.to_radians()).abs() < 1e-12);
//! # let _ = lo;
//! ```
//!
//! Degrees of freedom: `Rx`, `Ry`, `Rz` (rotations about the joint's local axes), `Tx`, `Ty`, `Tz`
//! (translations), `R(axis: (x, y, z))` and `T(axis: (x, y, z))` for other axes; each takes optional
//! `min` and `max`. A joint may give `rest_rotation: (w, x, y, z)` (a unit quaternion, default
//! identity) for a local frame that is rotated with respect to its parent.
//!
//! Names: each joint may list `aliases`, and the file may end with an `aliases` table from joint name
//! to H-Anim name (or a list of names), `aliases: { "Bip01 Head": "skullbase" }`, the same map as an
//! `--aliases` file (see [`super::aliases`]); a table entry naming no joint is an error.
//!
//! Two optional joint fields describe the skeleton's neutral standing pose (see
//! [`crate::rig::neutral`]): `neutral: [...]`, the joint's values in that pose, one per degree of freedom
//! in the order of `dofs` (degrees for rotations, metres for translations; absent: zeros), and
//! `locked: true`, which freezes the joint there unless a recipe calls `unlock` (helper bones, see
//! [`crate::rig::helpers`]). A skeleton whose zero pose is its standing pose (the default humanoid) needs
//! neither. [`skeleton_to_ron`] (behind `primo calibrate --out`) writes both, so an imported rig's derived
//! neutral pose and locks survive a round trip through RON.

use super::{Dof, JointSpec, NeutralOrigin, Skeleton, UpAxis};
use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DofLimits {
    #[serde(default)]
    pub min: Option<f64>,
    #[serde(default)]
    pub max: Option<f64>,
    #[serde(default)]
    pub axis: Option<(f64, f64, f64)>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum DofFile {
    Rx(#[serde(default)] DofLimits),
    Ry(#[serde(default)] DofLimits),
    Rz(#[serde(default)] DofLimits),
    Tx(#[serde(default)] DofLimits),
    Ty(#[serde(default)] DofLimits),
    Tz(#[serde(default)] DofLimits),
    R(DofLimits),
    T(DofLimits),
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointFile {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parent: Option<String>,
    #[serde(default)]
    pub offset: (f64, f64, f64),
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rest_rotation: Option<(f64, f64, f64, f64)>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub aliases: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dofs: Vec<DofFile>,
    #[serde(default)]
    pub mass: f64,
    #[serde(default)]
    pub com: (f64, f64, f64),
    /// Values of the joint's degrees of freedom in the neutral standing pose (degrees for rotations,
    /// metres for translations), one per dof; absent: zeros.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub neutral: Vec<f64>,
    /// Frozen at its neutral values unless a recipe unlocks it.
    #[serde(default, skip_serializing_if = "is_false")]
    pub locked: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename = "Skeleton", deny_unknown_fields)]
pub struct SkeletonFile {
    #[serde(default = "default_name")]
    pub name: String,
    #[serde(default)]
    pub up: UpAxis,
    /// Free text: where the proportions, limits and masses come from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    pub joints: Vec<JointFile>,
    /// Joint name -> H-Anim name (or names), the same map as an `--aliases` file: a rig's names kept
    /// with the rig. Added to the joints' own `aliases` lists.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub aliases: std::collections::BTreeMap<String, super::aliases::OneOrMany>,
}

/// Radians per degree.
const DEG: f64 = std::f64::consts::PI / 180.0;

fn default_name() -> String {
    "skeleton".into()
}

fn v3(t: (f64, f64, f64)) -> DVec3 {
    DVec3::new(t.0, t.1, t.2)
}

impl SkeletonFile {
    pub fn into_skeleton(self) -> Result<Skeleton, String> {
        let mut table_aliases = self.aliases;
        let mut specs = Vec::with_capacity(self.joints.len());
        // (joint name, neutral values in file units, locked), applied once the skeleton is built.
        let mut extras: Vec<(String, Vec<f64>, bool)> = Vec::new();
        for j in self.joints {
            if !j.neutral.is_empty() && j.neutral.len() != j.dofs.len() {
                return Err(format!(
                    "joint '{}': neutral has {} values for {} degrees of freedom",
                    j.name,
                    j.neutral.len(),
                    j.dofs.len()
                ));
            }
            if j.locked && j.dofs.is_empty() {
                return Err(format!("joint '{}': locked, but it has no degree of freedom", j.name));
            }
            extras.push((j.name.clone(), j.neutral.clone(), j.locked));
            let mut dofs = Vec::with_capacity(j.dofs.len());
            for d in &j.dofs {
                let (rot, axis, lim) = match d {
                    DofFile::Rx(l) => (true, Some(DVec3::X), l),
                    DofFile::Ry(l) => (true, Some(DVec3::Y), l),
                    DofFile::Rz(l) => (true, Some(DVec3::Z), l),
                    DofFile::Tx(l) => (false, Some(DVec3::X), l),
                    DofFile::Ty(l) => (false, Some(DVec3::Y), l),
                    DofFile::Tz(l) => (false, Some(DVec3::Z), l),
                    DofFile::R(l) => (true, l.axis.map(v3), l),
                    DofFile::T(l) => (false, l.axis.map(v3), l),
                };
                let axis = axis.ok_or_else(|| format!("joint '{}': R and T need an axis", j.name))?;
                if axis.length() < 1e-12 || !axis.is_finite() {
                    return Err(format!("joint '{}': degree of freedom axis is zero or not finite", j.name));
                }
                let scale = if rot { std::f64::consts::PI / 180.0 } else { 1.0 };
                let limits = match (lim.min, lim.max) {
                    (None, None) => None,
                    (a, b) => Some((a.unwrap_or(f64::NEG_INFINITY) * scale, b.unwrap_or(f64::INFINITY) * scale)),
                };
                let limits = limits.filter(|(a, b)| a.is_finite() || b.is_finite());
                let limits = match limits {
                    Some((a, b)) if !(a.is_finite() && b.is_finite()) => {
                        return Err(format!("joint '{}': give both min and max of a limit", j.name));
                    }
                    other => other,
                };
                dofs.push(if rot { Dof::rotation(axis, limits) } else { Dof::translation(axis, limits) });
            }
            let rest = match j.rest_rotation {
                None => DQuat::IDENTITY,
                Some((w, x, y, z)) => DQuat::from_xyzw(x, y, z, w),
            };
            let mut aliases = j.aliases;
            if let Some(key) = table_aliases.keys().find(|k| k.eq_ignore_ascii_case(&j.name)).cloned() {
                aliases.extend(table_aliases.remove(&key).iter().flat_map(|a| a.names().to_vec()));
            }
            specs.push(JointSpec {
                name: j.name,
                parent: j.parent,
                aliases,
                offset_m: v3(j.offset),
                rest_rotation: rest,
                dofs,
                mass_kg: j.mass,
                com_local_m: v3(j.com),
            });
        }
        if let Some(missing) = table_aliases.keys().next() {
            return Err(format!("aliases: no joint '{missing}'"));
        }
        let mut skeleton = Skeleton::with_name(&self.name, self.up, specs).map_err(|e| e.to_string())?;
        let mut neutral = vec![0.0; skeleton.dof_count()];
        let mut given = false;
        for (name, values, locked) in extras {
            let Some(j) = skeleton.joint_index(&name) else { continue };
            for (k, v) in values.iter().enumerate() {
                let i = skeleton.dof_start(j) + k;
                let scale = if skeleton.dof(i).kind == super::DofKind::Rotation { DEG } else { 1.0 };
                neutral[i] = v * scale;
                given = true;
            }
            if locked {
                skeleton.set_locked(j, true);
            }
        }
        if given {
            skeleton.set_neutral(&neutral, NeutralOrigin::File).map_err(|e| e.to_string())?;
        }
        Ok(skeleton)
    }

    /// The file form of a skeleton (limits back in degrees), for `primo calibrate --out` and converters.
    pub fn from_skeleton(skeleton: &Skeleton) -> Self {
        let joints = skeleton
            .joints()
            .iter()
            .map(|j| JointFile {
                name: j.name.clone(),
                parent: j.parent.map(|p| skeleton.joint(p).name.clone()),
                offset: j.offset_m.into(),
                rest_rotation: if j.rest_rotation == DQuat::IDENTITY {
                    None
                } else {
                    let q = j.rest_rotation;
                    Some((q.w, q.x, q.y, q.z))
                },
                aliases: j.aliases.clone(),
                dofs: j
                    .dofs
                    .iter()
                    .map(|d| {
                        let rot = d.kind == super::DofKind::Rotation;
                        let scale = if rot { 180.0 / std::f64::consts::PI } else { 1.0 };
                        let mut l = DofLimits {
                            min: d.limits.map(|l| l.0 * scale),
                            max: d.limits.map(|l| l.1 * scale),
                            axis: None,
                        };
                        match (rot, d.axis) {
                            (true, a) if a == DVec3::X => DofFile::Rx(l),
                            (true, a) if a == DVec3::Y => DofFile::Ry(l),
                            (true, a) if a == DVec3::Z => DofFile::Rz(l),
                            (false, a) if a == DVec3::X => DofFile::Tx(l),
                            (false, a) if a == DVec3::Y => DofFile::Ty(l),
                            (false, a) if a == DVec3::Z => DofFile::Tz(l),
                            (true, a) => {
                                l.axis = Some(a.into());
                                DofFile::R(l)
                            }
                            (false, a) => {
                                l.axis = Some(a.into());
                                DofFile::T(l)
                            }
                        }
                    })
                    .collect(),
                mass: j.mass_kg,
                com: j.com_local_m.into(),
                neutral: if j.dofs.iter().all(|d| d.neutral == 0.0) {
                    Vec::new()
                } else {
                    j.dofs
                        .iter()
                        .map(|d| if d.kind == super::DofKind::Rotation { d.neutral / DEG } else { d.neutral })
                        .collect()
                },
                locked: !j.dofs.is_empty() && j.dofs.iter().all(|d| d.locked),
            })
            .collect();
        SkeletonFile { name: skeleton.name.clone(), up: skeleton.up, source: None, joints, aliases: Default::default() }
    }
}

/// Parses a skeleton from RON text; the error says the line and column.
pub fn parse_skeleton_ron(text: &str) -> Result<Skeleton, String> {
    let options = ron::Options::default().with_default_extension(
        ron::extensions::Extensions::IMPLICIT_SOME | ron::extensions::Extensions::UNWRAP_VARIANT_NEWTYPES,
    );
    let file: SkeletonFile = options.from_str(text).map_err(|e| format!("{e}"))?;
    file.into_skeleton()
}

/// Writes a skeleton as RON text.
pub fn skeleton_to_ron(skeleton: &Skeleton) -> String {
    let file = SkeletonFile::from_skeleton(skeleton);
    let cfg = ron::ser::PrettyConfig::new().depth_limit(3).struct_names(false);
    let options = ron::Options::default().with_default_extension(
        ron::extensions::Extensions::IMPLICIT_SOME | ron::extensions::Extensions::UNWRAP_VARIANT_NEWTYPES,
    );
    options.to_string_pretty(&file, cfg).unwrap_or_default()
}

/// Reads a `.ron` skeleton file; errors name the file.
pub fn load_skeleton_ron(path: &Path) -> Result<Skeleton, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    parse_skeleton_ron(&text).map_err(|e| format!("{}: {e}", path.display()))
}
