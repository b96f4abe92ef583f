//! Joint-name aliases: the default humanoid's H-Anim names on skeletons imported from motion files.
//!
//! Recipes name joints the H-Anim way (`l_wrist`, `skullbase`, ...). Skeletons read from BVH or ASF
//! files use their own names; [`apply_builtin_aliases`] recognises the naming scheme of a skeleton and
//! adds the H-Anim names as aliases, so that the same recipe runs on all of them. Users can add their
//! own with [`load_alias_file`] and [`Skeleton::add_aliases`].
//!
//! # The mapping rule
//!
//! An H-Anim **joint** name is the joint that rotates the segment distal to it: `l_shoulder` is the
//! joint at the shoulder, which turns the upper arm. Motion files usually name a joint after the
//! segment (bone) it moves, and place it at the bone's start. So the H-Anim name goes to the joint
//! *named after the distal bone*: in CMU BVH `l_shoulder` is `LeftArm` (the upper arm), `l_elbow` is
//! `LeftForeArm`, `l_wrist` is `LeftHand`, `l_hip` is `LeftUpLeg`, `l_knee` is `LeftLeg`, `l_ankle` is
//! `LeftFoot`; the one foot joint between ankle and toes (`LeftToeBase`, at the ball of the foot) gets
//! both `l_metatarsophalangeal` (the default humanoid's name) and `l_midtarsal`. The
//! spine: `humanoid_root` is the pelvis (the body's root, not a floor-level reference bone), `sacroiliac`
//! the pelvis joint (the same joint where the skeleton has no separate one), `vl5` the lowest spine
//! joint, `vt10` the next one up, `vc7` the base of the neck, `skullbase` the joint that turns the head.
//! **Sites** (end points, H-Anim's `_tip` suffix): `skull_tip` (also `head_tip`), `l_hand_tip`,
//! `l_toe_tip` (also `l_forefoot_tip`) go to the End Sites (`<joint>_end`) where the file has them.
//!
//! | H-Anim | CMU BVH | CMU ASF | CC game rig | Mixamo | Unreal |
//! |---|---|---|---|---|---|
//! | humanoid_root | Hips | root | CC_Base_Hip | Hips | pelvis |
//! | sacroiliac | Hips | root | CC_Base_Pelvis | Hips | pelvis |
//! | vl5 | LowerBack | lowerback | CC_Base_Waist | Spine | spine_01 |
//! | vt10 | Spine | upperback | CC_Base_Spine01 | Spine1 | spine_02 |
//! | vc7 | Neck | lowerneck | CC_Base_NeckTwist01 | Neck | neck_01 |
//! | skullbase | Head | head | CC_Base_Head | Head | head |
//! | skull_tip | Head_end | head_end | - | HeadTop_End | head_end |
//! | l_sternoclavicular | LeftShoulder | lclavicle | CC_Base_L_Clavicle | LeftShoulder | clavicle_l |
//! | l_shoulder | LeftArm | lhumerus | CC_Base_L_Upperarm | LeftArm | upperarm_l |
//! | l_elbow | LeftForeArm | lradius | CC_Base_L_Forearm | LeftForeArm | lowerarm_l |
//! | l_wrist | LeftHand | lwrist | CC_Base_L_Hand | LeftHand | hand_l |
//! | l_hand_tip | LFingers_end | lfingers_end | - | LeftHandMiddle4 | - |
//! | l_hip | LeftUpLeg | lfemur | CC_Base_L_Thigh | LeftUpLeg | thigh_l |
//! | l_knee | LeftLeg | ltibia | CC_Base_L_Calf | LeftLeg | calf_l |
//! | l_ankle | LeftFoot | lfoot | CC_Base_L_Foot | LeftFoot | foot_l |
//! | l_midtarsal, l_metatarsophalangeal | LeftToeBase | ltoes | CC_Base_L_ToeBase | LeftToeBase | ball_l |
//! | l_toe_tip | LeftToeBase_end | ltoes_end | - | LeftToe_End | ball_l_end |
//!
//! and the same on the right (`r_...`: `Right...`, `RFingers_end`, `r...`, `CC_Base_R_...`, `..._r`).
//! The CC rig (Reallusion Character Creator / iClone, root `RL_BoneRoot`) has zero-length End Sites
//! at its finger and toe tips, so its tips are not mapped. Mixamo names are recognised with any
//! `prefix:` (`mixamorig:LeftArm`, `mixamorig1:LeftArm`) or none.
//!
//! A table applies only when its marker joints exist (CMU BVH: `LowerBack`, `Neck1`; CMU ASF:
//! `lfemur`, `lhumerus`; CC: `CC_Base_Hip`, `CC_Base_L_Thigh`; Mixamo: `Hips`, `Spine2`, `LeftUpLeg`;
//! Unreal: `pelvis`, `thigh_l`, `upperarm_l`); among those, the one that maps the most names wins.
//! An alias never replaces a real joint name or an earlier alias.
//!
//! When no table fits, the names are mapped automatically from the words of the joint names and the
//! shape of the tree ([`super::automap`]); [`map_names`] gives the order of all the sources and
//! reports which name went to which joint by which rule, and what stayed unmapped.
//!
//! # Alias files
//!
//! A RON map from joint name to H-Anim name (or a list of them), the `--aliases` format:
//!
//! ```text
//! // my rig
//! {
//!     "Bip01 L Hand": "l_wrist",
//!     "Bip01 Head": "skullbase",
//!     "Bip01 L Toe0": ["l_midtarsal", "l_metatarsophalangeal"],
//! }
//! ```
//!
//! or the older line format, read when the file does not start with `{`: one `alias = joint` per
//! line (note the other direction); `#` starts a comment; blank lines are ignored; names are trimmed
//! and may contain spaces or `:`. For example:
//!
//! ```text
//! # my rig
//! l_wrist = Bip01 L Hand
//! skullbase = Bip01 Head
//! ```
//!
//! ```
//! use primo::skeleton::{Skeleton, JointSpec, Dof, aliases};
//! use glam::DVec3;
//! let mut skeleton = Skeleton::new(vec![
//!     JointSpec::root("Bip01 Pelvis").with_dofs(Dof::free_root()),
//!     JointSpec::child("Bip01 Head", "Bip01 Pelvis", DVec3::new(0.0, 0.0, 0.7)),
//! ]).unwrap();
//! let pairs = aliases::parse_aliases("skullbase = Bip01 Head  # the head\nhumanoid_root=Bip01 Pelvis\n").unwrap();
//! skeleton.add_aliases(&pairs).unwrap();
//! assert_eq!(skeleton.joint_index("SKULLBASE"), Some(1));
//! assert_eq!(aliases::builtin_aliases_for(&skeleton).1, None); // no built-in table fits this rig
//! let ron = aliases::parse_aliases_ron(r#"{ "Bip01 Pelvis": ["sacroiliac", "humanoid_root"] }"#).unwrap();
//! assert_eq!(ron[0], ("sacroiliac".to_string(), "Bip01 Pelvis".to_string()));
//! ```

use super::file::place;
use super::Skeleton;
use std::path::{Path, PathBuf};

/// What went wrong reading an alias file or applying its pairs. As with
/// [`super::file::SkeletonFileError`], the cause (I/O, RON) is the
/// [`source`](std::error::Error::source) and the message holds only what this layer knows: the file,
/// the line, the names. `path` is `None` for text that came from no file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AliasError {
    /// The file could not be read.
    #[error("{}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A RON alias map that does not parse, or is not a map of names.
    #[error("{}line {line}, column {column}", place(path))]
    Syntax {
        path: Option<PathBuf>,
        line: usize,
        column: usize,
        #[source]
        source: ron::error::Error,
    },
    /// A line of an `alias = joint` file that is not one (`line` counts from 1).
    #[error("{}line {line}: {message}", place(path))]
    Line { path: Option<PathBuf>, line: usize, message: String },
    /// An entry of a RON alias map with an empty joint or alias name.
    #[error("{}empty joint or alias name in '{joint}: {alias}'", place(path))]
    EmptyName { path: Option<PathBuf>, joint: String, alias: String },
    /// A user pair names a joint the skeleton lacks; `source_name` is where the pair came from.
    #[error("{source_name}: no joint '{joint}' in skeleton '{skeleton}' (for '{alias}')")]
    UnknownJoint { source_name: String, joint: String, alias: String, skeleton: String },
}

impl AliasError {
    /// The same error, saying it was read from `file`.
    fn in_file(mut self, file: &Path) -> Self {
        match &mut self {
            AliasError::Syntax { path, .. } | AliasError::Line { path, .. } | AliasError::EmptyName { path, .. } => {
                *path = Some(file.to_path_buf())
            }
            AliasError::Read { .. } | AliasError::UnknownJoint { .. } => {}
        }
        self
    }
}

/// One built-in table: marker joints that must exist, and `(alias, candidate targets)` entries (the
/// first candidate that exists is used).
struct AliasTable {
    name: &'static str,
    /// Whether names may carry a `prefix:` (Mixamo).
    prefixed: bool,
    markers: &'static [&'static str],
    entries: &'static [(&'static str, &'static [&'static str])],
}

const CMU_BVH: AliasTable = AliasTable {
    name: "CMU BVH",
    prefixed: false,
    markers: &["LowerBack", "Neck1"],
    entries: &[
        ("humanoid_root", &["Hips"]),
        ("sacroiliac", &["Hips"]),
        ("vl5", &["LowerBack"]),
        ("vt10", &["Spine"]),
        ("vc7", &["Neck"]),
        ("skullbase", &["Head"]),
        ("skull_tip", &["Head_end"]),
        ("head_tip", &["Head_end"]),
        ("l_sternoclavicular", &["LeftShoulder"]),
        ("l_shoulder", &["LeftArm"]),
        ("l_elbow", &["LeftForeArm"]),
        ("l_wrist", &["LeftHand"]),
        ("l_hand_tip", &["LFingers_end", "LeftHand_end"]),
        ("l_hip", &["LeftUpLeg"]),
        ("l_knee", &["LeftLeg"]),
        ("l_ankle", &["LeftFoot"]),
        ("l_midtarsal", &["LeftToeBase"]),
        ("l_metatarsophalangeal", &["LeftToeBase"]),
        ("l_toe_tip", &["LeftToeBase_end"]),
        ("l_forefoot_tip", &["LeftToeBase_end"]),
        ("r_sternoclavicular", &["RightShoulder"]),
        ("r_shoulder", &["RightArm"]),
        ("r_elbow", &["RightForeArm"]),
        ("r_wrist", &["RightHand"]),
        ("r_hand_tip", &["RFingers_end", "RightHand_end"]),
        ("r_hip", &["RightUpLeg"]),
        ("r_knee", &["RightLeg"]),
        ("r_ankle", &["RightFoot"]),
        ("r_midtarsal", &["RightToeBase"]),
        ("r_metatarsophalangeal", &["RightToeBase"]),
        ("r_toe_tip", &["RightToeBase_end"]),
        ("r_forefoot_tip", &["RightToeBase_end"]),
    ],
};

const CMU_ASF: AliasTable = AliasTable {
    name: "CMU ASF",
    prefixed: false,
    markers: &["lfemur", "lhumerus"],
    entries: &[
        ("humanoid_root", &["root"]),
        ("sacroiliac", &["root"]),
        ("vl5", &["lowerback"]),
        ("vt10", &["upperback"]),
        ("vc7", &["lowerneck"]),
        ("skullbase", &["head"]),
        ("skull_tip", &["head_end"]),
        ("head_tip", &["head_end"]),
        ("l_sternoclavicular", &["lclavicle"]),
        ("l_shoulder", &["lhumerus"]),
        ("l_elbow", &["lradius"]),
        ("l_wrist", &["lwrist"]),
        ("l_hand_tip", &["lfingers_end", "lhand_end"]),
        ("l_hip", &["lfemur"]),
        ("l_knee", &["ltibia"]),
        ("l_ankle", &["lfoot"]),
        ("l_midtarsal", &["ltoes"]),
        ("l_metatarsophalangeal", &["ltoes"]),
        ("l_toe_tip", &["ltoes_end"]),
        ("l_forefoot_tip", &["ltoes_end"]),
        ("r_sternoclavicular", &["rclavicle"]),
        ("r_shoulder", &["rhumerus"]),
        ("r_elbow", &["rradius"]),
        ("r_wrist", &["rwrist"]),
        ("r_hand_tip", &["rfingers_end", "rhand_end"]),
        ("r_hip", &["rfemur"]),
        ("r_knee", &["rtibia"]),
        ("r_ankle", &["rfoot"]),
        ("r_midtarsal", &["rtoes"]),
        ("r_metatarsophalangeal", &["rtoes"]),
        ("r_toe_tip", &["rtoes_end"]),
        ("r_forefoot_tip", &["rtoes_end"]),
    ],
};

const CC_RIG: AliasTable = AliasTable {
    name: "Character Creator (CC_Base)",
    prefixed: false,
    markers: &["CC_Base_Hip", "CC_Base_L_Thigh"],
    entries: &[
        ("humanoid_root", &["CC_Base_Hip"]),
        ("sacroiliac", &["CC_Base_Pelvis", "CC_Base_Hip"]),
        ("vl5", &["CC_Base_Waist"]),
        ("vt10", &["CC_Base_Spine01"]),
        ("vc7", &["CC_Base_NeckTwist01"]),
        ("skullbase", &["CC_Base_Head"]),
        ("l_sternoclavicular", &["CC_Base_L_Clavicle"]),
        ("l_shoulder", &["CC_Base_L_Upperarm"]),
        ("l_elbow", &["CC_Base_L_Forearm"]),
        ("l_wrist", &["CC_Base_L_Hand"]),
        ("l_hip", &["CC_Base_L_Thigh"]),
        ("l_knee", &["CC_Base_L_Calf"]),
        ("l_ankle", &["CC_Base_L_Foot"]),
        ("l_midtarsal", &["CC_Base_L_ToeBase"]),
        ("l_metatarsophalangeal", &["CC_Base_L_ToeBase"]),
        ("r_sternoclavicular", &["CC_Base_R_Clavicle"]),
        ("r_shoulder", &["CC_Base_R_Upperarm"]),
        ("r_elbow", &["CC_Base_R_Forearm"]),
        ("r_wrist", &["CC_Base_R_Hand"]),
        ("r_hip", &["CC_Base_R_Thigh"]),
        ("r_knee", &["CC_Base_R_Calf"]),
        ("r_ankle", &["CC_Base_R_Foot"]),
        ("r_midtarsal", &["CC_Base_R_ToeBase"]),
        ("r_metatarsophalangeal", &["CC_Base_R_ToeBase"]),
    ],
};

const MIXAMO: AliasTable = AliasTable {
    name: "Mixamo",
    prefixed: true,
    markers: &["Hips", "Spine2", "LeftUpLeg"],
    entries: &[
        ("humanoid_root", &["Hips"]),
        ("sacroiliac", &["Hips"]),
        ("vl5", &["Spine"]),
        ("vt10", &["Spine1"]),
        ("vc7", &["Neck"]),
        ("skullbase", &["Head"]),
        ("skull_tip", &["HeadTop_End", "Head_end", "HeadTop_End_end"]),
        ("head_tip", &["HeadTop_End", "Head_end", "HeadTop_End_end"]),
        ("l_sternoclavicular", &["LeftShoulder"]),
        ("l_shoulder", &["LeftArm"]),
        ("l_elbow", &["LeftForeArm"]),
        ("l_wrist", &["LeftHand"]),
        ("l_hand_tip", &["LeftHandMiddle4", "LeftHandMiddle3_end", "LeftHand_end"]),
        ("l_hip", &["LeftUpLeg"]),
        ("l_knee", &["LeftLeg"]),
        ("l_ankle", &["LeftFoot"]),
        ("l_midtarsal", &["LeftToeBase"]),
        ("l_metatarsophalangeal", &["LeftToeBase"]),
        ("l_toe_tip", &["LeftToe_End", "LeftToeBase_end", "LeftToe_End_end"]),
        ("l_forefoot_tip", &["LeftToe_End", "LeftToeBase_end", "LeftToe_End_end"]),
        ("r_sternoclavicular", &["RightShoulder"]),
        ("r_shoulder", &["RightArm"]),
        ("r_elbow", &["RightForeArm"]),
        ("r_wrist", &["RightHand"]),
        ("r_hand_tip", &["RightHandMiddle4", "RightHandMiddle3_end", "RightHand_end"]),
        ("r_hip", &["RightUpLeg"]),
        ("r_knee", &["RightLeg"]),
        ("r_ankle", &["RightFoot"]),
        ("r_midtarsal", &["RightToeBase"]),
        ("r_metatarsophalangeal", &["RightToeBase"]),
        ("r_toe_tip", &["RightToe_End", "RightToeBase_end", "RightToe_End_end"]),
        ("r_forefoot_tip", &["RightToe_End", "RightToeBase_end", "RightToe_End_end"]),
    ],
};

const UNREAL: AliasTable = AliasTable {
    name: "Unreal",
    prefixed: false,
    markers: &["pelvis", "thigh_l", "upperarm_l"],
    entries: &[
        ("humanoid_root", &["pelvis"]),
        ("sacroiliac", &["pelvis"]),
        ("vl5", &["spine_01"]),
        ("vt10", &["spine_02"]),
        ("vc7", &["neck_01"]),
        ("skullbase", &["head"]),
        ("skull_tip", &["head_end"]),
        ("head_tip", &["head_end"]),
        ("l_sternoclavicular", &["clavicle_l"]),
        ("l_shoulder", &["upperarm_l"]),
        ("l_elbow", &["lowerarm_l"]),
        ("l_wrist", &["hand_l"]),
        ("l_hip", &["thigh_l"]),
        ("l_knee", &["calf_l"]),
        ("l_ankle", &["foot_l"]),
        ("l_midtarsal", &["ball_l"]),
        ("l_metatarsophalangeal", &["ball_l"]),
        ("l_toe_tip", &["ball_l_end"]),
        ("l_forefoot_tip", &["ball_l_end"]),
        ("r_sternoclavicular", &["clavicle_r"]),
        ("r_shoulder", &["upperarm_r"]),
        ("r_elbow", &["lowerarm_r"]),
        ("r_wrist", &["hand_r"]),
        ("r_hip", &["thigh_r"]),
        ("r_knee", &["calf_r"]),
        ("r_ankle", &["foot_r"]),
        ("r_midtarsal", &["ball_r"]),
        ("r_metatarsophalangeal", &["ball_r"]),
        ("r_toe_tip", &["ball_r_end"]),
        ("r_forefoot_tip", &["ball_r_end"]),
    ],
};

const TABLES: [&AliasTable; 5] = [&CMU_BVH, &CMU_ASF, &CC_RIG, &MIXAMO, &UNREAL];

/// The `(alias, joint)` pairs of the built-in table that fits `skeleton`, and the table's name; empty
/// when none fits. See the module docs for the tables and the rule.
pub fn builtin_aliases_for(skeleton: &Skeleton) -> (Vec<(String, String)>, Option<&'static str>) {
    // candidate prefixes: none, and the `xxx:` of names that have one (a few distinct ones at most)
    let mut prefixes: Vec<String> = vec![String::new()];
    for j in skeleton.joints() {
        if let Some(p) = j.name.rfind(':') {
            let prefix = j.name[..=p].to_string();
            if !prefixes.contains(&prefix) && prefixes.len() < 8 {
                prefixes.push(prefix);
            }
        }
    }
    // (score, pairs, table name)
    type Best = Option<(usize, Vec<(String, String)>, &'static str)>;
    let mut best: Best = None;
    for table in TABLES {
        let usable: &[String] = if table.prefixed { &prefixes } else { &prefixes[..1] };
        for prefix in usable {
            let has = |n: &str| skeleton.joint_index(&format!("{prefix}{n}")).is_some();
            if !table.markers.iter().all(|m| has(m)) {
                continue;
            }
            let pairs: Vec<(String, String)> = table
                .entries
                .iter()
                .filter_map(|(alias, candidates)| {
                    candidates.iter().find(|c| has(c)).map(|c| (alias.to_string(), format!("{prefix}{c}")))
                })
                .collect();
            if best.as_ref().is_none_or(|(score, _, _)| pairs.len() > *score) {
                best = Some((pairs.len(), pairs, table.name));
            }
        }
    }
    match best {
        Some((_, pairs, name)) => (pairs, Some(name)),
        None => (Vec::new(), None),
    }
}

/// Adds the H-Anim aliases of whichever built-in table fits the skeleton's names or, when none
/// fits, those of the automatic mapping ([`super::automap`]); returns how many aliases were added (0
/// when nothing could be mapped, or all were already there). [`map_names`] does the same and says
/// what went where.
pub fn apply_builtin_aliases(skeleton: &mut Skeleton) -> usize {
    let before: usize = skeleton.joints().iter().map(|j| j.aliases.len()).sum();
    let _ = map_names(skeleton, &[], "");
    let after: usize = skeleton.joints().iter().map(|j| j.aliases.len()).sum();
    after - before
}

/// The H-Anim names the shipped recipes and sensor specs use: what [`map_names`] tries to resolve on
/// every skeleton, and what `primo inspect` reports as mapped or not.
pub const HANIM_NAMES: &[&str] = &[
    "humanoid_root",
    "sacroiliac",
    "vl5",
    "vt10",
    "vc7",
    "skullbase",
    "skull_tip",
    "head_tip",
    "l_sternoclavicular",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "l_hand_tip",
    "r_sternoclavicular",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "r_hand_tip",
    "l_hip",
    "l_knee",
    "l_ankle",
    "l_midtarsal",
    "l_metatarsophalangeal",
    "l_toe_tip",
    "l_forefoot_tip",
    "r_hip",
    "r_knee",
    "r_ankle",
    "r_midtarsal",
    "r_metatarsophalangeal",
    "r_toe_tip",
    "r_forefoot_tip",
];

/// Where a name of a skeleton came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NameSource {
    /// The joint is called so.
    OwnName,
    /// An alias the skeleton already had (a skeleton file's `aliases`).
    SkeletonAlias,
    /// A user's alias file (its path).
    UserFile(String),
    /// A built-in table (its name).
    Table(&'static str),
    /// The automatic mapping from name words and the chain topology.
    Automatic,
}

impl std::fmt::Display for NameSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NameSource::OwnName => write!(f, "joint name"),
            NameSource::SkeletonAlias => write!(f, "skeleton alias"),
            NameSource::UserFile(p) => write!(f, "user file {p}"),
            NameSource::Table(t) => write!(f, "built-in table {t}"),
            NameSource::Automatic => write!(f, "automatic"),
        }
    }
}

/// What [`map_names`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NameMapping {
    /// `(name, joint index, source)` for every name of [`HANIM_NAMES`] that resolves, and for every
    /// alias of the user's file.
    pub mapped: Vec<(String, usize, NameSource)>,
    /// The names of [`HANIM_NAMES`] that no joint answers to.
    pub unmapped: Vec<String>,
    /// Aliases that were refused, and joints whose names the automatic mapping could not place.
    pub notes: Vec<String>,
}

/// Gives `skeleton` the recipes' H-Anim names, in this order, an earlier source always winning (an
/// alias never replaces a joint's own name or an earlier alias):
/// 1. the joints' own names and the aliases the skeleton already has;
/// 2. `user`, `(alias, joint)` pairs from `user_source` (an `--aliases` file); a pair naming a joint
///    the skeleton lacks is an error that names the file;
/// 3. the built-in table that fits the rig, if one does;
/// 4. only when no table fits, and the rig is not already H-Anim named (it has no joint called
///    `humanoid_root`), the automatic mapping of [`super::automap`].
///
/// Tables go first because each was checked joint by joint on its rig; the automatic mapping is for
/// what nobody checked, and running it after a table could only add guesses beside checked names
/// (the CC rig's zero-length tips, which its table leaves out on purpose).
pub fn map_names(
    skeleton: &mut Skeleton,
    user: &[(String, String)],
    user_source: &str,
) -> Result<NameMapping, AliasError> {
    let mut mapping = NameMapping::default();
    let mut known: Vec<(String, usize, NameSource)> = Vec::new();
    for name in HANIM_NAMES {
        if let Some(j) = skeleton.joint_index(name) {
            let own = skeleton.joint(j).name.eq_ignore_ascii_case(name);
            known.push((name.to_string(), j, if own { NameSource::OwnName } else { NameSource::SkeletonAlias }));
        }
    }
    let resolves = |s: &Skeleton, name: &str| s.joint_index(name).is_some();
    for (alias, joint) in user {
        let Some(j) = skeleton.joint_index(joint) else {
            return Err(AliasError::UnknownJoint {
                source_name: user_source.to_string(),
                joint: joint.clone(),
                alias: alias.clone(),
                skeleton: skeleton.name.clone(),
            });
        };
        match skeleton.joint_index(alias) {
            Some(other) if other != j => mapping.notes.push(format!(
                "{user_source}: '{alias}' already names joint '{}', not '{joint}': ignored",
                skeleton.joint(other).name
            )),
            Some(_) => {}
            None => {
                let _ = skeleton.add_aliases(&[(alias.clone(), joint.clone())]);
                known.push((alias.clone(), j, NameSource::UserFile(user_source.to_string())));
            }
        }
    }
    let (pairs, table) = builtin_aliases_for(skeleton);
    if let Some(table) = table {
        for (alias, joint) in &pairs {
            if !resolves(skeleton, alias) {
                let _ = skeleton.add_aliases(&[(alias.clone(), joint.clone())]);
                if let Some(j) = skeleton.joint_index(alias) {
                    known.push((alias.clone(), j, NameSource::Table(table)));
                }
            }
        }
    } else if !skeleton.joints().iter().any(|j| j.name.eq_ignore_ascii_case("humanoid_root")) {
        let auto = super::automap::automatic_names(skeleton);
        for (alias, j) in auto.pairs {
            if !resolves(skeleton, &alias) {
                let target = skeleton.joint(j).name.clone();
                let _ = skeleton.add_aliases(&[(alias.clone(), target)]);
                known.push((alias, j, NameSource::Automatic));
            }
        }
        mapping.notes.extend(auto.notes);
    }
    // report in the order of HANIM_NAMES, then the user's other aliases
    for name in HANIM_NAMES {
        match known.iter().position(|(n, _, _)| n.eq_ignore_ascii_case(name)) {
            Some(k) => mapping.mapped.push(known[k].clone()),
            None => mapping.unmapped.push(name.to_string()),
        }
    }
    for entry in known {
        if !HANIM_NAMES.iter().any(|n| n.eq_ignore_ascii_case(&entry.0)) {
            mapping.mapped.push(entry);
        }
    }
    Ok(mapping)
}

/// A joint's H-Anim name or names in a RON alias map.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

impl OneOrMany {
    pub fn names(&self) -> &[String] {
        match self {
            OneOrMany::One(s) => std::slice::from_ref(s),
            OneOrMany::Many(v) => v,
        }
    }
}

/// Parses a RON alias map, `{ "joint name": "h-anim name", "other joint": ["name", "name"], }`
/// (joint name -> H-Anim name or names, as DESIGN.md's `--aliases` contract has it), into
/// `(alias, joint)` pairs; the error gives the line and column.
pub fn parse_aliases_ron(text: &str) -> Result<Vec<(String, String)>, AliasError> {
    let map: std::collections::BTreeMap<String, OneOrMany> = ron::from_str(text).map_err(|e| AliasError::Syntax {
        path: None,
        line: e.span.start.line,
        column: e.span.start.col,
        source: e.code,
    })?;
    let mut out = Vec::new();
    for (joint, names) in &map {
        for alias in names.names() {
            if alias.trim().is_empty() || joint.trim().is_empty() {
                return Err(AliasError::EmptyName { path: None, joint: joint.clone(), alias: alias.clone() });
            }
            out.push((alias.trim().to_string(), joint.trim().to_string()));
        }
    }
    Ok(out)
}

/// Whether alias text is a RON map rather than `alias = joint` lines: its first character that is
/// not blank or in a `//` comment line is `{`.
fn is_ron_map(text: &str) -> bool {
    text.lines().map(str::trim).find(|l| !l.is_empty() && !l.starts_with("//")).is_some_and(|l| l.starts_with('{'))
}

/// Parses alias text (`alias = joint` per line, `#` comments); the error names the line.
pub fn parse_aliases(text: &str) -> Result<Vec<(String, String)>, AliasError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = match raw.find('#') {
            Some(p) => &raw[..p],
            None => raw,
        }
        .trim();
        if line.is_empty() {
            continue;
        }
        let Some((alias, joint)) = line.split_once('=') else {
            let message = format!("expected 'alias = joint', found '{line}'");
            return Err(AliasError::Line { path: None, line: i + 1, message });
        };
        let (alias, joint) = (alias.trim(), joint.trim());
        if alias.is_empty() || joint.is_empty() {
            let message = format!("empty alias or joint name in '{line}'");
            return Err(AliasError::Line { path: None, line: i + 1, message });
        }
        out.push((alias.to_string(), joint.to_string()));
    }
    Ok(out)
}

/// Reads an alias file, RON map or `alias = joint` lines (see the module docs), as `(alias, joint)`
/// pairs; the error names the file and line.
pub fn load_alias_file(path: &Path) -> Result<Vec<(String, String)>, AliasError> {
    let bytes = std::fs::read(path).map_err(|source| AliasError::Read { path: path.to_path_buf(), source })?;
    let text = String::from_utf8_lossy(&bytes);
    let parsed = if is_ron_map(&text) { parse_aliases_ron(&text) } else { parse_aliases(&text) };
    parsed.map_err(|e| e.in_file(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::JointSpec;
    use glam::DVec3;

    fn chain(names: &[&str]) -> Skeleton {
        let mut specs = vec![JointSpec::root(names[0])];
        for w in names.windows(2) {
            specs.push(JointSpec::child(w[1], w[0], DVec3::X));
        }
        Skeleton::new(specs).unwrap()
    }

    #[test]
    fn mixamo_prefix_is_recognised() {
        let names =
            ["mixamorig:Hips", "mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2", "mixamorig:LeftUpLeg"];
        let mut s = chain(&names);
        assert_eq!(builtin_aliases_for(&s).1, Some("Mixamo"));
        assert_eq!(apply_builtin_aliases(&mut s), 5); // humanoid_root, sacroiliac, vl5, vt10, l_hip
        assert_eq!(s.joint_index("l_hip"), s.joint_index("mixamorig:LeftUpLeg"));
        assert_eq!(s.joint_index("vl5"), s.joint_index("mixamorig:Spine"));
        assert_eq!(apply_builtin_aliases(&mut s), 0, "applying twice adds nothing");
    }

    #[test]
    fn unreal_names_map_by_meaning() {
        let mut s = chain(&["root", "pelvis", "thigh_l", "calf_l", "foot_l", "upperarm_l"]);
        apply_builtin_aliases(&mut s);
        assert_eq!(s.joint_index("humanoid_root"), Some(1)); // the pelvis, not the floor-level root
        assert_eq!(s.joint_index("l_knee"), Some(3));
    }

    #[test]
    fn alias_file_errors_name_the_line() {
        let e = parse_aliases("# c\n\nl_wrist = a\nbroken line\n").unwrap_err();
        assert!(matches!(e, AliasError::Line { line: 4, .. }), "{e:?}");
        assert!(e.to_string().starts_with("line 4: "), "{e}");
        assert!(matches!(parse_aliases("x = \n").unwrap_err(), AliasError::Line { line: 1, .. }));
        assert_eq!(parse_aliases("a=b # c").unwrap(), vec![("a".to_string(), "b".to_string())]);
    }
}
