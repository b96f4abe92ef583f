//! Calibration (`primo::calibrate`): recovery of known marker offsets and segment scales on synthetic
//! data, the recipe call `calibrate(options)`, a calibrated session, and marker RMS bounds on the real
//! gait2354 and Plug-in Gait trials in `../shared/data` (skipped, with a message, when it is absent).

use glam::DVec3;
use primo::calibrate::{self, CalibrationOptions, Marker, PoseFit};
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::recordings::{self, Recording, Sample};
use primo::script::{Language, Recipe};
use primo::session::{Session, SessionOptions};
use primo::skeleton::{file::load_skeleton_ron, Skeleton, UpAxis};
use primo::Posture;
use std::path::{Path, PathBuf};

fn humanoid() -> Skeleton {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("skeletons/humanoid.ron");
    load_skeleton_ron(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn joint(s: &Skeleton, name: &str) -> usize {
    s.joint_index(name).unwrap_or_else(|| panic!("no joint {name}"))
}

/// The truth of the synthetic test: segment factors (joint whose child offsets are scaled, factor).
const TRUE_SCALES: [(&str, f64); 5] =
    [("sacroiliac", 1.10), ("r_hip", 1.06), ("l_hip", 1.06), ("r_knee", 0.95), ("l_knee", 0.95)];

/// Markers at known offsets (metres, in the truth skeleton's joint frames), three or four per
/// segment and not collinear, like a lower-body cluster set.
fn true_markers(s: &Skeleton) -> Vec<Marker> {
    let spec: &[(&str, &str, [f64; 3])] = &[
        ("RASI", "humanoid_root", [0.12, 0.09, 0.10]),
        ("LASI", "humanoid_root", [-0.12, 0.09, 0.10]),
        ("RPSI", "humanoid_root", [0.05, -0.10, 0.12]),
        ("LPSI", "humanoid_root", [-0.05, -0.10, 0.12]),
        ("RTH1", "r_hip", [0.08, 0.02, -0.15]),
        ("RTH2", "r_hip", [0.06, 0.07, -0.30]),
        ("RTH3", "r_hip", [0.09, -0.03, -0.38]),
        ("LTH1", "l_hip", [-0.08, 0.02, -0.15]),
        ("LTH2", "l_hip", [-0.06, 0.07, -0.30]),
        ("LTH3", "l_hip", [-0.09, -0.03, -0.38]),
        ("RSH1", "r_knee", [0.07, 0.00, -0.08]),
        ("RSH2", "r_knee", [0.03, 0.06, -0.20]),
        ("RSH3", "r_knee", [0.06, -0.02, -0.36]),
        ("LSH1", "l_knee", [-0.07, 0.00, -0.08]),
        ("LSH2", "l_knee", [-0.03, 0.06, -0.20]),
        ("LSH3", "l_knee", [-0.06, -0.02, -0.36]),
        ("RHEE", "r_ankle", [0.00, -0.07, -0.03]),
        ("RTOE", "r_ankle", [0.00, 0.15, -0.03]),
        ("RMT5", "r_ankle", [0.05, 0.10, -0.04]),
        ("LHEE", "l_ankle", [0.00, -0.07, -0.03]),
        ("LTOE", "l_ankle", [0.00, 0.15, -0.03]),
        ("LMT5", "l_ankle", [-0.05, 0.10, -0.04]),
        ("STRN", "vt10", [0.00, 0.10, 0.05]),
        ("C7", "vt10", [0.00, -0.08, 0.20]),
        ("RBAK", "vt10", [0.08, -0.10, 0.10]),
    ];
    spec.iter()
        .map(|(n, j, o)| Marker {
            sensor: n.to_string(),
            joint: joint(s, j),
            offset_m: DVec3::from_array(*o),
            weight: 1.0,
        })
        .collect()
}

/// A calibration "trial" of `frames` postures of the truth skeleton: standing, then hip and knee
/// flexion and hip abduction varying over the frames (a range-of-motion trial), noise-free.
fn synthetic_recording(truth: &Skeleton, markers: &[Marker], frames: usize) -> Recording {
    let names: Vec<String> = markers.iter().map(|m| m.sensor.clone()).collect();
    let mut rec = Recording::new(names, frames, 100.0);
    rec.up = UpAxis::Z;
    let mut fk = FkBuffer::new(truth);
    for f in 0..frames {
        let t = f as f64 / frames.max(1) as f64;
        let mut q = Posture::rest(truth);
        q.q[0] = 0.3;
        q.q[1] = 1.2;
        q.q[3] = 0.4; // heading
        let set = |q: &mut Posture, name: &str, k: usize, v: f64| {
            let i = truth.dof_start(joint(truth, name)) + k;
            q.q[i] = v;
        };
        let phase = std::f64::consts::TAU * t;
        set(&mut q, "r_hip", 0, 0.6 * phase.sin().max(0.0));
        set(&mut q, "l_hip", 0, 0.6 * (-phase.sin()).max(0.0));
        set(&mut q, "r_hip", 1, -0.2 * (2.0 * phase).sin().abs());
        set(&mut q, "l_hip", 1, 0.2 * (2.0 * phase).cos().abs());
        set(&mut q, "r_knee", 0, -phase.sin().abs());
        set(&mut q, "l_knee", 0, -phase.cos().abs());
        set(&mut q, "r_ankle", 0, 0.2 * phase.cos());
        set(&mut q, "l_ankle", 0, -0.2 * phase.cos());
        forward_kinematics(truth, &q, &mut fk);
        for (k, m) in markers.iter().enumerate() {
            rec.set_sample(f, k, Sample::at(fk.point_world(m.joint, m.offset_m)));
        }
    }
    rec
}

#[test]
fn synthetic_offsets_and_scales_are_recovered() {
    let model = humanoid();
    let mut factors = vec![1.0; model.joint_count()];
    for (name, s) in TRUE_SCALES {
        factors[joint(&model, name)] = s;
    }
    let truth = calibrate::scale::scale_skeleton(&model, &factors, None).unwrap_or_else(|e| panic!("{e}"));
    let markers = true_markers(&truth);
    let recording = synthetic_recording(&truth, &markers, 24);
    // Initial guesses: the true offsets moved by up to 1.5 cm (a deterministic pattern).
    let guesses: Vec<Marker> = markers
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let d = DVec3::new(
                0.015 * ((k * 7 % 5) as f64 / 2.0 - 1.0),
                0.015 * ((k * 3 % 5) as f64 / 2.0 - 1.0),
                0.015 * ((k * 11 % 5) as f64 / 2.0 - 1.0),
            );
            Marker { offset_m: m.offset_m + d, ..m.clone() }
        })
        .collect();
    let options = CalibrationOptions {
        max_frames: 24,
        rounds: 60,
        offset_prior: 0.0,
        min_gain: 0.0,
        ..CalibrationOptions::default()
    };
    let result = calibrate::calibrate(&model, &recording, &guesses, &options).unwrap_or_else(|e| panic!("{e:#}"));
    eprintln!("synthetic: RMS {:.2} mm -> {:.3} mm", result.rms_before_m * 1e3, result.rms_after_m * 1e3);
    let mut worst_scale_pct: f64 = 0.0;
    for (name, s) in TRUE_SCALES {
        let got = result.scales.iter().find(|x| x.joint == name).map(|x| x.scale).unwrap_or(f64::NAN);
        let pct = 100.0 * (got / s - 1.0).abs();
        eprintln!("  scale {name}: true {s:.3}, fitted {got:.4} ({pct:.2} %)");
        worst_scale_pct = worst_scale_pct.max(pct);
    }
    let mut worst_mm: f64 = 0.0;
    for (m, t) in result.markers.iter().zip(&markers) {
        // Not checked: the trunk does not move in this trial, so its length and these offsets trade
        // off; and the feet end their chains, so a constant ankle angle and the foot markers' offsets
        // trade off exactly (only the rest attraction and the prior tell them apart).
        if ["STRN", "C7", "RBAK", "RHEE", "RTOE", "RMT5", "LHEE", "LTOE", "LMT5"].contains(&t.sensor.as_str()) {
            continue;
        }
        let mm = (m.offset_m - t.offset_m).length() * 1e3;
        worst_mm = worst_mm.max(mm);
    }
    eprintln!("  worst offset error (pelvis and legs) {worst_mm:.2} mm, worst scale error {worst_scale_pct:.2} %");
    // Tolerances (measured: see docs/calibration.md): noise-free data, 24 frames of hip and knee motion.
    // Measured: RMS 18.6 -> 0.34 mm, scales within 2.2 %, pelvis, thigh and shank offsets within
    // 9.7 mm (docs/calibration.md). The bounds leave about 30 % for changes in the solver.
    assert!(result.rms_after_m < 0.0006, "RMS after {:.2} mm", result.rms_after_m * 1e3);
    assert!(result.rms_after_m < 0.05 * result.rms_before_m);
    assert!(worst_mm < 13.0, "an offset is {worst_mm:.2} mm off");
    assert!(worst_scale_pct < 3.0, "a scale is {worst_scale_pct:.2} % off");
}

#[test]
fn recipe_markers_and_the_calibrate_call() {
    let skeleton = humanoid();
    let text = r#"
        calibrate(#{ frames: [0, 5], scale: true });
        position("r_knee", #{ name: "k", offset: vec3(0.05, 0.0, 0.0), goal: sensor("RKNE"), weight: 2.0 });
        position("r_hip", #{ name: "h" });
        posture("rest", 0.05);
    "#;
    let mut recipe =
        Recipe::load_str(text, Language::Rhai, Path::new("cal.rhai"), &skeleton, &[]).unwrap_or_else(|e| panic!("{e}"));
    let req = recipe.calibration_request().cloned().unwrap_or_else(|| panic!("no calibration request"));
    assert_eq!(req.frames, Some((0, 5)));
    assert!(req.scale && req.offsets);
    let markers = calibrate::markers_from_recipe(&mut recipe, &skeleton);
    assert_eq!(markers.len(), 1, "only the sensor-bound position constraint is a marker");
    assert_eq!(markers[0].sensor, "RKNE");
    assert_eq!(markers[0].joint, joint(&skeleton, "r_knee"));
    assert_eq!(markers[0].weight, 2.0);
    // The same call in Lua.
    let lua = "primo.calibrate({ frames = { 2, 9 } })";
    let recipe =
        Recipe::load_str(lua, Language::Lua, Path::new("cal.lua"), &skeleton, &[]).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(recipe.calibration_request().and_then(|r| r.frames), Some((2, 9)));
    // Bad options are errors that name the call.
    for bad in [r#"calibrate(#{ frames: [5, 1] });"#, r#"calibrate(#{ scael: true });"#, r#"calibrate(#{ scale: 1 });"#]
    {
        let e = Recipe::load_str(bad, Language::Rhai, Path::new("bad.rhai"), &skeleton, &[]).map(|_| ()).unwrap_err();
        assert!(e.to_string().contains("calibrate"), "{e}");
    }
}

#[test]
fn a_session_uses_the_calibrated_offsets_and_skeleton() {
    let model = humanoid();
    let mut factors = vec![1.0; model.joint_count()];
    for (name, s) in TRUE_SCALES {
        factors[joint(&model, name)] = s;
    }
    let truth = calibrate::scale::scale_skeleton(&model, &factors, None).unwrap_or_else(|e| panic!("{e}"));
    let markers = true_markers(&truth);
    let recording = synthetic_recording(&truth, &markers, 60);
    // A recipe with every marker at offset zero on its joint: calibration must supply the offsets.
    let mut text = String::new();
    for m in &markers {
        text.push_str(&format!(
            "position(\"{}\", #{{ goal: sensor(\"{}\") }});\n",
            model.joint(m.joint).name,
            m.sensor
        ));
    }
    text.push_str("posture(\"rest\", 0.05);\n");
    let load =
        || Recipe::load_str(&text, Language::Rhai, Path::new("s.rhai"), &model, &[]).unwrap_or_else(|e| panic!("{e}"));
    let mut recipe = load();
    let guesses = calibrate::markers_from_recipe(&mut recipe, &model);
    let options = CalibrationOptions { max_frames: 20, offset_prior: 0.0, rounds: 20, ..CalibrationOptions::default() };
    let result = calibrate::calibrate(&model, &recording, &guesses, &options).unwrap_or_else(|e| panic!("{e:#}"));
    let mut session = Session::new(model.clone(), load(), SessionOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    let changed = session.apply_calibration(&result).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(changed, markers.len());
    let names: std::sync::Arc<[String]> = recording.sensor_names.clone().into();
    let idx = calibrate::sensor_indices(&recording, &result.markers);
    let mut fk = FkBuffer::new(&session.skeleton);
    let mut worst: f64 = 0.0;
    let mut sum = 0.0;
    let first = calibrate::measured(&recording, 0, &idx);
    let skeleton = session.skeleton.clone();
    calibrate::fit_root(&skeleton, &mut session.posture, &result.markers, &first);
    for f in 0..recording.frame_count() {
        let frame = primo::frame::SensorFrame::from_recording(&recording, &names, f);
        session.process(&frame).unwrap_or_else(|e| panic!("{e}"));
        forward_kinematics(&session.skeleton, &session.posture, &mut fk);
        let rms = calibrate::marker_rms_m(&fk, &result.markers, &calibrate::measured(&recording, f, &idx));
        worst = worst.max(rms.unwrap_or(f64::INFINITY));
        sum += rms.unwrap_or(f64::INFINITY);
    }
    let mean = sum / recording.frame_count() as f64;
    eprintln!(
        "calibrated session on synthetic data: marker RMS mean {:.2} mm, worst {:.2} mm (calibration fit: {:.2} mm)",
        mean * 1e3,
        worst * 1e3,
        result.rms_after_m * 1e3
    );
    // Measured: mean 5.7 mm, worst 11.6 mm: the session follows the calibrated model as closely as
    // the calibration's own fit (5.7 mm on its frames; from all-zero initial offsets the rounds stop
    // in a gauge valley, see docs/calibration.md). Uncalibrated, every offset is zero: centimetres.
    assert!(mean < 0.008 && worst < 0.015, "RMS mean {:.2} mm, worst {:.2} mm", mean * 1e3, worst * 1e3);
}

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipping: ../shared/data not found (the real-data calibration checks need it)");
        None
    }
}

/// Calibrates a recipe on a static trial, then fits every frame of the motion trial in `window`
/// (seconds) with the calibrated model by the same weighted least squares; returns (calibration
/// result, mean and max per-frame RMS over `counted` markers, or all when empty).
fn real_case(
    recipe: &str,
    static_trial: &Path,
    motion: &Path,
    window: (f64, f64),
    counted: &[&str],
) -> (calibrate::CalibrationResult, f64, f64) {
    let skeleton = humanoid();
    let recipe_path = Path::new(env!("CARGO_MANIFEST_DIR")).join(recipe);
    let mut recipe = Recipe::load(&recipe_path, &skeleton, &[]).unwrap_or_else(|e| panic!("{e}"));
    let markers = calibrate::markers_from_recipe(&mut recipe, &skeleton);
    let cal = recordings::read_markers(static_trial, None).unwrap_or_else(|e| panic!("{e}"));
    let result = calibrate::calibrate(&skeleton, &cal, &markers, &CalibrationOptions::default())
        .unwrap_or_else(|e| panic!("{e:#}"));
    let trial = recordings::read_markers(motion, None).unwrap_or_else(|e| panic!("{e}"));
    let subset: Vec<Marker> = if counted.is_empty() {
        result.markers.clone()
    } else {
        result.markers.iter().filter(|m| counted.contains(&m.sensor.as_str())).cloned().collect()
    };
    let idx_all = calibrate::sensor_indices(&trial, &result.markers);
    let idx = calibrate::sensor_indices(&trial, &subset);
    let mut fit = PoseFit::new(&result.markers, &result.skeleton, trial.up, 100);
    let mut posture = Posture::rest(&result.skeleton);
    primo::solver::align_up(&result.skeleton, &mut posture, trial.up);
    let mut fk = FkBuffer::new(&result.skeleton);
    let mut stats = calibrate::RmsStats::default();
    for f in 0..trial.frame_count() {
        let measured = calibrate::measured(&trial, f, &idx_all);
        if f == 0 {
            calibrate::fit_root(&result.skeleton, &mut posture, &result.markers, &measured);
        }
        fit.solve(&result.skeleton, &mut posture, &measured);
        let t = trial.time_s(f);
        if t + 1e-6 < window.0 || t - 1e-6 > window.1 {
            continue;
        }
        forward_kinematics(&result.skeleton, &posture, &mut fk);
        stats.push(calibrate::marker_rms_m(&fk, &subset, &calibrate::measured(&trial, f, &idx)));
    }
    (result, stats.mean_m(), stats.max_m())
}

/// OpenSim's IK marker set of the gait2354 example (subject01_Setup_IK.xml).
const OPENSIM_IK_MARKERS: [&str; 31] = [
    "Sternum",
    "R.Acromium",
    "L.Acromium",
    "Top.Head",
    "R.ASIS",
    "L.ASIS",
    "V.Sacral",
    "R.Thigh.Upper",
    "R.Thigh.Front",
    "R.Thigh.Rear",
    "R.Shank.Upper",
    "R.Shank.Front",
    "R.Shank.Rear",
    "R.Heel",
    "R.Midfoot.Sup",
    "R.Midfoot.Lat",
    "R.Toe.Lat",
    "R.Toe.Med",
    "R.Toe.Tip",
    "L.Thigh.Upper",
    "L.Thigh.Front",
    "L.Thigh.Rear",
    "L.Shank.Upper",
    "L.Shank.Front",
    "L.Shank.Rear",
    "L.Heel",
    "L.Midfoot.Sup",
    "L.Midfoot.Lat",
    "L.Toe.Lat",
    "L.Toe.Med",
    "L.Toe.Tip",
];

#[test]
fn gait2354_static_then_walk_marker_rms() {
    let Some(d) = data_dir() else { return };
    let g = d.join("trc/gait2354");
    let (result, mean, max) = real_case(
        "scripts/opensim_gait2354.rhai",
        &g.join("subject01_static.trc"),
        &g.join("subject01_walk1.trc"),
        (0.4, 1.6),
        &OPENSIM_IK_MARKERS,
    );
    eprintln!(
        "gait2354: static RMS {:.2} -> {:.2} mm; walk 0.4-1.6 s RMS mean {:.2} mm, max {:.2} mm (OpenSim IK: about 22 mm)",
        result.rms_before_m * 1e3,
        result.rms_after_m * 1e3,
        mean * 1e3,
        max * 1e3
    );
    // Measured 17.8 -> 1.65 mm on the static trial and 12.2 / 14.6 mm on the walk (docs/calibration.md);
    // the bounds leave about 25 % for solver or recipe changes.
    assert!(result.rms_after_m < 0.0025);
    assert!(result.rms_before_m > 5.0 * result.rms_after_m);
    assert!(mean < 0.016 && max < 0.019, "walk RMS mean {:.2} mm max {:.2} mm", mean * 1e3, max * 1e3);
    // Leg lengths: the subject is within 10 % of the 1.75 m humanoid.
    for leg in ["l_hip", "r_hip", "l_knee", "r_knee"] {
        let s = result.scales.iter().find(|s| s.joint == leg).map_or(f64::NAN, |s| s.scale);
        assert!((0.9..1.1).contains(&s), "{leg} scale {s}");
    }
}

#[test]
fn plugin_gait_calibration_then_motion_marker_rms() {
    let Some(d) = data_dir() else { return };
    let c = d.join("c3d");
    let (result, mean, max) = real_case(
        "scripts/plugin_gait.rhai",
        &c.join("btk_PiG_Calibration-FlatFoot-Full.c3d"),
        &c.join("btk_PiG_Motion-FlatFoot-Full.c3d"),
        (0.0, f64::INFINITY),
        &[],
    );
    eprintln!(
        "Plug-in Gait: static RMS {:.2} -> {:.2} mm; motion RMS mean {:.2} mm, max {:.2} mm",
        result.rms_before_m * 1e3,
        result.rms_after_m * 1e3,
        mean * 1e3,
        max * 1e3
    );
    // Measured 75.6 -> 4.4 mm on the static trial and about 15 / 25 mm on the motion trial.
    assert!(result.rms_after_m < 0.006);
    assert!(mean < 0.020 && max < 0.032, "motion RMS mean {:.2} mm max {:.2} mm", mean * 1e3, max * 1e3);
}
