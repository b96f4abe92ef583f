//! Automatic H-Anim names for rigs that no built-in alias table knows.
//!
//! Export conventions differ in spelling (`UpperArm_L`, `upperarm.L`, `L_UpperArm`, `LeftUpperArm`,
//! `left_upper_arm`, `l_upperarm`) and in vocabulary (upper arm, arm, shoulder, humerus), but not in
//! anatomy: every humanoid rig has a leg chain hip -> knee -> ankle -> toe hanging from the pelvis and
//! an arm chain clavicle -> shoulder -> elbow -> wrist hanging from the spine, and a spine ending in
//! the head. So a name alone is only a vote; the place of the joint in the tree decides. That is what
//! resolves the words that mean different joints on different rigs: `Shoulder_L` is the clavicle when
//! `UpperArm_L` is its child and the upper arm when `Elbow_L` is; CMU's `LeftArm` is the upper arm
//! because `LeftForeArm` follows it; a `Knee_L` that hangs below the foot maps to nothing.
//!
//! # How a name is read
//!
//! 1. A namespace (`mixamorig:`, anything up to the last `:`) is dropped.
//! 2. The name is cut at `_ . - ` and spaces, at lower-to-upper case changes (`UpperArm`), before the
//!    last capital of a run of capitals followed by a small letter (`LThumb` -> `L Thumb`), and
//!    between letters and digits (`Spine1`).
//! 3. Each piece is lower-cased and, where it is a run of known words (`upperarm`, `lhipjoint`,
//!    `toebase`), split into them; a lone `l` or `r` is only taken at the start of a piece.
//! 4. `l`/`left` and `r`/`right` anywhere mark the side (a name with both has none); pieces shared by
//!    most of the rig's joints (`CC_Base_`, `Bip01`) carry no meaning and are ignored.
//!
//! # How the chains are found
//!
//! Each limb is a sequence of roles (arm: clavicle, upper arm, lower arm, hand; leg: upper leg, lower
//! leg, foot, toe). A joint's words give it a score for each role (2 for an unambiguous word such as
//! `forearm` or `thigh`, 2.5 for a hand or a foot, which end the chain and are trusted most, 1 for a
//! word that other rigs use for a neighbouring joint, such as `shoulder`, `arm`, `leg` or a sided
//! `hip`). Along every root-to-leaf path of the tree, the roles are placed on
//! joints of one side in chain order so that the total score is highest; a role skipped between two
//! placed ones costs 0.75, which is what makes `Shoulder_L -> Elbow_L` an upper arm and an elbow rather
//! than a clavicle and an elbow. Twist, roll, finger and end bones never take a limb role.
//!
//! The spine is read from the head down: the head is the highest unsided joint with degrees of
//! freedom called head or skull; `vc7` is the lowest neck joint above it; `humanoid_root` is the
//! joint where the legs and the spine part (their lowest common ancestor), or, on a rig without legs,
//! the joint on the head's chain called hips or pelvis; `vl5` and `vt10` are the first two joints
//! with degrees of freedom above the root on the way to the neck. `sacroiliac` is the joint that
//! carries both legs when it is a separate child of the root (a game rig's pelvis), else the root.
//! A leg must leave the spine at the root and an arm above it; a limb that does not is dropped.
//! Sites (`_tip`) go to the farthest end point (a leaf with no degree of freedom and a non-zero
//! offset) below the head, the hand (thumbs excepted) and the toe.

use super::Skeleton;
use glam::{DQuat, DVec3};

/// Left or right, as read from a name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    /// The H-Anim prefix of this side.
    pub fn prefix(self) -> &'static str {
        match self {
            Side::Left => "l_",
            Side::Right => "r_",
        }
    }
    fn word(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// A joint name read as a side and lower-case words (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NameWords {
    pub side: Option<Side>,
    pub words: Vec<String>,
}

/// Words that a run of small letters may be split into (`leftupperarm` -> `left upper arm`). Only
/// words that help to tell joints apart; a piece that is not a run of them stays whole.
const VOCABULARY: &[&str] = &[
    "left", "right", "upper", "lower", "up", "low", "fore", "arm", "forearm", "leg", "thigh", "calf", "shin", "knee",
    "foot", "ankle", "toe", "toes", "ball", "hand", "wrist", "clavicle", "collar", "shoulder", "hip", "hips", "pelvis",
    "root", "spine", "chest", "torso", "back", "waist", "abdomen", "neck", "head", "skull", "base", "end", "top",
    "joint", "bone", "twist", "roll", "finger", "fingers", "thumb", "index", "middle", "ring", "pinky", "elbow",
    "humerus", "femur", "tibia", "radius", "ulna", "nub", "site", "tip", "heel", "lumbar", "thorax", "jaw", "eye",
];

/// Words that make a joint a helper, a finger, a face bone or an end point: never a limb or spine role.
const NOT_A_BODY_JOINT: &[&str] = &[
    "twist",
    "roll",
    "share",
    "helper",
    "ik",
    "pole",
    "target",
    "ctrl",
    "control",
    "nub",
    "end",
    "site",
    "tip",
    "top",
    "finger",
    "fingers",
    "thumb",
    "index",
    "middle",
    "ring",
    "pinky",
    "carpal",
    "metacarpal",
    "bend",
    "corrective",
    "adjust",
    "jaw",
    "eye",
    "eyes",
    "teeth",
    "tongue",
    "lip",
    "brow",
    "cheek",
    "nose",
    "ear",
    "lid",
    "breast",
    "rib",
    "hair",
    "weapon",
    "prop",
];

/// Splits a name into lower-case pieces (steps 1 to 3 of the module docs), sides included.
pub fn tokenize(name: &str) -> Vec<String> {
    let name = match name.rfind(':') {
        Some(p) => &name[p + 1..],
        None => name,
    };
    let mut out = Vec::new();
    for raw in name.split(|c: char| !c.is_alphanumeric()).filter(|s| !s.is_empty()) {
        let chars: Vec<char> = raw.chars().collect();
        let mut start = 0;
        for i in 1..chars.len() {
            let (a, b) = (chars[i - 1], chars[i]);
            let case_up = a.is_lowercase() && b.is_uppercase();
            let digit_edge = a.is_ascii_digit() != b.is_ascii_digit();
            let caps_run_end =
                a.is_uppercase() && b.is_uppercase() && chars.get(i + 1).is_some_and(|c| c.is_lowercase());
            if case_up || digit_edge || caps_run_end {
                out.extend(split_words(&chars[start..i].iter().collect::<String>().to_lowercase()));
                start = i;
            }
        }
        out.extend(split_words(&chars[start..].iter().collect::<String>().to_lowercase()));
    }
    out
}

/// Splits a lower-case piece into the fewest words of [`VOCABULARY`] (a leading `l` or `r` allowed),
/// or returns it whole when it is not a run of them.
fn split_words(piece: &str) -> Vec<String> {
    let n = piece.len();
    if n == 0 || !piece.is_ascii() {
        return vec![piece.to_string()];
    }
    // best[i]: fewest words covering piece[i..], and the length of the first of them
    let mut best: Vec<Option<(usize, usize)>> = vec![None; n + 1];
    best[n] = Some((0, 0));
    for i in (0..n).rev() {
        let mut candidates: Vec<usize> =
            VOCABULARY.iter().filter(|w| piece[i..].starts_with(*w)).map(|w| w.len()).collect();
        if i == 0 && (piece.starts_with('l') || piece.starts_with('r')) {
            candidates.push(1);
        }
        best[i] = candidates
            .into_iter()
            .filter_map(|len| best[i + len].map(|(count, _)| (count + 1, len)))
            .min_by_key(|&(count, len)| (count, std::cmp::Reverse(len)));
    }
    let mut out = Vec::new();
    let mut i = 0;
    while i < n {
        match best[i] {
            Some((_, len)) if len > 0 => {
                out.push(piece[i..i + len].to_string());
                i += len;
            }
            _ => return vec![piece.to_string()],
        }
    }
    out
}

/// Reads a name: its side and its other words, `ignored` pieces left out.
pub fn read_name(name: &str, ignored: &[String]) -> NameWords {
    let pieces = tokenize(name);
    let is_left = |w: &str| w == "l" || w == "left";
    let is_right = |w: &str| w == "r" || w == "right";
    let left = pieces.iter().any(|w| is_left(w));
    let right = pieces.iter().any(|w| is_right(w));
    let side = match (left, right) {
        (true, false) => Some(Side::Left),
        (false, true) => Some(Side::Right),
        _ => None,
    };
    let words = pieces
        .into_iter()
        .filter(|w| side.is_none() || !(is_left(w) || is_right(w)))
        .filter(|w| !ignored.contains(w))
        .collect();
    NameWords { side, words }
}

/// A limb role, in chain order within its limb.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Clavicle,
    UpperArm,
    LowerArm,
    Hand,
    UpperLeg,
    LowerLeg,
    Foot,
    Toe,
}

const ARM: [Role; 4] = [Role::Clavicle, Role::UpperArm, Role::LowerArm, Role::Hand];
const LEG: [Role; 4] = [Role::UpperLeg, Role::LowerLeg, Role::Foot, Role::Toe];

impl Role {
    /// The H-Anim joint names this role takes (without the side prefix).
    fn hanim(self) -> &'static [&'static str] {
        match self {
            Role::Clavicle => &["sternoclavicular"],
            Role::UpperArm => &["shoulder"],
            Role::LowerArm => &["elbow"],
            Role::Hand => &["wrist"],
            Role::UpperLeg => &["hip"],
            Role::LowerLeg => &["knee"],
            Role::Foot => &["ankle"],
            Role::Toe => &["midtarsal", "metatarsophalangeal"],
        }
    }
    fn what(self) -> &'static str {
        match self {
            Role::Clavicle => "clavicle",
            Role::UpperArm => "upper arm",
            Role::LowerArm => "lower arm",
            Role::Hand => "hand",
            Role::UpperLeg => "upper leg",
            Role::LowerLeg => "lower leg",
            Role::Foot => "foot",
            Role::Toe => "toe",
        }
    }
}

/// How well `words` name `role`: 2 unambiguous, 1 a word rigs also use for a neighbouring joint,
/// 0.5 barely, 0 not at all (see the module docs).
fn role_score(role: Role, words: &[String]) -> f64 {
    let has = |w: &str| words.iter().any(|x| x == w);
    if words.iter().any(|w| NOT_A_BODY_JOINT.contains(&w.as_str())) {
        return 0.0;
    }
    let upper = has("upper") || has("up");
    let lower = has("lower") || has("low");
    let arm = has("arm") || has("uparm");
    let leg = has("leg");
    let toe = has("toe") || has("toes") || has("ball") || has("metatarsophalangeal") || has("midtarsal");
    match role {
        Role::Clavicle if has("clavicle") || has("collar") || has("clav") || has("scapula") => 2.0,
        Role::Clavicle if has("sternoclavicular") => 2.0,
        Role::Clavicle if has("shoulder") && !arm => 1.0,
        Role::UpperArm if (arm && upper) || has("humerus") || has("uparm") => 2.0,
        Role::UpperArm if arm && !lower && !has("fore") => 1.0,
        Role::UpperArm if has("shoulder") => 1.0,
        Role::LowerArm if has("forearm") || (arm && (lower || has("fore"))) || has("elbow") => 2.0,
        Role::LowerArm if has("radius") || has("ulna") || has("lowarm") => 2.0,
        Role::Hand if has("hand") || has("wrist") || has("palm") => END_OF_CHAIN,
        Role::UpperLeg if has("thigh") || has("femur") || has("upleg") || (leg && upper) => 2.0,
        Role::UpperLeg if has("hip") => 1.0,
        Role::UpperLeg if leg && !lower => 0.5,
        Role::LowerLeg if has("calf") || has("shin") || has("knee") || has("tibia") || has("crus") => 2.0,
        Role::LowerLeg if leg && lower => 2.0,
        Role::LowerLeg if leg && !upper => 1.0,
        Role::Foot if (has("foot") || has("ankle") || has("talus")) && !toe => END_OF_CHAIN,
        Role::Toe if toe => 2.0,
        _ => 0.0,
    }
}

/// Penalty for a role left out between two placed ones (see the module docs).
const SKIP_COST: f64 = 0.75;

/// The score of an unambiguous hand or foot word: above the other roles' 2, so that where names
/// contradict the tree (a `Knee_L` below `Foot_L`) the joint that ends the limb keeps its role and
/// the one out of place is dropped, not the other way round.
const END_OF_CHAIN: f64 = 2.5;

/// One limb found on the rig: the joint of each role (`None`: the rig has none there) and its score.
#[derive(Debug, Clone)]
struct Limb {
    joints: [Option<usize>; 4],
    score: f64,
}

impl Limb {
    fn top(&self) -> Option<usize> {
        self.joints.iter().flatten().next().copied()
    }
}

/// The best placement of `roles` along `path` (root first) on joints of side `side`.
fn place_on_path(path: &[usize], roles: &[Role; 4], scores: &dyn Fn(usize, Role) -> f64) -> Option<Limb> {
    let l = path.len();
    // best[k][i]: the best total with role k at position i the last role placed; back[k][i] the
    // previous (role, position)
    let mut best = vec![vec![f64::NEG_INFINITY; l]; 4];
    let mut back: Vec<Vec<Option<(usize, usize)>>> = vec![vec![None; l]; 4];
    for i in 0..l {
        for k in 0..4 {
            let s = scores(path[i], roles[k]);
            if s <= 0.0 {
                continue;
            }
            let mut total = s; // no role placed before this one: leading roles skipped, free
            let mut from = None;
            for (kp, row) in best.iter().enumerate().take(k) {
                for (ip, &before) in row.iter().enumerate().take(i) {
                    let t = before + s - SKIP_COST * (k - kp - 1) as f64;
                    if t > total {
                        total = t;
                        from = Some((kp, ip));
                    }
                }
            }
            best[k][i] = total;
            back[k][i] = from;
        }
    }
    let mut end: Option<(usize, usize)> = None;
    let mut top = 0.0;
    for (k, row) in best.iter().enumerate() {
        for (i, &v) in row.iter().enumerate() {
            if v > top {
                top = v;
                end = Some((k, i));
            }
        }
    }
    let mut joints = [None; 4];
    let mut at = end;
    while let Some((k, i)) = at {
        joints[k] = Some(path[i]);
        at = back[k][i];
    }
    end.map(|_| Limb { joints, score: top })
}

/// What [`automatic_names`] found: `(H-Anim name, joint index)` pairs and notes on what it refused.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AutoMap {
    pub pairs: Vec<(String, usize)>,
    pub notes: Vec<String>,
}

/// Maps the H-Anim names the recipes use onto `skeleton` from its joint names and its tree (see the
/// module docs). Looks only at the joints' own names, never at aliases already added.
pub fn automatic_names(skeleton: &Skeleton) -> AutoMap {
    let n = skeleton.joint_count();
    let ignored = shared_pieces(skeleton);
    let read: Vec<NameWords> = skeleton.joints().iter().map(|j| read_name(&j.name, &ignored)).collect();
    let has_dofs = |j: usize| !skeleton.joint(j).dofs.is_empty();
    let is_site = |j: usize| {
        skeleton.children(j).is_empty()
            && skeleton.joint(j).dofs.is_empty()
            && skeleton.joint(j).offset_m.length() > 1e-9
    };
    let mut out = AutoMap::default();

    // limbs, each side on its own
    let leaves: Vec<usize> = (0..n).filter(|&j| skeleton.children(j).is_empty()).collect();
    let paths: Vec<Vec<usize>> = leaves
        .iter()
        .map(|&leaf| {
            let mut p = skeleton.chain_to_root(leaf);
            p.reverse();
            p
        })
        .collect();
    let best_limb = |roles: &[Role; 4], side: Side| -> Option<Limb> {
        let scores =
            |j: usize, role: Role| if read[j].side == Some(side) { role_score(role, &read[j].words) } else { 0.0 };
        let mut best: Option<Limb> = None;
        for path in &paths {
            if let Some(limb) = place_on_path(path, roles, &scores) {
                if best.as_ref().is_none_or(|b| limb.score > b.score) {
                    best = Some(limb);
                }
            }
        }
        best
    };
    let sides = [Side::Left, Side::Right];
    let mut arms: Vec<(Side, Limb)> = sides.iter().filter_map(|&s| best_limb(&ARM, s).map(|l| (s, l))).collect();
    let mut legs: Vec<(Side, Limb)> = sides.iter().filter_map(|&s| best_limb(&LEG, s).map(|l| (s, l))).collect();

    // the head and its chain
    let head = (0..n)
        .filter(|&j| read[j].side.is_none() && has_dofs(j))
        .filter(|&j| read[j].words.iter().any(|w| w == "head" || w == "skull" || w == "skullbase"))
        .find(|&j| !read[j].words.iter().any(|w| NOT_A_BODY_JOINT.contains(&w.as_str())));
    let head_path: Vec<usize> = head
        .map(|h| {
            let mut p = skeleton.chain_to_root(h);
            p.reverse();
            p
        })
        .unwrap_or_default();
    let on_head_path = |j: usize| head_path.contains(&j);
    // where a chain leaves the head's chain
    let branch_of = |j: usize| skeleton.chain_to_root(j).into_iter().find(|k| on_head_path(*k));

    // the root: where legs and spine part, else a joint called hips or pelvis
    let leg_tops: Vec<usize> = legs.iter().filter_map(|(_, l)| l.top()).collect();
    let lca = |a: usize, b: usize| {
        let up = skeleton.chain_to_root(a);
        skeleton.chain_to_root(b).into_iter().find(|k| up.contains(k))
    };
    let root_by_name = || {
        let pool: Vec<usize> = if head.is_some() { head_path.clone() } else { (0..n).collect() };
        let score = |j: usize| {
            let w = &read[j].words;
            let has = |x: &str| w.iter().any(|y| y == x);
            if read[j].side.is_some() {
                0
            } else if has("hips") || has("pelvis") || has("sacroiliac") {
                2
            } else if has("hip") || has("root") {
                1
            } else {
                0
            }
        };
        let mut best: Option<(usize, usize)> = None;
        for j in pool {
            let s = score(j);
            if s > 0 && best.is_none_or(|(bs, _)| s >= bs) {
                best = Some((s, j));
            }
        }
        best.map(|(_, j)| j)
    };
    let mut root = match (leg_tops.as_slice(), head) {
        ([], _) => root_by_name(),
        ([a], Some(h)) => lca(*a, h),
        ([a], None) => skeleton.chain_to_root(*a).get(1).copied(),
        ([a, b, ..], Some(h)) => lca(*a, *b).and_then(|p| lca(p, h)),
        ([a, b, ..], None) => lca(*a, *b),
    };
    // a leg must leave the spine at the root, an arm above it
    if let (Some(r), Some(_)) = (root, head) {
        legs.retain(|(side, limb)| {
            let ok = limb.top().and_then(branch_of) == Some(r);
            if !ok {
                out.notes.push(format!("the {} leg chain does not hang from the pelvis: not mapped", side.word()));
            }
            ok
        });
        arms.retain(|(side, limb)| {
            let ok = limb.top().and_then(branch_of).is_some_and(|b| b != r && skeleton.is_ancestor_or_self(r, b));
            if !ok {
                out.notes.push(format!("the {} arm chain does not hang from the spine: not mapped", side.word()));
            }
            ok
        });
    }
    if legs.is_empty() && !leg_tops.is_empty() {
        root = root_by_name();
    }

    // the spine
    let mut push = |name: String, joint: usize| out.pairs.push((name, joint));
    if let Some(r) = root {
        push("humanoid_root".into(), r);
        let tops: Vec<usize> = legs.iter().filter_map(|(_, l)| l.top()).collect();
        let sacroiliac = match tops.as_slice() {
            [a, b] => lca(*a, *b).filter(|&p| p != r && !on_head_path(p) && skeleton.is_ancestor_or_self(r, p)),
            _ => None,
        };
        push("sacroiliac".into(), sacroiliac.unwrap_or(r));
    }
    if let Some(h) = head {
        push("skullbase".into(), h);
        let neck = head_path
            .iter()
            .copied()
            .filter(|&j| j != h && read[j].side.is_none())
            .find(|&j| read[j].words.iter().any(|w| w == "neck" || w == "cervical"));
        if let Some(k) = neck {
            push("vc7".into(), k);
        }
        if let Some(r) = root.filter(|&r| on_head_path(r)) {
            let stop = neck.unwrap_or(h);
            let spine: Vec<usize> = head_path
                .iter()
                .copied()
                .skip_while(|&j| j != r)
                .skip(1)
                .take_while(|&j| j != stop)
                .filter(|&j| has_dofs(j) && read[j].side.is_none())
                .filter(|&j| !read[j].words.iter().any(|w| NOT_A_BODY_JOINT.contains(&w.as_str())))
                .collect();
            for (name, j) in ["vl5", "vt10"].iter().zip(spine) {
                push(name.to_string(), j);
            }
        }
        if let Some(tip) = farthest_site(skeleton, h, &read, &is_site, &[]) {
            push("skull_tip".into(), tip);
            push("head_tip".into(), tip);
        }
    }

    // the limbs, and the notes on joints whose names say a role their place does not allow
    for (roles, limbs) in [(&ARM, &arms), (&LEG, &legs)] {
        for (side, limb) in limbs.iter() {
            for (role, joint) in roles.iter().zip(limb.joints) {
                if let Some(j) = joint {
                    for h in role.hanim() {
                        push(format!("{}{h}", side.prefix()), j);
                    }
                }
            }
            let prefix = side.prefix();
            if let Some(j) = limb.joints[3] {
                let (names, avoid): (&[&str], &[&str]) = if roles[0] == Role::Clavicle {
                    (&["hand_tip"], &["thumb"])
                } else {
                    (&["toe_tip", "forefoot_tip"], &[])
                };
                if let Some(tip) = farthest_site(skeleton, j, &read, &is_site, avoid) {
                    for name in names {
                        push(format!("{prefix}{name}"), tip);
                    }
                }
            }
        }
    }
    for (j, w) in read.iter().enumerate() {
        let Some(side) = w.side else { continue };
        // joints below a limb's last joint (toe segments, a hand bone below the wrist) are expected
        let placed = arms.iter().chain(&legs).any(|(_, l)| {
            l.joints.contains(&Some(j))
                || l.joints.iter().rev().flatten().next().is_some_and(|&e| skeleton.is_ancestor_or_self(e, j))
        });
        if placed {
            continue;
        }
        for role in ARM.iter().chain(&LEG) {
            if role_score(*role, &w.words) >= 2.0 {
                let limb = if ARM.contains(role) { "arm" } else { "leg" };
                out.notes.push(format!(
                    "'{}' reads as the {} {} but the {} {} chain has no place for it there: not mapped",
                    skeleton.joint(j).name,
                    side.word(),
                    role.what(),
                    side.word(),
                    limb
                ));
                break;
            }
        }
    }
    out
}

/// Pieces of names shared by most joints of a rig (a vendor prefix such as `CC_Base_`): they say
/// nothing about any one joint. Small rigs have none; sides and body words are never dropped.
fn shared_pieces(skeleton: &Skeleton) -> Vec<String> {
    let n = skeleton.joint_count();
    if n < 8 {
        return Vec::new();
    }
    let mut counts: std::collections::BTreeMap<String, usize> = Default::default();
    for j in skeleton.joints() {
        let mut pieces = tokenize(&j.name);
        pieces.sort();
        pieces.dedup();
        for p in pieces {
            *counts.entry(p).or_default() += 1;
        }
    }
    counts
        .into_iter()
        .filter(|(p, c)| 5 * c > 3 * n && !matches!(p.as_str(), "l" | "r" | "left" | "right"))
        .filter(|(p, _)| !VOCABULARY.contains(&p.as_str()) || p == "base" || p == "bone" || p == "joint")
        .map(|(p, _)| p)
        .collect()
}

/// The end point below `joint` farthest from it in the zero pose, skipping branches whose names hold
/// one of `avoid` (thumbs for the hand tip).
fn farthest_site(
    skeleton: &Skeleton,
    joint: usize,
    read: &[NameWords],
    is_site: &dyn Fn(usize) -> bool,
    avoid: &[&str],
) -> Option<usize> {
    // positions relative to `joint`, in its frame, by walking down the tree (children come after
    // their parents in a skeleton)
    let n = skeleton.joint_count();
    let mut pos: Vec<Option<(DVec3, DQuat)>> = vec![None; n];
    pos[joint] = Some((DVec3::ZERO, DQuat::IDENTITY));
    let mut best: Option<(f64, usize)> = None;
    for j in joint + 1..n {
        let Some(p) = skeleton.joint(j).parent else { continue };
        let Some((pp, pr)) = pos[p] else { continue };
        if read[j].words.iter().any(|w| avoid.contains(&w.as_str()) || w == "jaw" || w == "eye") {
            continue;
        }
        let sj = skeleton.joint(j);
        let here = (pp + pr * sj.offset_m, pr * sj.rest_rotation);
        pos[j] = Some(here);
        if is_site(j) {
            let d = here.0.length();
            if best.is_none_or(|(bd, _)| d > bd) {
                best = Some((d, j));
            }
        }
    }
    best.map(|(_, j)| j)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(name: &str) -> (Option<Side>, Vec<String>) {
        let r = read_name(name, &[]);
        (r.side, r.words)
    }

    #[test]
    fn names_split_into_sides_and_words() {
        let upper_arm = (Some(Side::Left), vec!["upper".to_string(), "arm".to_string()]);
        for name in ["UpperArm_L", "upperarm.L", "L_UpperArm", "LeftUpperArm", "left_upper_arm", "l_upperarm"] {
            assert_eq!(words(name), upper_arm, "{name}");
        }
        assert_eq!(words("mixamorig:RightForeArm"), (Some(Side::Right), vec!["fore".to_string(), "arm".to_string()]));
        assert_eq!(words("l_forearm").1, vec!["forearm"]);
        assert_eq!(words("LHipJoint").1, vec!["hip", "joint"]);
        assert_eq!(words("LThumb"), (Some(Side::Left), vec!["thumb".to_string()]));
        assert_eq!(words("Spine1"), (None, vec!["spine".to_string(), "1".to_string()]));
        assert_eq!(words("rtibia"), (Some(Side::Right), vec!["tibia".to_string()]));
        // a lone r or l is a side only at the start of a piece, and a word that is not a run of
        // known words stays whole
        assert_eq!(words("RL_BoneRoot").0, None);
        assert_eq!(words("lumbar"), (None, vec!["lumbar".to_string()]));
        assert_eq!(words("Larynx").1, vec!["larynx"]);
    }

    #[test]
    fn words_score_the_roles_they_can_mean() {
        let w = |s: &str| read_name(s, &[]).words;
        assert_eq!(role_score(Role::UpperArm, &w("LeftArm")), 1.0);
        assert_eq!(role_score(Role::LowerArm, &w("LeftArm")), 0.0);
        assert_eq!(role_score(Role::Clavicle, &w("Shoulder_L")), 1.0);
        assert_eq!(role_score(Role::UpperArm, &w("Shoulder_L")), 1.0);
        assert_eq!(role_score(Role::UpperArm, &w("UpperArmTwist_L")), 0.0);
        assert_eq!(role_score(Role::LowerLeg, &w("LeftLeg")), 1.0);
        assert_eq!(role_score(Role::UpperLeg, &w("LeftUpLeg")), 2.0);
        assert_eq!(role_score(Role::Foot, &w("LeftToeBase")), 0.0);
        assert_eq!(role_score(Role::Toe, &w("LeftToeBase")), 2.0);
        assert_eq!(role_score(Role::Toe, &w("LeftToe_End")), 0.0);
    }
}
