//! Any rig's names (issue 16, item 9): the recipes' H-Anim names reach a rig that no built-in table
//! knows, through the automatic mapping (name words checked against the chain topology), a user's
//! RON alias map and a skeleton file's `aliases` table; and the sparse recipes run on a renamed CMU
//! clip exactly as on the original (skipped, with a message, without `../shared/data`).

use glam::DVec3;
use primo::eval::{self, EvalOptions};
use primo::skeleton::aliases::{self, NameSource, HANIM_NAMES};
use primo::skeleton::automap;
use primo::skeleton::{Dof, JointSpec, Skeleton};
use std::path::{Path, PathBuf};

/// The body parts of the test rig, in the order the rig's joints are built.
const CLAVICLE: usize = 0;
const UPPER_ARM: usize = 1;
const LOWER_ARM: usize = 2;
const HAND: usize = 3;
const UPPER_LEG: usize = 4;
const LOWER_LEG: usize = 5;
const FOOT: usize = 6;
const TOE: usize = 7;

/// A small humanoid (metres, Y up) whose sided joints are named by `name(part, left)`; the spine is
/// `Hips, Spine, Chest, Neck, Head`, and each chain ends in a `<joint>_end` site.
fn rig(name: &dyn Fn(usize, bool) -> String, legs: bool) -> Skeleton {
    let ball = || vec![Dof::rot_z(None), Dof::rot_x(None), Dof::rot_y(None)];
    let mut specs = vec![
        JointSpec::root("Hips").with_dofs(Dof::free_root()),
        JointSpec::child("Spine", "Hips", DVec3::new(0.0, 0.1, 0.0)).with_dofs(ball()),
        JointSpec::child("Chest", "Spine", DVec3::new(0.0, 0.2, 0.0)).with_dofs(ball()),
        JointSpec::child("Neck", "Chest", DVec3::new(0.0, 0.2, 0.0)).with_dofs(ball()),
        JointSpec::child("Head", "Neck", DVec3::new(0.0, 0.1, 0.0)).with_dofs(ball()),
        JointSpec::child("Head_end", "Head", DVec3::new(0.0, 0.2, 0.0)),
    ];
    for left in [true, false] {
        let x = if left { 1.0 } else { -1.0 };
        let n = |part: usize| name(part, left);
        let arm = [(CLAVICLE, 0.05), (UPPER_ARM, 0.15), (LOWER_ARM, 0.3), (HAND, 0.25)];
        let mut parent = "Chest".to_string();
        for (part, reach) in arm {
            let offset =
                if part == CLAVICLE { DVec3::new(0.03 * x, 0.15, 0.0) } else { DVec3::new(reach * x, 0.0, 0.0) };
            specs.push(JointSpec::child(&n(part), &parent, offset).with_dofs(ball()));
            parent = n(part);
        }
        specs.push(JointSpec::child(&format!("{parent}_end"), &parent, DVec3::new(0.1 * x, 0.0, 0.0)));
        if legs {
            let leg = [(UPPER_LEG, DVec3::new(0.1 * x, -0.05, 0.0)), (LOWER_LEG, DVec3::new(0.0, -0.45, 0.0))];
            let leg = leg.into_iter().chain([(FOOT, DVec3::new(0.0, -0.42, 0.0)), (TOE, DVec3::new(0.0, -0.05, 0.12))]);
            let mut parent = "Hips".to_string();
            for (part, offset) in leg {
                specs.push(JointSpec::child(&n(part), &parent, offset).with_dofs(ball()));
                parent = n(part);
            }
            specs.push(JointSpec::child(&format!("{parent}_end"), &parent, DVec3::new(0.0, 0.0, 0.05)));
        }
    }
    Skeleton::with_name("test rig", primo::skeleton::UpAxis::Y, specs).expect("valid rig")
}

/// The H-Anim names a fully mapped rig answers to, with the joint each must be: `(name, joint name)`.
fn expected(name: &dyn Fn(usize, bool) -> String) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = [
        ("humanoid_root", "Hips"),
        ("sacroiliac", "Hips"),
        ("vl5", "Spine"),
        ("vt10", "Chest"),
        ("vc7", "Neck"),
        ("skullbase", "Head"),
        ("skull_tip", "Head_end"),
        ("head_tip", "Head_end"),
    ]
    .iter()
    .map(|(a, b)| (a.to_string(), b.to_string()))
    .collect();
    for (left, p) in [(true, "l_"), (false, "r_")] {
        let n = |part: usize| name(part, left);
        let parts = [
            ("sternoclavicular", n(CLAVICLE)),
            ("shoulder", n(UPPER_ARM)),
            ("elbow", n(LOWER_ARM)),
            ("wrist", n(HAND)),
            ("hand_tip", format!("{}_end", n(HAND))),
            ("hip", n(UPPER_LEG)),
            ("knee", n(LOWER_LEG)),
            ("ankle", n(FOOT)),
            ("midtarsal", n(TOE)),
            ("metatarsophalangeal", n(TOE)),
            ("toe_tip", format!("{}_end", n(TOE))),
            ("forefoot_tip", format!("{}_end", n(TOE))),
        ];
        out.extend(parts.into_iter().map(|(h, j)| (format!("{p}{h}"), j)));
    }
    out
}

fn check_mapping(convention: &str, skeleton: &Skeleton, expected: &[(String, String)]) {
    for (hanim, joint) in expected {
        let got = skeleton.joint_index(hanim).map(|j| skeleton.joint(j).name.clone());
        assert_eq!(got.as_deref(), Some(joint.as_str()), "{convention}: {hanim}");
    }
}

/// Six spellings of the same parts, and two vocabularies (CMU's and an anatomical one), all map every
/// recipe name to the right joint, with no built-in table involved.
#[test]
fn every_naming_convention_maps_every_recipe_name() {
    let words = ["Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toes"];
    let snake = ["shoulder", "upper_arm", "lower_arm", "hand", "upper_leg", "lower_leg", "foot", "toes"];
    let cmu = ["Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "ToeBase"];
    let anatomy = ["Clavicle", "Shoulder", "Elbow", "Wrist", "Thigh", "Knee", "Ankle", "Ball"];
    // `L_Shoulder` and `l_shoulder` are the H-Anim name itself (names are case-insensitive), and a
    // joint's own name wins over any mapping: these rigs' clavicles must be called something else
    let clavicle = ["Clavicle", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toes"];
    let short = ["clavicle", "upperarm", "lowerarm", "hand", "upperleg", "lowerleg", "foot", "toes"];
    let side = |left: bool, l: &'static str, r: &'static str| if left { l } else { r };
    type Namer = Box<dyn Fn(usize, bool) -> String>;
    let conventions: Vec<(&str, Namer)> = vec![
        ("UpperArm_L", Box::new(move |p, l| format!("{}_{}", words[p], side(l, "L", "R")))),
        ("upperarm.L", Box::new(move |p, l| format!("{}.{}", words[p].to_lowercase(), side(l, "L", "R")))),
        ("L_UpperArm", Box::new(move |p, l| format!("{}_{}", side(l, "L", "R"), clavicle[p]))),
        ("LeftUpperArm", Box::new(move |p, l| format!("{}{}", side(l, "Left", "Right"), words[p]))),
        ("left_upper_arm", Box::new(move |p, l| format!("{}_{}", side(l, "left", "right"), snake[p]))),
        ("l_upperarm", Box::new(move |p, l| format!("{}_{}", side(l, "l", "r"), short[p]))),
        ("LeftArm (CMU words)", Box::new(move |p, l| format!("{}{}", side(l, "Left", "Right"), cmu[p]))),
        ("Elbow_L (anatomy)", Box::new(move |p, l| format!("{}_{}", anatomy[p], side(l, "L", "R")))),
    ];
    for (convention, name) in &conventions {
        let mut skeleton = rig(name.as_ref(), true);
        let mapping = aliases::map_names(&mut skeleton, &[], "").expect("mapping");
        assert!(mapping.unmapped.is_empty(), "{convention}: unmapped {:?}", mapping.unmapped);
        assert!(mapping.notes.is_empty(), "{convention}: {:?}", mapping.notes);
        check_mapping(convention, &skeleton, &expected(name.as_ref()));
        assert!(
            mapping.mapped.iter().all(|(_, _, source)| *source == NameSource::Automatic),
            "{convention}: every name comes from the automatic mapping"
        );
    }
}

/// The place in the tree decides what a word means: a `Shoulder_L` with the elbow as its child is the
/// upper arm (no clavicle), and a `Knee_L` below the foot is no knee (and is reported).
#[test]
fn the_tree_decides_what_a_name_means() {
    let names = |p: usize, l: bool| {
        let part = ["Clavicle", "Shoulder", "Elbow", "Wrist", "Thigh", "Foot", "Knee", "Toe"][p];
        format!("{part}_{}", if l { "L" } else { "R" })
    };
    // built as Clavicle -> Shoulder -> ... and Thigh -> Foot -> Knee -> Toe (slots LOWER_LEG and FOOT
    // hold Foot and Knee)
    let mut skeleton = rig(&names, true);
    let mapping = aliases::map_names(&mut skeleton, &[], "").expect("mapping");
    let name_of = |s: &Skeleton, hanim: &str| s.joint_index(hanim).map(|j| s.joint(j).name.clone());
    assert_eq!(name_of(&skeleton, "l_hip").as_deref(), Some("Thigh_L"));
    assert_eq!(name_of(&skeleton, "l_ankle").as_deref(), Some("Foot_L"));
    assert_eq!(name_of(&skeleton, "l_knee"), None, "a knee below the ankle is not a knee");
    assert!(mapping.unmapped.contains(&"l_knee".to_string()) && mapping.unmapped.contains(&"r_knee".to_string()));
    assert!(mapping.notes.iter().any(|n| n.contains("'Knee_L'")), "{:?}", mapping.notes);

    // no clavicle: the shoulder is the upper arm
    let names = |p: usize, l: bool| {
        let part = ["Shoulder", "Elbow", "Wrist", "Hand", "Thigh", "Shin", "Foot", "Toe"][p];
        format!("{part}_{}", if l { "L" } else { "R" })
    };
    let mut skeleton = rig(&names, true);
    aliases::map_names(&mut skeleton, &[], "").expect("mapping");
    assert_eq!(name_of(&skeleton, "l_shoulder").as_deref(), Some("Shoulder_L"));
    assert_eq!(name_of(&skeleton, "l_elbow").as_deref(), Some("Elbow_L"));
    assert_eq!(name_of(&skeleton, "l_sternoclavicular"), None);
    // `Wrist` then `Hand`: the first is the wrist joint, the H-Anim meaning
    assert_eq!(name_of(&skeleton, "l_wrist").as_deref(), Some("Wrist_L"));
    assert_eq!(name_of(&skeleton, "l_knee").as_deref(), Some("Shin_L"));
}

/// A rig with no legs maps its spine and arms and no leg name, and says which names it lacks.
#[test]
fn a_rig_without_legs_maps_no_leg_names() {
    let names = |p: usize, l: bool| {
        let part = ["Shoulder", "UpperArm", "LowerArm", "Hand", "-", "-", "-", "-"][p];
        format!("{part}_{}", if l { "L" } else { "R" })
    };
    let mut skeleton = rig(&names, false);
    let mapping = aliases::map_names(&mut skeleton, &[], "").expect("mapping");
    for side in ["l_", "r_"] {
        for leg in ["hip", "knee", "ankle", "midtarsal", "metatarsophalangeal", "toe_tip", "forefoot_tip"] {
            let name = format!("{side}{leg}");
            assert!(skeleton.joint_index(&name).is_none(), "{name} mapped on a rig without legs");
            assert!(mapping.unmapped.contains(&name), "{name} is reported as not mapped");
        }
    }
    assert_eq!(mapping.unmapped.len(), 14);
    let expected: Vec<(String, String)> =
        expected(&names).into_iter().filter(|(h, _)| !mapping.unmapped.contains(h)).collect();
    check_mapping("no legs", &skeleton, &expected);
    assert_eq!(skeleton.joint_index("humanoid_root"), skeleton.joint_index("Hips"), "the root by its name");
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("primo_rig_names_{tag}_{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// A user's RON map goes before the automatic mapping, a skeleton file's `aliases` table is read, and
/// either naming a joint the rig lacks is an error that says so.
#[test]
fn user_maps_go_first_and_name_what_is_wrong() {
    let names = |p: usize, l: bool| {
        let part = ["Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toes"][p];
        format!("{part}_{}", if l { "L" } else { "R" })
    };
    let dir = temp_dir("user");
    // the user says the chest is the lowest spine joint: it wins over the automatic vl5 = Spine
    let file = dir.join("map.ron");
    std::fs::write(&file, "// my rig\n{\n    \"Chest\": \"vl5\",\n    \"Toes_L\": [\"l_midtarsal\", \"my_toe\"],\n}\n")
        .expect("write");
    let pairs = aliases::load_alias_file(&file).expect("RON alias file");
    let mut skeleton = rig(&names, true);
    let mapping = aliases::map_names(&mut skeleton, &pairs, "map.ron").expect("mapping");
    assert_eq!(skeleton.joint_index("vl5"), skeleton.joint_index("Chest"));
    assert_eq!(skeleton.joint_index("my_toe"), skeleton.joint_index("Toes_L"));
    assert_eq!(skeleton.joint_index("vt10"), skeleton.joint_index("Chest"), "the automatic mapping still fills vt10");
    let source = |name: &str| mapping.mapped.iter().find(|(n, _, _)| n == name).map(|(_, _, s)| s.clone());
    assert_eq!(source("vl5"), Some(NameSource::UserFile("map.ron".into())));
    assert_eq!(source("my_toe"), Some(NameSource::UserFile("map.ron".into())));
    assert_eq!(source("vc7"), Some(NameSource::Automatic));

    std::fs::write(&file, "{ \"Chset\": \"vl5\" }").expect("write");
    let pairs = aliases::load_alias_file(&file).expect("parses");
    let err = aliases::map_names(&mut rig(&names, true), &pairs, "map.ron").expect_err("no such joint");
    assert!(matches!(&err, aliases::AliasError::UnknownJoint { joint, .. } if joint == "Chset"), "{err:?}");
    let err = err.to_string();
    assert!(err.contains("map.ron") && err.contains("Chset"), "{err}");
    std::fs::write(&file, "{ \"Chest\": 3 }").expect("write");
    let err = aliases::load_alias_file(&file).expect_err("not a name");
    assert!(matches!(err, aliases::AliasError::Syntax { line: 1, .. }), "{err:?}");
    let err = err.to_string();
    assert!(err.contains("map.ron") && err.contains("line 1"), "{err}");

    // a skeleton file's table, from joint name to H-Anim name
    let text = primo::skeleton::file::skeleton_to_ron(&rig(&names, true));
    let with_table = |table: &str| {
        format!("{},\n    aliases: {table},\n)", text.trim_end().trim_end_matches(')').trim_end().trim_end_matches(','))
    };
    let skeleton = primo::skeleton::file::parse_skeleton_ron(&with_table(
        "{ \"Neck\": \"vc7\", \"Head\": [\"skullbase\", \"my_head\"] }",
    ))
    .expect("skeleton with an aliases table");
    assert_eq!(skeleton.joint_index("my_head"), skeleton.joint_index("Head"));
    assert_eq!(skeleton.joint_index("vc7"), skeleton.joint_index("Neck"));
    let err =
        primo::skeleton::file::parse_skeleton_ron(&with_table("{ \"Nekc\": \"vc7\" }")).expect_err("no such joint");
    assert!(err.to_string().contains("Nekc"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `primo inspect --aliases` prints each name's joint and rule, and what it could not map.
#[test]
fn inspect_prints_the_mapping() {
    let names = |p: usize, l: bool| {
        let part = ["Shoulder", "UpperArm", "LowerArm", "Hand", "-", "-", "-", "-"][p];
        format!("{part}_{}", if l { "L" } else { "R" })
    };
    let dir = temp_dir("inspect");
    let skeleton_file = dir.join("rig.ron");
    std::fs::write(&skeleton_file, primo::skeleton::file::skeleton_to_ron(&rig(&names, false))).expect("write");
    let map = dir.join("map.ron");
    std::fs::write(&map, "{ \"Chest\": \"vl5\" }").expect("write");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_primo"))
        .arg("inspect")
        .arg(&skeleton_file)
        .arg("--aliases")
        .arg(&map)
        .output()
        .expect("primo runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    let line =
        |name: &str| text.lines().find(|l| l.trim_start().starts_with(&format!("{name} "))).unwrap_or("").to_string();
    assert!(line("vl5").contains("Chest") && line("vl5").contains("user file"), "{text}");
    assert!(line("l_elbow").contains("LowerArm_L") && line("l_elbow").contains("automatic"), "{text}");
    let missing = text.lines().find(|l| l.contains("not mapped:")).unwrap_or("");
    assert!(missing.contains("l_knee") && !missing.contains("l_elbow"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

// ----- a renamed CMU clip ------------------------------------------------------------------------

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipping: ../shared/data not found");
        None
    }
}

/// CMU 01_01's joints renamed into the convention of issue 16, item 9 (the joints not listed keep
/// their CMU names: `LHipJoint`, `Spine1`, `Neck1`, the fingers).
const RENAMES: &[(&str, &str)] = &[
    ("LowerBack", "Spine"),
    ("Spine", "Chest"),
    ("LeftShoulder", "Shoulder_L"),
    ("LeftArm", "UpperArm_L"),
    ("LeftForeArm", "LowerArm_L"),
    ("LeftHand", "Hand_L"),
    ("LeftUpLeg", "UpperLeg_L"),
    ("LeftLeg", "LowerLeg_L"),
    ("LeftFoot", "Foot_L"),
    ("LeftToeBase", "Toes_L"),
    ("RightShoulder", "Shoulder_R"),
    ("RightArm", "UpperArm_R"),
    ("RightForeArm", "LowerArm_R"),
    ("RightHand", "Hand_R"),
    ("RightUpLeg", "UpperLeg_R"),
    ("RightLeg", "LowerLeg_R"),
    ("RightFoot", "Foot_R"),
    ("RightToeBase", "Toes_R"),
];

/// Renames the `ROOT` / `JOINT` lines of BVH text (whole names only).
fn renamed_bvh(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.split_inclusive('\n') {
        let trimmed = line.trim_start();
        let keyword = ["JOINT ", "ROOT "].into_iter().find(|k| trimmed.starts_with(k));
        if let Some(k) = keyword {
            let name = trimmed[k.len()..].trim();
            if let Some((_, new)) = RENAMES.iter().find(|(old, _)| *old == name) {
                let indent = &line[..line.len() - trimmed.len()];
                out.push_str(&format!("{indent}{k}{new}\n"));
                continue;
            }
        }
        out.push_str(line);
    }
    out
}

/// The renamed clip is refused by every built-in table, mapped automatically to exactly the joints
/// the CMU table picks on the original, and `six_point` and `vr_three_point` give the same MPJPE on
/// both (within 1e-6 cm).
#[test]
fn sparse_recipes_run_unchanged_on_a_renamed_cmu_clip() {
    let Some(data) = data_dir() else { return };
    let path = data.join("bvh/cmu_01_01.bvh");
    let text = std::fs::read_to_string(&path).expect("read cmu_01_01.bvh");
    let units = eval::suite::CMU_UNITS_M;
    let original = primo::recordings::bvh::read_bvh_str(&text, units, &path).expect("original clip");
    let renamed = primo::recordings::bvh::read_bvh_str(&renamed_bvh(&text), units, Path::new("renamed.bvh"))
        .expect("renamed clip");
    assert!(renamed.skeleton.joint_index("UpperArm_L").is_some() && renamed.skeleton.joint_index("LeftArm").is_none());

    let (mut a, mut b) = (original.skeleton.clone(), renamed.skeleton.clone());
    assert_eq!(aliases::builtin_aliases_for(&b).1, None, "no built-in table fits the renamed rig");
    aliases::map_names(&mut a, &[], "").expect("original mapping");
    let mapping = aliases::map_names(&mut b, &[], "").expect("renamed mapping");
    assert!(mapping.notes.is_empty(), "{:?}", mapping.notes);
    let expected = [
        ("humanoid_root", "Hips"),
        ("sacroiliac", "Hips"),
        ("vl5", "Spine"),
        ("vt10", "Chest"),
        ("vc7", "Neck"),
        ("skullbase", "Head"),
        ("skull_tip", "Head_end"),
        ("l_sternoclavicular", "Shoulder_L"),
        ("l_shoulder", "UpperArm_L"),
        ("l_elbow", "LowerArm_L"),
        ("l_wrist", "Hand_L"),
        ("l_hand_tip", "LFingers_end"),
        ("l_hip", "UpperLeg_L"),
        ("l_knee", "LowerLeg_L"),
        ("l_ankle", "Foot_L"),
        ("l_metatarsophalangeal", "Toes_L"),
        ("l_toe_tip", "Toes_L_end"),
        ("r_shoulder", "UpperArm_R"),
        ("r_wrist", "Hand_R"),
        ("r_ankle", "Foot_R"),
    ];
    for (hanim, joint) in expected {
        let got = b.joint_index(hanim).map(|j| b.joint(j).name.clone());
        assert_eq!(got.as_deref(), Some(joint), "{hanim}");
    }
    // every recipe name goes to the same joint (the same index) as the CMU table's on the original
    for hanim in HANIM_NAMES {
        assert_eq!(b.joint_index(hanim), a.joint_index(hanim), "{hanim}");
    }

    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for recipe in ["six_point.rhai", "vr_three_point.rhai"] {
        let r = eval::suite::RECIPES.iter().find(|r| r.file.ends_with(recipe)).expect("recipe in the suite");
        let options = EvalOptions { sensors: r.sensors.into(), frames: Some(240), ..EvalOptions::default() };
        let run = |clip| eval::evaluate(clip, &root.join(r.file), &[root.join("scripts")], &options).expect("evaluate");
        let (on_original, on_renamed) = (run(&original).prioritized, run(&renamed).prioritized);
        eprintln!(
            "{recipe}, cmu_01_01, 240 frames: MPJPE {:.6} cm (original) and {:.6} cm (renamed)",
            on_original.mpjpe_cm, on_renamed.mpjpe_cm
        );
        assert_eq!(on_renamed.recipe_errors, 0);
        assert!(on_original.mpjpe_cm.is_finite() && on_original.mpjpe_cm > 0.0);
        assert!((on_original.mpjpe_cm - on_renamed.mpjpe_cm).abs() < 1e-6, "{recipe}");
        assert!((on_original.rotation_deg - on_renamed.rotation_deg).abs() < 1e-6, "{recipe}");
    }
}

/// On the rigs the built-in tables were written for (CMU BVH, CMU ASF, the 101-joint CC game rig),
/// the automatic mapping, run as if no table existed, picks the table's joint for every name the
/// table maps, maps nothing the table leaves out (the CC rig's zero-length tips), and has nothing to
/// report.
#[test]
fn the_automatic_mapping_agrees_with_every_built_in_table_on_its_rig() {
    let Some(data) = data_dir() else { return };
    let bvh = |f: &str, units: f64| primo::recordings::bvh::read_bvh(&data.join(f), units).expect("clip").skeleton;
    let rigs = [
        ("CMU BVH", bvh("bvh/cmu_01_01.bvh", eval::suite::CMU_UNITS_M)),
        ("CMU ASF", primo::recordings::asf::read_asf(&data.join("amc/01.asf"), None).expect("asf")),
        ("CC", bvh("bvh/cmu_02_01_walk_ccrig.bvh", 0.01)),
    ];
    for (rig, skeleton) in rigs {
        let (table, name) = aliases::builtin_aliases_for(&skeleton);
        assert!(name.is_some() && !table.is_empty(), "{rig}: a table fits");
        let auto = automap::automatic_names(&skeleton);
        assert!(auto.notes.is_empty(), "{rig}: {:?}", auto.notes);
        for hanim in HANIM_NAMES {
            let by_table = table.iter().find(|(a, _)| a == hanim).map(|(_, j)| j.clone());
            let by_words = auto.pairs.iter().find(|(a, _)| a == hanim).map(|(_, j)| skeleton.joint(*j).name.clone());
            assert_eq!(by_words, by_table, "{rig}: {hanim}");
        }
    }
}
