//! The HTTP and WebSocket server of the viewer (see the module docs of [`crate::viewer`]).

use super::messages::{FrameMsg, SceneMsg};
use super::{SceneAssets, Shared};
use anyhow::Context;
use serde::Serialize;
use std::io::{Read, Seek, SeekFrom};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tiny_http::{Header, Request, Response, StatusCode};

/// Where and what to serve.
#[derive(Debug, Clone)]
pub struct ViewerConfig {
    /// A loopback address (`127.0.0.1:0` picks a free port).
    pub addr: SocketAddr,
    /// The folder with `node_modules/three` (three.js is installed with npm, not built in).
    pub web_dir: PathBuf,
    /// A folder whose `index.html`, `viewer.js` and `viewer.css` replace the built-in ones where it
    /// has them (`--web-dir`: work on the page without rebuilding); `None` serves the built-in page.
    pub page_dir: Option<PathBuf>,
    /// The reference video file, served at `/video`.
    pub video: Option<PathBuf>,
}

/// Counters of the stream, for tests and the end-of-run summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ViewerStats {
    pub clients: usize,
    /// Frames written to clients, all clients together.
    pub frames_sent: u64,
    /// Frames that a client skipped because it was still busy with an older one.
    pub frames_skipped: u64,
}

/// A running viewer server; dropping it stops accepting requests and ends idle client threads.
pub struct ViewerServer {
    shared: Arc<Shared>,
    server: Arc<tiny_http::Server>,
    addr: SocketAddr,
    video: Option<PathBuf>,
}

impl ViewerServer {
    /// Starts a server for a live session (frames come from [`super::live_sink`]).
    pub fn start_live(config: ViewerConfig, assets: SceneAssets) -> anyhow::Result<Self> {
        Self::start(config, SceneMsg::default(), assets, None)
    }

    /// Starts a server for a finished run: the scene and every frame are fixed.
    pub fn start_recorded(
        config: ViewerConfig,
        scene: SceneMsg,
        assets: SceneAssets,
        frames: &[FrameMsg],
    ) -> anyhow::Result<Self> {
        #[derive(Serialize)]
        struct All<'a> {
            frames: &'a [FrameMsg],
        }
        let json = serde_json::to_vec(&All { frames })?;
        Self::start(config, scene, assets, Some(json))
    }

    fn start(
        config: ViewerConfig,
        scene: SceneMsg,
        assets: SceneAssets,
        recorded: Option<Vec<u8>>,
    ) -> anyhow::Result<Self> {
        if !config.addr.ip().is_loopback() {
            anyhow::bail!("the viewer serves on loopback only; {} is not a loopback address", config.addr);
        }
        if let Some(v) = &config.video {
            if !v.is_file() {
                anyhow::bail!("--video {}: no such file", v.display());
            }
        }
        let shared = Arc::new(Shared::new(scene, assets, recorded));
        // The server's threads (tiny_http's and ours) are started from a thread that blocks SIGPIPE,
        // so they inherit the mask: `primo` restores SIGPIPE's default action (a quiet exit when
        // stdout is a closed pipe), and a browser closing a connection mid-write must only fail that
        // write.
        let (tx, rx) = std::sync::mpsc::channel();
        let addr = config.addr;
        let dirs = Dirs { web: config.web_dir.clone(), page: config.page_dir.clone() };
        let video = config.video.clone();
        let shared2 = shared.clone();
        std::thread::Builder::new().name("viewer-http".into()).spawn(move || {
            block_sigpipe();
            match tiny_http::Server::http(addr) {
                Ok(server) => {
                    let server = Arc::new(server);
                    let _ = tx.send(Ok(server.clone()));
                    accept_loop(&server, &shared2, &dirs, video.as_deref());
                }
                Err(e) => {
                    let _ =
                        tx.send(Err(anyhow::Error::from_boxed(e).context(format!("viewer: cannot listen on {addr}"))));
                }
            }
        })?;
        let server = rx.recv().context("viewer: the server thread ended before it started")??;
        let addr =
            server.server_addr().to_ip().ok_or_else(|| anyhow::anyhow!("viewer: the server has no IP address"))?;
        Ok(ViewerServer { shared, server, addr, video: config.video })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's address, `http://127.0.0.1:PORT/`.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }

    pub fn stats(&self) -> ViewerStats {
        ViewerStats {
            clients: self.shared.clients.load(Ordering::SeqCst),
            frames_sent: self.shared.frames_sent.load(Ordering::SeqCst),
            frames_skipped: self.shared.frames_skipped.load(Ordering::SeqCst),
        }
    }

    /// The served video file, if any.
    pub fn video(&self) -> Option<&Path> {
        self.video.as_deref()
    }

    pub(crate) fn shared(&self) -> &Arc<Shared> {
        &self.shared
    }
}

impl Drop for ViewerServer {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
        self.shared.changed.notify_all();
        self.server.unblock();
    }
}

#[cfg(unix)]
fn block_sigpipe() {
    // SAFETY: plain libc calls on a local, initialised signal set; only this thread's mask changes.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGPIPE);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
}

#[cfg(not(unix))]
fn block_sigpipe() {}

/// Where the server finds what it does not build in: three.js, and the page files that replace the
/// built-in ones.
#[derive(Clone)]
struct Dirs {
    web: PathBuf,
    page: Option<PathBuf>,
}

/// The page, built into the binary: a `primo` copied anywhere serves it, and it always matches the
/// messages this binary sends.
const BUILT_IN_PAGE: [(&str, &str); 3] = [
    ("index.html", include_str!("../../web/index.html")),
    ("viewer.js", include_str!("../../web/viewer.js")),
    ("viewer.css", include_str!("../../web/viewer.css")),
];

/// A page file: from the page folder when one is given and has it, else the built-in one.
fn page_file(name: &str, page_dir: Option<&Path>) -> Response<std::io::Cursor<Vec<u8>>> {
    if let Some(data) = page_dir.and_then(|d| std::fs::read(d.join(name)).ok()) {
        return bytes(data, content_type(Path::new(name)));
    }
    match BUILT_IN_PAGE.iter().find(|(n, _)| *n == name) {
        Some((_, built_in)) => bytes(built_in.as_bytes().to_vec(), content_type(Path::new(name))),
        None => text(404, &format!("not found: /{name}")),
    }
}

fn accept_loop(server: &tiny_http::Server, shared: &Arc<Shared>, dirs: &Dirs, video: Option<&Path>) {
    for request in server.incoming_requests() {
        if shared.shutdown.load(Ordering::SeqCst) {
            break;
        }
        let shared = shared.clone();
        let dirs = dirs.clone();
        let video = video.map(Path::to_path_buf);
        // One thread per request: a WebSocket lives as long as its page, and a video or the
        // recorded frames may take a while to send; requests are few (one page on loopback).
        let spawned = std::thread::Builder::new()
            .name("viewer-request".into())
            .spawn(move || handle(request, &shared, &dirs, video.as_deref()));
        if let Err(e) = spawned {
            eprintln!("viewer: cannot start a request thread: {e}");
        }
    }
}

fn header(name: &str, value: &str) -> Option<Header> {
    Header::from_bytes(name.as_bytes(), value.as_bytes()).ok()
}

fn with_headers<R: Read>(mut response: Response<R>, headers: &[(&str, &str)]) -> Response<R> {
    for (k, v) in headers {
        if let Some(h) = header(k, v) {
            response.add_header(h);
        }
    }
    response
}

fn text(status: u16, body: &str) -> Response<std::io::Cursor<Vec<u8>>> {
    with_headers(
        Response::from_string(body).with_status_code(StatusCode(status)),
        &[("Content-Type", "text/plain; charset=utf-8")],
    )
}

fn bytes(body: Vec<u8>, content_type: &str) -> Response<std::io::Cursor<Vec<u8>>> {
    with_headers(Response::from_data(body), &[("Content-Type", content_type), ("Cache-Control", "no-store")])
}

fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase().as_str() {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "json" => "application/json",
        "mp4" | "m4v" => "video/mp4",
        "webm" => "video/webm",
        "ogv" | "ogg" => "video/ogg",
        "mov" => "video/quicktime",
        _ => "application/octet-stream",
    }
}

/// A file of three.js (`rest` checked by [`vendor_path`]). When three.js is not installed at all the
/// answer is the setup instruction, which the page shows.
fn three_file(web_dir: &Path, rest: &str) -> Response<std::io::Cursor<Vec<u8>>> {
    let path = web_dir.join("node_modules/three").join(rest);
    match std::fs::read(&path) {
        Ok(data) => bytes(data, content_type(&path)),
        Err(_) if !super::three_installed(web_dir) => text(404, &super::three_missing_message(web_dir)),
        Err(e) => text(404, &format!("{}: {e}", path.display())),
    }
}

/// `rest` of `/vendor/three/<rest>` if it is a plain relative path under the parts of three.js the
/// page uses (no `..`, no odd characters).
fn vendor_path(rest: &str) -> Option<&str> {
    let plain = rest.split('/').all(|c| {
        !c.is_empty() && c != "." && c != ".." && c.chars().all(|ch| ch.is_ascii_alphanumeric() || "._-".contains(ch))
    });
    (plain && (rest.starts_with("build/") || rest.starts_with("examples/jsm/"))).then_some(rest)
}

fn handle(request: Request, shared: &Arc<Shared>, dirs: &Dirs, video: Option<&Path>) {
    let url = request.url().to_string();
    let path = url.split(['?', '#']).next().unwrap_or("/");
    let response = match path {
        "/" | "/index.html" => page_file("index.html", dirs.page.as_deref()),
        "/viewer.js" | "/viewer.css" => page_file(&path[1..], dirs.page.as_deref()),
        "/ws" => return serve_websocket(request, shared),
        "/scene.json" => {
            let scene = shared.scene();
            match serde_json::to_vec(&SceneWire::new(&scene, &shared.assets)) {
                Ok(json) => bytes(json, "application/json"),
                Err(e) => text(500, &format!("scene: {e}")),
            }
        }
        "/frames.json" => match &shared.recorded_frames {
            Some(json) => bytes(json.clone(), "application/json"),
            None => text(404, "a live session streams its frames over /ws"),
        },
        "/video" => return serve_video(request, video),
        "/favicon.ico" => text(204, ""),
        p => match p.strip_prefix("/vendor/three/").and_then(vendor_path) {
            Some(rest) => three_file(&dirs.web, rest),
            None => text(404, &format!("not found: {p}")),
        },
    };
    let _ = request.respond(response);
}

/// The scene as sent: `{"type": "scene", ...scene fields, ...asset fields}`.
#[derive(Serialize)]
struct SceneWire<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    #[serde(flatten)]
    scene: &'a SceneMsg,
    #[serde(flatten)]
    assets: &'a SceneAssets,
}

impl<'a> SceneWire<'a> {
    fn new(scene: &'a SceneMsg, assets: &'a SceneAssets) -> Self {
        SceneWire { kind: "scene", scene, assets }
    }
}

/// A frame as sent: `{"type": "frame", "skipped": N, ...frame fields}`; `skipped` counts the frames
/// this client missed since its last one.
#[derive(Serialize)]
struct FrameWire<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    seq: u64,
    skipped: u64,
    #[serde(flatten)]
    frame: &'a FrameMsg,
}

/// The reference video, with byte ranges (browsers seek in a video with range requests).
fn serve_video(request: Request, video: Option<&Path>) {
    let Some(path) = video else {
        let _ = request.respond(text(404, "no --video was given"));
        return;
    };
    let mut f = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) => {
            let _ = request.respond(text(404, &format!("{}: {e}", path.display())));
            return;
        }
    };
    let len = f.metadata().map(|m| m.len()).unwrap_or(0);
    let range =
        request.headers().iter().find(|h| h.field.equiv("Range")).and_then(|h| parse_range(h.value.as_str(), len));
    let ctype = content_type(path);
    match range {
        Some((start, end)) if f.seek(SeekFrom::Start(start)).is_ok() => {
            let n = end - start + 1;
            let content_range = format!("bytes {start}-{end}/{len}");
            let response = with_headers(
                Response::new(StatusCode(206), Vec::new(), f.take(n), Some(n as usize), None),
                &[("Content-Type", ctype), ("Accept-Ranges", "bytes"), ("Content-Range", &content_range)],
            );
            let _ = request.respond(response);
        }
        _ => {
            let response = with_headers(
                Response::new(StatusCode(200), Vec::new(), f, Some(len as usize), None),
                &[("Content-Type", ctype), ("Accept-Ranges", "bytes")],
            );
            let _ = request.respond(response);
        }
    }
}

/// `bytes=START-[END]` or `bytes=-SUFFIX` within a file of `len` bytes, as (first, last) inclusive.
fn parse_range(value: &str, len: u64) -> Option<(u64, u64)> {
    let spec = value.trim().strip_prefix("bytes=")?.split(',').next()?.trim();
    let (a, b) = spec.split_once('-')?;
    if len == 0 {
        return None;
    }
    let (start, end) = if a.is_empty() {
        let suffix: u64 = b.parse().ok()?;
        (len.saturating_sub(suffix), len - 1)
    } else {
        let start: u64 = a.parse().ok()?;
        let end = if b.is_empty() { len - 1 } else { b.parse::<u64>().ok()?.min(len - 1) };
        (start, end)
    };
    (start <= end && start < len).then_some((start, end))
}

/// Upgrades the request to a WebSocket and streams to it until it fails or the server stops.
fn serve_websocket(request: Request, shared: &Arc<Shared>) {
    let key = request.headers().iter().find(|h| h.field.equiv("Sec-WebSocket-Key")).map(|h| h.value.to_string());
    let Some(key) = key else {
        let _ = request.respond(text(400, "this address takes WebSocket connections only"));
        return;
    };
    let accept = tungstenite::handshake::derive_accept_key(key.trim().as_bytes());
    let response = with_headers(Response::empty(StatusCode(101)), &[("Sec-WebSocket-Accept", &accept)]);
    let stream = request.upgrade("websocket", response);
    let mut ws = tungstenite::WebSocket::from_raw_socket(stream, tungstenite::protocol::Role::Server, None);
    shared.clients.fetch_add(1, Ordering::SeqCst);
    let _ = stream_frames(&mut ws, shared);
    shared.clients.fetch_sub(1, Ordering::SeqCst);
    let _ = ws.close(None);
    let _ = ws.flush();
}

/// The per-client loop: the scene, then always the newest frame (see the module docs).
fn stream_frames<S: std::io::Read + std::io::Write>(
    ws: &mut tungstenite::WebSocket<S>,
    shared: &Arc<Shared>,
) -> anyhow::Result<()> {
    let mut last_seq = 0u64;
    let mut last_scene_rev = u64::MAX;
    loop {
        let (seq, frame, scene, scene_rev) = {
            let mut latest = shared.lock();
            loop {
                if shared.shutdown.load(Ordering::SeqCst) {
                    return Ok(());
                }
                if latest.seq != last_seq || latest.scene_rev != last_scene_rev {
                    break;
                }
                latest = shared
                    .changed
                    .wait_timeout(latest, Duration::from_millis(500))
                    .map(|(guard, _)| guard)
                    .unwrap_or_else(|e| e.into_inner().0);
            }
            (latest.seq, latest.frame.clone(), latest.scene.clone(), latest.scene_rev)
        };
        if scene_rev != last_scene_rev {
            let json = serde_json::to_string(&SceneWire::new(&scene, &shared.assets))?;
            ws.send(tungstenite::Message::text(json))?;
            last_scene_rev = scene_rev;
        }
        if seq != last_seq {
            if let Some(frame) = frame {
                let skipped = if last_seq == 0 { 0 } else { seq - last_seq - 1 };
                let json = serde_json::to_string(&FrameWire { kind: "frame", seq, skipped, frame: &frame })?;
                ws.send(tungstenite::Message::text(json))?;
                shared.frames_sent.fetch_add(1, Ordering::SeqCst);
                shared.frames_skipped.fetch_add(skipped, Ordering::SeqCst);
            }
            last_seq = seq;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges() {
        assert_eq!(parse_range("bytes=0-99", 1000), Some((0, 99)));
        assert_eq!(parse_range("bytes=900-", 1000), Some((900, 999)));
        assert_eq!(parse_range("bytes=-100", 1000), Some((900, 999)));
        assert_eq!(parse_range("bytes=990-2000", 1000), Some((990, 999)));
        assert_eq!(parse_range("bytes=1000-", 1000), None);
        assert_eq!(parse_range("items=0-1", 1000), None);
    }

    #[test]
    fn vendor_paths_stay_inside_three() {
        assert_eq!(vendor_path("build/three.module.js"), Some("build/three.module.js"));
        assert_eq!(
            vendor_path("examples/jsm/controls/OrbitControls.js"),
            Some("examples/jsm/controls/OrbitControls.js")
        );
        assert_eq!(vendor_path("build/../../../etc/passwd"), None);
        assert_eq!(vendor_path("package.json"), None);
        assert_eq!(vendor_path("build//x.js"), None);
    }
}
