//! The viewer server end to end, in process: the page and three.js paths over HTTP (the page built
//! in, as a copied binary serves it), the scene and frames of a session on the bundled clarinet
//! sample over a WebSocket, the body's capsule radii on the humanoid and imported rigs, a stalled
//! client that must not hold the session back, a finished run's frames, the reference video's byte
//! ranges, and the OBJ props and meshes.

use primo::frame::SensorFrame;
use primo::recordings;
use primo::script::Recipe;
use primo::session::{Mode, Session, SessionOptions};
use primo::viewer::{self, assets, SceneAssets, ViewerConfig, ViewerServer};
use primo::{Posture, Skeleton};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn humanoid() -> Skeleton {
    primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron")).expect("humanoid loads")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("primo-viewer-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn config(video: Option<PathBuf>) -> ViewerConfig {
    ViewerConfig { addr: "127.0.0.1:0".parse().expect("address"), web_dir: root().join("web"), page_dir: None, video }
}

/// A GET over a fresh connection: (status, headers, body).
fn get(addr: SocketAddr, path: &str, extra_headers: &str) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).expect("connects");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{extra_headers}\r\n").expect("request");
    let mut data = Vec::new();
    s.read_to_end(&mut data).expect("response");
    let split = data.windows(4).position(|w| w == b"\r\n\r\n").expect("header end");
    let head = String::from_utf8_lossy(&data[..split]).to_string();
    let status = head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).expect("status");
    (status, head, data[split + 4..].to_vec())
}

/// The clarinet session of `primo run`, solved online (one iteration a frame) for speed.
fn clarinet_session(skeleton: &Skeleton, up: primo::skeleton::UpAxis) -> Session {
    let recipe = Recipe::load(&root().join("scripts/clarinet.rhai"), skeleton, &[root().join("scripts")])
        .unwrap_or_else(|e| panic!("{e}"));
    let options =
        SessionOptions { mode: Mode::Online { iterations: 1, budget_us: None }, up, ..SessionOptions::default() };
    Session::new(skeleton.clone(), recipe, options).expect("session starts")
}

fn sample() -> recordings::Recording {
    recordings::read_markers(&root().join("recordings/clarinet_synthetic.c3d"), None).expect("sample reads")
}

fn wait_for_clients(server: &ViewerServer, n: usize) {
    let t = Instant::now();
    while server.stats().clients < n {
        assert!(t.elapsed() < Duration::from_secs(10), "client did not connect");
        std::thread::sleep(Duration::from_millis(10));
    }
}

type Ws = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>;

fn connect(addr: SocketAddr) -> Ws {
    let (ws, response) = tungstenite::connect(format!("ws://{addr}/ws")).expect("WebSocket connects");
    assert_eq!(response.status().as_u16(), 101);
    ws
}

/// The page (built in) and three.js (from web/node_modules) are served; nothing outside three's
/// build and examples is.
#[test]
fn serves_the_page_and_only_the_page() {
    let server = ViewerServer::start_live(config(None), SceneAssets::default()).expect("server starts");
    let addr = server.local_addr();
    assert!(addr.ip().is_loopback() && addr.port() != 0);
    let (status, head, body) = get(addr, "/", "");
    assert_eq!(status, 200);
    assert!(head.to_ascii_lowercase().contains("content-type: text/html"), "{head}");
    let page = String::from_utf8_lossy(&body);
    assert!(page.contains("importmap") && page.contains("/vendor/three/build/three.module.js"), "{page}");
    let (status, head, _) = get(addr, "/viewer.js", "");
    assert_eq!(status, 200);
    assert!(head.to_ascii_lowercase().contains("text/javascript"), "module scripts need a JavaScript type: {head}");
    assert_eq!(get(addr, "/vendor/three/../../Cargo.toml", "").0, 404);
    assert_eq!(get(addr, "/vendor/three/package.json", "").0, 404);
    assert_eq!(get(addr, "/frames.json", "").0, 404, "a live session has no recorded frames");
    assert_eq!(get(addr, "/ws", "").0, 400, "a plain GET of the WebSocket path is refused");
    let three = get(addr, "/vendor/three/build/three.module.js", "");
    if viewer::three_installed(&root().join("web")) {
        assert_eq!(three.0, 200);
    } else {
        assert_eq!(three.0, 404);
        assert!(String::from_utf8_lossy(&three.2).contains("npm ci --prefix web"));
    }
    assert!(ViewerServer::start_live(
        ViewerConfig { addr: "0.0.0.0:0".parse().expect("address"), ..config(None) },
        SceneAssets::default()
    )
    .is_err());
}

/// A `primo` binary copied to another folder has no source tree: the page comes from the binary. A
/// web folder without page files (here an empty one, as `--web-dir` would give) serves the built-in
/// page byte for byte, a folder with its own `viewer.css` serves that file instead, and the missing
/// three.js answers with where it was looked for and how to install it.
#[test]
fn the_page_is_built_in() {
    let empty = temp_dir("empty-web");
    let config = |page_dir: Option<PathBuf>| ViewerConfig {
        addr: "127.0.0.1:0".parse().expect("address"),
        web_dir: empty.clone(),
        page_dir,
        video: None,
    };
    for page_dir in [None, Some(empty.clone())] {
        let server = ViewerServer::start_live(config(page_dir.clone()), SceneAssets::default()).expect("starts");
        for (route, file) in [
            ("/", "index.html"),
            ("/index.html", "index.html"),
            ("/viewer.js", "viewer.js"),
            ("/viewer.css", "viewer.css"),
        ] {
            let (status, _, body) = get(server.local_addr(), route, "");
            let source = std::fs::read(root().join("web").join(file)).expect("page source");
            assert_eq!(status, 200, "{route} with page folder {page_dir:?}");
            assert!(
                body == source,
                "{route} is not the built-in {file} ({} bytes, {} expected)",
                body.len(),
                source.len()
            );
        }
        let (status, _, body) = get(server.local_addr(), "/vendor/three/build/three.module.js", "");
        let message = String::from_utf8_lossy(&body);
        assert_eq!(status, 404);
        let looked_at = empty.join("node_modules/three/build/three.module.js");
        assert!(message.contains(&looked_at.display().to_string()), "names where it looked: {message}");
        assert!(message.contains("npm ci --prefix web"), "says how to install it: {message}");
    }
    let css = "/* a page under development */ body { color: red; }";
    std::fs::write(empty.join("viewer.css"), css).expect("css written");
    let server = ViewerServer::start_live(config(Some(empty.clone())), SceneAssets::default()).expect("starts");
    let (status, head, body) = get(server.local_addr(), "/viewer.css", "");
    assert_eq!((status, body.as_slice()), (200, css.as_bytes()), "the folder's own file");
    assert!(head.to_ascii_lowercase().contains("text/css"), "{head}");
    let (_, _, js) = get(server.local_addr(), "/viewer.js", "");
    assert_eq!(js, std::fs::read(root().join("web/viewer.js")).expect("source"), "the rest stays built in");
    let _ = std::fs::remove_dir_all(&empty);
}

/// The scene gives each bone the radius its capsule is drawn with: on the default humanoid the trunk
/// is thicker than the thighs, the thighs than the shanks, the upper arms than the forearms, the
/// head a head (0.08 to 0.11 m), in plausible sizes in metres.
#[test]
fn scene_sizes_the_body_from_the_skeleton() {
    let skeleton = humanoid();
    let scene = viewer::messages::skeleton_scene(&skeleton, skeleton.up, "live", "t", 100.0);
    let r = |name: &str| scene.joints[skeleton.joint_index(name).expect("joint")].radius_m as f64;
    let json = serde_json::to_value(&scene).expect("JSON");
    assert_eq!(json["joints"][skeleton.joint_index("l_knee").expect("knee")]["radius_m"].as_f64(), Some(r("l_knee")));
    let (trunk, thigh, shank) = (r("vt10"), r("l_knee"), r("l_ankle"));
    let (upper_arm, forearm, hand, head) = (r("l_elbow"), r("l_wrist"), r("l_hand_tip"), r("skull_tip"));
    eprintln!("humanoid radii (m): trunk {trunk}, thigh {thigh}, shank {shank}, upper arm {upper_arm}, forearm {forearm}, hand {hand}, head {head}");
    assert!(trunk > thigh && thigh > shank, "trunk {trunk}, thigh {thigh}, shank {shank}");
    assert!(upper_arm > forearm && forearm > hand, "upper arm {upper_arm}, forearm {forearm}, hand {hand}");
    assert!((0.06..0.1).contains(&thigh) && (0.025..0.045).contains(&forearm), "thigh {thigh}, forearm {forearm}");
    assert!((0.08..0.11).contains(&head), "head {head}");
    assert_eq!(scene.joints[skeleton.root()].radius_m, 0.0);
}

/// Imported rigs of other sizes, units and joint counts: the CMU skeleton (no fingers) and the game
/// rig with fingers, a root on the floor and centimetres. A finger is thinner than a forearm, a
/// forearm than a thigh, and the rig's floor-to-hips bone is drawn thin.
#[test]
fn imported_rigs_get_a_body() {
    let data = root().join("../shared/data/bvh");
    if !data.is_dir() {
        eprintln!("skipped: imported_rigs_get_a_body: ../shared/data/bvh is absent (see ../shared/data/SOURCES.md)");
        return;
    }
    let cmu = recordings::bvh::read_bvh(&data.join("cmu_01_01.bvh"), 0.0254 / 0.45).expect("CMU BVH reads").skeleton;
    let rig = recordings::bvh::read_bvh(&data.join("cmu_02_01_walk_ccrig.bvh"), 0.01).expect("rig BVH reads").skeleton;
    for (sk, thigh, forearm, finger) in [
        (&cmu, "LeftUpLeg", "LeftForeArm", None),
        (&rig, "CC_Base_L_Thigh", "CC_Base_L_Forearm", Some("CC_Base_L_Index2")),
    ] {
        let radii = viewer::body::segment_radii_m(sk);
        let size = viewer::body::skeleton_size_m(sk);
        // A bone's radius is stored on its child joint.
        let bone = |parent: &str| {
            let p = sk.joint_index(parent).unwrap_or_else(|| panic!("{}: no joint {parent}", sk.name));
            sk.children(p).iter().map(|&c| radii[c]).fold(0.0, f64::max)
        };
        let (t, f) = (bone(thigh), bone(forearm));
        eprintln!("{}: size {size:.2} m, thigh {t:.3} m, forearm {f:.3} m", sk.name);
        assert!((1.4..2.2).contains(&size), "{}: size {size} m", sk.name);
        assert!((0.05..0.11).contains(&t) && (0.02..0.05).contains(&f) && f < t, "{}: thigh {t}, forearm {f}", sk.name);
        if let Some(finger) = finger {
            let g = bone(finger);
            assert!(g < 0.5 * f && g > 0.0, "{}: finger {g}, forearm {f}", sk.name);
        }
        // The head is found without its name: the widest end of the body lies in the head.
        let ends = viewer::body::body_ends(sk);
        let head = (0..sk.joint_count())
            .filter(|&j| ends[j])
            .max_by(|&a, &b| radii[a].total_cmp(&radii[b]))
            .expect("the skeleton has ends");
        let in_head = sk.chain_to_root(head).iter().any(|&j| sk.joint(j).name.contains("Head"));
        assert!(in_head, "{}: the widest end is {}", sk.name, sk.joint(head).name);
        assert!(
            radii[head] >= viewer::body::HEAD_RADIUS_PER_HEIGHT * size * 0.999,
            "{}: head {}",
            sk.name,
            radii[head]
        );
    }
    let hips = rig.joint_index("CC_Base_Hip").expect("hip joint");
    assert!(radii_of(&rig)[hips] < 0.02, "the rig's root-to-hips bone: {} m", radii_of(&rig)[hips]);
}

fn radii_of(sk: &Skeleton) -> Vec<f64> {
    viewer::body::segment_radii_m(sk)
}

/// A client receives the scene (skeleton, sensors, constraints by level) and then frames with joint
/// positions in metres, sensors with validity, constraints with goals and residuals.
#[test]
fn streams_scene_and_frames_of_a_session() {
    let skeleton = humanoid();
    let recording = sample();
    let prop = assets::parse_prop("CLAR_TOP:CLAR_BELL").expect("built-in prop");
    let server = ViewerServer::start_live(config(None), SceneAssets { props: vec![prop], ..Default::default() })
        .expect("server starts");
    let mut session = clarinet_session(&skeleton, recording.up);
    session.add_sink(Box::new(viewer::live_sink(&server, &skeleton, recording.up, recording.rate_hz, "sample")));
    let addr = server.local_addr();
    let reader = std::thread::spawn(move || {
        let mut ws = connect(addr);
        let mut scenes = Vec::new();
        let mut frames = Vec::new();
        while frames.len() < 30 {
            let msg = ws.read().expect("message");
            let text = msg.to_text().expect("text message").to_string();
            let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
            match v["type"].as_str() {
                Some("scene") => scenes.push(v),
                Some("frame") => frames.push(v),
                other => panic!("unknown message type {other:?}"),
            }
        }
        (scenes, frames)
    });
    wait_for_clients(&server, 1);
    let names: Arc<[String]> = recording.sensor_names.clone().into();
    // Paced a little so that the client sees most frames (the stream itself never waits).
    for f in 0..400 {
        let frame = SensorFrame::from_recording(&recording, &names, f);
        session.process(&frame).expect("frame solves");
        std::thread::sleep(Duration::from_millis(2));
        if reader.is_finished() {
            break;
        }
    }
    let (scenes, frames) = reader.join().expect("reader");
    let scene = scenes.last().expect("a scene message");
    assert_eq!(scenes[0]["joints"].as_array().map(Vec::len), Some(skeleton.joint_count()), "scene first");
    assert_eq!(scene["mode"], "live");
    assert_eq!(scene["up"], serde_json::json!([0.0, 0.0, 1.0]));
    assert_eq!(scene["joints"][0]["parent"], serde_json::Value::Null);
    assert_eq!(scene["sensors"].as_array().map(Vec::len), Some(recording.sensor_count()));
    let levels: Vec<u64> =
        scene["constraints"].as_array().expect("constraints").iter().filter_map(|c| c["level"].as_u64()).collect();
    for l in [1, 2, 3, 4] {
        assert!(levels.contains(&l), "level {l} in {levels:?}");
    }
    assert!(scene["level_colors"].as_array().is_some_and(|c| c.len() >= 4));
    assert_eq!(scene["props"][0]["sensor_a"], "CLAR_TOP");
    let mut last_index = None;
    for f in &frames {
        let joints = f["joints_m"].as_array().expect("joints");
        assert_eq!(joints.len(), 3 * skeleton.joint_count());
        for p in joints.chunks(3) {
            let (x, y, z) = (
                p[0].as_f64().unwrap_or(f64::NAN),
                p[1].as_f64().unwrap_or(f64::NAN),
                p[2].as_f64().unwrap_or(f64::NAN),
            );
            assert!(x.abs() < 3.0 && y.abs() < 3.0 && (-0.1..2.2).contains(&z), "joint at ({x}, {y}, {z}) m");
        }
        assert_eq!(f["sensors_m"].as_array().map(Vec::len), Some(3 * recording.sensor_count()));
        assert_eq!(f["sensor_valid"].as_array().map(Vec::len), Some(recording.sensor_count()));
        let index = f["index"].as_u64().expect("index");
        assert!(last_index.is_none_or(|l| index > l), "frames in order");
        last_index = Some(index);
        let constraints = f["constraints"].as_array().expect("constraints");
        let lhand = constraints.iter().find(|c| c["name"] == "lhand").expect("lhand");
        assert_eq!(lhand["level"], 2);
        assert!(lhand["goal_m"].is_array() && lhand["effector_m"].is_array());
        assert!(lhand["residual"].as_f64().is_some_and(|r| r.is_finite() && r >= 0.0));
        let com = f["com_m"].as_array().expect("centre of mass");
        assert!(com[2].as_f64().is_some_and(|z| (0.6..1.3).contains(&z)), "centre of mass height {com:?}");
        assert_eq!(f["com_floor_m"][2], 0.0);
        assert!(f["support_m"].as_array().is_some_and(|p| p.len() >= 3), "support polygon of heels and toes");
        assert!(f["iterations"].as_u64().is_some());
        assert_eq!(f["generation"], 0);
        assert_eq!(f["recipe_error"], serde_json::Value::Null);
    }
    // After the first frames the feet stand on the floor.
    let last = frames.last().expect("frames");
    let ankle = skeleton.joint_index("l_ankle").expect("ankle");
    let z = last["joints_m"][3 * ankle + 2].as_f64().expect("ankle z");
    assert!((0.0..0.2).contains(&z), "left ankle {z} m above the floor");
}

/// A client that never reads: its thread blocks in a write once the socket's buffers are full, and
/// the session goes on at full speed; the client skips frames instead.
#[test]
fn a_stalled_client_does_not_slow_the_session() {
    let skeleton = humanoid();
    let recording = sample();
    let server = ViewerServer::start_live(config(None), SceneAssets::default()).expect("server starts");
    let mut session = clarinet_session(&skeleton, recording.up);
    session.add_sink(Box::new(viewer::live_sink(&server, &skeleton, recording.up, recording.rate_hz, "sample")));
    let stalled = connect(server.local_addr());
    wait_for_clients(&server, 1);
    let names: Arc<[String]> = recording.sensor_names.clone().into();
    let start = Instant::now();
    let mut worst = Duration::ZERO;
    let frames = recording.frame_count().min(6000);
    for f in 0..frames {
        let frame = SensorFrame::from_recording(&recording, &names, f);
        let t = Instant::now();
        session.process(&frame).expect("frame solves");
        if f > 0 {
            worst = worst.max(t.elapsed());
        }
    }
    let total = start.elapsed();
    let stats = server.stats();
    eprintln!(
        "stalled client: {frames} frames in {:.2} s, worst frame {:.2} ms, sinks {:.1} us per frame; sent {}, skipped {}",
        total.as_secs_f64(),
        worst.as_secs_f64() * 1e3,
        session.stages.sinks_us / frames as f64,
        stats.frames_sent,
        stats.frames_skipped
    );
    assert!(stats.frames_skipped > 0, "the stalled client's buffers never filled: {stats:?}");
    assert!(stats.frames_sent < frames as u64);
    // Generous bounds for a loaded two-core machine: a blocked write would hold a frame forever.
    assert!(worst < Duration::from_millis(500), "worst frame {worst:?}");
    assert!(session.stages.sinks_us / (frames as f64) < 2000.0, "viewer sink cost per frame");
    assert_eq!(server.stats().clients, 1, "the stalled client is still connected");
    drop(stalled);
}

/// A finished run: every frame from /frames.json, the scene from /scene.json.
#[test]
fn serves_a_finished_run() {
    let skeleton = humanoid();
    let postures: Vec<Posture> = (0..25).map(|_| Posture::rest(&skeleton)).collect();
    let run = viewer::recorded::RecordedRun {
        skeleton: &skeleton,
        postures: &postures,
        rate_hz: 50.0,
        up: skeleton.up,
        report: None,
        recording: None,
        support_joints: viewer::recorded::default_support_joints(&skeleton),
    };
    let (scene, frames) = viewer::recorded::recorded_frames(&run, "rest", false);
    assert_eq!(frames.len(), 25);
    assert!((frames[1].time_s - 0.02).abs() < 1e-12);
    let server = ViewerServer::start_recorded(config(None), scene, SceneAssets::default(), &frames).expect("starts");
    let (status, _, body) = get(server.local_addr(), "/frames.json", "");
    assert_eq!(status, 200);
    let v: serde_json::Value = serde_json::from_slice(&body).expect("JSON");
    assert_eq!(v["frames"].as_array().map(Vec::len), Some(25));
    assert_eq!(v["frames"][0]["joints_m"].as_array().map(Vec::len), Some(3 * skeleton.joint_count()));
    assert!(v["frames"][0]["support_m"].as_array().is_some_and(|p| p.len() >= 3));
    let (_, _, body) = get(server.local_addr(), "/scene.json", "");
    let s: serde_json::Value = serde_json::from_slice(&body).expect("JSON");
    assert_eq!(s["type"], "scene");
    assert_eq!(s["mode"], "recorded");
    assert_eq!(s["frame_count"], 25);
}

/// What the live viewer computed for each frame: its constraint messages (as streamed), the same
/// points at full precision, and the posture (as the run's BVH would hold it).
#[derive(Default)]
struct LiveLog {
    msgs: Vec<Vec<viewer::messages::ConstraintMsg>>,
    points: Vec<Vec<LivePoints>>,
    postures: Vec<Posture>,
}

/// A constraint's id, goal point and effector point in one frame, at full precision.
type LivePoints = (u64, Option<glam::DVec3>, Option<glam::DVec3>);

/// A sink that records what [`viewer::live_sink`] would stream, through the same functions.
struct LiveRecorder {
    up: primo::skeleton::UpAxis,
    log: Arc<std::sync::Mutex<LiveLog>>,
}

impl primo::sinks::Sink for LiveRecorder {
    fn frame(&mut self, out: &primo::sinks::FrameOut) -> anyhow::Result<()> {
        let msgs = viewer::messages::constraint_msgs(out.report, out.tasks, out.fk, self.up);
        let points = out
            .report
            .tasks
            .iter()
            .map(|t| {
                let (g, e) = out
                    .tasks
                    .get(t.handle)
                    .map(|task| primo::tasks::points::constraint_points(task, out.fk, self.up))
                    .unwrap_or((None, None));
                (t.handle.to_bits(), g, e)
            })
            .collect();
        let mut log = self.log.lock().unwrap_or_else(|e| e.into_inner());
        log.msgs.push(msgs);
        log.points.push(points);
        log.postures.push(out.posture.clone());
        Ok(())
    }
    fn finish(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
    fn describe(&self) -> String {
        "live recorder".into()
    }
}

/// A short run writes a report whose constraints carry the goal and effector points of the live
/// viewer (to the report's 1 µm rounding), and `primo view` serves them in its frames exactly as the
/// live stream does, so playback draws the same error lines; a killed run's report is still repaired.
#[test]
fn finished_run_frames_carry_the_live_constraint_points() {
    let dir = temp_dir("report-points");
    let skeleton = humanoid();
    let recording = sample();
    let mut session = clarinet_session(&skeleton, recording.up);
    let report_path = dir.join("run.json");
    // As `primo run --report` creates it: without the up axis, which it infers.
    session.add_sink(Box::new(primo::sinks::Inline::new(
        primo::sinks::ReportJson::create(&report_path, recording.rate_hz).expect("report"),
    )));
    let log = Arc::new(std::sync::Mutex::new(LiveLog::default()));
    session.add_sink(Box::new(LiveRecorder { up: recording.up, log: log.clone() }));
    let names: Arc<[String]> = recording.sensor_names.clone().into();
    let n = 120.min(recording.frame_count());
    for f in 0..n {
        session.process(&SensorFrame::from_recording(&recording, &names, f)).expect("frame solves");
    }
    session.finish().expect("sinks finish");
    let log = log.lock().unwrap_or_else(|e| e.into_inner());
    assert_eq!(log.points.len(), n);

    let report = primo::plot::Report::from_path(&report_path).expect("report reads");
    assert!(!report.repaired && report.summary.is_some());
    assert_eq!(report.frames.len(), n);
    // Half the rounding step, and a little for the decimal text.
    let tol = 0.5e-6 + 1e-12;
    let mut kinds_with_points = std::collections::BTreeSet::new();
    let mut compared = 0;
    for (f, live) in report.frames.iter().zip(&log.points) {
        assert_eq!(f.constraints.len(), live.len());
        for (c, (id, goal, effector)) in f.constraints.iter().zip(live) {
            assert_eq!(c.id, *id);
            for (what, written, live) in [("goal", c.goal_m, *goal), ("effector", c.effector_m, *effector)] {
                match (written, live) {
                    (Some(w), Some(l)) => {
                        let d = (glam::DVec3::from_array(w) - l).abs().max_element();
                        assert!(d <= tol, "frame {} {} {what}: report {w:?}, live {l:?}", f.frame, c.label());
                        compared += 1;
                    }
                    (None, None) => {}
                    (w, l) => panic!("frame {} {} {what}: report {w:?}, live {l:?}", f.frame, c.label()),
                }
            }
            if c.goal_m.is_some() && c.effector_m.is_some() {
                kinds_with_points.insert(c.kind.clone().unwrap_or_default());
            }
        }
    }
    for kind in ["position", "fix_position", "center_of_mass"] {
        assert!(kinds_with_points.contains(kind), "{kind} has points: {kinds_with_points:?}");
    }
    assert!(compared > 1000, "{compared} points compared");
    // A kind without points writes none.
    let text = std::fs::read_to_string(&report_path).expect("report text");
    let first: serde_json::Value =
        serde_json::from_str(text.lines().nth(2).expect("first frame line").trim_end_matches(',')).expect("frame JSON");
    for c in first["constraints"].as_array().expect("constraints") {
        if ["orientation", "joint_target", "posture"].contains(&c["kind"].as_str().unwrap_or("")) {
            assert!(c.get("goal_m").is_none() && c.get("effector_m").is_none(), "{c}");
        }
    }

    // Playback serves the live messages' points (both rounded to 0.1 mm for the page).
    let run = viewer::recorded::RecordedRun {
        skeleton: &skeleton,
        postures: &log.postures,
        rate_hz: recording.rate_hz,
        up: recording.up,
        report: Some(&report),
        recording: Some(&recording),
        support_joints: viewer::recorded::default_support_joints(&skeleton),
    };
    let (_, frames) = viewer::recorded::recorded_frames(&run, "run", false);
    assert_eq!(frames.len(), n);
    let mut lines = 0;
    for (frame, live) in frames.iter().zip(&log.msgs) {
        assert_eq!(frame.constraints.len(), live.len());
        for (r, l) in frame.constraints.iter().zip(live) {
            assert_eq!((r.id, r.level, &r.kind), (l.id, l.level, &l.kind));
            for (served, streamed) in [(r.goal_m, l.goal_m), (r.effector_m, l.effector_m)] {
                assert_eq!(served.is_some(), streamed.is_some(), "{} in frame {}", l.name, frame.index);
                if let (Some(a), Some(b)) = (served, streamed) {
                    // Equal, but for a value within the report's 1 µm of a 0.1 mm rounding boundary,
                    // which rounds to the neighbouring 0.1 mm (one step, plus f32 spacing near 2 m).
                    let d = (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0f32, f32::max);
                    assert!(d <= 1.0e-4 + 4.0e-7, "{} in frame {}: served {a:?}, streamed {b:?}", l.name, frame.index);
                }
            }
            lines += usize::from(r.goal_m.is_some() && r.effector_m.is_some() && r.active);
        }
    }
    assert!(lines > n, "{lines} constraint lines in {n} frames");

    // A run killed mid-frame: the report is closed after its last whole frame, points and all.
    // Frame 60 is line 62 (after the format and the frames' opening lines).
    let cut = text.lines().take(62).map(|l| l.len() + 1).sum::<usize>() + 40;
    let killed = dir.join("killed.json");
    std::fs::write(&killed, &text[..cut]).expect("written");
    assert!(primo::sinks::repair_report(&killed).expect("repairs"));
    let repaired = primo::plot::Report::from_path(&killed).expect("repaired report reads");
    assert_eq!(repaired.frames.len(), 60);
    let as_json = |r: &primo::plot::Report| serde_json::to_value(&r.frames[59].constraints).expect("JSON");
    assert_eq!(as_json(&repaired), as_json(&report));
    assert!(repaired.frames[59].constraints.iter().any(|c| c.goal_m.is_some() && c.effector_m.is_some()));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The reference video is served whole and by byte ranges (for seeking).
#[test]
fn serves_the_video_by_ranges() {
    let dir = temp_dir("video");
    let video = dir.join("reference.mp4");
    let data: Vec<u8> = (0..10_000u32).map(|i| (i % 251) as u8).collect();
    std::fs::write(&video, &data).expect("video written");
    let server = ViewerServer::start_live(config(Some(video)), SceneAssets::default()).expect("starts");
    let (status, head, body) = get(server.local_addr(), "/video", "");
    assert_eq!(status, 200);
    assert!(head.to_ascii_lowercase().contains("video/mp4"));
    assert_eq!(body, data);
    let (status, head, body) = get(server.local_addr(), "/video", "Range: bytes=100-199\r\n");
    assert_eq!(status, 206);
    assert!(head.contains("bytes 100-199/10000"), "{head}");
    assert_eq!(body, &data[100..200]);
}

fn write_obj(dir: &Path) -> PathBuf {
    // A long thin box along X, 0.5 by 0.02 by 0.04 (our own text).
    let path = dir.join("stick.obj");
    let (x, y, z) = (0.5, 0.02, 0.04);
    let mut text = String::from("o stick\n");
    for i in 0..8 {
        let v = [if i & 1 == 0 { 0.0 } else { x }, if i & 2 == 0 { 0.0 } else { y }, if i & 4 == 0 { 0.0 } else { z }];
        text.push_str(&format!("v {} {} {}\n", v[0], v[1], v[2]));
    }
    for f in ["1 3 4 2", "5 6 8 7", "1 2 6 5", "3 7 8 4", "1 5 7 3", "2 4 8 6"] {
        text.push_str(&format!("f {f}\n"));
    }
    std::fs::write(&path, text).expect("OBJ written");
    path
}

/// OBJ props are normalised along +Y from 0 to 1; segment meshes keep their units and name a joint.
#[test]
fn obj_props_and_meshes() {
    let dir = temp_dir("obj");
    let obj = write_obj(&dir);
    let prop = assets::parse_prop(&format!("{}:A:B", obj.display())).expect("prop loads");
    assert_eq!((prop.sensor_a.as_str(), prop.sensor_b.as_str()), ("A", "B"));
    assert_eq!(prop.mesh.indices.len(), 12 * 3, "six quads triangulated");
    let ys: Vec<f32> = prop.mesh.vertices.chunks(3).map(|v| v[1]).collect();
    let (lo, hi) = ys.iter().fold((f32::MAX, f32::MIN), |(a, b), &y| (a.min(y), b.max(y)));
    assert!(lo.abs() < 1e-6 && (hi - 1.0).abs() < 1e-6, "long axis along +Y from 0 to 1: {lo}..{hi}");
    let thick = prop.mesh.vertices.chunks(3).map(|v| v[0].abs().max(v[2].abs())).fold(0.0f32, f32::max);
    assert!((thick - 0.04).abs() < 1e-5, "cross-section scaled with the length: {thick}");
    let clarinet = assets::parse_prop("CLAR_TOP:CLAR_BELL").expect("built-in");
    assert!(clarinet.mesh.indices.len() > 100);
    assert!(assets::parse_prop("only_one").is_err());
    assert!(assets::parse_prop(&format!("{}:A:B", dir.join("missing.obj").display())).is_err());
    let skeleton = humanoid();
    let mesh = assets::parse_mesh(&format!("l_wrist:{}", obj.display()), &skeleton).expect("mesh loads");
    assert_eq!(mesh.joint, skeleton.joint_index("l_wrist").expect("joint"));
    assert!(assets::parse_mesh(&format!("no_such_joint:{}", obj.display()), &skeleton).is_err());
    // The built-in model round-trips through OBJ text.
    let text = assets::mesh_to_obj(&assets::clarinet_mesh(), 0.66);
    let path = dir.join("clarinet.obj");
    std::fs::write(&path, text).expect("written");
    let back = assets::load_obj(&path).expect("reads back");
    assert_eq!(back.indices.len(), assets::clarinet_mesh().indices.len());
}
