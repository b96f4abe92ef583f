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

use super::{Dof, JointSpec, NeutralOrigin, Skeleton, SkeletonError, UpAxis};
use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What went wrong reading a skeleton file. The cause (the I/O error, RON's message, the skeleton's
/// own check) is kept as the [`source`](std::error::Error::source) and is not repeated in the
/// message: a caller that prints the chain (the command line does) says each part once, and one that
/// matches on the variant gets the file, line and joint as fields. `path` is `None` for text that came
/// from no file ([`parse_skeleton_ron`]); [`load_skeleton_ron`] fills it in.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SkeletonFileError {
    /// The file could not be read.
    #[error("{}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The text is not RON, or not the shape of a skeleton file (unknown field, wrong type).
    #[error("{}line {line}, column {column}", place(path))]
    Syntax {
        path: Option<PathBuf>,
        line: usize,
        column: usize,
        #[source]
        source: ron::error::Error,
    },
    /// A value the format cannot mean (a limit with one bound, a zero axis, an alias for no joint).
    #[error("{}{}{message}", place(path), joint.as_ref().map(|j| format!("joint '{j}': ")).unwrap_or_default())]
    Invalid { path: Option<PathBuf>, joint: Option<String>, message: String },
    /// The joints do not make a skeleton (duplicate names, a missing parent, a bad neutral pose).
    #[error("{}skeleton '{name}'", place(path))]
    Skeleton {
        path: Option<PathBuf>,
        name: String,
        #[source]
        source: SkeletonError,
    },
}

impl SkeletonFileError {
    /// The same error, saying it was read from `file`.
    fn in_file(mut self, file: &Path) -> Self {
        match &mut self {
            SkeletonFileError::Read { .. } => {}
            SkeletonFileError::Syntax { path, .. }
            | SkeletonFileError::Invalid { path, .. }
            | SkeletonFileError::Skeleton { path, .. } => *path = Some(file.to_path_buf()),
        }
        self
    }

    fn invalid(joint: &str, message: impl Into<String>) -> Self {
        SkeletonFileError::Invalid { path: None, joint: Some(joint.to_string()), message: message.into() }
    }
}

/// `"PATH: "`, or nothing for text that came from no file (the alias maps' errors use it too).
pub(super) fn place(path: &Option<PathBuf>) -> String {
    path.as_ref().map(|p| format!("{}: ", p.display())).unwrap_or_default()
}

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
    /// Builds the skeleton the file describes (limits from degrees to radians, the alias table and
    /// the neutral pose applied); the error names the joint.
    pub fn into_skeleton(self) -> Result<Skeleton, SkeletonFileError> {
        let mut table_aliases = self.aliases;
        let mut specs = Vec::with_capacity(self.joints.len());
        // (joint name, neutral values in file units, locked), applied once the skeleton is built.
        let mut extras: Vec<(String, Vec<f64>, bool)> = Vec::new();
        for j in self.joints {
            if !j.neutral.is_empty() && j.neutral.len() != j.dofs.len() {
                return Err(SkeletonFileError::invalid(
                    &j.name,
                    format!("neutral has {} values for {} degrees of freedom", j.neutral.len(), j.dofs.len()),
                ));
            }
            if j.locked && j.dofs.is_empty() {
                return Err(SkeletonFileError::invalid(&j.name, "locked, but it has no degree of freedom"));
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
                let axis = axis.ok_or_else(|| SkeletonFileError::invalid(&j.name, "R and T need an axis"))?;
                if axis.length() < 1e-12 || !axis.is_finite() {
                    return Err(SkeletonFileError::invalid(&j.name, "degree of freedom axis is zero or not finite"));
                }
                let scale = if rot { std::f64::consts::PI / 180.0 } else { 1.0 };
                let limits = match (lim.min, lim.max) {
                    (None, None) => None,
                    (a, b) => Some((a.unwrap_or(f64::NEG_INFINITY) * scale, b.unwrap_or(f64::INFINITY) * scale)),
                };
                let limits = limits.filter(|(a, b)| a.is_finite() || b.is_finite());
                let limits = match limits {
                    Some((a, b)) if !(a.is_finite() && b.is_finite()) => {
                        return Err(SkeletonFileError::invalid(&j.name, "give both min and max of a limit"));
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
            return Err(SkeletonFileError::Invalid {
                path: None,
                joint: None,
                message: format!("aliases: no joint '{missing}'"),
            });
        }
        let built = |source| SkeletonFileError::Skeleton { path: None, name: self.name.clone(), source };
        let mut skeleton = Skeleton::with_name(&self.name, self.up, specs).map_err(built)?;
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
            skeleton.set_neutral(&neutral, NeutralOrigin::File).map_err(built)?;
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

/// Parses a skeleton from RON text; a syntax error says the line and column.
pub fn parse_skeleton_ron(text: &str) -> Result<Skeleton, SkeletonFileError> {
    let options = ron::Options::default().with_default_extension(
        ron::extensions::Extensions::IMPLICIT_SOME | ron::extensions::Extensions::UNWRAP_VARIANT_NEWTYPES,
    );
    let file: SkeletonFile = options.from_str(text).map_err(|e| SkeletonFileError::Syntax {
        path: None,
        line: e.span.start.line,
        column: e.span.start.col,
        source: e.code,
    })?;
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
pub fn load_skeleton_ron(path: &Path) -> Result<Skeleton, SkeletonFileError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| SkeletonFileError::Read { path: path.to_path_buf(), source })?;
    parse_skeleton_ron(&text).map_err(|e| e.in_file(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    /// The error and its causes joined by ": ", as the command line prints them.
    fn chain(e: SkeletonFileError) -> String {
        format!("{:#}", anyhow::Error::new(e))
    }

    #[test]
    fn a_missing_file_keeps_the_io_error() {
        let path = std::env::temp_dir().join(format!("primo-no-such-skeleton-{}.ron", std::process::id()));
        let e = load_skeleton_ron(&path).expect_err("the file does not exist");
        assert!(matches!(&e, SkeletonFileError::Read { path: p, .. } if *p == path), "{e:?}");
        let io = e.source().and_then(|s| s.downcast_ref::<std::io::Error>()).expect("an io::Error cause");
        assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
        let text = chain(e);
        assert_eq!(text.matches(&*path.to_string_lossy()).count(), 1, "{text}");
        assert!(text.len() > path.to_string_lossy().len() + 2, "the cause is printed too: {text}");
    }

    #[test]
    fn a_syntax_error_gives_line_and_column_once() {
        let path = std::env::temp_dir().join(format!("primo-bad-skeleton-{}.ron", std::process::id()));
        std::fs::write(&path, "Skeleton(\n  joints: [\n    (name: \"p\", mass: \"heavy\"),\n  ],\n)\n").expect("write");
        let e = load_skeleton_ron(&path).expect_err("mass is not a number");
        let _ = std::fs::remove_file(&path);
        let SkeletonFileError::Syntax { path: Some(p), line, column, .. } = &e else { panic!("{e:?}") };
        assert_eq!((p, *line), (&path, 3), "{e:?}");
        let column = *column;
        assert!(column > 1, "{e:?}");
        assert!(e.source().is_some_and(|s| s.is::<ron::error::Error>()), "{e:?}");
        let text = chain(e);
        assert!(text.contains(&format!(": line 3, column {column}: ")), "{text}");
        assert!(!text.contains(&format!("3:{column}")), "RON's own position is not repeated: {text}");
    }

    #[test]
    fn a_bad_tree_keeps_the_skeleton_error() {
        let text = "Skeleton(name: \"twice\", joints: [(name: \"p\"), (name: \"P\", parent: \"p\")])";
        let e = parse_skeleton_ron(text).expect_err("a duplicate name");
        assert!(
            matches!(&e, SkeletonFileError::Skeleton { path: None, name, source: SkeletonError::DuplicateName(j) }
                if name == "twice" && j.eq_ignore_ascii_case("p")),
            "{e:?}"
        );
        assert!(chain(e).starts_with("skeleton 'twice': joint "));
    }
}
