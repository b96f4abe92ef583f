//! The recipe runner end to end: sessions on the synthetic clarinet sample, hot reload under a running
//! session, missing sensors, and the `primo run` command with its outputs (including after a crash).

use primo::frame::SensorFrame;
use primo::kinematics::{forward_kinematics, FkBuffer};
use primo::sample::generate_clarinet;
use primo::script::Recipe;
use primo::session::{Mode, Session, SessionOptions};
use primo::solver::SolveStatus;
use primo::{Posture, Skeleton};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn humanoid() -> Skeleton {
    primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron")).expect("humanoid loads")
}

fn session(skeleton: &Skeleton, recipe: &Path, watch: bool) -> Session {
    let recipe = Recipe::load(recipe, skeleton, &[root().join("scripts")]).unwrap_or_else(|e| panic!("{e}"));
    let options = SessionOptions { mode: Mode::Offline { iterations: 20 }, watch, ..SessionOptions::default() };
    Session::new(skeleton.clone(), recipe, options).expect("session starts")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("primo-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// The clarinet recipe reconstructs the sample: in Rhai and in Lua the postures are identical bit for
/// bit, the fixed feet stay within 0.2 mm of the truth's, and the joints the sensors pin down (head,
/// right shoulder, hip and knee, both wrists) are within 1 cm of the generating postures (the left side, which no sensor sees, is left to the
/// posture attraction and is not asserted).
#[test]
fn clarinet_recipe_reconstructs_the_sample_in_both_languages() {
    let skeleton = humanoid();
    let sample = generate_clarinet(&skeleton, 4.0, 100.0, 2007).expect("sample generates");
    let names: Arc<[String]> = sample.recording.sensor_names.clone().into();
    let run = |recipe: &str| {
        let mut s = session(&skeleton, &root().join("scripts").join(recipe), false);
        let mut out: Vec<Posture> = Vec::new();
        for f in 0..sample.recording.frame_count() {
            let frame = SensorFrame::from_recording(&sample.recording, &names, f);
            let report = s.process(&frame).expect("frame solves").clone();
            assert_ne!(report.status, SolveStatus::NonFinite, "frame {f}");
            out.push(s.posture.clone());
        }
        assert!(s.errors.is_empty(), "recipe errors: {:?}", s.errors);
        out
    };
    let rhai = run("clarinet.rhai");
    let lua = run("clarinet.lua");
    for (f, (a, b)) in rhai.iter().zip(&lua).enumerate() {
        for (x, y) in a.q.iter().zip(&b.q) {
            assert_eq!(x.to_bits(), y.to_bits(), "frame {f}: Rhai and Lua differ");
        }
    }
    let mut fk = FkBuffer::new(&skeleton);
    let mut fk_truth = FkBuffer::new(&skeleton);
    let sensed = ["skullbase", "r_shoulder", "r_hip", "r_knee", "r_wrist", "l_wrist"];
    let mut worst_sensed: f64 = 0.0;
    let mut worst_feet: f64 = 0.0;
    // The first half second is the body settling from the skeleton's rest pose into the performer's
    // posture (the first frame starts from rest); it is not part of the comparison.
    for (solved, truth) in rhai.iter().zip(&sample.truth).skip(50) {
        forward_kinematics(&skeleton, solved, &mut fk);
        forward_kinematics(&skeleton, truth, &mut fk_truth);
        for name in sensed {
            let j = skeleton.joint_index(name).expect("joint");
            let e = (fk.joint_position(j) - fk_truth.joint_position(j)).length();
            worst_sensed = worst_sensed.max(e);
        }
        for name in ["l_ankle", "r_ankle"] {
            let j = skeleton.joint_index(name).expect("joint");
            worst_feet = worst_feet.max((fk.joint_position(j) - fk_truth.joint_position(j)).length());
        }
    }
    eprintln!("clarinet: worst sensed-joint error {worst_sensed:.4} m, worst foot error {worst_feet:.6} m");
    assert!(worst_feet < 2e-4, "feet {worst_feet} m from the truth");
    assert!(worst_sensed < 0.01, "a sensed joint is {worst_sensed} m from the truth");
}

/// The balance inequality does not fight the body markers. In the bundled sample the right knee
/// marker is occluded around 5.5 s and 8.7 s; its constraint fades out, the other body markers then
/// pull the centre of mass against the edge of the support polygon, and a constraint that let go as
/// soon as it was met alternated with them (balance met, then 4 mm outside, iteration after
/// iteration) until the 20-iteration cap: 48 of these 900 frames were capped that way. Holding the
/// constraint on the edge it reached settles them. Also checks that balance holds on every frame.
#[test]
fn balance_at_the_support_edge_settles_instead_of_alternating() {
    let skeleton = humanoid();
    let recording = primo::recordings::read_markers(&root().join("recordings/clarinet_synthetic.c3d"), None)
        .expect("the bundled sample reads");
    let names: Arc<[String]> = recording.sensor_names.clone().into();
    let mut s = session(&skeleton, &root().join("scripts/clarinet.rhai"), false);
    let frames = recording.frame_count().min(900);
    let mut capped = Vec::new();
    for f in 0..frames {
        let frame = SensorFrame::from_recording(&recording, &names, f);
        let report = s.process(&frame).expect("frame solves").clone();
        if report.status == SolveStatus::Capped {
            capped.push(f);
        }
        let balance = report
            .levels
            .iter()
            .find(|l| l.priority == 3)
            .map(|l| l.residual)
            .unwrap_or_else(|| panic!("frame {f}: the report has no priority-3 (balance) level"));
        assert!(balance <= 1e-3, "frame {f}: balance off by {balance} m");
    }
    assert!(capped.len() <= 5, "{} of {frames} frames used all 20 iterations: {capped:?}", capped.len());
}

/// Missing samples: a constraint bound to a sensor is inactive on the frames where the sensor is
/// missing, and the recipe counts exactly those frames.
#[test]
fn missing_sensor_frames_are_counted_and_skipped() {
    let skeleton = humanoid();
    let sample = generate_clarinet(&skeleton, 40.0, 50.0, 7).expect("sample generates");
    let names: Arc<[String]> = sample.recording.sensor_names.clone().into();
    let mut s = session(&skeleton, &root().join("scripts/clarinet.rhai"), false);
    let head = sample.recording.sensor_index("HEAD").expect("HEAD");
    let gaps = sample.recording.gap_count(head);
    assert!(gaps > 0, "the sample must have HEAD occlusions for this test");
    for f in 0..sample.recording.frame_count() {
        let frame = SensorFrame::from_recording(&sample.recording, &names, f);
        s.process(&frame).expect("frame solves");
    }
    let counted = s.recipe.current().missing_frames();
    let head_count = counted.iter().find(|m| m.sensor == "HEAD").map(|m| m.frames).unwrap_or(0);
    assert_eq!(head_count as usize, gaps);
}

fn write_recipe(dir: &Path, text: &str) {
    // Save like an editor does: write a temporary file, then rename it over the recipe.
    let tmp = dir.join(".recipe.rhai.tmp");
    std::fs::write(&tmp, text).expect("write");
    std::fs::rename(&tmp, dir.join("recipe.rhai")).expect("rename");
}

/// Hot reload under a running session: change a priority, break the syntax, fix it. The generation
/// counts the good reloads, the broken one keeps the last good recipe with an error naming the file
/// and line, and every frame is solved throughout. Prints the reload latency (save to first frame
/// solved with the new recipe).
#[test]
fn hot_reload_keeps_the_session_running() {
    let skeleton = humanoid();
    let dir = temp_dir("reload");
    let good = "fix_position(\"l_ankle\", #{ priority: 1 });\nposition(\"r_wrist\", #{ name: \"hand\", priority: 2, goal: vec3(0.3, 0.4, 1.2) });\n";
    write_recipe(&dir, good);
    let mut s = session(&skeleton, &dir.join("recipe.rhai"), true);
    let names: Arc<[String]> = vec!["X".to_string()].into();
    let mut index = 0u64;
    let mut frame = || {
        index += 1;
        SensorFrame {
            index,
            time_s: index as f64 * 0.01,
            names: names.clone(),
            samples: vec![primo::recordings::Sample::MISSING],
        }
    };
    let mut run_until = |s: &mut Session, what: &dyn Fn(&Session) -> bool| -> Duration {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(10) {
            let report = s.process(&frame()).expect("frame solves").clone();
            assert_ne!(report.status, SolveStatus::NonFinite);
            if what(s) {
                return start.elapsed();
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        panic!("timed out waiting for the reload");
    };
    run_until(&mut s, &|s| s.frames() >= 5);
    // 1. Change a priority.
    std::thread::sleep(Duration::from_millis(150));
    write_recipe(&dir, &good.replace("priority: 2", "priority: 3"));
    let latency = run_until(&mut s, &|s| s.recipe.generation() == 1);
    let hand = s.recipe.current().task_handle("hand").expect("named constraint");
    assert_eq!(s.tasks.get(hand).map(|t| t.priority), Some(3));
    eprintln!("reload latency: {:.1} ms", latency.as_secs_f64() * 1e3);
    // 2. Break the syntax: the old recipe keeps running, the error names the file and line.
    std::thread::sleep(Duration::from_millis(150));
    write_recipe(&dir, "fix_position(\"l_ankle\", #{ priority: 1 });\nposition(\"r_wrist\" #{ oops });\n");
    run_until(&mut s, &|s| !s.errors.is_empty());
    let error = s.errors.last().cloned().unwrap_or_default();
    assert!(error.contains("recipe.rhai:2"), "error should name the file and line: {error}");
    assert_eq!(s.recipe.generation(), 1);
    assert_eq!(s.tasks.get(hand).map(|t| t.priority), Some(3), "the last good recipe keeps running");
    // 3. Fix it.
    std::thread::sleep(Duration::from_millis(150));
    write_recipe(&dir, good);
    run_until(&mut s, &|s| s.recipe.generation() == 2);
    let hand = s.recipe.current().task_handle("hand").expect("named constraint");
    assert_eq!(s.tasks.get(hand).map(|t| t.priority), Some(2));
    assert_eq!(s.frames(), s.summary.frames as u64, "every frame was solved");
    let _ = std::fs::remove_dir_all(&dir);
}

fn primo() -> std::process::Command {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_primo"));
    c.current_dir(root());
    c
}

/// `primo run` on the bundled sample writes the three outputs: the positions CSV follows its contract
/// (header and one row per frame), the BVH reads back with the right frame count, the report parses
/// and has one entry per frame.
#[test]
fn primo_run_writes_its_outputs() {
    let dir = temp_dir("run");
    let out = primo()
        .args([
            "run",
            "scripts/clarinet.rhai",
            "--recording",
            "recordings/clarinet_synthetic.c3d",
            "--frames",
            "150",
            "-q",
        ])
        .arg("--bvh")
        .arg(dir.join("a.bvh"))
        .arg("--positions")
        .arg(dir.join("a.csv"))
        .arg("--report")
        .arg(dir.join("a.json"))
        .output()
        .expect("primo runs");
    assert!(out.status.success(), "primo run failed: {}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("150 frames"), "summary: {stdout}");
    let skeleton = humanoid();
    let csv = std::fs::read_to_string(dir.join("a.csv")).expect("csv");
    let mut lines = csv.lines();
    let header = lines.next().unwrap_or_default();
    let mut expected = String::from("frame,time_s");
    for j in skeleton.joints() {
        expected.push_str(&format!(",{0}_x,{0}_y,{0}_z", j.name));
    }
    assert_eq!(header, expected);
    assert_eq!(lines.count(), 150);
    let clip = primo::recordings::bvh::read_bvh(&dir.join("a.bvh"), 1.0).expect("bvh reads back");
    assert_eq!(clip.postures.len(), 150);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("a.json")).expect("json")).expect("report parses");
    assert_eq!(report["frames"].as_array().map(|a| a.len()), Some(150));
    assert_eq!(report["summary"]["frames"].as_u64(), Some(150));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run killed hard leaves readable outputs: every complete CSV row parses, the BVH reads back with a
/// frame count that matches its complete rows, and the report can be closed by `repair_report`.
#[test]
fn killed_run_leaves_readable_outputs() {
    let dir = temp_dir("kill");
    let mut child = primo()
        .args([
            "run",
            "scripts/clarinet.rhai",
            "--recording",
            "recordings/clarinet_synthetic.c3d",
            "-q",
            "--iterations",
            "200",
        ])
        .arg("--bvh")
        .arg(dir.join("k.bvh"))
        .arg("--positions")
        .arg(dir.join("k.csv"))
        .arg("--report")
        .arg(dir.join("k.json"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("primo starts");
    // Let it write for a while (the sinks flush at least every 100 frames, one second of data).
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(100));
        let rows = std::fs::read_to_string(dir.join("k.csv")).map(|t| t.lines().count()).unwrap_or(0);
        if rows > 250 {
            break;
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    let csv = std::fs::read_to_string(dir.join("k.csv")).expect("csv exists");
    let complete: Vec<&str> = csv.lines().skip(1).filter(|l| l.ends_with(|c: char| c.is_ascii_digit())).collect();
    assert!(complete.len() >= 100, "only {} rows survived", complete.len());
    let columns = csv.lines().next().map(|h| h.split(',').count()).unwrap_or(0);
    let full_rows = complete.iter().filter(|l| l.split(',').count() == columns).count();
    assert!(full_rows >= 100);
    let clip = primo::recordings::bvh::read_bvh(&dir.join("k.bvh"), 1.0).expect("a killed run's BVH reads");
    assert!(clip.postures.len() >= 100, "BVH kept {} frames", clip.postures.len());
    let repaired = primo::sinks::repair_report(&dir.join("k.json")).expect("report repairs");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("k.json")).expect("json")).expect("parses");
    assert!(repaired || report["summary"].is_object());
    assert!(report["frames"].as_array().map(|a| a.len()).unwrap_or(0) >= 100);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `primo bench --json` prints one JSON object with the issue's fields, for the default humanoid and
/// for a generated skeleton, with figures that make sense (the clarinet-shaped set has 9 constraints
/// plus the posture term and the two fixed feet counted apart: 11 tasks on 4 levels).
#[test]
fn primo_bench_json_reports_the_required_fields() {
    for (args, dofs) in [
        (vec!["bench", "--json", "--frames", "30"], 50u64),
        (vec!["bench", "--json", "--frames", "10", "--generated", "300"], 300),
    ] {
        let out = primo().args(&args).output().unwrap();
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8(out.stdout).unwrap();
        let figures: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
        let number =
            |key: &str| figures[key].as_f64().unwrap_or_else(|| panic!("{args:?}: no number '{key}' in {text}"));
        assert_eq!(number("dofs") as u64, dofs, "{args:?}");
        assert!(number("constraints") >= 9.0 && number("levels") == 4.0, "{args:?}: {text}");
        assert!(number("us_per_iteration_median") > 0.0, "{args:?}: {text}");
        assert!(number("iterations_to_converge_median") >= 0.0 && number("iterations_to_converge_median") <= 20.0);
        assert!(number("frames_per_second_cap20") > 0.0, "{args:?}: {text}");
        assert!(number("clamp_passes_per_iteration") >= 1.0, "{args:?}: {text}");
        let share = number("one_pass_share");
        assert!((0.0..=1.0).contains(&share), "{args:?}: {text}");
    }
}

/// `primo bench --repeat K` times each frame K times and keeps the fastest: the solves themselves are
/// the same (same clamping passes and single-pass share as without it, and the same convergence),
/// and the JSON says how many repeats were taken.
#[test]
fn primo_bench_repeat_times_the_same_solves() {
    let figures = |extra: &[&str]| {
        let mut args = vec!["bench", "--json", "--frames", "60"];
        args.extend_from_slice(extra);
        let out = primo().args(&args).output().unwrap();
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_str::<serde_json::Value>(String::from_utf8(out.stdout).unwrap().trim()).unwrap()
    };
    let (once, thrice) = (figures(&[]), figures(&["--repeat", "3"]));
    assert_eq!(once["repeat"].as_u64(), Some(1));
    assert_eq!(thrice["repeat"].as_u64(), Some(3));
    for key in ["clamp_passes_per_iteration", "one_pass_share", "iterations_to_converge_median", "converged_share"] {
        assert_eq!(once[key], thrice[key], "{key}: {once} against {thrice}");
    }
    assert!(thrice["us_per_iteration_median"].as_f64().is_some_and(|us| us > 0.0));
}

/// Offline, a frame whose highest level is still outside its tolerance at the iteration cap, while
/// the solve is still making progress, goes on until that level is met (up to the first frame's
/// cap); online the cap holds. A hand goal that jumps 0.6 m between two frames needs more than the
/// 4 iterations allowed here (the task's error step is at most 0.1 m per iteration).
#[test]
fn offline_frames_converge_their_highest_level_past_the_cap() {
    use primo::script::Language;
    let skeleton = humanoid();
    let source = r#"
        position("r_wrist", #{ name: "hand", goal: sensor("HAND"), priority: 1, tolerance: 0.001 });
        posture("neutral", 0.05);
    "#;
    let names: std::sync::Arc<[String]> = vec!["HAND".to_string()].into();
    let frame = |index: u64, hand_m: glam::DVec3| SensorFrame {
        index,
        time_s: index as f64 * 0.01,
        names: names.clone(),
        samples: vec![primo::frame::Sample::at(hand_m)],
    };
    let near = glam::DVec3::new(0.25, -0.25, 1.0);
    let far = glam::DVec3::new(0.25, -0.45, 1.55);
    for (mode, extends) in
        [(Mode::Offline { iterations: 4 }, true), (Mode::Online { iterations: 4, budget_us: None }, false)]
    {
        let recipe = Recipe::load_str(source, Language::Rhai, Path::new("jump.rhai"), &skeleton, &[])
            .unwrap_or_else(|e| panic!("{e}"));
        let mut s = Session::new(skeleton.clone(), recipe, SessionOptions { mode, ..SessionOptions::default() })
            .expect("session");
        s.process(&frame(0, near)).expect("frame 0");
        let report = s.process(&frame(1, far)).expect("frame 1").clone();
        let hand = report.tasks[0].clone();
        if extends {
            assert!(report.iterations > 4, "{mode:?}: {} iterations", report.iterations);
            assert!(
                hand.within_tolerance,
                "{mode:?}: hand {} m off after {} iterations",
                hand.residual, report.iterations
            );
        } else {
            assert_eq!(report.iterations, 4, "{mode:?}");
            assert!(!hand.within_tolerance, "{mode:?}: the jump was met within the cap, the test proves nothing");
        }
    }
}

/// The file sinks write the same bytes on the writer thread as on the session's own thread: the
/// BVH, the positions CSV and the glTF are identical, and the report differs only in the measured
/// solve times. The clip is longer than a few batches so that records are recycled.
#[test]
fn writer_thread_writes_what_the_session_thread_writes() {
    use primo::sinks::{gltf::GltfSink, BvhSink, Inline, PositionsCsv, RecordSink, ReportJson, WriterThread};
    let skeleton = humanoid();
    let sample = generate_clarinet(&skeleton, 3.0, 100.0, 11).expect("sample generates");
    let names: Arc<[String]> = sample.recording.sensor_names.clone().into();
    let dir = temp_dir("writer");
    let files = |tag: &str| -> Vec<Box<dyn RecordSink + Send>> {
        let path = |ext: &str| dir.join(format!("{tag}.{ext}"));
        let up = primo::skeleton::UpAxis::Z;
        vec![
            Box::new(BvhSink::create(&path("bvh"), &skeleton, 100.0).expect("bvh")),
            Box::new(PositionsCsv::create(&path("csv"), &skeleton, 100.0).expect("csv")),
            Box::new(ReportJson::create(&path("json"), 100.0).expect("report").with_up(up)),
            Box::new(GltfSink::create(&path("glb"), &skeleton, 100.0, up).expect("glb")),
        ]
    };
    let run = |threaded: bool| {
        let mut s = session(&skeleton, &root().join("scripts/clarinet.rhai"), false);
        let tag = if threaded { "threaded" } else { "direct" };
        if threaded {
            s.add_sink(Box::new(WriterThread::spawn(files(tag), None).expect("writer starts")));
        } else {
            for sink in files(tag) {
                s.add_sink(Box::new(Inline::new(sink)));
            }
        }
        for f in 0..sample.recording.frame_count() {
            s.process(&SensorFrame::from_recording(&sample.recording, &names, f)).expect("frame solves");
        }
        s.finish().expect("outputs complete");
        let outputs: Vec<String> = s.sinks().flat_map(|k| k.outputs()).collect();
        assert_eq!(outputs.len(), 4, "one summary line per file: {outputs:?}");
    };
    run(false);
    run(true);
    for ext in ["bvh", "csv", "glb"] {
        let direct = std::fs::read(dir.join(format!("direct.{ext}"))).expect("direct output");
        let threaded = std::fs::read(dir.join(format!("threaded.{ext}"))).expect("threaded output");
        assert!(direct.len() > 1000, "{ext}: {} bytes", direct.len());
        assert!(direct == threaded, "{ext}: the writer thread wrote other bytes");
    }
    let report = |tag: &str| {
        let text = std::fs::read_to_string(dir.join(format!("{tag}.json"))).expect("report");
        let mut v: serde_json::Value = serde_json::from_str(&text).expect("report parses");
        for frame in v["frames"].as_array_mut().expect("frames") {
            frame["time_us"] = serde_json::Value::Null;
        }
        v["summary"]["solve_time_us_mean"] = serde_json::Value::Null;
        v
    };
    let (direct, threaded) = (report("direct"), report("threaded"));
    assert_eq!(direct["frames"].as_array().map(|a| a.len()), Some(sample.recording.frame_count()));
    assert!(direct["frames"][10]["constraints"][0]["goal_m"].is_array(), "the report has points");
    assert_eq!(direct, threaded);
    let _ = std::fs::remove_dir_all(&dir);
}
