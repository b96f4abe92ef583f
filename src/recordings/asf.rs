//! Acclaim ASF (skeleton) and AMC (motion) files, as written by Vicon BodyBuilder and used by the CMU
//! motion capture database.
//!
//! # ASF, as primo reads it
//!
//! Keywords start with `:`; `#` starts a comment; commas and parentheses count as white space.
//! - `:units` gives `mass`, `length` and `angle` (`deg` or `rad`). The `length` value is a multiplier
//!   whose base unit the format does not name; primo follows the CMU/Vicon convention that one file
//!   unit is `1 / length` inches, i.e. `units_m = 0.0254 / length` metres (CMU files say `length 0.45`,
//!   so a unit is 0.05644 m). Pass `units_m` to override this for files of other origins. The angle
//!   unit applies to `axis`, `orientation`, `limits` and, unless the AMC file says otherwise, to the
//!   AMC values.
//! - `:root` gives `order` (the AMC layout of the root's values, for example `TX TY TZ RX RY RZ`),
//!   `axis` (the rotation order of `orientation`), `position` and `orientation` (a preset pose).
//! - `:bonedata` holds `begin ... end` blocks with `name`, `direction` (a unit vector in world axes,
//!   in the rest pose), `length`, `axis ax ay az ORDER` (the bone's local frame: angles about X, Y, Z
//!   in world axes, composed in the given order), `dof` (any of `rx ry rz tx ty tz l`) and `limits`,
//!   one `(min max)` pair per dof (`inf` allowed).
//! - `:hierarchy` holds `begin`, lines `parent child child ...`, `end`.
//!
//! **Rotation order.** Acclaim rotations (the `axis` angles, the root `order`, a bone's `dof` list) are
//! applied in the order written about fixed axes: `rx ry rz` is `M = Rz * Ry * Rx`, and `axis ... XYZ`
//! is `C = Rz(az) * Ry(ay) * Rx(ax)`. (The CMU BVH conversion of the same trial confirms it: its
//! `Zrotation Yrotation Xrotation` channels carry the AMC values `rz ry rx`.) primo's degrees of
//! freedom compose left to right about moving axes (see [`crate::skeleton`]), so **a joint's rotation
//! degrees of freedom are listed in reverse of the ASF `dof` line** (`rz ry rx` for `dof rx ry rz`),
//! which gives the same matrix. Translations are listed first (as the root's translations are in
//! world axes, whatever their place in `order`).
//!
//! # The skeleton built
//!
//! In the rest pose the bone `b` has its own frame `C_b` (world from bone, from `axis`) and runs from its
//! start along `direction * length`. Its motion is `M_b` in that frame, so its world rotation is
//! `W_b = W_parent * C_b * M_b * C_b^-1`. primo models this exactly with one joint per bone, at the
//! bone's start, named after the bone:
//! - `rest_rotation = C_parent^-1 * C_b` (for a bone hanging off the root, `C_root` is the root's
//!   `orientation` frame);
//! - `offset = C_parent^-1 * (direction_parent * length_parent)`: the bone starts where its parent ends
//!   (children of the root start at the root);
//! - degrees of freedom about the axes of the bone frame, as above, limits converted to radians
//!   (metres for translations; a pair with an infinite bound leaves the dof unbounded);
//! - the joint's frame after its degrees of freedom is then `W_b * C_b`, and FK gives the same points as
//!   the Acclaim formula.
//!
//! The root joint is `root`, at `position`, with `rest_rotation = C_root` and translations along the
//! world axes. Every leaf bone also gets a zero-degree-of-freedom end joint **`<bone>_end`** at its far
//! end (the same naming as BVH End Sites), so that toe, head and finger tips are points of the skeleton.
//! Masses follow the length rule of [`crate::recordings::bvh`] (75 kg shared by bone length, centre of
//! mass mid-bone), an approximation. The up axis is guessed from the rest pose as for BVH.
//!
//! Not modelled: the `l` (bone length) dof, whose AMC values are read and ignored by
//! [`read_asf_amc`] and [`AsfSkeleton::read_amc_str`]; bone translations `tx ty tz` are translations along
//! the bone frame's axes.
//!
//! # AMC
//!
//! An AMC file starts with keywords (`:FULLY-SPECIFIED`, `:DEGREES` or `:RADIANS`), then frames: a line
//! holding the frame number, then one line per bone, `name v1 v2 ...` in the order of the bone's
//! `dof` line (the root's by `order`). Frame numbers must increase. A bone absent from a frame keeps its
//! rest value (zero). Angles are degrees unless the file says `:RADIANS` (for [`AsfSkeleton`], unless
//! the ASF's `angle` is `rad` and the AMC says nothing); translations are in the ASF's length units.
//! The format has no frame rate: the CMU database records at 120 Hz, which [`read_asf_amc`] assumes
//! ([`AMC_DEFAULT_RATE_HZ`]); [`read_asf_amc_with`] takes another.
//!
//! [`read_amc`] takes a bare [`Skeleton`]: it then expects each joint's values as translations (in
//! the skeleton's order) followed by rotations in reverse skeleton order, which is the layout of every
//! ASF whose `order` and `dof` lines put translations first and have no `l`. For anything else, read
//! through [`parse_asf`], whose [`AsfSkeleton`] keeps the file's exact layout.
//!
//! ```
//! use primo::recordings::asf::{parse_asf, read_amc_str};
//! use std::path::Path;
//! let asf = ":units\n length 1\n angle deg\n:root\n order TX TY TZ RX RY RZ\n axis XYZ\n position 0 0 0\n \
//!            orientation 0 0 0\n:bonedata\n begin\n  name thigh\n  direction 0 -1 0\n  length 10\n  axis 0 0 0 XYZ\n  \
//!            dof rx rz\n  limits (-90 90) (-10 10)\n end\n:hierarchy\n begin\n  root thigh\n end\n";
//! let parsed = parse_asf(asf, Some(0.01), Path::new("leg.asf")).unwrap();
//! let skeleton = &parsed.skeleton;
//! assert_eq!(skeleton.joint_count(), 3); // root, thigh, thigh_end
//! // the thigh's dofs are listed rz, rx (reverse of the dof line)
//! assert_eq!(skeleton.joint(1).dofs[0].axis, glam::DVec3::Z);
//! let amc = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 100 0 0 0 0\nthigh 30 5\n";
//! let postures = parsed.read_amc_str(amc, Path::new("leg.amc")).unwrap();
//! assert!((postures[0].q[1] - 1.0).abs() < 1e-12); // TY 100 units of 1 cm
//! assert!((postures[0].q[7] - 30f64.to_radians()).abs() < 1e-12); // rx is the thigh's second dof
//! // the bare-skeleton reader uses the same layout here
//! assert_eq!(read_amc_str(amc, skeleton, 0.01, Path::new("leg.amc")).unwrap(), postures);
//! ```

use super::{Location, MotionClip, RecordingError};
use crate::posture::Posture;
use crate::rig::{assign_length_masses, guess_up_axis, DEFAULT_BODY_MASS_KG};
use crate::skeleton::{Dof, DofKind, JointSpec, Skeleton, UpAxis};
use glam::{DQuat, DVec3};
use std::collections::{HashMap, HashSet};
use std::path::Path;

/// The rate assumed for AMC files, which carry none (the CMU database's rate).
pub const AMC_DEFAULT_RATE_HZ: f64 = 120.0;

/// Where one AMC value goes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Slot {
    /// Posture index, and whether the value is a length (else an angle).
    Dof { index: usize, length: bool },
    /// Read and ignored (the `l` dof).
    Skip,
}

/// A skeleton read from an ASF file, with what is needed to read its AMC files exactly.
#[derive(Debug, Clone)]
pub struct AsfSkeleton {
    pub skeleton: Skeleton,
    /// Metres per file unit used for the skeleton (and for AMC translations).
    pub units_m: f64,
    /// Whether the ASF gives angles in degrees (the default for AMC values).
    pub angles_in_degrees: bool,
    /// Lower-cased bone name to its AMC value slots.
    layout: HashMap<String, Vec<Slot>>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum AsfDof {
    R(usize),
    T(usize),
    L,
}

/// A dof's `(min, max)` in file units; `None` is unbounded.
type Limit = Option<(f64, f64)>;

#[derive(Debug, Clone)]
struct Bone {
    name: String,
    line: usize,
    direction: DVec3,
    length: f64,
    axis: DVec3,
    axis_order: [usize; 3],
    dofs: Vec<AsfDof>,
    /// Limits per dof, in file units (degrees or radians, length units).
    limits: Vec<Limit>,
}

/// Reads an ASF file. `units_m` (metres per file unit) overrides the `:units length` rule.
pub fn read_asf(path: &Path, units_m: Option<f64>) -> Result<Skeleton, RecordingError> {
    Ok(parse_asf(&read_text(path)?, units_m, path)?.skeleton)
}

/// Parses ASF text; `path` only names the source in errors and gives the skeleton its name.
pub fn read_asf_str(text: &str, units_m: Option<f64>, path: &Path) -> Result<Skeleton, RecordingError> {
    Ok(parse_asf(text, units_m, path)?.skeleton)
}

/// Reads an AMC file for a skeleton read from ASF, whose translations are in `units_m` metres per
/// unit (see the module docs for the layout assumed).
pub fn read_amc(path: &Path, skeleton: &Skeleton, units_m: f64) -> Result<Vec<Posture>, RecordingError> {
    read_amc_str(&read_text(path)?, skeleton, units_m, path)
}

/// Parses AMC text for a bare skeleton (see [`read_amc`]).
pub fn read_amc_str(
    text: &str,
    skeleton: &Skeleton,
    units_m: f64,
    path: &Path,
) -> Result<Vec<Posture>, RecordingError> {
    if !(units_m.is_finite() && units_m > 0.0) {
        return Err(RecordingError::format(path, Location::Whole, format!("units_m must be positive, not {units_m}")));
    }
    let mut layout = HashMap::new();
    for (j, joint) in skeleton.joints().iter().enumerate() {
        if joint.dofs.is_empty() {
            continue;
        }
        let start = skeleton.dof_start(j);
        let mut slots = Vec::with_capacity(joint.dofs.len());
        for (k, d) in joint.dofs.iter().enumerate() {
            if d.kind == DofKind::Translation {
                slots.push(Slot::Dof { index: start + k, length: true });
            }
        }
        for (k, d) in joint.dofs.iter().enumerate().rev() {
            if d.kind == DofKind::Rotation {
                slots.push(Slot::Dof { index: start + k, length: false });
            }
        }
        layout.insert(joint.name.to_lowercase(), slots);
    }
    parse_amc(text, skeleton, &layout, units_m, true, path)
}

/// Reads an ASF and an AMC file as a clip at [`AMC_DEFAULT_RATE_HZ`], lengths by the ASF's units.
pub fn read_asf_amc(asf: &Path, amc: &Path) -> Result<MotionClip, RecordingError> {
    read_asf_amc_with(asf, amc, None, AMC_DEFAULT_RATE_HZ)
}

/// Reads an ASF and an AMC file as a clip, with explicit units (`None`: the ASF's) and rate.
pub fn read_asf_amc_with(
    asf: &Path,
    amc: &Path,
    units_m: Option<f64>,
    rate_hz: f64,
) -> Result<MotionClip, RecordingError> {
    let parsed = parse_asf(&read_text(asf)?, units_m, asf)?;
    let postures = parsed.read_amc_str(&read_text(amc)?, amc)?;
    Ok(MotionClip { skeleton: parsed.skeleton, postures, rate_hz })
}

fn read_text(path: &Path) -> Result<String, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, e))?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

impl AsfSkeleton {
    /// Reads an AMC file with this skeleton's exact value layout.
    pub fn read_amc(&self, path: &Path) -> Result<Vec<Posture>, RecordingError> {
        self.read_amc_str(&read_text(path)?, path)
    }

    /// Parses AMC text with this skeleton's exact value layout.
    pub fn read_amc_str(&self, text: &str, path: &Path) -> Result<Vec<Posture>, RecordingError> {
        parse_amc(text, &self.skeleton, &self.layout, self.units_m, self.angles_in_degrees, path)
    }
}

/// Splits a line into tokens: `#` starts a comment, commas and parentheses are white space.
fn tokens(line: &str) -> Vec<&str> {
    let line = match line.find('#') {
        Some(p) => &line[..p],
        None => line,
    };
    let words =
        || line.split(|c: char| c.is_whitespace() || c == ',' || c == '(' || c == ')').filter(|t| !t.is_empty());
    // Counted first so that a line of one-byte words costs one 16-byte slice per two bytes, not
    // three times that while a growing vector reallocates (issue 20: memory bounded by the file).
    let mut out = Vec::with_capacity(words().count());
    out.extend(words());
    out
}

/// The most bones an ASF may define, and the most children its hierarchy may list. A bone can be
/// written in twenty bytes (`begin`, `name b1`, `end`) but costs a few kilobytes once it is a
/// joint of the skeleton and a slot of every posture, so the bone count is the one thing a bound on
/// memory proportional to the file (issue 20) cannot pay for; this cap keeps the skeleton within
/// the fixed part of that bound. Real skeletons stay far below it (the CMU ASF has 30 bones).
const MAX_BONES: usize = 16_384;

fn parse_order(token: &str) -> Option<[usize; 3]> {
    let t = token.to_ascii_uppercase();
    let b = t.as_bytes();
    if b.len() != 3 {
        return None;
    }
    let mut out = [0; 3];
    let mut seen = [false; 3];
    for (k, c) in b.iter().enumerate() {
        let a = match c {
            b'X' => 0,
            b'Y' => 1,
            b'Z' => 2,
            _ => return None,
        };
        if seen[a] {
            return None;
        }
        seen[a] = true;
        out[k] = a;
    }
    Some(out)
}

fn axis_vec(axis: usize) -> DVec3 {
    match axis {
        0 => DVec3::X,
        1 => DVec3::Y,
        _ => DVec3::Z,
    }
}

/// `R = R(order[2]) * R(order[1]) * R(order[0])`: the first axis of the order is applied first.
fn fixed_axes_rotation(angles_rad: DVec3, order: [usize; 3]) -> DQuat {
    let mut q = DQuat::IDENTITY;
    for &a in &order {
        q = DQuat::from_axis_angle(axis_vec(a), angles_rad[a]) * q;
    }
    q.normalize()
}

fn parse_dof_token(t: &str) -> Option<AsfDof> {
    match t.to_ascii_lowercase().as_str() {
        "rx" => Some(AsfDof::R(0)),
        "ry" => Some(AsfDof::R(1)),
        "rz" => Some(AsfDof::R(2)),
        "tx" => Some(AsfDof::T(0)),
        "ty" => Some(AsfDof::T(1)),
        "tz" => Some(AsfDof::T(2)),
        "l" => Some(AsfDof::L),
        _ => None,
    }
}

fn looks_numeric(t: &str) -> bool {
    let l = t.to_ascii_lowercase();
    l.starts_with(|c: char| c.is_ascii_digit() || c == '-' || c == '+' || c == '.') || l.starts_with("inf")
}

#[derive(PartialEq, Clone, Copy)]
enum Section {
    None,
    Units,
    Documentation,
    Root,
    BoneData,
    Hierarchy,
    Other,
}

/// Parses ASF text into a skeleton and the layout of its AMC files.
pub fn parse_asf(text: &str, units_m: Option<f64>, path: &Path) -> Result<AsfSkeleton, RecordingError> {
    let err = |line: usize, msg: String| RecordingError::format(path, Location::Line(line), msg);
    let num = |t: &str, line: usize, what: &str| -> Result<f64, RecordingError> {
        t.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| err(line, format!("{what}: '{t}' is not a number")))
    };
    let mut section = Section::None;
    let mut length_mult = 1.0;
    let mut degrees = true;
    let mut root_order: Vec<AsfDof> = Vec::new();
    let mut root_axis = [0, 1, 2];
    let mut root_position = DVec3::ZERO;
    let mut root_orientation = DVec3::ZERO;
    let mut bones: Vec<Bone> = Vec::new();
    let mut current: Option<Bone> = None;
    let mut in_hierarchy_block = false;
    let mut hierarchy_children = 0usize;
    let mut children: HashMap<String, Vec<(String, usize)>> = HashMap::new();
    let mut name_line: HashMap<String, usize> = HashMap::new();
    let mut asf_name = String::new();
    // limits spanning lines: (pairs still expected)
    let mut limits_open = false;
    let mut last_line = 0;

    for (i, raw) in text.lines().enumerate() {
        let n = i + 1;
        last_line = n;
        let trimmed = raw.trim_start();
        if trimmed.starts_with(':') {
            if current.is_some() {
                return Err(err(n, "bone block without 'end'".into()));
            }
            limits_open = false;
            let toks = tokens(trimmed);
            let kw = toks.first().map(|t| t.to_ascii_lowercase()).unwrap_or_default();
            section = match kw.as_str() {
                ":units" => Section::Units,
                ":documentation" => Section::Documentation,
                ":root" => Section::Root,
                ":bonedata" => Section::BoneData,
                ":hierarchy" => Section::Hierarchy,
                ":name" => {
                    asf_name = toks[1..].join(" ");
                    Section::Other
                }
                _ => Section::Other,
            };
            continue;
        }
        if section == Section::Documentation || section == Section::Other {
            continue;
        }
        let toks = tokens(raw);
        let Some(first) = toks.first() else { continue };
        let key = first.to_ascii_lowercase();
        match section {
            Section::Units => match key.as_str() {
                "length" => {
                    let v = num(toks.get(1).copied().unwrap_or(""), n, "length")?;
                    if v <= 0.0 {
                        return Err(err(n, "length multiplier must be positive".into()));
                    }
                    length_mult = v;
                }
                "angle" => {
                    degrees = match toks.get(1).map(|t| t.to_ascii_lowercase()).as_deref() {
                        Some("deg") | Some("degree") | Some("degrees") => true,
                        Some("rad") | Some("radian") | Some("radians") => false,
                        other => return Err(err(n, format!("angle unit {other:?} (use deg or rad)"))),
                    }
                }
                _ => {}
            },
            Section::Root => match key.as_str() {
                "order" => {
                    root_order.clear();
                    for t in &toks[1..] {
                        match parse_dof_token(t) {
                            Some(d @ (AsfDof::R(_) | AsfDof::T(_))) if !root_order.contains(&d) => root_order.push(d),
                            _ => return Err(err(n, format!("root order: '{t}' (use TX TY TZ RX RY RZ, each once)"))),
                        }
                    }
                }
                "axis" => {
                    let t = toks.get(1).copied().unwrap_or("");
                    root_axis =
                        parse_order(t).ok_or_else(|| err(n, format!("root axis: '{t}' is not an axis order")))?;
                }
                "position" | "orientation" => {
                    if toks.len() < 4 {
                        return Err(err(n, format!("root {key} needs 3 numbers")));
                    }
                    let v = DVec3::new(num(toks[1], n, &key)?, num(toks[2], n, &key)?, num(toks[3], n, &key)?);
                    if key == "position" {
                        root_position = v;
                    } else {
                        root_orientation = v;
                    }
                }
                _ => {}
            },
            Section::BoneData => {
                if key == "begin" && current.is_none() {
                    if bones.len() >= MAX_BONES {
                        return Err(RecordingError::Unsupported {
                            path: path.to_path_buf(),
                            message: format!("line {n}: more than {MAX_BONES} bones"),
                        });
                    }
                    limits_open = false;
                    current = Some(Bone {
                        name: String::new(),
                        line: n,
                        direction: DVec3::ZERO,
                        length: 0.0,
                        axis: DVec3::ZERO,
                        axis_order: [0, 1, 2],
                        dofs: Vec::new(),
                        limits: Vec::new(),
                    });
                    continue;
                }
                let Some(bone) = current.as_mut() else {
                    return Err(err(n, format!("'{first}' outside a bone's begin/end block")));
                };
                if limits_open && looks_numeric(first) {
                    push_limits(bone, &toks, n, path)?;
                    limits_open = bone.limits.len() < bone.dofs.len();
                    continue;
                }
                limits_open = false;
                match key.as_str() {
                    "end" => {
                        let Some(done) = current.take() else { continue };
                        if done.name.is_empty() {
                            return Err(err(done.line, "bone without a name".into()));
                        }
                        if !done.limits.is_empty() && done.limits.len() != done.dofs.len() {
                            return Err(err(
                                n,
                                format!(
                                    "bone '{}': {} limits for {} dofs",
                                    done.name,
                                    done.limits.len(),
                                    done.dofs.len()
                                ),
                            ));
                        }
                        let lower = done.name.to_lowercase();
                        if lower == "root" || name_line.contains_key(&lower) {
                            return Err(err(done.line, format!("bone '{}' is defined twice", done.name)));
                        }
                        name_line.insert(lower, done.line);
                        bones.push(done);
                    }
                    "begin" => return Err(err(n, "'begin' inside a bone block".into())),
                    "name" => {
                        bone.name = toks.get(1).map(|s| s.to_string()).unwrap_or_default();
                    }
                    "direction" => {
                        if toks.len() < 4 {
                            return Err(err(n, "direction needs 3 numbers".into()));
                        }
                        bone.direction = DVec3::new(
                            num(toks[1], n, "direction")?,
                            num(toks[2], n, "direction")?,
                            num(toks[3], n, "direction")?,
                        );
                    }
                    "length" => {
                        let v = num(toks.get(1).copied().unwrap_or(""), n, "length")?;
                        if v < 0.0 {
                            return Err(err(n, "negative bone length".into()));
                        }
                        bone.length = v;
                    }
                    "axis" => {
                        if toks.len() < 5 {
                            return Err(err(n, "axis needs 3 angles and an order (e.g. XYZ)".into()));
                        }
                        bone.axis =
                            DVec3::new(num(toks[1], n, "axis")?, num(toks[2], n, "axis")?, num(toks[3], n, "axis")?);
                        bone.axis_order =
                            parse_order(toks[4]).ok_or_else(|| err(n, format!("axis order '{}'", toks[4])))?;
                    }
                    "dof" => {
                        bone.dofs.clear();
                        // `l` may repeat, so the count is bounded apart: seven is one of each.
                        if toks.len() - 1 > 7 {
                            return Err(err(
                                n,
                                format!("dof: {} channels (at most rx ry rz tx ty tz l)", toks.len() - 1),
                            ));
                        }
                        for t in &toks[1..] {
                            match parse_dof_token(t) {
                                Some(d) if d == AsfDof::L || !bone.dofs.contains(&d) => bone.dofs.push(d),
                                _ => return Err(err(n, format!("dof '{t}' (use rx ry rz tx ty tz l, each once)"))),
                            }
                        }
                    }
                    "limits" => {
                        bone.limits.clear();
                        push_limits(bone, &toks[1..], n, path)?;
                        limits_open = bone.limits.len() < bone.dofs.len();
                    }
                    _ => {} // id, bodymass, cofmass, ...
                }
            }
            Section::Hierarchy => match key.as_str() {
                "begin" => in_hierarchy_block = true,
                "end" => in_hierarchy_block = false,
                _ => {
                    if !in_hierarchy_block {
                        return Err(err(n, format!("'{first}' outside the hierarchy's begin/end")));
                    }
                    if hierarchy_children + toks.len() - 1 > MAX_BONES {
                        return Err(RecordingError::Unsupported {
                            path: path.to_path_buf(),
                            message: format!("line {n}: the hierarchy lists more than {MAX_BONES} children"),
                        });
                    }
                    hierarchy_children += toks.len() - 1;
                    let entry = children.entry(first.to_lowercase()).or_default();
                    for c in &toks[1..] {
                        entry.push((c.to_lowercase(), n));
                    }
                }
            },
            Section::None => return Err(err(n, format!("'{first}' before any ':' section"))),
            Section::Documentation | Section::Other => {}
        }
    }
    if current.is_some() {
        return Err(err(last_line.max(1), "the file ends inside a bone block".into()));
    }
    if bones.is_empty() && children.is_empty() && root_order.is_empty() {
        return Err(err(last_line.max(1), "no :root, :bonedata or :hierarchy: not an ASF file".into()));
    }

    let units_m = match units_m {
        Some(u) if u.is_finite() && u > 0.0 => u,
        Some(u) => {
            return Err(RecordingError::format(path, Location::Whole, format!("units_m must be positive, not {u}")))
        }
        None => 0.0254 / length_mult,
    };
    let angle = if degrees { std::f64::consts::PI / 180.0 } else { 1.0 };

    // --- tree: depth-first from the root ---
    let bone_index: HashMap<String, usize> =
        bones.iter().enumerate().map(|(k, b)| (b.name.to_lowercase(), k)).collect();
    let mut has_parent: HashSet<String> = HashSet::new();
    for (parent, kids) in &children {
        if parent != "root" && !bone_index.contains_key(parent) {
            let line = kids.first().map(|k| k.1).unwrap_or(1);
            return Err(err(line, format!("hierarchy names unknown bone '{parent}'")));
        }
        for (c, line) in kids {
            if !bone_index.contains_key(c) {
                return Err(err(*line, format!("hierarchy names unknown bone '{c}'")));
            }
            if !has_parent.insert(c.clone()) {
                return Err(err(*line, format!("bone '{c}' has two parents")));
            }
        }
    }

    // specs: root, then bones depth-first; node = None for root, Some(bone) for a bone; end joints
    // follow their leaf bone.
    struct Item {
        bone: Option<usize>,
        parent: Option<usize>, // index into specs
    }
    let root_c = fixed_axes_rotation(root_orientation * angle, root_axis);
    let frame_of = |bone: Option<usize>| -> DQuat {
        match bone {
            None => root_c,
            Some(b) => fixed_axes_rotation(bones[b].axis * angle, bones[b].axis_order),
        }
    };
    let bone_vec = |b: usize| -> DVec3 {
        let d = bones[b].direction;
        let d = if d.length() > 1e-12 { d.normalize() } else { DVec3::ZERO };
        d * bones[b].length * units_m
    };
    let mut specs: Vec<JointSpec> = Vec::new();
    let mut parents: Vec<Option<usize>> = Vec::new();
    let mut spec_bone: Vec<Option<usize>> = Vec::new();
    let mut layout: HashMap<String, Vec<Slot>> = HashMap::new();
    let mut taken: HashSet<String> = HashSet::new();
    let mut stack = vec![Item { bone: None, parent: None }];
    let mut visited = vec![false; bones.len()];
    let mut dof_base = 0usize;
    while let Some(item) = stack.pop() {
        let this = specs.len();
        let c_self = frame_of(item.bone);
        let (name, mut spec, asf_dofs, limits): (String, JointSpec, Vec<AsfDof>, Vec<Limit>) = match item.bone {
            None => {
                let mut s = JointSpec::root("root");
                s.offset_m = root_position * units_m;
                s.rest_rotation = root_c;
                ("root".into(), s, root_order.clone(), Vec::new())
            }
            Some(b) => {
                let parent_spec = item.parent.unwrap_or(0);
                let parent_bone = spec_bone[parent_spec];
                let c_parent = frame_of(parent_bone);
                let offset = match parent_bone {
                    None => DVec3::ZERO,
                    Some(pb) => c_parent.inverse() * bone_vec(pb),
                };
                let mut s = JointSpec::child(&bones[b].name, &specs[parent_spec].name, offset);
                s.rest_rotation = (c_parent.inverse() * c_self).normalize();
                (bones[b].name.clone(), s, bones[b].dofs.clone(), bones[b].limits.clone())
            }
        };
        taken.insert(name.to_lowercase());
        // dofs: translations in file order, then rotations reversed
        let mut dofs: Vec<Dof> = Vec::new();
        let mut slot_of_asf: Vec<Slot> = vec![Slot::Skip; asf_dofs.len()];
        let is_root = item.bone.is_none();
        for (k, d) in asf_dofs.iter().enumerate() {
            if let AsfDof::T(a) = d {
                let axis = if is_root { c_self.inverse() * axis_vec(*a) } else { axis_vec(*a) };
                let lim = limits.get(k).copied().flatten().map(|(lo, hi)| (lo * units_m, hi * units_m));
                slot_of_asf[k] = Slot::Dof { index: dof_base + dofs.len(), length: true };
                dofs.push(Dof::translation(axis, lim));
            }
        }
        for (k, d) in asf_dofs.iter().enumerate().rev() {
            if let AsfDof::R(a) = d {
                let lim = limits.get(k).copied().flatten().map(|(lo, hi)| (lo * angle, hi * angle));
                slot_of_asf[k] = Slot::Dof { index: dof_base + dofs.len(), length: false };
                dofs.push(Dof::rotation(axis_vec(*a), lim));
            }
        }
        dof_base += dofs.len();
        spec.dofs = dofs;
        layout.insert(name.to_lowercase(), slot_of_asf);
        specs.push(spec);
        parents.push(item.parent);
        spec_bone.push(item.bone);

        let kids: Vec<usize> = children
            .get(&name.to_lowercase())
            .map(|v| v.iter().filter_map(|(c, _)| bone_index.get(c).copied()).collect())
            .unwrap_or_default();
        if let Some(b) = item.bone {
            if kids.is_empty() {
                // end joint at the bone's far end (pushed now, so it comes right after the bone)
                let end_name = unique_end_name(&bones[b].name, &bone_index, &taken);
                taken.insert(end_name.to_lowercase());
                let offset = c_self.inverse() * bone_vec(b);
                specs.push(JointSpec::child(&end_name, &bones[b].name, offset));
                parents.push(Some(this));
                spec_bone.push(None);
            }
        }
        for &k in kids.iter().rev() {
            if visited[k] {
                return Err(err(bones[k].line, format!("bone '{}' appears twice in the hierarchy", bones[k].name)));
            }
            visited[k] = true;
            stack.push(Item { bone: Some(k), parent: Some(this) });
        }
    }
    if let Some(k) = visited.iter().position(|v| !v) {
        return Err(err(bones[k].line, format!("bone '{}' is not attached to the root in :hierarchy", bones[k].name)));
    }
    assign_length_masses(&mut specs, &parents, DEFAULT_BODY_MASS_KG);
    let name = path
        .file_stem()
        .and_then(|s| s.to_str())
        .map(str::to_string)
        .or_else(|| (!asf_name.is_empty()).then(|| asf_name.clone()))
        .unwrap_or_else(|| "asf".into());
    let mut skeleton = Skeleton::with_name(&name, UpAxis::Y, specs)
        .map_err(|e| RecordingError::format(path, Location::Whole, format!("invalid skeleton: {e}")))?;
    // dof indices above assume the given order was kept (it is: parents come first)
    let kept = spec_bone.iter().enumerate().all(|(k, b)| match b {
        Some(b) => skeleton.joint(k).name == bones[*b].name,
        None => true,
    });
    if !kept || skeleton.dof_count() != dof_base {
        return Err(RecordingError::format(path, Location::Whole, "internal error: joint order changed"));
    }
    skeleton.up = guess_up_axis(&skeleton, &Posture { q: vec![0.0; skeleton.dof_count()] });
    for d in 0..skeleton.dof_count() {
        if let Some(limits) = skeleton.dof(d).limits {
            let _ = skeleton.set_dof_limits(d, Some(limits), crate::skeleton::LimitSource::Asf);
        }
    }
    // Neutral pose by posing (the ASF has no frames), helper locks, humanoid limits where the file
    // gives none; this also sets `up` to the neutral pose's up axis.
    crate::rig::neutral::apply_import_policy(&mut skeleton, &[]);
    Ok(AsfSkeleton { skeleton, units_m, angles_in_degrees: degrees, layout })
}

fn unique_end_name(bone: &str, bone_index: &HashMap<String, usize>, taken: &HashSet<String>) -> String {
    let base = format!("{bone}_end");
    let mut name = base.clone();
    let mut k = 2;
    while bone_index.contains_key(&name.to_lowercase()) || taken.contains(&name.to_lowercase()) {
        name = format!("{base}{k}");
        k += 1;
    }
    name
}

/// Adds `(lo hi)` pairs from `toks` to the bone's limits; an infinite bound makes the dof unbounded.
fn push_limits(bone: &mut Bone, toks: &[&str], line: usize, path: &Path) -> Result<(), RecordingError> {
    let err = |msg: String| RecordingError::format(path, Location::Line(line), msg);
    if toks.len() % 2 != 0 {
        return Err(err("limits come in (min max) pairs".into()));
    }
    for pair in toks.chunks(2) {
        let parse = |t: &str| t.parse::<f64>().ok().filter(|v| !v.is_nan());
        let (Some(lo), Some(hi)) = (parse(pair[0]), parse(pair[1])) else {
            return Err(err(format!("limits ({} {}) are not numbers", pair[0], pair[1])));
        };
        if lo > hi {
            return Err(err(format!("limits ({lo} {hi}): min above max")));
        }
        if bone.limits.len() >= bone.dofs.len() {
            return Err(err(format!("bone '{}': more limits than dofs", bone.name)));
        }
        bone.limits.push(if lo.is_finite() && hi.is_finite() { Some((lo, hi)) } else { None });
    }
    Ok(())
}

/// The postures of an AMC file may take at most this many bytes per byte of the file, plus
/// [`AMC_SLACK_BYTES`]. A frame that lists its bones holds its values as text (two bytes or more for
/// the eight of an f64), so real files use about four; a file of bare frame numbers would use
/// hundreds (a whole posture for a line of three bytes) and is refused.
const AMC_BYTES_PER_FILE_BYTE: usize = 10;
/// See [`AMC_BYTES_PER_FILE_BYTE`].
const AMC_SLACK_BYTES: usize = 16 << 20;

fn parse_amc(
    text: &str,
    skeleton: &Skeleton,
    layout: &HashMap<String, Vec<Slot>>,
    units_m: f64,
    default_degrees: bool,
    path: &Path,
) -> Result<Vec<Posture>, RecordingError> {
    let err = |line: usize, msg: String| RecordingError::format(path, Location::Line(line), msg);
    let mut degrees = default_degrees;
    let n_dofs = skeleton.dof_count();
    let mut postures: Vec<Posture> = Vec::new();
    let mut current: Option<Posture> = None;
    let mut last_frame: Option<i64> = None;
    for (i, raw) in text.lines().enumerate() {
        let n = i + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if line.starts_with(':') {
            let kw = line.split_whitespace().next().unwrap_or("").to_ascii_uppercase();
            match kw.as_str() {
                ":DEGREES" => degrees = true,
                ":RADIANS" => degrees = false,
                _ => {}
            }
            continue;
        }
        let mut words = line.split_whitespace();
        let Some(first) = words.next() else { continue };
        let mut words = words.peekable();
        if words.peek().is_none() {
            if let Ok(frame) = first.parse::<i64>() {
                if last_frame.is_some_and(|l| frame <= l) {
                    return Err(err(n, format!("frame number {frame} does not follow {}", last_frame.unwrap_or(0))));
                }
                last_frame = Some(frame);
                if let Some(p) = current.take() {
                    postures.push(p);
                }
                // Bound the memory by the input: a frame that lists no bone costs a whole posture for
                // its number line alone (see AMC_BYTES_PER_FILE_BYTE). The vector of postures grows by
                // doubling, so its entries are counted three times.
                let frame_bytes = n_dofs * std::mem::size_of::<f64>() + 3 * std::mem::size_of::<Posture>();
                let budget = text.len().saturating_mul(AMC_BYTES_PER_FILE_BYTE).saturating_add(AMC_SLACK_BYTES);
                if (postures.len() + 1).saturating_mul(frame_bytes) > budget {
                    return Err(err(
                        n,
                        format!(
                            "{} frames of {n_dofs} dofs would take more than {} MB for a {}-byte file: frames list \
                             almost no bones; refusing",
                            postures.len() + 1,
                            budget / 1_000_000,
                            text.len()
                        ),
                    ));
                }
                current = Some(Posture { q: vec![0.0; n_dofs] });
                continue;
            }
        }
        let Some(posture) = current.as_mut() else {
            return Err(err(n, format!("'{first}' before the first frame number")));
        };
        // by name, else through the skeleton's aliases
        let slots = layout
            .get(&first.to_lowercase())
            .or_else(|| skeleton.joint_index(first).and_then(|j| layout.get(&skeleton.joint(j).name.to_lowercase())));
        let Some(slots) = slots else {
            return Err(err(n, format!("unknown bone '{first}' (not in the skeleton, or without dofs)")));
        };
        // At most one value more than expected is collected: a long line costs no memory.
        let rest: Vec<&str> = words.by_ref().take(slots.len() + 1).collect();
        if rest.len() != slots.len() {
            let count = rest.len() + words.count();
            return Err(err(n, format!("bone '{first}' has {count} values, expected {}", slots.len())));
        }
        for (word, slot) in rest.iter().zip(slots) {
            let v = word
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(n, format!("bone '{first}': '{word}' is not a number")))?;
            if let Slot::Dof { index, length } = *slot {
                let scale = if length {
                    units_m
                } else if degrees {
                    std::f64::consts::PI / 180.0
                } else {
                    1.0
                };
                if let Some(q) = posture.q.get_mut(index) {
                    *q = v * scale;
                }
            }
        }
    }
    if let Some(p) = current.take() {
        postures.push(p);
    }
    Ok(postures)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{forward_kinematics, FkBuffer};

    /// The Acclaim formula, computed directly: world rotation of each bone and the position of its start.
    #[test]
    fn fk_matches_acclaim_formula_for_oblique_frames() {
        let asf = ":units\n length 1\n angle deg\n:root\n order TX TY TZ RX RY RZ\n axis XYZ\n position 1 2 3\n \
                   orientation 0 0 0\n:bonedata\n begin\n name a\n direction 0 1 0\n length 2\n axis 10 -30 70 XYZ\n \
                   dof rx ry rz\n end\n begin\n name b\n direction 1 0 0\n length 3\n axis -90 20 45 ZXY\n dof rz rx\n \
                   end\n:hierarchy\n begin\n root a\n a b\n end\n";
        let parsed = parse_asf(asf, Some(1.0), Path::new("t.asf")).unwrap();
        let s = &parsed.skeleton;
        let amc = "1\nroot 0.5 0.1 -0.2 10 20 30\na 11 -22 33\nb 44 -55\n";
        let p = &parsed.read_amc_str(amc, Path::new("t.amc")).unwrap()[0];
        let mut fk = FkBuffer::new(s);
        forward_kinematics(s, p, &mut fk);
        let d = |x: f64| x.to_radians();
        let rx = |a: f64| DQuat::from_rotation_x(d(a));
        let ry = |a: f64| DQuat::from_rotation_y(d(a));
        let rz = |a: f64| DQuat::from_rotation_z(d(a));
        let c_a = rz(70.0) * ry(-30.0) * rx(10.0);
        let c_b = ry(20.0) * rx(-90.0) * rz(45.0); // order Z X Y: Z applied first
        let w_root = rz(30.0) * ry(20.0) * rx(10.0);
        let w_a = w_root * c_a * (rz(33.0) * ry(-22.0) * rx(11.0)) * c_a.inverse();
        let w_b = w_a * c_b * (rx(-55.0) * rz(44.0)) * c_b.inverse();
        let root_pos = DVec3::new(1.5, 2.1, 2.8);
        let b_start = root_pos + w_a * DVec3::new(0.0, 2.0, 0.0);
        let b_end = b_start + w_b * DVec3::new(3.0, 0.0, 0.0);
        let ia = s.joint_index("a").unwrap();
        let ib = s.joint_index("b").unwrap();
        let ie = s.joint_index("b_end").unwrap();
        assert!((fk.joint_position(0) - root_pos).length() < 1e-12);
        assert!((fk.joint_position(ia) - root_pos).length() < 1e-12);
        assert!((fk.joint_position(ib) - b_start).length() < 1e-12);
        assert!((fk.joint_position(ie) - b_end).length() < 1e-12);
        let expected = glam::DMat3::from_quat(w_b * c_b);
        assert!(fk.joint_rotation(ib).abs_diff_eq(expected, 1e-12));
    }

    #[test]
    fn errors_name_the_line() {
        let asf = ":bonedata\n begin\n name a\n direction 0 1 x\n end\n";
        let e = parse_asf(asf, None, Path::new("t.asf")).unwrap_err().to_string();
        assert!(e.contains("line 4"), "{e}");
        let asf =
            ":root\n order TX TY TZ\n:bonedata\n begin\n name a\n dof rx\n end\n:hierarchy\n begin\n root a\n end\n";
        let parsed = parse_asf(asf, None, Path::new("t.asf")).unwrap();
        let e = parsed.read_amc_str("1\nroot 0 0 0\na 1 2\n", Path::new("t.amc")).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("expected 1"), "{e}");
        let e = parsed.read_amc_str("1\nroot 0 0 0\nzz 1\n", Path::new("t.amc")).unwrap_err().to_string();
        assert!(e.contains("unknown bone 'zz'"), "{e}");
    }
}
