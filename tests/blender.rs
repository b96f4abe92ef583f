//! primo's BVH as real importers see it.
//!
//! - the written file: three rotation channels (ZYX) on every joint, six on the root, End Sites for
//!   leaves; read back, every joint of the default humanoid is where it was (1e-6 m);
//! - Blender (headless) imports the BVH and the glTF of a short `primo run` of the bundled sample, and
//!   its bone heads match primo's positions CSV within 1 mm on several frames. Skips with a message
//!   when Blender (or the numpy its glTF importer needs) is missing, except under CI (the `CI` variable
//!   set), where that is a failure.

use glam::{DMat3, DVec3};
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::recordings::bvh;
use primo::skeleton::{Skeleton, UpAxis};
use primo::Posture;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("primo_blender_{}_{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn humanoid() -> Skeleton {
    primo::recordings::skeleton_files::load_skeleton(None, None).unwrap()
}

fn fk_of(s: &Skeleton, p: &Posture) -> FkBuffer {
    let mut fk = FkBuffer::new(s);
    forward_kinematics(s, p, &mut fk);
    fk
}

/// Postures that move every degree of freedom through a wide range (up to ±1.4 rad, past 90° of
/// hip flexion, so the decomposition meets its gimbal region), root translations in metres.
fn sweeping_postures(s: &Skeleton, n: usize) -> Vec<Posture> {
    (0..n)
        .map(|k| Posture {
            q: (0..s.dof_count()).map(|i| 1.4 * ((k as f64) * 0.173 + (i as f64) * 1.7).sin()).collect(),
        })
        .collect()
}

#[test]
fn humanoid_bvh_has_three_rotations_per_joint_and_reads_back_in_place() {
    let s = humanoid();
    let mut postures = sweeping_postures(&s, 120);
    postures[0] = Posture::rest(&s);
    let dir = temp_dir("round_trip");
    let path = dir.join("humanoid.bvh");
    bvh::write_bvh(&path, &s, &postures, 120.0).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    // Every CHANNELS line is the root's six or three rotations in one order, optionally after positions.
    let channel_lines: Vec<&str> = text.lines().map(str::trim).filter(|l| l.starts_with("CHANNELS")).collect();
    let leaves = s.joints().iter().enumerate().filter(|&(j, x)| x.dofs.is_empty() && s.children(j).is_empty()).count();
    assert_eq!(channel_lines.len(), s.joint_count() - leaves);
    assert_eq!(channel_lines[0], "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation");
    for line in &channel_lines[1..] {
        assert_eq!(*line, "CHANNELS 3 Zrotation Yrotation Xrotation");
    }
    assert_eq!(text.matches("End Site").count(), leaves);

    let back = bvh::read_bvh(&path, 1.0).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(back.postures.len(), postures.len());
    let order = bvh::bvh_joint_order(&s);
    let mut worst: f64 = 0.0;
    for (p, pb) in postures.iter().zip(&back.postures) {
        let (fa, fb) = (fk_of(&s, p), fk_of(&back.skeleton, pb));
        for (k, &j) in order.iter().enumerate() {
            worst = worst.max((fa.joint_position(j) - fb.joint_position(k)).length());
        }
    }
    eprintln!("humanoid BVH round trip: {} frames, largest joint position error {worst:.2e} m", postures.len());
    assert!(worst < 1e-6, "{worst} m");
}

#[test]
fn imported_cmu_clip_reads_back_in_place() {
    let path = root().join("../shared/data/bvh/cmu_01_01.bvh");
    if !path.is_file() {
        eprintln!("skipped: {} not found", path.display());
        return;
    }
    let units_m = 0.0254 / 0.45; // CMU units
    let clip = bvh::read_bvh(&path, units_m).unwrap();
    let frames = &clip.postures[..400];
    let dir = temp_dir("cmu");
    let out = dir.join("cmu.bvh");
    bvh::write_bvh(&out, &clip.skeleton, frames, clip.rate_hz).unwrap();
    let back = bvh::read_bvh(&out, 1.0).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    let order = bvh::bvh_joint_order(&clip.skeleton);
    let mut worst: f64 = 0.0;
    for (p, pb) in frames.iter().zip(&back.postures) {
        let (fa, fb) = (fk_of(&clip.skeleton, p), fk_of(&back.skeleton, pb));
        for (k, &j) in order.iter().enumerate() {
            worst = worst.max((fa.joint_position(j) - fb.joint_position(k)).length());
        }
    }
    eprintln!("CMU 01_01 BVH round trip: {} frames, largest joint position error {worst:.2e} m", frames.len());
    assert!(worst < 1e-6, "{worst} m");
}

/// The import script: prints `HEAD <frame> <bone> x y z` (Blender world, metres) on the given
/// frames of the file's animation (frame 0 = the file's first frame).
const BLENDER_SCRIPT: &str = r#"
import builtins, sys, bpy

# Debian's Blender 3.4 BVH importer opens its file with mode 'rU', which its Python 3.11 refuses:
# a packaging bug of that Blender, worked around here by dropping the 'U'.
_open = builtins.open
def _open_without_u(file, mode="r", *args, **kwargs):
    if isinstance(mode, str):
        mode = mode.replace("U", "")
    return _open(file, mode, *args, **kwargs)
builtins.open = _open_without_u

# Its glTF importer uses `numpy.bool`, an alias that Debian 12's numpy 1.24 no longer has (another
# packaging mismatch): restored as the builtin it stood for.
import numpy
if not hasattr(numpy, "bool"):
    numpy.bool = bool

kind, path, frames, fps = sys.argv[sys.argv.index("--") + 1:]
frames = [int(f) for f in frames.split(",")]
scene = bpy.context.scene
scene.render.fps = int(fps)
scene.render.fps_base = 1.0
if kind == "bvh":
    # primo writes the recording's axes; forward Y and up Z make Blender's axis conversion the identity.
    bpy.ops.import_anim.bvh(filepath=path, axis_forward="Y", axis_up="Z", global_scale=1.0, frame_start=1,
                            use_fps_scale=False, update_scene_duration=True, rotate_mode="NATIVE")
else:
    bpy.ops.import_scene.gltf(filepath=path)
armatures = [o for o in scene.objects if o.type == "ARMATURE"]
if len(armatures) != 1:
    print("ERROR armatures", len(armatures))
    sys.exit(3)
arm = armatures[0]
start = arm.animation_data.action.frame_range[0]
for f in frames:
    scene.frame_set(int(round(start + f)))
    for bone in arm.pose.bones:
        p = arm.matrix_world @ bone.head
        print("HEAD", f, bone.name, repr(p.x), repr(p.y), repr(p.z))
"#;

/// Why Blender cannot run here, if it cannot (a failure under CI).
fn blender_or_skip(test: &str) -> Option<PathBuf> {
    let blender = std::env::var_os("BLENDER").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("blender"));
    let ok = Command::new(&blender).args(["-b", "--version"]).output().map(|o| o.status.success()).unwrap_or(false);
    if ok {
        return Some(blender);
    }
    let why = format!("{} not found (apt-get install --no-install-recommends blender)", blender.display());
    if std::env::var_os("CI").is_some() {
        panic!("the Blender test cannot run under CI: {why}");
    }
    eprintln!("skipped: {test}: {why}");
    None
}

/// Bone heads Blender reports: (frame, bone) -> position.
fn blender_heads(
    blender: &Path,
    dir: &Path,
    kind: &str,
    file: &Path,
    frames: &[usize],
    fps: u32,
) -> HashMap<(usize, String), DVec3> {
    let script = dir.join("import.py");
    std::fs::write(&script, BLENDER_SCRIPT).unwrap();
    let frames_arg = frames.iter().map(|f| f.to_string()).collect::<Vec<_>>().join(",");
    let out = Command::new(blender)
        .args(["-b", "--factory-startup", "--python-exit-code", "2", "--python"])
        .arg(&script)
        .arg("--")
        .args([kind, file.to_str().unwrap(), &frames_arg, &fps.to_string()])
        .output()
        .expect("blender runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "blender failed on {}:\n{stdout}\n{}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let mut heads = HashMap::new();
    for line in stdout.lines().filter(|l| l.starts_with("HEAD ")) {
        let w: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(w.len(), 6, "{line}");
        let v = |i: usize| w[i].parse::<f64>().unwrap();
        heads.insert((w[1].parse().unwrap(), w[2].to_string()), DVec3::new(v(3), v(4), v(5)));
    }
    heads
}

/// primo's positions CSV: (frame, joint) -> position.
fn positions_csv(path: &Path) -> HashMap<(usize, String), DVec3> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let mut out = HashMap::new();
    for line in lines {
        let v: Vec<&str> = line.split(',').collect();
        let frame: usize = v[0].parse().unwrap();
        for (c, name) in header.iter().enumerate().skip(2).step_by(3) {
            let joint = name.trim_end_matches("_x").to_string();
            let p = |k: usize| v[c + k].parse::<f64>().unwrap();
            out.insert((frame, joint), DVec3::new(p(0), p(1), p(2)));
        }
    }
    out
}

/// Compares Blender's bone heads, turned by `to_blender`, with primo's positions; returns the
/// largest difference and how many points were compared.
fn compare(
    heads: &HashMap<(usize, String), DVec3>,
    primo: &HashMap<(usize, String), DVec3>,
    to_blender: DMat3,
    what: &str,
) -> (f64, usize) {
    let mut worst: f64 = 0.0;
    let mut n = 0;
    for ((frame, bone), &p) in heads {
        let expected =
            primo.get(&(*frame, bone.clone())).unwrap_or_else(|| panic!("{what}: bone {bone} is no joint of the CSV"));
        let d = (p - to_blender * *expected).length();
        assert!(d < 1e-3, "{what}: frame {frame}, {bone}: Blender {p}, primo {} ({d} m)", to_blender * *expected);
        worst = worst.max(d);
        n += 1;
    }
    (worst, n)
}

#[test]
fn blender_imports_the_bvh_and_the_gltf_of_a_run() {
    let Some(blender) = blender_or_skip("blender_imports_the_bvh_and_the_gltf_of_a_run") else { return };
    let dir = temp_dir("import");
    let (bvh_path, csv_path, glb_path) = (dir.join("run.bvh"), dir.join("run.csv"), dir.join("run.glb"));
    let out = Command::new(env!("CARGO_BIN_EXE_primo"))
        .current_dir(root())
        .args(["run", "--quiet", "--frames", "200", "--bvh"])
        .arg(&bvh_path)
        .arg("--positions")
        .arg(&csv_path)
        .arg("--gltf")
        .arg(&glb_path)
        .output()
        .unwrap();
    assert!(out.status.success(), "primo run failed: {}", String::from_utf8_lossy(&out.stderr));
    let primo = positions_csv(&csv_path);
    let rate = bvh::read_bvh(&bvh_path, 1.0).unwrap().rate_hz.round() as u32;
    let frames = [0, 37, 111, 199];

    let heads = blender_heads(&blender, &dir, "bvh", &bvh_path, &frames, rate);
    // End Sites are bone tails in Blender, so every other joint is a bone.
    let s = humanoid();
    let bones = s.joints().iter().enumerate().filter(|&(j, x)| !x.dofs.is_empty() || !s.children(j).is_empty()).count();
    assert_eq!(heads.len(), bones * frames.len(), "{:?}", heads.keys().take(5).collect::<Vec<_>>());
    let (worst, n) = compare(&heads, &primo, DMat3::IDENTITY, "BVH");
    eprintln!("Blender BVH import: {n} bone heads on frames {frames:?}, largest difference {worst:.2e} m");

    // glTF: primo's Z-up world turned to glTF's Y up, which Blender turns to its Z up.
    let heads = blender_heads(&blender, &dir, "gltf", &glb_path, &frames, rate);
    assert_eq!(heads.len(), s.joint_count() * frames.len());
    let gltf_to_blender = DMat3::from_cols(DVec3::X, DVec3::Z, -DVec3::Y);
    let to_blender = gltf_to_blender * primo::sinks::gltf::gltf_from_world(UpAxis::Z);
    let (worst, n) = compare(&heads, &primo, to_blender, "glTF");
    eprintln!("Blender glTF import: {n} bone heads on frames {frames:?}, largest difference {worst:.2e} m");
    std::fs::remove_dir_all(&dir).ok();
}
