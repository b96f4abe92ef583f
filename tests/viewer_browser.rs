//! The viewer in a real browser: `primo run --view` on the bundled sample with a watched copy of the
//! clarinet recipe, and `web/tests/viewer.spec.mjs` driving headless Chromium through playwright-core
//! (page loads, skeleton pixels on a screenshot, frames stream, the panel follows recipe reloads and
//! errors). Skips with a message when Chromium, node or `web/node_modules` is missing, except under CI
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

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
    l.local_addr().expect("address").port()
}

#[test]
fn viewer_page_in_headless_chromium() {
    let chromium =
        std::env::var_os("CHROMIUM").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    if let Some(why) = missing_prerequisite(&chromium) {
        if std::env::var_os("CI").is_some() {
            panic!("the browser test cannot run under CI: {why}");
        }
        eprintln!("skipped: viewer browser test: {why}");
        return;
    }
    let dir = std::env::temp_dir().join(format!("primo-viewer-browser-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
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
        .env("PRIMO_WEB_DIR", root().join("web"))
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .spawn()
        .expect("primo starts");
    let mut primo = Primo(child);
    let out_dir = root().join("target/viewer-browser");
    let start = Instant::now();
    let mut node = Command::new("node")
        .arg(root().join("web/tests/viewer.spec.mjs"))
        .env("PRIMO_URL", format!("http://{addr}/"))
        .env("PRIMO_RECIPE", &recipe)
        .env("PRIMO_OUT", &out_dir)
        .env("CHROMIUM", &chromium)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("node starts");
    // The script bounds each of its waits; this bounds the whole.
    let status = loop {
        if let Some(s) = node.try_wait().expect("node status") {
            break Some(s);
        }
        if start.elapsed() > Duration::from_secs(240) {
            let _ = node.kill();
            let _ = node.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut report = String::new();
    if let Some(mut o) = node.stdout.take() {
        let _ = o.read_to_string(&mut report);
    }
    if let Some(mut e) = node.stderr.take() {
        let _ = e.read_to_string(&mut report);
    }
    let _ = primo.0.kill();
    let _ = primo.0.wait();
    let primo_log = std::fs::read_to_string(&log_path).unwrap_or_default();
    eprintln!("{report}\nscreenshots in {}\nprimo's log:\n{primo_log}", out_dir.display());
    assert!(status.is_some(), "the browser test did not finish in 240 s");
    assert!(status.is_some_and(|s| s.success()), "the browser test failed:\n{report}");
    assert!(primo_log.contains("recipe reloaded"), "the session did not reload the recipe:\n{primo_log}");
    let _ = std::fs::remove_dir_all(&dir);
}
