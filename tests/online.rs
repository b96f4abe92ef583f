//! The online path end to end: a recording played out by the emulator on a pseudo-terminal (the
//! lines protocol) and on loopback UDP (OSC), received as a live device, solved by a session in online
//! mode, gives the same postures as the offline run of the same recording.

use primo::devices::emulate::{EmulateConfig, Emulator, Protocol};
use primo::devices::{open, DeviceOptions};
use primo::frame::SensorFrame;
use primo::recordings::Recording;
use primo::sample::generate_clarinet;
use primo::script::Recipe;
use primo::session::{Mode, Session, SessionOptions};
use primo::{Posture, Skeleton};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn session(skeleton: &Skeleton, mode: Mode) -> Session {
    let recipe = Recipe::load(&root().join("scripts/clarinet.rhai"), skeleton, &[root().join("scripts")])
        .unwrap_or_else(|e| panic!("{e}"));
    Session::new(skeleton.clone(), recipe, SessionOptions { mode, ..SessionOptions::default() }).expect("session")
}

fn offline(skeleton: &Skeleton, rec: &Recording) -> Vec<Posture> {
    let names: Arc<[String]> = rec.sensor_names.clone().into();
    let mut s = session(skeleton, Mode::Offline { iterations: 20 });
    (0..rec.frame_count())
        .map(|f| {
            s.process(&SensorFrame::from_recording(rec, &names, f)).expect("solves");
            s.posture.clone()
        })
        .collect()
}

/// Receives `rec` played by the emulator to `target` (`pty`, or an OSC address the device listens on
/// first) and solves every frame online with 20 iterations.
fn online(skeleton: &Skeleton, rec: &Recording, target: &str) -> BTreeMap<u64, Posture> {
    // For OSC the receiver listens before the emulator sends (UDP keeps nothing for a closed port).
    let mut early = if target.starts_with("osc://") {
        Some(open(target, &DeviceOptions::default()).expect("OSC device opens"))
    } else {
        None
    };
    let emulator =
        Emulator::spawn(rec.clone(), target, EmulateConfig { protocol: Protocol::Lines, ..Default::default() })
            .expect("emulator starts");
    let mut device = match early.take() {
        Some(d) => d,
        None => open(emulator.receive_uri(), &DeviceOptions::default()).expect("device opens"),
    };
    let mut s = session(skeleton, Mode::Online { iterations: 20, budget_us: None });
    let mut out = BTreeMap::new();
    let start = Instant::now();
    while out.len() < rec.frame_count() && start.elapsed() < Duration::from_secs(15) {
        match device.poll(Duration::from_millis(50)) {
            Ok(Some(frame)) => {
                s.process(&frame).expect("solves");
                out.insert(frame.index, s.posture.clone());
            }
            Ok(None) => {
                if emulator.is_finished() && start.elapsed() > Duration::from_secs(1) {
                    break;
                }
            }
            Err(e) if e.is_end_of_stream() => break,
            Err(e) => panic!("device error: {e}"),
        }
    }
    emulator.stop();
    let _ = emulator.join();
    out
}

fn compare(offline: &[Posture], online: &BTreeMap<u64, Posture>, tolerance: f64) -> f64 {
    let mut worst: f64 = 0.0;
    for (index, p) in online {
        let q = &offline[*index as usize];
        for (a, b) in p.q.iter().zip(&q.q) {
            worst = worst.max((a - b).abs());
        }
    }
    assert!(worst <= tolerance, "online and offline differ by {worst}");
    worst
}

/// Lines protocol over a pseudo-terminal: the samples arrive bit-exact, so every frame's posture
/// equals the offline one.
#[cfg(unix)]
#[test]
fn emulator_over_pty_matches_offline() {
    let skeleton = primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron")).expect("humanoid");
    let rec = generate_clarinet(&skeleton, 1.5, 100.0, 11).expect("sample").recording;
    let reference = offline(&skeleton, &rec);
    let got = online(&skeleton, &rec, "pty");
    assert_eq!(got.len(), rec.frame_count(), "every frame arrives");
    let worst = compare(&reference, &got, 1e-12);
    eprintln!("pty: {} frames, largest joint difference {worst:e}", got.len());
}

/// OSC over loopback UDP: 32-bit floats, so postures agree within what single precision allows on
/// metre-scale positions (a few micrometres, a few microradians once solved).
#[test]
fn emulator_over_osc_matches_offline() {
    let skeleton = primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron")).expect("humanoid");
    let rec = generate_clarinet(&skeleton, 1.5, 100.0, 12).expect("sample").recording;
    let reference = offline(&skeleton, &rec);
    let got = online(&skeleton, &rec, "osc://127.0.0.1:39517");
    assert!(got.len() * 10 >= rec.frame_count() * 9, "only {} of {} frames arrived", got.len(), rec.frame_count());
    let worst = compare(&reference, &got, 1e-3);
    eprintln!("osc: {} frames, largest joint difference {worst:e}", got.len());
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("primo-online-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// One recipe file describes a whole setup: `primo run RECIPE` with no --recording or --device
/// opens the device the recipe declares (its replay file found beside the recipe), the recipe's
/// sensor alias works on the live stream, and `osc_send` from `on_frame` reaches the --osc-out target
/// with the sensor's position.
#[test]
fn recipe_declares_its_device_and_sends_osc() {
    let skeleton = primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron")).expect("humanoid");
    let rec = generate_clarinet(&skeleton, 2.0, 100.0, 13).expect("sample").recording;
    let dir = temp_dir("declared");
    primo::recordings::c3d::write_c3d(&dir.join("take.c3d"), &rec).expect("writes the take");
    let recipe = dir.join("setup.rhai");
    std::fs::write(
        &recipe,
        r#"
device("replay:take.c3d?speed=4");
sensor_alias("top", "CLAR_TOP");
position("r_wrist", #{ name: "rhand", goal: sensor("top"), priority: 1 });
posture("rest", 0.1);
fn on_frame(frame) {
    let p = frame.sensor("top");
    if p != () { osc_send("/test/top", [frame.index, p]); }
}
"#,
    )
    .expect("recipe");
    let listener = std::net::UdpSocket::bind("127.0.0.1:0").expect("UDP listener");
    listener.set_read_timeout(Some(Duration::from_millis(200))).expect("timeout");
    let target = listener.local_addr().expect("address").to_string();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_primo"))
        .arg("run")
        .arg(&recipe)
        .args(["--osc-out", &target, "--seconds", "3", "-q"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("primo runs");
    // Collect /test/top messages while the run goes on.
    let mut got: Vec<(usize, [f32; 3])> = Vec::new();
    let start = Instant::now();
    let mut buf = vec![0u8; 65536];
    while start.elapsed() < Duration::from_secs(8) {
        let Ok(n) = listener.recv(&mut buf) else {
            if got.len() > 10 && start.elapsed() > Duration::from_secs(4) {
                break;
            }
            continue;
        };
        let Ok((_, packet)) = rosc::decoder::decode_udp(&buf[..n]) else { continue };
        let mut stack = vec![packet];
        while let Some(p) = stack.pop() {
            match p {
                rosc::OscPacket::Bundle(b) => stack.extend(b.content),
                rosc::OscPacket::Message(m) if m.addr == "/test/top" => {
                    let index = match m.args.first() {
                        Some(rosc::OscType::Int(i)) => *i as usize,
                        other => panic!("index argument: {other:?}"),
                    };
                    let xyz: Vec<f32> = m.args[1..].iter().filter_map(|a| a.clone().float()).collect();
                    assert_eq!(xyz.len(), 3, "x y z after the index: {:?}", m.args);
                    got.push((index, [xyz[0], xyz[1], xyz[2]]));
                }
                rosc::OscPacket::Message(_) => {}
            }
        }
    }
    let out = child.wait_with_output().expect("primo ends");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "primo run failed:\n{stdout}\n{stderr}");
    assert!(stderr.contains("using the recipe's device"), "{stderr}");
    assert!(stdout.contains("latency arrival to posture out"), "{stdout}");
    assert!(got.len() >= 50, "only {} osc_send messages arrived:\n{stdout}\n{stderr}", got.len());
    let top = rec.sensor_index("CLAR_TOP").expect("CLAR_TOP");
    for (index, xyz) in &got {
        let s = rec.sample(*index, top);
        assert!(s.valid, "frame {index}: sent a missing sample");
        for k in 0..3 {
            assert!((f64::from(xyz[k]) - s.position[k]).abs() < 1e-5, "frame {index}: {xyz:?} vs {:?}", s.position);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// On a live stream the loop gives each recipe callback half the frame period: an `on_frame` that
/// turns endless after frame 100, under an operation budget too large to stop it, is stopped by that
/// time budget and suspended after three frames, while the stream goes on to its end.
#[test]
fn live_streams_give_callbacks_a_time_budget_from_the_frame_period() {
    use primo::devices::replay::ReplayDevice;
    use primo::script::{Callback, Language, Limits};
    use primo::session::run_loop::{self, LoopEnd, LoopOptions, NoObserver};
    let skeleton = primo::skeleton::file::load_skeleton_ron(&root().join("skeletons/humanoid.ron")).expect("humanoid");
    let limits = Limits { rhai_operations: u64::MAX, ..Limits::default() };
    let source = r#"
        position("r_wrist", #{ name: "hand", goal: vec3(0.3, -0.2, 1.0), priority: 1 });
        fn on_frame(frame) { if frame.index >= 100 { loop { } } }
    "#;
    let recipe = Recipe::load_str_with_limits(
        source,
        Language::Rhai,
        std::path::Path::new("live.rhai"),
        &skeleton,
        &[],
        &limits,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let options = SessionOptions { mode: Mode::Online { iterations: 1, budget_us: None }, ..SessionOptions::default() };
    let mut session = Session::new(skeleton, recipe, options).expect("session");
    let rec = generate_clarinet(&session.skeleton, 0.4, 500.0, 3).expect("sample").recording;
    let mut device = ReplayDevice::shared("replay:live", Arc::new(rec), 1.0, false).expect("replay");
    let loop_options = LoopOptions { callback_budget_share: Some(0.5), ..LoopOptions::default() };
    let outcome = run_loop::run(&mut session, &mut device, &loop_options, &mut NoObserver).expect("loop runs");
    assert_eq!((outcome.end, outcome.frames), (LoopEnd::EndOfStream, 200));
    assert_eq!(session.recipe.suspended_callbacks(), [Callback::OnFrame]);
    let budget_errors = session.errors.iter().filter(|e| e.contains("time budget")).count();
    assert!(budget_errors >= 1, "{:?}", session.errors);
    assert!(
        session.errors.iter().any(|e| e.contains("suspended until the recipe is reloaded")),
        "{:?}",
        session.errors
    );
}
