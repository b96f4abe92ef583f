//! The browser viewer: a loopback HTTP server for the page (built in from `web/`, three.js from
//! `web/node_modules`) and a WebSocket stream of solved frames (see `docs/viewer.md` for the protocol
//! and the options). The page draws the body as capsules sized by [`body`].
//!
//! The engine is synchronous, so the server is too: `tiny_http` accepts requests on its own threads
//! and every WebSocket client gets a thread of its own (`tungstenite` over the upgraded stream). The
//! session never waits for a browser: [`ViewerSink`] builds a [`FrameMsg`] and puts it into one
//! latest-value slot (a mutex held for a pointer swap, and a condition variable). Each client thread
//! wakes on it, takes the newest frame, serialises and sends it with a blocking write; frames that
//! arrive while a client is still writing replace each other in the slot, so a slow client skips
//! frames and a stalled one blocks only its own thread.
//!
//! Finished runs (`primo view`) have no stream: the page fetches the scene and every frame from
//! `/scene.json` and `/frames.json` and plays them on a timeline.

pub mod assets;
pub mod body;
pub mod messages;
pub mod recorded;
mod server;

pub use assets::{Prop, SceneAssets, SegmentMesh, VideoInfo};
pub use messages::{FrameMsg, SceneMsg};
pub use server::{ViewerConfig, ViewerServer, ViewerStats};

use crate::sinks::{FrameOut, Sink};
use crate::skeleton::{Skeleton, UpAxis};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize};
use std::sync::{Arc, Condvar, Mutex};

/// The fixed port of `--view` without an address (printed at start).
pub const DEFAULT_PORT: u16 = 7420;

/// The newest frame and scene, shared by the sink (writer) and the client threads (readers).
#[derive(Default)]
struct Latest {
    /// Number of frames published so far; a client that last sent `seq` has nothing new to send.
    seq: u64,
    frame: Option<Arc<FrameMsg>>,
    scene: Arc<SceneMsg>,
    /// Bumped when the scene changes (hot reload, new sensors): clients send it again.
    scene_rev: u64,
}

/// State shared between the session's sink and the server threads.
pub(crate) struct Shared {
    latest: Mutex<Latest>,
    changed: Condvar,
    shutdown: AtomicBool,
    assets: SceneAssets,
    /// Recorded mode: every frame as one JSON document (`/frames.json`).
    recorded_frames: Option<Vec<u8>>,
    clients: AtomicUsize,
    frames_sent: AtomicU64,
    frames_skipped: AtomicU64,
}

impl Shared {
    fn new(scene: SceneMsg, assets: SceneAssets, recorded_frames: Option<Vec<u8>>) -> Self {
        Shared {
            latest: Mutex::new(Latest { scene: Arc::new(scene), ..Default::default() }),
            changed: Condvar::new(),
            shutdown: AtomicBool::new(false),
            assets,
            recorded_frames,
            clients: AtomicUsize::new(0),
            frames_sent: AtomicU64::new(0),
            frames_skipped: AtomicU64::new(0),
        }
    }

    /// The lock, recovered if a client thread panicked while holding it (the data is two pointers
    /// and counters, always consistent).
    fn lock(&self) -> std::sync::MutexGuard<'_, Latest> {
        self.latest.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Replaces the newest frame (and the scene when given). Never waits for a client: the lock is
    /// only ever held for pointer swaps.
    fn publish(&self, frame: Arc<FrameMsg>, scene: Option<SceneMsg>) {
        {
            let mut latest = self.lock();
            latest.seq += 1;
            latest.frame = Some(frame);
            if let Some(scene) = scene {
                latest.scene = Arc::new(scene);
                latest.scene_rev += 1;
            }
        }
        self.changed.notify_all();
    }

    fn scene(&self) -> Arc<SceneMsg> {
        self.lock().scene.clone()
    }
}

/// The sink of a live session: turns each [`FrameOut`] into a [`FrameMsg`] for the server.
pub struct ViewerSink {
    shared: Arc<Shared>,
    up: UpAxis,
    url: String,
    scene: SceneMsg,
    /// What the scene was built from: task-set revision, recipe generation, sensor count.
    scene_key: Option<(u64, u64, usize)>,
    with_rotations: bool,
    last_error: Option<(usize, String)>,
    error_generation: Option<u64>,
    frames: u64,
}

impl ViewerSink {
    /// Whether the scene must be rebuilt for this frame (first frame, reload, other sensors).
    fn scene_key(out: &FrameOut) -> (u64, u64, usize) {
        (out.tasks.revision(), out.generation, out.sensors.names.len())
    }
}

impl Sink for ViewerSink {
    fn frame(&mut self, out: &FrameOut) -> anyhow::Result<()> {
        let key = Self::scene_key(out);
        let scene = if self.scene_key != Some(key) {
            self.scene_key = Some(key);
            self.scene.sensors = out.sensors.names.to_vec();
            self.scene.constraints = messages::constraint_infos(out.tasks);
            Some(self.scene.clone())
        } else {
            None
        };
        // A new error is one whose count or text differs from the last seen; it belongs to the
        // generation current now (a failed reload keeps the generation).
        if let Some(last) = out.recipe_errors.last() {
            let changed = match &self.last_error {
                Some((n, text)) => *n != out.recipe_errors.len() || text != last,
                None => true,
            };
            if changed {
                self.last_error = Some((out.recipe_errors.len(), last.clone()));
                self.error_generation = Some(out.generation);
            }
        }
        let mut msg = FrameMsg {
            index: out.index,
            time_s: out.time_s,
            iterations: out.report.iterations,
            solve_us: out.report.time_us,
            status: format!("{:?}", out.report.status).to_lowercase(),
            generation: out.generation,
            recipe_error: self.last_error.as_ref().map(|(_, e)| e.clone()),
            recipe_error_generation: self.error_generation,
            recipe_errors: out.recipe_errors.len(),
            ..Default::default()
        };
        messages::fill_body(&mut msg, out.fk, out.skeleton.joint_count(), self.up, self.with_rotations);
        msg.sensors_m.reserve(out.sensors.samples.len() * 3);
        for s in &out.sensors.samples {
            let p = if s.valid && s.position.is_finite() { s.position } else { glam::DVec3::ZERO };
            messages::push_point(&mut msg.sensors_m, p);
            msg.sensor_valid.push(u8::from(s.valid));
        }
        msg.constraints = messages::constraint_msgs(out.report, out.tasks, out.fk, self.up);
        if let Some(joints) = crate::tasks::points::support_joints(out.tasks) {
            msg.support_m = crate::tasks::points::support_polygon(out.fk, &joints, self.up)
                .into_iter()
                .map(messages::point)
                .collect();
        }
        self.shared.publish(Arc::new(msg), scene);
        self.frames += 1;
        Ok(())
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        Ok(())
    }

    fn describe(&self) -> String {
        format!("viewer           {} ({} frames streamed)", self.url, self.frames)
    }
}

/// Builds the sink that feeds a live server. `up` is the world's up axis (the session's).
pub fn live_sink(server: &ViewerServer, skeleton: &Skeleton, up: UpAxis, rate_hz: f64, title: &str) -> ViewerSink {
    let scene = messages::skeleton_scene(skeleton, up, "live", title, rate_hz);
    server.shared().publish_scene(scene.clone());
    ViewerSink {
        shared: server.shared().clone(),
        up,
        url: server.url(),
        scene,
        scene_key: None,
        with_rotations: !server.shared().assets.meshes.is_empty(),
        last_error: None,
        error_generation: None,
        frames: 0,
    }
}

impl Shared {
    /// Sets the scene without a frame (before the first one).
    fn publish_scene(&self, scene: SceneMsg) {
        {
            let mut latest = self.lock();
            latest.scene = Arc::new(scene);
            latest.scene_rev += 1;
        }
        self.changed.notify_all();
    }
}

/// True when `web_dir` holds the installed three.js that the page imports.
pub fn three_installed(web_dir: &std::path::Path) -> bool {
    web_dir.join("node_modules/three/build/three.module.js").is_file()
}

/// The message printed (and served to the page) when three.js is missing: the file looked for, and
/// how to install it there.
pub fn three_missing_message(web_dir: &std::path::Path) -> String {
    format!(
        "the viewer page needs three.js, which is not installed: {} does not exist. Install it with \
         `npm ci --prefix web` in the primo repository, or point --web-dir (or PRIMO_WEB_DIR) to a folder \
         that has node_modules/three",
        web_dir.join("node_modules/three/build/three.module.js").display()
    )
}
