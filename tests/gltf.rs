//! glTF 2.0 export (`primo run --gltf`, `primo convert CLIP.bvh OUT.glb`).
//!
//! - the GLB is decoded here (container, JSON, binary chunk, accessors) and its nodes, animated, are
//!   where primo's forward kinematics puts the joints, turned to glTF's Y up (1e-5 m), on the default
//!   humanoid (Z up) and on an imported CMU clip (Y up);
//! - the Khronos glTF-Validator (npm `gltf-validator`, pinned in web/package-lock.json) finds no
//!   error in the files of a run and of a conversion. Skips with a message when node or
//!   `web/node_modules/gltf-validator` is missing, except under CI (the `CI` variable set).

use glam::{DMat3, DMat4, DQuat, DVec3};
use gltf_json as json;
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::recordings::bvh;
use primo::sinks::gltf::{glb_bytes, gltf_from_world};
use primo::skeleton::{Skeleton, UpAxis};
use primo::Posture;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("primo_gltf_{}_{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A GLB split into its JSON and binary chunks, checking the container on the way.
fn split_glb(bytes: &[u8]) -> (json::Root, Vec<u8>) {
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap()) as usize;
    assert_eq!(&bytes[0..4], b"glTF");
    assert_eq!(u32_at(4), 2, "version");
    assert_eq!(u32_at(8), bytes.len(), "length in the header");
    let json_len = u32_at(12);
    assert_eq!(&bytes[16..20], b"JSON");
    assert_eq!(json_len % 4, 0);
    let json_text = &bytes[20..20 + json_len];
    let bin_at = 20 + json_len;
    let bin_len = u32_at(bin_at);
    assert_eq!(&bytes[bin_at + 4..bin_at + 8], b"BIN\0");
    assert_eq!(bin_len % 4, 0);
    assert_eq!(bin_at + 8 + bin_len, bytes.len());
    let root = json::Root::from_slice(json_text).expect("the JSON chunk is a glTF document");
    (root, bytes[bin_at + 8..].to_vec())
}

/// The floats of an accessor (every float accessor of primo's files is tightly packed).
fn floats(root: &json::Root, bin: &[u8], accessor: json::Index<json::Accessor>) -> Vec<f32> {
    let a = &root.accessors[accessor.value()];
    let view = &root.buffer_views[a.buffer_view.unwrap().value()];
    let start = view.byte_offset.map_or(0, |o| o.0 as usize) + a.byte_offset.map_or(0, |o| o.0 as usize);
    let data = &bin[start..start + view.byte_length.0 as usize];
    data.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}

/// World position of every node (by index) at keyframe `k` of the file's animation.
fn node_positions(root: &json::Root, bin: &[u8], k: usize) -> Vec<DVec3> {
    let n = root.nodes.len();
    let mut local: Vec<(DQuat, DVec3)> = root
        .nodes
        .iter()
        .map(|node| {
            let r = node.rotation.as_ref().map_or([0.0, 0.0, 0.0, 1.0], |q| q.0);
            let t = node.translation.unwrap_or([0.0; 3]);
            (
                DQuat::from_xyzw(r[0] as f64, r[1] as f64, r[2] as f64, r[3] as f64),
                DVec3::new(t[0] as f64, t[1] as f64, t[2] as f64),
            )
        })
        .collect();
    let animation = &root.animations[0];
    for channel in &animation.channels {
        let sampler = &animation.samplers[channel.sampler.value()];
        let values = floats(root, bin, sampler.output);
        let node = channel.target.node.value();
        match channel.target.path {
            json::validation::Checked::Valid(json::animation::Property::Rotation) => {
                let v = &values[4 * k..4 * k + 4];
                local[node].0 = DQuat::from_xyzw(v[0] as f64, v[1] as f64, v[2] as f64, v[3] as f64);
            }
            json::validation::Checked::Valid(json::animation::Property::Translation) => {
                let v = &values[3 * k..3 * k + 3];
                local[node].1 = DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            }
            _ => panic!("unexpected channel"),
        }
    }
    let mut parent = vec![None; n];
    for (i, node) in root.nodes.iter().enumerate() {
        for c in node.children.iter().flatten() {
            parent[c.value()] = Some(i);
        }
    }
    // Nodes in an order with parents first (primo writes them so; checked).
    let mut world = vec![DMat4::IDENTITY; n];
    for i in 0..n {
        let m = DMat4::from_rotation_translation(local[i].0, local[i].1);
        world[i] = match parent[i] {
            Some(p) => {
                assert!(p < i, "node {i} comes before its parent {p}");
                world[p] * m
            }
            None => m,
        };
    }
    world.iter().map(|m| m.w_axis.truncate()).collect()
}

/// Decodes the GLB of `postures` and compares every joint node with primo's forward kinematics on
/// `frames`; returns the largest difference in metres.
fn check_against_fk(s: &Skeleton, postures: &[Posture], rate_hz: f64, up: UpAxis, frames: &[usize]) -> f64 {
    let bytes = glb_bytes(s, postures, rate_hz, up).unwrap();
    let (root, bin) = split_glb(&bytes);
    assert_eq!(root.animations.len(), 1);
    let sampler = &root.animations[0].samplers[0];
    let times = floats(&root, &bin, sampler.input);
    assert_eq!(times.len(), postures.len());
    assert!((times[postures.len() - 1] as f64 - (postures.len() - 1) as f64 / rate_hz).abs() < 1e-5);
    // Every joint with a rotation has its own rotation channel; the root also a translation.
    let names: Vec<_> = root.nodes.iter().map(|n| n.name.clone().unwrap_or_default()).collect();
    for (j, joint) in s.joints().iter().enumerate() {
        assert_eq!(names[j], joint.name);
    }
    assert_eq!(root.skins.len(), 1);
    assert_eq!(root.skins[0].joints.len(), s.joint_count());
    let to_gltf = gltf_from_world(up);
    let mut fk = FkBuffer::new(s);
    let mut worst: f64 = 0.0;
    for &k in frames {
        forward_kinematics(s, &postures[k], &mut fk);
        let nodes = node_positions(&root, &bin, k);
        for (j, node) in nodes.iter().enumerate().take(s.joint_count()) {
            let expected = to_gltf * fk.joint_position(j);
            let d = (*node - expected).length();
            assert!(d < 1e-5, "frame {k}, {}: glTF {node} primo {expected} ({d} m)", s.joint(j).name);
            worst = worst.max(d);
        }
    }
    worst
}

#[test]
fn gltf_nodes_follow_forward_kinematics_on_the_humanoid() {
    let s = primo::recordings::skeleton_files::load_skeleton(None, None).unwrap();
    let postures: Vec<Posture> = (0..90)
        .map(|k| Posture {
            q: (0..s.dof_count())
                .map(|i| {
                    if i < 3 {
                        0.3 * (k as f64 * 0.05 + i as f64).sin()
                    } else {
                        1.2 * ((k as f64) * 0.21 + (i as f64) * 1.3).sin()
                    }
                })
                .collect(),
        })
        .collect();
    let worst = check_against_fk(&s, &postures, 120.0, UpAxis::Z, &[0, 1, 45, 89]);
    eprintln!("humanoid glTF: largest node position difference {worst:.2e} m");
    // Z up becomes Y up, and the humanoid's forward (+Y) becomes glTF's forward (+Z).
    let r = gltf_from_world(UpAxis::Z);
    assert!((r * DVec3::Z - DVec3::Y).length() < 1e-12 && (r * DVec3::Y - DVec3::Z).length() < 1e-12);
    assert!((r.determinant() - 1.0).abs() < 1e-12);
    assert_eq!(gltf_from_world(UpAxis::Y), DMat3::IDENTITY);
    assert!((gltf_from_world(UpAxis::X) * DVec3::X - DVec3::Y).length() < 1e-12);
}

#[test]
fn gltf_nodes_follow_forward_kinematics_on_a_cmu_clip() {
    let path = root().join("../shared/data/bvh/cmu_01_01.bvh");
    if !path.is_file() {
        eprintln!("skipped: {} not found", path.display());
        return;
    }
    let clip = bvh::read_bvh(&path, 0.0254 / 0.45).unwrap();
    let up = primo::rig::guess_up_axis(&clip.skeleton, &clip.postures[0]);
    assert_eq!(up, UpAxis::Y);
    let frames = &clip.postures[..600];
    let worst = check_against_fk(&clip.skeleton, frames, clip.rate_hz, up, &[0, 250, 599]);
    eprintln!("CMU 01_01 glTF: largest node position difference {worst:.2e} m");
}

#[test]
fn an_empty_clip_is_a_rest_pose_without_animation() {
    let s = primo::recordings::skeleton_files::load_skeleton(None, None).unwrap();
    let (root, _) = split_glb(&glb_bytes(&s, &[], 60.0, UpAxis::Z).unwrap());
    assert!(root.animations.is_empty());
    assert_eq!(root.nodes.len(), s.joint_count() + 1); // the joints and the body
    assert!(glb_bytes(&s, &[Posture { q: vec![0.0; 2] }], 60.0, UpAxis::Z)
        .unwrap_err()
        .to_string()
        .contains("frame 0"));
}

/// Runs the Khronos validator on `file`: (errors, warnings, the report's issue messages).
fn validate(file: &Path) -> (u64, u64, String) {
    let script = r#"
const validator = require("gltf-validator");
const fs = require("fs");
const bytes = new Uint8Array(fs.readFileSync(process.env.GLB_PATH));
validator.validateBytes(bytes, { maxIssues: 50 }).then(
  (report) => console.log(JSON.stringify(report.issues)),
  (error) => { console.error(String(error)); process.exit(2); });
"#;
    let out = Command::new("node")
        .current_dir(root().join("web"))
        .args(["-e", script])
        .env("GLB_PATH", file)
        .output()
        .expect("node runs");
    assert!(out.status.success(), "validator failed: {}", String::from_utf8_lossy(&out.stderr));
    let issues: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the validator prints JSON");
    let count = |k: &str| issues[k].as_u64().unwrap_or(u64::MAX);
    (count("numErrors"), count("numWarnings"), issues["messages"].to_string())
}

fn node_or_skip(test: &str) -> bool {
    let why = if !root().join("web/node_modules/gltf-validator").is_dir() {
        Some("web/node_modules/gltf-validator missing (npm ci --prefix web)".to_string())
    } else {
        match Command::new("node").arg("--version").output() {
            Ok(o) if o.status.success() => None,
            _ => Some("node not found (apt-get install nodejs npm)".to_string()),
        }
    };
    match why {
        None => true,
        Some(why) if std::env::var_os("CI").is_some() => panic!("the glTF validator test cannot run under CI: {why}"),
        Some(why) => {
            eprintln!("skipped: {test}: {why}");
            false
        }
    }
}

#[test]
fn gltf_validator_finds_no_errors() {
    if !node_or_skip("gltf_validator_finds_no_errors") {
        return;
    }
    let dir = temp_dir("validate");
    let run_glb = dir.join("run.glb");
    let out = Command::new(env!("CARGO_BIN_EXE_primo"))
        .current_dir(root())
        .args(["run", "--quiet", "--frames", "200", "--gltf"])
        .arg(&run_glb)
        .output()
        .unwrap();
    assert!(out.status.success(), "primo run failed: {}", String::from_utf8_lossy(&out.stderr));
    let mut files = vec![run_glb];
    let cmu = root().join("../shared/data/bvh/cmu_01_01.bvh");
    if cmu.is_file() {
        let glb = dir.join("cmu.glb");
        let out = Command::new(env!("CARGO_BIN_EXE_primo"))
            .args(["convert", "--units", "0.05644444444"])
            .arg(&cmu)
            .arg(&glb)
            .output()
            .unwrap();
        assert!(out.status.success(), "primo convert failed: {}", String::from_utf8_lossy(&out.stderr));
        files.push(glb);
    } else {
        eprintln!("note: {} not found; only the run's file is validated", cmu.display());
    }
    for file in &files {
        let (errors, warnings, messages) = validate(file);
        eprintln!("glTF-Validator on {}: {errors} errors, {warnings} warnings: {messages}", file.display());
        assert_eq!(errors, 0, "{}: {messages}", file.display());
    }
    std::fs::remove_dir_all(&dir).ok();
}
