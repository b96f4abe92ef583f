//! Helper joints: bones of an imported rig that are not free degrees of freedom of a body.
//!
//! Rigs made for animation carry bones that drive skinning or the face, not the skeleton's motion:
//! twist, roll and "share" bones (CC `CC_Base_L_ForearmTwist01`, `CC_Base_L_KneeShareBone`, Unreal
//! `upperarm_twist_01_l`, Rokoko `LeftArmRoll`), breasts and rib twists, the face, jaw, eyes, teeth and
//! tongue. A motion file gives them constant or derived values; left free, a solver uses them as extra
//! joints (about 20 degrees of mean rotation error on the CC rig). Fingers and toes without a sensor
//! are in the same case: nothing observes them. And a second pelvis joint at the same place as the
//! first (CC `CC_Base_Pelvis` under `CC_Base_Hip`) lets the legs turn against the spine about the
//! hips' centre, a motion no body has (the pelvis is one bone).
//!
//! [`lock_helpers`] marks all of them locked by default: a session freezes them at their neutral
//! values (leaves them out of the solver's scope), and a recipe can `unlock(joint)` any of them or
//! `lock(joint)` another. A digit that a recipe's constraint hangs from (a marker on a fingertip, a
//! glove's joints) is sensed, so the session frees it without being asked (see
//! `Session::apply_locks`).
//!
//! The rules, on the joint's own name, lower-cased, and the H-Anim names the alias tables give:
//! - a name containing `twist`, `share`, `roll`, `breast`, `rib`, `facial`, `jaw`, `eye`, `teeth`,
//!   `tongue` is a helper, unless the joint is one of the body's mapped joints (`vc7` is
//!   `CC_Base_NeckTwist01` on the CC rig) or lies between two of them (an ancestor of a mapped joint
//!   carries the body above it, whatever its name);
//! - every joint with degrees of freedom below a wrist or below a toe joint
//!   (`l_metatarsophalangeal`) is a digit;
//! - a joint with rotations whose parent is the pelvis (`humanoid_root`), whose offset from it is
//!   under a centimetre and which carries the legs but not the spine is a duplicate pelvis. The
//!   spine test keeps the lumbar joint of rigs that start the spine at the hips' centre (CMU's
//!   `LowerBack`, `vl5` in the alias tables): locked, the whole trunk lost its lowest bend, and
//!   `six_point`'s head (level 3) met its tolerance on a third of the frames of CMU 01_01.

use crate::skeleton::{DofKind, Skeleton};

/// Name parts of helper bones (lower case).
pub const HELPER_TOKENS: &[&str] =
    &["twist", "share", "roll", "breast", "rib", "facial", "jaw", "eye", "teeth", "tongue"];

/// The body's H-Anim joints: never helpers, and neither are their ancestors.
const BODY: &[&str] = &[
    "humanoid_root",
    "vl5",
    "vt10",
    "vc7",
    "skullbase",
    "l_sternoclavicular",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "l_hip",
    "l_knee",
    "l_ankle",
    "l_metatarsophalangeal",
    "r_sternoclavicular",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "r_hip",
    "r_knee",
    "r_ankle",
    "r_metatarsophalangeal",
];

/// Why a joint is a helper, or `None` (see the module docs). `skeleton` must carry H-Anim aliases.
pub fn helper_reason(skeleton: &Skeleton, joint: usize) -> Option<String> {
    let j = skeleton.joint(joint);
    if j.dofs.is_empty() || joint == skeleton.root() {
        return None;
    }
    let body: Vec<usize> = BODY.iter().filter_map(|n| skeleton.joint_index(n)).collect();
    let carries_body = body.iter().any(|&b| skeleton.is_ancestor_or_self(joint, b));
    let lower = j.name.to_lowercase();
    if !carries_body {
        if let Some(t) = HELPER_TOKENS.iter().find(|t| lower.contains(*t)) {
            return Some(format!("helper bone ('{t}' in its name)"));
        }
        if let Some(end) = digit_of(skeleton, joint) {
            return Some(format!("digit (below {end})"));
        }
    }
    let pelvis = skeleton.joint_index("humanoid_root")?;
    let rotates = j.dofs.iter().any(|d| d.kind == DofKind::Rotation);
    let carries = |names: &[&str]| {
        names.iter().filter_map(|n| skeleton.joint_index(n)).any(|b| skeleton.is_ancestor_or_self(joint, b))
    };
    let carries_legs = carries(&["l_hip", "r_hip"]);
    let carries_spine = carries(&["vl5", "vt10", "vc7", "skullbase"]);
    if j.parent == Some(pelvis) && rotates && j.offset_m.length() < 0.01 && carries_legs && !carries_spine {
        return Some("duplicate pelvis (under 1 cm from humanoid_root)".into());
    }
    None
}

/// The wrist or toe joint (H-Anim name) that `joint` lies below, when it is a finger or toe joint;
/// `skeleton` must carry H-Anim aliases.
pub fn digit_of(skeleton: &Skeleton, joint: usize) -> Option<&'static str> {
    ["l_wrist", "r_wrist", "l_metatarsophalangeal", "r_metatarsophalangeal"]
        .into_iter()
        .find(|end| skeleton.joint_index(end).is_some_and(|e| e != joint && skeleton.is_ancestor_or_self(e, joint)))
}

/// Locks every helper joint of `skeleton` (which must carry H-Anim aliases); returns the joints
/// locked and why.
pub fn lock_helpers(skeleton: &mut Skeleton) -> Vec<(usize, String)> {
    let found: Vec<(usize, String)> =
        (0..skeleton.joint_count()).filter_map(|j| helper_reason(skeleton, j).map(|r| (j, r))).collect();
    for (j, _) in &found {
        skeleton.set_locked(*j, true);
    }
    found
}
