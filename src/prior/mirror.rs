//! Left-right mirroring of a skeleton's postures: every clip of a prior can also serve as its
//! mirror image, so a database that saw a right-handed punch or a walk with the left foot leading
//! also holds the other side (the augmentation that motion-matching and pose-estimation datasets use).
//!
//! A posture is mirrored by reflecting the whole body in its sagittal plane, `M` (a world matrix;
//! its normal is the body's lateral axis in the neutral pose). Each joint `j` has a twin `p` (its
//! other-side joint, or itself on the midline). The mirrored motion has the twin's world positions
//! reflected, `x*_j = M x_p`, and world rotations `R*_j = M R_p C_j`, where the constant
//! `C_j = W_p^T M W_j` (`W` the world rotations of the neutral pose) makes the mirror of the neutral
//! pose the neutral pose itself, whatever the bone frames are. Forward kinematics
//! (`R_j = R_parent rest_j E_j(q_j)`, with `E_j` the product of the joint's rotations) then needs
//!
//! ```text
//! E_j(q*_j) = rest_j^T C_parent^T rest_p E_p(q_p) C_j        (C_parent = M at the root)
//! ```
//!
//! Since `C^T Rot(a, theta) C = Rot(C^T a, -theta)` for a reflection-like `C`, a joint whose twin's
//! axes map onto its own (`C_j^T a_p = s a_j`, `s = +1 or -1`) and whose constant part
//! `rest_j^T C_parent^T rest_p C_j` is the identity mirrors dof by dof: `q* = -s q_p` (the default
//! humanoid, and BVH rigs whose zero pose is their standing pose). Any other joint's rotation is
//! fitted to the equation above by Gauss-Newton, warm from the clip's previous frame (rigs whose
//! bones carry their own frames, as exported from Blender or Character Creator). Translations
//! mirror by the same rule (`q* = s q_p`). A skeleton whose twins hang from joints that are not
//! twins, or whose offsets are far from mirror images, has no mirror, and [`Mirror::of`] names the
//! joint.
//!
//! ```
//! use primo::prior::mirror::Mirror;
//! let humanoid = primo::rig::limits::default_humanoid().unwrap();
//! let mirror = Mirror::of(&humanoid).unwrap();
//! let mut q = humanoid.neutral();
//! let knee = humanoid.dof_range(humanoid.joint_index("l_knee").unwrap()).start;
//! q[knee] = 1.0;
//! let mirrored = mirror.apply(&q, None);
//! let right_knee = humanoid.dof_range(humanoid.joint_index("r_knee").unwrap()).start;
//! assert!((mirrored[right_knee] - 1.0).abs() < 1e-12); // the right knee bends as the left did
//! assert_eq!(mirror.apply(&mirrored, None), q); // twice is the identity
//! ```

use crate::kinematics::{forward_kinematics, FkBuffer};
use crate::skeleton::{DofKind, Skeleton};
use crate::Posture;
use glam::{DMat3, DQuat, DVec3};

/// Largest entry of a joint's constant part minus the identity, and of `C_j^T a_p -+ a_j`, for the
/// dof-by-dof rule.
const EXACT: f64 = 1e-9;
/// Largest `|offset_j - C_parent^T offset_p|`, as a share of the offset's length plus this many
/// metres: loose, since bone lengths may differ a little between the sides without changing what the
/// dofs mean (it catches a wrong pairing).
const OFFSET_SHARE: f64 = 0.25;
const OFFSET_SLACK_M: f64 = 0.01;
/// Largest angle between the estimated lateral axis and a coordinate axis for the axis to be taken.
const SNAP_RAD: f64 = 0.0873;
/// Gauss-Newton of a fitted joint: iterations, and the rotation error (radians) that ends them.
const FIT_ITERATIONS: usize = 30;
const FIT_TOLERANCE_RAD: f64 = 1e-12;

/// How one joint's dofs are mirrored.
#[derive(Debug, Clone, PartialEq)]
enum JointRule {
    /// `q*[start + k] = sign[start + k] * q[twin_start + k]` for every rotation.
    DofByDof,
    /// The rotation fitted to `E_j(q*) = before * E_p(q_p) * after`.
    Fitted { before: DMat3, after: DMat3 },
}

#[derive(Debug, Clone, PartialEq)]
struct JointMirror {
    start: usize,
    twin_start: usize,
    rule: JointRule,
    /// (dof index within the joint, axis) of the joint's rotations, and of its twin's.
    rotations: Vec<(usize, DVec3)>,
    twin_rotations: Vec<(usize, DVec3)>,
    translation: TranslationRows,
}

/// A joint's translations: for each of its translation dofs (index within the joint), the twin's
/// translation dofs and weights that make it, `v*[index] = sum w_i v_twin[index_i]`.
type TranslationRows = Vec<(usize, Vec<(usize, f64)>)>;

/// The mirror image of a skeleton's postures (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct Mirror {
    joints: Vec<JointMirror>,
    /// Sign of each rotation dof under the dof-by-dof rule.
    sign: Vec<f64>,
    /// The pose the mirror is taken about (it mirrors onto itself); a clip's first frame starts
    /// the fitted joints' solves from it.
    reference: Vec<f64>,
    /// The unit normal of the mirror plane (the body's lateral axis in the neutral pose), world frame.
    pub lateral: DVec3,
    /// `C_j` of every joint (see the module documentation).
    corrections: Vec<DMat3>,
    twins: Vec<usize>,
}

impl Mirror {
    /// The mirror of `skeleton`, or why it has none.
    pub fn of(skeleton: &Skeleton) -> Result<Mirror, String> {
        // The pose the mirror is taken about: the neutral (standing) pose, unless the zero pose
        // mirrors every joint exactly, dof by dof, and the neutral pose does not: that is a rig
        // authored symmetric in its zero pose (an ASF skeleton, whose neutral pose comes from a
        // performer's frame and leans with them).
        let neutral = skeleton.neutral();
        let by_neutral = Self::about(skeleton, &neutral);
        if by_neutral.as_ref().is_ok_and(|m| m.fitted_joints() == 0) {
            return by_neutral;
        }
        match Self::about(skeleton, &vec![0.0; skeleton.dof_count()]) {
            Ok(zero) if zero.fitted_joints() == 0 => Ok(zero),
            _ => by_neutral,
        }
    }

    fn about(skeleton: &Skeleton, reference: &[f64]) -> Result<Mirror, String> {
        let pair = pairs(skeleton)?;
        let mut fk = FkBuffer::new(skeleton);
        forward_kinematics(skeleton, &Posture { q: reference.to_vec() }, &mut fk);

        // The lateral axis: the dominant direction between twins (sign-free, so no side is needed).
        let mut scatter = DMat3::ZERO;
        for (j, &p) in pair.iter().enumerate() {
            if p > j {
                let d = fk.joint_position(p) - fk.joint_position(j);
                scatter += outer(d, d);
            }
        }
        let lateral = dominant_direction(scatter).ok_or("no left and right joints apart from each other")?;
        // Skeletons are authored with the lateral axis along a coordinate axis; a performer's
        // asymmetry tilts the estimate by a degree or two, and a tilted plane would bend the
        // mirrored spine, so an estimate within SNAP_RAD of an axis is that axis.
        let lateral = [DVec3::X, DVec3::Y, DVec3::Z]
            .into_iter()
            .find(|a| lateral.dot(*a).abs() >= SNAP_RAD.cos())
            .unwrap_or(lateral);
        let reflection = DMat3::IDENTITY - 2.0 * outer(lateral, lateral);
        let corrections: Vec<DMat3> = (0..skeleton.joint_count())
            .map(|j| fk.joint_rotation(pair[j]).transpose() * reflection * fk.joint_rotation(j))
            .collect();

        let mut joints = Vec::with_capacity(skeleton.joint_count());
        let mut sign = vec![1.0; skeleton.dof_count()];
        for (j, &p) in pair.iter().enumerate() {
            let (joint, twin) = (skeleton.joint(j), skeleton.joint(p));
            let what = if p == j {
                format!("{} (on the midline)", joint.name)
            } else {
                format!("{} and {}", joint.name, twin.name)
            };
            let parent_correction = joint.parent.map_or(reflection, |par| corrections[par]);
            let rest = DMat3::from_quat(joint.rest_rotation);
            let twin_rest = DMat3::from_quat(twin.rest_rotation);
            // The root's offset places the whole body and only shifts the mirrored motion.
            if joint.parent.is_some() {
                let mirrored_offset = parent_correction.transpose() * twin.offset_m;
                let allowed = OFFSET_SHARE * joint.offset_m.length() + OFFSET_SLACK_M;
                if (joint.offset_m - mirrored_offset).length() > allowed {
                    return Err(format!("{what}: the offsets are not mirror images"));
                }
            }
            if joint.dofs.iter().map(|d| d.kind).ne(twin.dofs.iter().map(|d| d.kind)) {
                return Err(format!("{what}: their dofs are not of the same kinds in the same order"));
            }
            for (kind, name) in [(DofKind::Rotation, "rotations"), (DofKind::Translation, "translations")] {
                if joint.dofs.iter().filter(|d| d.kind == kind).count() > 3 {
                    return Err(format!("{what}: more than three {name} in one joint cannot be mirrored"));
                }
            }
            let (start, twin_start) = (skeleton.dof_start(j), skeleton.dof_start(p));
            let mut seen_rotation = false;
            let mut dof_by_dof = true;
            // (dof index, axis in the parent's frame, the twin's axis in its parent's frame).
            let mut translations: Vec<(usize, DVec3, DVec3)> = Vec::new();
            for (k, (dof, twin_dof)) in joint.dofs.iter().zip(&twin.dofs).enumerate() {
                match dof.kind {
                    DofKind::Translation => {
                        if seen_rotation {
                            return Err(format!("{what}: a translation after a rotation cannot be mirrored"));
                        }
                        translations.push((k, rest * dof.axis, twin_rest * twin_dof.axis));
                    }
                    DofKind::Rotation => {
                        seen_rotation = true;
                        let mapped = corrections[j].transpose() * twin_dof.axis;
                        let s = mapped.dot(dof.axis).signum();
                        dof_by_dof &= (mapped - s * dof.axis).abs().max_element() <= EXACT;
                        sign[start + k] = -s;
                    }
                }
            }
            // Translations: the mirrored joint's move in its parent's frame is `C_parent^T` of the
            // twin's, `sum_k v*_k b_k = C_parent^T sum_k v_k b'_k`, solved for `v*` by least
            // squares over the joint's translation axes (exact when they span the twin's image).
            let translation = translation_map(&translations, parent_correction)
                .ok_or_else(|| format!("{what}: the translations are not mirror images"))?;
            let before = rest.transpose() * parent_correction.transpose() * twin_rest;
            let constant = before * corrections[j];
            dof_by_dof &= (constant - DMat3::IDENTITY).abs().to_cols_array().iter().all(|v| *v <= EXACT);
            let rotations_of = |jt: &crate::skeleton::Joint| -> Vec<(usize, DVec3)> {
                jt.dofs
                    .iter()
                    .enumerate()
                    .filter(|(_, d)| d.kind == DofKind::Rotation)
                    .map(|(k, d)| (k, d.axis))
                    .collect()
            };
            joints.push(JointMirror {
                start,
                twin_start,
                rule: if dof_by_dof {
                    JointRule::DofByDof
                } else {
                    JointRule::Fitted { before, after: corrections[j] }
                },
                rotations: rotations_of(joint),
                twin_rotations: rotations_of(twin),
                translation,
            });
        }
        Ok(Mirror { joints, sign, reference: reference.to_vec(), lateral, corrections, twins: pair })
    }

    /// The joint on the other side of `joint` (itself on the midline).
    pub fn twin(&self, joint: usize) -> usize {
        self.twins[joint]
    }

    /// How many joints are mirrored by a fit rather than dof by dof.
    pub fn fitted_joints(&self) -> usize {
        self.joints.iter().filter(|j| matches!(j.rule, JointRule::Fitted { .. })).count()
    }

    /// The reflection `M` (world frame).
    pub fn reflection(&self) -> DMat3 {
        DMat3::IDENTITY - 2.0 * outer(self.lateral, self.lateral)
    }

    /// The constant `C_j` of joint `j`: the mirrored motion's world rotation of `j` is
    /// `M R_twin C_j`.
    pub fn correction(&self, joint: usize) -> DMat3 {
        self.corrections[joint]
    }

    /// The mirror image of posture values `q` (skeleton order). `previous`, the mirror image of the
    /// clip's previous frame, starts the fitted joints' solves (else the reference pose does), so that
    /// a clip's mirrored angles stay on one branch from frame to frame.
    ///
    /// # Panics
    /// When `q` (or `previous`) holds fewer values than the skeleton has dofs.
    pub fn apply(&self, q: &[f64], previous: Option<&[f64]>) -> Vec<f64> {
        let mut out = previous.map_or_else(|| self.reference.clone(), <[f64]>::to_vec);
        for joint in &self.joints {
            for (k, row) in &joint.translation {
                out[joint.start + k] = row.iter().map(|&(i, w)| w * q[joint.twin_start + i]).sum();
            }
            match &joint.rule {
                JointRule::DofByDof => {
                    for &(k, _) in &joint.rotations {
                        out[joint.start + k] = self.sign[joint.start + k] * q[joint.twin_start + k];
                    }
                }
                JointRule::Fitted { before, after } => {
                    let mut twin_rotation = DMat3::IDENTITY;
                    for &(k, axis) in &joint.twin_rotations {
                        twin_rotation *= DMat3::from_axis_angle(axis, q[joint.twin_start + k]);
                    }
                    let target = *before * twin_rotation * *after;
                    fit_rotation(&joint.rotations, target, joint.start, &mut out);
                }
            }
        }
        out
    }
}

/// The linear map of a joint's translation dofs from its twin's (see [`Mirror::of`]): for each
/// translation `(index, axis b_k, twin axis b'_k)`, the row of `v*_k` in terms of the twin's values.
/// `None` when the joint's axes cannot make the image of one of the twin's (at most three of each,
/// which `Mirror::of` checks).
fn translation_map(translations: &[(usize, DVec3, DVec3)], parent_correction: DMat3) -> Option<TranslationRows> {
    let d = translations.len();
    // Normal equations of B v* = C^T B' v: (B^T B) v* = B^T C^T B' v.
    let mut normal = [[0.0; 3]; 3];
    for a in 0..d {
        for b in 0..d {
            normal[a][b] = translations[a].1.dot(translations[b].1);
        }
        normal[a][a] += 1e-15;
    }
    let mut rows: TranslationRows = translations.iter().map(|t| (t.0, Vec::with_capacity(d))).collect();
    for &(twin_index, _, twin_axis) in translations {
        let image = parent_correction.transpose() * twin_axis;
        let mut right = [0.0; 3];
        for a in 0..d {
            right[a] = translations[a].1.dot(image);
        }
        let column = solve_small(&normal, &right, d)?;
        let made: DVec3 = (0..d).map(|a| translations[a].1 * column[a]).sum();
        if (made - image).length() > 1e-6 {
            return None;
        }
        for a in 0..d {
            // Axes that map onto each other give coefficients of 0 or 1 up to rounding: exact ones
            // keep a mirror of a mirror bit-identical.
            let c = if (column[a] - column[a].round()).abs() < EXACT { column[a].round() } else { column[a] };
            if c != 0.0 {
                rows[a].1.push((twin_index, c));
            }
        }
    }
    Some(rows)
}

/// Fits the rotation dofs `rotations` (index within the joint from `start`, local axis) of one
/// joint so that their product is `target`, from the values in `q` (Gauss-Newton on the rotation
/// error in the joint's frame, damped against gimbal lock). Joints of fewer than three rotations
/// get the nearest rotation they can make.
fn fit_rotation(rotations: &[(usize, DVec3)], target: DMat3, start: usize, q: &mut [f64]) {
    // At most three rotations (`Mirror::of` refuses more): fixed arrays, as this runs for every
    // fitted joint of every database frame.
    let d = rotations.len().min(3);
    if d == 0 {
        return;
    }
    for _ in 0..FIT_ITERATIONS {
        let mut factors = [DMat3::IDENTITY; 3];
        for (f, &(k, axis)) in factors.iter_mut().zip(&rotations[..d]) {
            *f = DMat3::from_axis_angle(axis, q[start + k]);
        }
        // Suffix products: after[k] = Rot_(k+1) ... Rot_(d-1).
        let mut after = [DMat3::IDENTITY; 3];
        for k in (0..d - 1).rev() {
            after[k] = factors[k + 1] * after[k + 1];
        }
        let current = factors[0] * after[0];
        let error = rotation_vector(current.transpose() * target);
        // A NaN error (non-finite input) ends the fit too.
        if error.length().is_nan() || error.length() <= FIT_TOLERANCE_RAD {
            return;
        }
        // Body-frame Jacobian column of dof k: its axis carried through the rotations after it.
        let mut columns = [DVec3::ZERO; 3];
        for k in 0..d {
            columns[k] = after[k].transpose() * rotations[k].1;
        }
        let mut normal = [[0.0; 3]; 3];
        let mut right = [0.0; 3];
        for a in 0..d {
            for b in 0..d {
                normal[a][b] = columns[a].dot(columns[b]);
            }
            normal[a][a] += 1e-12;
            right[a] = columns[a].dot(error);
        }
        let Some(step) = solve_small(&normal, &right, d) else { return };
        for (k, &(index, _)) in rotations[..d].iter().enumerate() {
            q[start + index] += step[k];
        }
    }
}

/// The rotation vector (axis times angle, radians in [0, pi]) of a rotation matrix, accurate for
/// small angles too (`atan2` of the quaternion's parts, where `acos` of its scalar part loses half
/// the digits).
fn rotation_vector(m: DMat3) -> DVec3 {
    let q = DQuat::from_mat3(&m).normalize();
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let sin_half = v.length();
    if sin_half < 1e-300 {
        return 2.0 * v;
    }
    v * (2.0 * sin_half.atan2(q.w) / sin_half)
}

/// Solves a symmetric positive definite system of up to 3 unknowns (the unused rows and columns are
/// the identity's).
fn solve_small(a: &[[f64; 3]; 3], b: &[f64; 3], n: usize) -> Option<[f64; 3]> {
    let entry = |r: usize, c: usize| {
        if r < n && c < n {
            a[r][c]
        } else if r == c {
            1.0
        } else {
            0.0
        }
    };
    let m = DMat3::from_cols_array_2d(&[0, 1, 2].map(|c| [0, 1, 2].map(|r| entry(r, c))));
    let det = m.determinant();
    if det.is_nan() || det.abs() <= 1e-300 {
        return None;
    }
    let rhs = DVec3::from_array([0, 1, 2].map(|r| if r < n { b[r] } else { 0.0 }));
    Some((m.inverse() * rhs).to_array())
}

fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// `pair[j]`: the twin of joint `j` on the other side, or `j` for a joint with no side. A twin is
/// found by swapping a side word in the joint's name or in one of its aliases ("l"/"r" as a word,
/// "Left"/"Right" and their cases), or a leading side letter where the swapped name exists, so
/// `l_hip`, `CC_Base_L_Thigh`, `LeftUpLeg`, `thigh.L` and CMU's `lfemur` and `lhipjoint` all pair.
fn pairs(skeleton: &Skeleton) -> Result<Vec<usize>, String> {
    let mut pair: Vec<usize> = (0..skeleton.joint_count()).collect();
    for (j, joint) in skeleton.joints().iter().enumerate() {
        // Side words first; then a side letter fused to the name (CMU's `lfemur`, `rhipjoint`),
        // taken only when the other side's name exists.
        let twin = std::iter::once(&joint.name)
            .chain(&joint.aliases)
            .filter_map(|name| swap_side(name))
            .chain(swap_first_letter(&joint.name))
            .filter_map(|name| skeleton.joint_index(&name))
            .find(|&t| t != j);
        if let Some(t) = twin {
            pair[j] = t;
        }
    }
    for (j, &t) in pair.iter().enumerate() {
        if pair[t] != j {
            return Err(format!(
                "{} pairs with {}, which pairs with {}",
                skeleton.joint(j).name,
                skeleton.joint(t).name,
                skeleton.joint(pair[t]).name
            ));
        }
        let parent = skeleton.joint(j).parent;
        let twin_parent = skeleton.joint(t).parent;
        if parent.map(|p| pair[p]) != twin_parent {
            return Err(format!(
                "{} and {} hang from joints that are not twins",
                skeleton.joint(j).name,
                skeleton.joint(t).name
            ));
        }
    }
    if pair.iter().enumerate().all(|(j, &t)| t == j) {
        return Err("no joint has a left or right twin".into());
    }
    Ok(pair)
}

/// `name` with every side word swapped, or `None` when it has none. Words are runs of letters,
/// split at non-letters and at case changes.
fn swap_side(name: &str) -> Option<String> {
    let chars: Vec<char> = name.chars().collect();
    let mut out = String::with_capacity(name.len() + 1);
    let mut swapped = false;
    let mut i = 0;
    while i < chars.len() {
        if !chars[i].is_alphabetic() {
            out.push(chars[i]);
            i += 1;
            continue;
        }
        // A word ends where a lower-case letter meets an upper-case one ("LeftArm"), or before the
        // last capital of a run of capitals that a lower-case letter follows ("LArm").
        let start = i;
        i += 1;
        while i < chars.len() && chars[i].is_alphabetic() {
            let lower_to_upper = chars[i - 1].is_lowercase() && chars[i].is_uppercase();
            let capital_starts_word = chars[i - 1].is_uppercase()
                && chars[i].is_uppercase()
                && chars.get(i + 1).is_some_and(|c| c.is_lowercase());
            if lower_to_upper || capital_starts_word {
                break;
            }
            i += 1;
        }
        let end = i;
        let word: String = chars[start..end].iter().collect();
        let twin = match word.as_str() {
            "l" => Some("r"),
            "r" => Some("l"),
            "L" => Some("R"),
            "R" => Some("L"),
            "left" => Some("right"),
            "right" => Some("left"),
            "Left" => Some("Right"),
            "Right" => Some("Left"),
            "LEFT" => Some("RIGHT"),
            "RIGHT" => Some("LEFT"),
            _ => None,
        };
        match twin {
            Some(t) => {
                out.push_str(t);
                swapped = true;
            }
            None => out.push_str(&word),
        }
    }
    swapped.then_some(out)
}

/// `name` with a leading side letter swapped (`lfemur` to `rfemur`), when it starts with one.
fn swap_first_letter(name: &str) -> Option<String> {
    let mut chars = name.chars();
    let twin = match chars.next()? {
        'l' => 'r',
        'r' => 'l',
        'L' => 'R',
        'R' => 'L',
        _ => return None,
    };
    Some(std::iter::once(twin).chain(chars).collect())
}

/// The unit eigenvector of the largest eigenvalue of a symmetric positive semi-definite matrix, or
/// `None` for a zero (or non-finite) one.
fn dominant_direction(scatter: DMat3) -> Option<DVec3> {
    let m = nalgebra::Matrix3::from_column_slice(&scatter.to_cols_array());
    if !m.iter().all(|v| v.is_finite()) || m.amax() <= 0.0 {
        return None;
    }
    let eigen = m.symmetric_eigen();
    let largest = eigen.eigenvalues.imax();
    let v = eigen.eigenvectors.column(largest);
    Some(DVec3::new(v[0], v[1], v[2]).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::{Dof, JointSpec};

    #[test]
    fn side_words_swap_in_every_naming_style() {
        for (name, twin) in [
            ("l_hip", "r_hip"),
            ("CC_Base_L_Thigh", "CC_Base_R_Thigh"),
            ("LeftUpLeg", "RightUpLeg"),
            ("mixamorig:RightHand", "mixamorig:LeftHand"),
            ("thigh.L", "thigh.R"),
            ("Bip01 L Thigh", "Bip01 R Thigh"),
            ("LArm", "RArm"),
        ] {
            assert_eq!(swap_side(name).as_deref(), Some(twin), "{name}");
        }
        for name in ["RL_BoneRoot", "Hips", "Spine01", "lowerback", "skullbase"] {
            assert_eq!(swap_side(name), None, "{name}");
        }
        // CMU's fused side letters pair only where the other side's joint exists.
        let cmu = Skeleton::new(vec![
            JointSpec::root("root").with_dofs(Dof::free_root()),
            JointSpec::child("lowerback", "root", DVec3::new(0.0, 0.0, 0.1)),
            JointSpec::child("lfemur", "root", DVec3::new(0.1, 0.0, -0.1)),
            JointSpec::child("rfemur", "root", DVec3::new(-0.1, 0.0, -0.1)),
        ])
        .expect("skeleton");
        let pair = pairs(&cmu).expect("pairs");
        let index = |n: &str| cmu.joint_index(n).expect(n);
        assert_eq!(pair[index("lfemur")], index("rfemur"));
        assert_eq!(pair[index("lowerback")], index("lowerback"), "no 'rowerback' to pair with");
    }

    /// The defining property: forward kinematics of the mirrored posture is the reflection of the
    /// original's, joint for twin: positions (relative to the root) `M x_p`, rotations `M R_p C_j`.
    fn assert_mirrors(s: &Skeleton, q: &[f64]) {
        let mirror = Mirror::of(s).expect("symmetric skeleton");
        let pair: Vec<usize> = (0..s.joint_count()).map(|j| mirror.twin(j)).collect();
        let m = mirror.reflection();
        let (mut fk, mut fk_mirrored) = (FkBuffer::new(s), FkBuffer::new(s));
        forward_kinematics(s, &Posture { q: q.to_vec() }, &mut fk);
        forward_kinematics(s, &Posture { q: mirror.apply(q, None) }, &mut fk_mirrored);
        let root = s.root();
        for (j, &p) in pair.iter().enumerate() {
            let expected = m * (fk.joint_position(p) - fk.joint_position(root));
            let got = fk_mirrored.joint_position(j) - fk_mirrored.joint_position(root);
            assert!((got - expected).length() < 1e-9, "{}: {got} against {expected}", s.joint(j).name);
            let rotation_error = (fk_mirrored.joint_rotation(j) - m * fk.joint_rotation(p) * mirror.correction(j))
                .to_cols_array()
                .iter()
                .fold(0.0f64, |a, v| a.max(v.abs()));
            assert!(rotation_error < 1e-9, "{}: rotation off by {rotation_error}", s.joint(j).name);
        }
    }

    #[test]
    fn the_humanoid_mirrors_joint_for_twin() {
        let s = crate::rig::limits::default_humanoid().expect("humanoid");
        let mirror = Mirror::of(&s).expect("the humanoid is symmetric");
        assert!(mirror.lateral.x.abs() > 1.0 - 1e-9, "the humanoid's lateral axis is X: {}", mirror.lateral);
        // A posture with every dof away from zero, including the root's turn and translation.
        let q: Vec<f64> = (0..s.dof_count()).map(|i| 0.3 * ((i as f64) * 1.7).sin() + 0.05).collect();
        assert_mirrors(&s, &q);
        assert_eq!(mirror.fitted_joints(), 0, "the humanoid mirrors dof by dof");
        assert_eq!(mirror.apply(&mirror.apply(&q, None), None), q);
    }

    /// A rig with rest rotations and mixed naming; `right_arm` gives the right arm's rotation axes.
    fn rig(right_arm: [DVec3; 3]) -> Skeleton {
        let turn = glam::DQuat::from_rotation_y(0.4);
        let turn_mirrored = glam::DQuat::from_rotation_y(-0.4);
        let left_arm = vec![Dof::rot_z(None), Dof::rot_y(None), Dof::rot_x(None)];
        let right_arm = right_arm.iter().map(|&a| Dof::rotation(a, None)).collect();
        Skeleton::new(vec![
            JointSpec::root("Hips").with_dofs(Dof::free_root()),
            JointSpec::child("Spine", "Hips", DVec3::new(0.0, 0.1, 0.0))
                .with_dofs(vec![Dof::rot_x(None), Dof::rot_z(None)]),
            JointSpec::child("LeftArm", "Spine", DVec3::new(0.2, 0.3, 0.0))
                .with_rest_rotation(turn)
                .with_dofs(left_arm),
            JointSpec::child("RightArm", "Spine", DVec3::new(-0.2, 0.3, 0.0))
                .with_rest_rotation(turn_mirrored)
                .with_dofs(right_arm),
            JointSpec::child("LeftHand", "LeftArm", DVec3::new(0.25, 0.0, 0.05)).with_dofs(vec![Dof::rot_y(None)]),
            JointSpec::child("RightHand", "RightArm", DVec3::new(-0.25, 0.0, 0.05)).with_dofs(vec![Dof::rot_y(None)]),
        ])
        .expect("rig")
    }

    fn wavy(s: &Skeleton, phase: f64) -> Vec<f64> {
        (0..s.dof_count()).map(|i| 0.4 * ((i as f64) * 2.3 + phase).cos()).collect()
    }

    #[test]
    fn rest_rotations_mirror_dof_by_dof() {
        let s = rig([DVec3::Z, DVec3::Y, DVec3::X]);
        assert_eq!(Mirror::of(&s).expect("mirror").fitted_joints(), 0);
        assert_mirrors(&s, &wavy(&s, 0.0));
    }

    #[test]
    fn bones_with_their_own_frames_and_other_axes_are_fitted() {
        // The right arm's bone frame is rolled a quarter turn about its local Z (as Blender's bone
        // rolls do) and turns about X, Y, Z where the left turns about Z, Y, X; its hand undoes the
        // roll, so the zero pose is still symmetric in space. Both arms need the fit, exactly.
        let roll = glam::DQuat::from_rotation_z(std::f64::consts::FRAC_PI_2);
        let left_arm = vec![Dof::rot_z(None), Dof::rot_y(None), Dof::rot_x(None)];
        let right_arm = vec![Dof::rot_x(None), Dof::rot_y(None), Dof::rot_z(None)];
        let s = Skeleton::new(vec![
            JointSpec::root("Hips").with_dofs(Dof::free_root()),
            JointSpec::child("Spine", "Hips", DVec3::new(0.0, 0.1, 0.0))
                .with_dofs(vec![Dof::rot_x(None), Dof::rot_z(None)]),
            JointSpec::child("LeftArm", "Spine", DVec3::new(0.2, 0.3, 0.0))
                .with_rest_rotation(glam::DQuat::from_rotation_y(0.4))
                .with_dofs(left_arm),
            JointSpec::child("RightArm", "Spine", DVec3::new(-0.2, 0.3, 0.0))
                .with_rest_rotation(glam::DQuat::from_rotation_y(-0.4) * roll)
                .with_dofs(right_arm),
            JointSpec::child("LeftHand", "LeftArm", DVec3::new(0.25, 0.0, 0.05)).with_dofs(vec![Dof::rot_y(None)]),
            JointSpec::child("RightHand", "RightArm", roll.inverse() * DVec3::new(-0.25, 0.0, 0.05))
                .with_rest_rotation(roll.inverse())
                .with_dofs(vec![Dof::rot_y(None)]),
        ])
        .expect("rig");
        let mirror = Mirror::of(&s).expect("mirror");
        assert!(mirror.fitted_joints() >= 2, "both arms are fitted ({})", mirror.fitted_joints());
        assert_mirrors(&s, &wavy(&s, 0.5));
        // The mirror of the mirror is the posture again (near the neutral pose, on the same branch
        // of the fitted joints' Euler angles).
        let q = wavy(&s, 1.0);
        let back = mirror.apply(&mirror.apply(&q, None), None);
        for (a, b) in back.iter().zip(&q) {
            assert!((a - b).abs() < 1e-9, "{a} against {b}");
        }
    }

    #[test]
    fn a_rig_without_twins_or_with_stray_offsets_is_refused_with_the_joint_named() {
        let lone = Skeleton::new(vec![
            JointSpec::root("Hips").with_dofs(Dof::free_root()),
            JointSpec::child("LeftArm", "Hips", DVec3::new(0.2, 0.3, 0.0)).with_dofs(vec![Dof::rot_x(None)]),
            JointSpec::child("RightArm", "Hips", DVec3::new(-0.2, 0.3, 0.0)).with_dofs(vec![Dof::rot_x(None)]),
            JointSpec::child("LeftEar", "Hips", DVec3::new(0.1, 0.5, 0.0)),
        ])
        .expect("rig");
        let why = Mirror::of(&lone).expect_err("a side joint without a twin");
        assert!(why.contains("LeftEar") && why.contains("midline"), "{why}");
        let crossed = Skeleton::new(vec![
            JointSpec::root("Hips").with_dofs(Dof::free_root()),
            JointSpec::child("LeftArm", "Hips", DVec3::new(0.2, 0.3, 0.0)),
            JointSpec::child("RightArm", "Hips", DVec3::new(-0.2, 0.3, 0.0)),
            JointSpec::child("LeftHand", "LeftArm", DVec3::new(0.1, 0.0, 0.0)),
            JointSpec::child("RightHand", "Hips", DVec3::new(-0.3, 0.3, 0.0)),
        ])
        .expect("rig");
        let why = Mirror::of(&crossed).expect_err("twins under joints that are not twins");
        assert!(why.contains("LeftHand") && why.contains("not twins"), "{why}");
        // Four rotations in one joint (a hand-written skeleton file may have them).
        let four = || vec![Dof::rot_x(None), Dof::rot_y(None), Dof::rot_z(None), Dof::rot_x(None)];
        let many = Skeleton::new(vec![
            JointSpec::root("Hips").with_dofs(Dof::free_root()),
            JointSpec::child("LeftArm", "Hips", DVec3::new(0.2, 0.3, 0.0)).with_dofs(four()),
            JointSpec::child("RightArm", "Hips", DVec3::new(-0.2, 0.3, 0.0)).with_dofs(four()),
        ])
        .expect("rig");
        let why = Mirror::of(&many).expect_err("four rotations");
        assert!(why.contains("LeftArm") && why.contains("more than three rotations"), "{why}");
    }
}
