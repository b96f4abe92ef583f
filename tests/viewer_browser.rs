//! The viewer in a real browser: `primo run --view` on the bundled sample with a watched copy of the
//! clarinet recipe, and `web/tests/viewer.spec.mjs` driving headless Chromium through playwright-core
//! (page loads, the body drawn as volumes on a screenshot, frames stream, the panel follows recipe
//! reloads and errors); and `primo view` of a short run with a reference video that Chromium itself recorded
//! (`web/tests/video.spec.mjs`: MediaRecorder on a canvas, no ffmpeg), whose element must follow the
//! timeline. Skips with a message when Chromium, node or `web/node_modules` is missing, except under CI
//! (the `CI` variable set), where that is a failure.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Why the test cannot run here, if it cannot.
fn missing_prerequisite(chromium: &Path) -> Option<String> {
    if !chromium.is_file() {
        return Some(format!("{} not found (apt-get install chromium)", chromium.display()));
    }
    for package in ["three", "playwright-core"] {
        if !root().join("web/node_modules").join(package).is_dir() {
            return Some(format!("web/node_modules/{package} missing (npm ci --prefix web)"));
        }
    }
    match Command::new("node").arg("--version").output() {
        Ok(o) if o.status.success() => None,
        _ => Some("node not found (apt-get install nodejs npm)".to_string()),
    }
}

/// Ends the primo process this test started, whatever happens to the test.
struct Primo(Child);

impl Drop for Primo {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// One browser test at a time: both drive Chromium on software WebGL, and the video test measures
/// timings that a second browser on a two-core machine would blur.
static BROWSER: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn browser_lock() -> std::sync::MutexGuard<'static, ()> {
    BROWSER.lock().unwrap_or_else(|e| e.into_inner())
}

/// Chromium's path, or why the browser tests cannot run (a failure under CI).
fn chromium_or_skip(test: &str) -> Option<PathBuf> {
    let chromium =
        std::env::var_os("CHROMIUM").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    if let Some(why) = missing_prerequisite(&chromium) {
        if std::env::var_os("CI").is_some() {
            panic!("the browser test cannot run under CI: {why}");
        }
        eprintln!("skipped: {test}: {why}");
        return None;
    }
    Some(chromium)
}

/// Runs `node ARGS` with the environment, bounded by `limit`: (exit status, None when it ran past
/// the limit; its stdout and stderr).
fn node(args: &[&std::ffi::OsStr], envs: &[(&str, &std::ffi::OsStr)], limit: Duration) -> (Option<bool>, String) {
    let mut child = Command::new("node")
        .args(args)
        .envs(envs.iter().copied())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("node starts");
    // Drained on threads, so that a chatty script never blocks on a full pipe.
    let drain = |pipe: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut text = String::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_string(&mut text);
            }
            text
        })
    };
    let out = drain(child.stdout.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let err = drain(child.stderr.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("node status") {
            break Some(s.success());
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let text = out.join().unwrap_or_default() + &err.join().unwrap_or_default();
    (status, text)
}

/// The reference video in a real browser: Chromium records a 7 s WebM of a canvas whose colour
/// encodes its time; `primo view` plays a 6 s run with it at offset 0.5 s; the page must load it,
/// seek it to frame time + offset when scrubbed (showing that picture), keep it in step while
/// playing, pause it with the timeline and follow the speed.
#[test]
fn reference_video_in_headless_chromium() {
    let Some(chromium) = chromium_or_skip("viewer video browser test") else { return };
    let _one_browser = browser_lock();
    let dir = fresh_dir("primo-viewer-video");
    let out_dir = root().join("target/viewer-browser");
    let spec = root().join("web/tests/video.spec.mjs");
    let webm = dir.join("reference.webm");
    let envs = [("CHROMIUM", chromium.as_os_str()), ("PRIMO_OUT", out_dir.as_os_str())];
    let (made, log) = node(&[spec.as_os_str(), "make".as_ref(), webm.as_os_str()], &envs, Duration::from_secs(120));
    eprintln!("{log}");
    assert_eq!(made, Some(true), "Chromium did not record the WebM:\n{log}");

    let (bvh, report) = (dir.join("run.bvh"), dir.join("run.json"));
    let solved = Command::new(env!("CARGO_BIN_EXE_primo"))
        .arg("run")
        .arg(root().join("scripts/clarinet.rhai"))
        .args(["--online", "--quiet", "--frames", "600", "--bvh"])
        .arg(&bvh)
        .arg("--report")
        .arg(&report)
        .output()
        .expect("primo run starts");
    assert!(solved.status.success(), "primo run failed:\n{}", String::from_utf8_lossy(&solved.stderr));

    let addr = format!("127.0.0.1:{}", free_port());
    let log_path = dir.join("primo.log");
    let child = Command::new(env!("CARGO_BIN_EXE_primo"))
        .arg("view")
        .arg(&bvh)
        .arg("--report")
        .arg(&report)
        .args(["--addr", &addr, "--video-offset", "0.5", "--video"])
        .arg(&webm)
        // The page built into this primo, and three.js from web/ of the source tree.
        .env_remove("PRIMO_WEB_DIR")
        .stdout(Stdio::null())
        .stderr(Stdio::from(std::fs::File::create(&log_path).expect("log file")))
        .spawn()
        .expect("primo view starts");
    let mut primo = Primo(child);
    let url = std::ffi::OsString::from(format!("http://{addr}/"));
    let envs = [envs[0], envs[1], ("PRIMO_URL", url.as_os_str()), ("PRIMO_VIDEO_OFFSET", "0.5".as_ref())];
    let (status, report_text) = node(&[spec.as_os_str(), "check".as_ref()], &envs, Duration::from_secs(180));
    let _ = primo.0.kill();
    let _ = primo.0.wait();
    let primo_log = std::fs::read_to_string(&log_path).unwrap_or_default();
    eprintln!("{report_text}\nscreenshots in {}\nprimo's log:\n{primo_log}", out_dir.display());
    assert!(status.is_some(), "the video browser test did not finish in 180 s");
    assert_eq!(status, Some(true), "the video browser test failed:\n{report_text}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// An empty folder under the system's temporary folder, named for the test and this process.
fn fresh_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
    l.local_addr().expect("address").port()
}

#[test]
fn viewer_page_in_headless_chromium() {
    let Some(chromium) = chromium_or_skip("viewer browser test") else { return };
    let _one_browser = browser_lock();
    let dir = fresh_dir("primo-viewer-browser");
    let recipe = dir.join("clarinet.rhai");
    std::fs::copy(root().join("scripts/clarinet.rhai"), &recipe).expect("recipe copied");
    let log_path = dir.join("primo.log");
    let log = std::fs::File::create(&log_path).expect("log file");
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    let child = Command::new(env!("CARGO_BIN_EXE_primo"))
        .arg("run")
        .arg(&recipe)
        .args(["--view", &addr, "--watch", "--quiet", "--online", "--frames", "6000"])
        .args(["--prop", "CLAR_TOP:CLAR_BELL"])
        // The page built into this primo, and three.js from web/ of the source tree.
        .env_remove("PRIMO_WEB_DIR")
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .spawn()
        .expect("primo starts");
    let mut primo = Primo(child);
    let out_dir = root().join("target/viewer-browser");
    let spec = root().join("web/tests/viewer.spec.mjs");
    let url = std::ffi::OsString::from(format!("http://{addr}/"));
    let envs = [
        ("PRIMO_URL", url.as_os_str()),
        ("PRIMO_RECIPE", recipe.as_os_str()),
        ("PRIMO_OUT", out_dir.as_os_str()),
        ("CHROMIUM", chromium.as_os_str()),
    ];
    // The script bounds each of its waits; this bounds the whole.
    let (status, report) = node(&[spec.as_os_str()], &envs, Duration::from_secs(240));
    let _ = primo.0.kill();
    let _ = primo.0.wait();
    let primo_log = std::fs::read_to_string(&log_path).unwrap_or_default();
    eprintln!("{report}\nscreenshots in {}\nprimo's log:\n{primo_log}", out_dir.display());
    assert!(status.is_some(), "the browser test did not finish in 240 s");
    assert_eq!(status, Some(true), "the browser test failed:\n{report}");
    assert!(primo_log.contains("recipe reloaded"), "the session did not reload the recipe:\n{primo_log}");
    let _ = std::fs::remove_dir_all(&dir);
}
