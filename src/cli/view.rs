//! `primo view RESULT`: a finished run in the browser viewer, with a timeline; and the viewer options
//! that `primo run --view` shares (props, segment meshes, reference video, the page's folder).

use crate::recordings::{self, bvh};
use crate::session::Session;
use crate::skeleton::{Skeleton, UpAxis};
use crate::viewer::{self, assets, SceneAssets, VideoInfo, ViewerConfig, ViewerServer};
use anyhow::Context;
use clap::Args;
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What the viewer draws besides the body, and where its page lives (shared by `run --view` and
/// `view`).
#[derive(Args, Debug, Clone, Default)]
pub struct ViewerArgs {
    /// A prop between two sensors: [FILE.obj:]SENSOR_A:SENSOR_B (the model's longest axis is laid
    /// from A to B; no file: a built-in clarinet-like shape). Repeatable.
    #[arg(long = "prop", value_name = "[OBJ:]A:B")]
    pub props: Vec<String>,
    /// A mesh drawn in a segment's frame: SEGMENT:FILE.obj (metres, the joint's local axes). Repeatable.
    #[arg(long = "mesh", value_name = "SEGMENT:OBJ")]
    pub meshes: Vec<String>,
    /// A reference video played beside the 3-D view, in sync with the frames.
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// Video time of frame time 0, seconds (the video shows frame time t at t + offset).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub video_offset: f64,
    /// A web folder (default: PRIMO_WEB_DIR, else web/ of the source tree): three.js comes from its
    /// node_modules/three, and its index.html, viewer.js, viewer.css replace the built-in page.
    #[arg(long)]
    pub web_dir: Option<PathBuf>,
}

#[derive(Args, Debug, Clone)]
pub struct ViewArgs {
    /// The run's BVH (`primo run --bvh`) or its report (`--report`; then give --bvh).
    pub result: PathBuf,
    /// The run's BVH, when RESULT is the report.
    #[arg(long)]
    pub bvh: Option<PathBuf>,
    /// The run's JSON report: residuals by level, iterations and solve times in the panel.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// The recording the run solved: its sensors are drawn beside the skeleton.
    #[arg(long)]
    pub recording: Option<PathBuf>,
    /// Metres per unit of the recording (CSV) or the BVH (default: the BVH is in metres, as primo
    /// writes it).
    #[arg(long)]
    pub units: Option<String>,
    /// Address to serve on (loopback only).
    #[arg(long, default_value_t = format!("127.0.0.1:{}", viewer::DEFAULT_PORT))]
    pub addr: String,
    /// Joints whose floor projections make the support polygon (default: heels and toe tips).
    #[arg(long, value_delimiter = ',')]
    pub support: Vec<String>,
    /// Write the built-in clarinet-like model as an OBJ file (0.66 m long, along +Y) and exit.
    #[arg(long, value_name = "FILE")]
    pub write_clarinet_obj: Option<PathBuf>,
    #[command(flatten)]
    pub viewer: ViewerArgs,
}

/// The web folder that was asked for: `--web-dir`, else `PRIMO_WEB_DIR`.
fn chosen_web_dir(args: &ViewerArgs) -> Option<PathBuf> {
    args.web_dir.clone().or_else(|| std::env::var_os("PRIMO_WEB_DIR").map(PathBuf::from))
}

/// Where three.js is looked for: the chosen web folder, else `web/` of the source tree.
pub fn web_dir(args: &ViewerArgs) -> PathBuf {
    chosen_web_dir(args).unwrap_or_else(|| super::project_dir().join("web"))
}

/// Parses a `--view` address: `HOST:PORT`, `:PORT` or `PORT` (host 127.0.0.1), loopback only.
pub fn parse_view_addr(text: &str) -> anyhow::Result<SocketAddr> {
    let t = text.trim();
    let full = if let Ok(port) = t.parse::<u16>() {
        format!("127.0.0.1:{port}")
    } else if let Some(port) = t.strip_prefix(':') {
        format!("127.0.0.1:{port}")
    } else {
        t.to_string()
    };
    let bad = || {
        anyhow::anyhow!(
            "--view '{text}': expected a loopback ADDR:PORT such as 127.0.0.1:{} (a recipe goes before --view)",
            viewer::DEFAULT_PORT
        )
    };
    let addr = full.to_socket_addrs().map_err(|_| bad())?.find(|a| a.ip().is_loopback()).ok_or_else(bad)?;
    Ok(addr)
}

/// Reads the props, meshes and video of the options.
pub fn scene_assets(args: &ViewerArgs, skeleton: &Skeleton) -> anyhow::Result<SceneAssets> {
    let props = args.props.iter().map(|p| assets::parse_prop(p)).collect::<anyhow::Result<Vec<_>>>()?;
    let meshes = args.meshes.iter().map(|m| assets::parse_mesh(m, skeleton)).collect::<anyhow::Result<Vec<_>>>()?;
    let video = args.video.as_ref().map(|v| VideoInfo {
        url: "/video".to_string(),
        name: v.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        offset_s: args.video_offset,
    });
    Ok(SceneAssets { props, meshes, video })
}

fn config(addr: SocketAddr, args: &ViewerArgs) -> ViewerConfig {
    // The page itself is built in; only a folder the user chose replaces it.
    ViewerConfig { addr, web_dir: web_dir(args), page_dir: chosen_web_dir(args), video: args.video.clone() }
}

fn warn_if_three_missing(web: &Path) {
    if !viewer::three_installed(web) {
        eprintln!("viewer: {}", viewer::three_missing_message(web));
    }
}

/// Starts the viewer of a live session (`primo run --view`) and attaches its sink; `None` when no
/// `--view` was given. `up` is the world's up axis, `rate_hz` the source's rate (0 if unknown).
pub fn start_live(
    view: Option<&str>,
    args: &ViewerArgs,
    session: &mut Session,
    rate_hz: f64,
    title: &str,
) -> anyhow::Result<Option<ViewerServer>> {
    let Some(view) = view else { return Ok(None) };
    let addr = parse_view_addr(view)?;
    let assets = scene_assets(args, &session.skeleton)?;
    let config = config(addr, args);
    warn_if_three_missing(&config.web_dir);
    let server = ViewerServer::start_live(config, assets)?;
    // A recording's file name (not its whole path) or a device URI.
    let title =
        Path::new(title).file_name().filter(|_| !title.contains("://")).map_or(title.into(), |n| n.to_string_lossy());
    let sink = viewer::live_sink(&server, &session.skeleton, session.options.up, rate_hz, &title);
    session.add_sink(Box::new(sink));
    eprintln!("viewer: {} (loopback only)", server.url());
    Ok(Some(server))
}

/// After a viewed session: keeps serving the last frame until `stopped()` (Ctrl-C).
pub fn linger(server: Option<ViewerServer>, stopped: impl Fn() -> bool) {
    let Some(server) = server else { return };
    if stopped() {
        return;
    }
    eprintln!("viewer: the session is finished; still serving {} (Ctrl-C to stop)", server.url());
    while !stopped() {
        std::thread::sleep(Duration::from_millis(100));
    }
}

pub fn run(args: ViewArgs) -> anyhow::Result<()> {
    if let Some(out) = &args.write_clarinet_obj {
        let obj = assets::mesh_to_obj(&assets::clarinet_mesh(), 0.66);
        std::fs::write(out, obj).with_context(|| format!("writing {}", out.display()))?;
        println!("wrote {}", out.display());
        return Ok(());
    }
    let units = super::parse_units_arg(args.units.as_deref())?;
    let ext = recordings::extension(&args.result);
    let (bvh_path, report_path) = match ext.as_str() {
        "bvh" => (args.result.clone(), args.report.clone()),
        "json" => (
            args.bvh.clone().ok_or_else(|| {
                anyhow::anyhow!("{}: a report holds no postures; give the run's BVH with --bvh", args.result.display())
            })?,
            Some(args.result.clone()),
        ),
        other => {
            anyhow::bail!("{}: expected the run's .bvh or its report .json (not '.{other}')", args.result.display())
        }
    };
    let clip = bvh::read_bvh(&bvh_path, units.unwrap_or(1.0))?;
    if clip.postures.is_empty() {
        anyhow::bail!("{}: no frames", bvh_path.display());
    }
    let report = match &report_path {
        Some(p) => {
            super::repair::repair_before_reading(p);
            Some(crate::plot::Report::from_path(p)?)
        }
        None => None,
    };
    let recording = match &args.recording {
        Some(p) => Some(recordings::read_markers(p, units)?),
        None => None,
    };
    let up: UpAxis = match &recording {
        Some(r) => r.up,
        None => crate::rig::guess_up_axis(&clip.skeleton, &clip.postures[0]),
    };
    let support_joints = if args.support.is_empty() {
        viewer::recorded::default_support_joints(&clip.skeleton)
    } else {
        args.support
            .iter()
            .map(|n| clip.skeleton.joint_index(n).ok_or_else(|| anyhow::anyhow!("--support: no joint '{n}'")))
            .collect::<anyhow::Result<Vec<_>>>()?
    };
    let assets = scene_assets(&args.viewer, &clip.skeleton)?;
    let run = viewer::recorded::RecordedRun {
        skeleton: &clip.skeleton,
        postures: &clip.postures,
        rate_hz: clip.rate_hz,
        up,
        report: report.as_ref(),
        recording: recording.as_ref(),
        support_joints,
    };
    let title = bvh_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let (scene, frames) = viewer::recorded::recorded_frames(&run, &title, !assets.meshes.is_empty());
    let addr = parse_view_addr(&args.addr)?;
    let config = config(addr, &args.viewer);
    warn_if_three_missing(&config.web_dir);
    let server = ViewerServer::start_recorded(config, scene, assets, &frames)?;
    println!("viewer: {} ({} frames of {}; Ctrl-C to stop)", server.url(), frames.len(), bvh_path.display());
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn view_addresses_are_loopback() {
        assert_eq!(parse_view_addr("127.0.0.1:8000").ok(), Some("127.0.0.1:8000".parse().expect("address")));
        assert_eq!(parse_view_addr(":8001").ok(), Some("127.0.0.1:8001".parse().expect("address")));
        assert_eq!(parse_view_addr("8002").ok(), Some("127.0.0.1:8002".parse().expect("address")));
        assert!(parse_view_addr("localhost:8003").is_ok_and(|a| a.ip().is_loopback()));
        assert!(parse_view_addr("0.0.0.0:8004").is_err());
        assert!(parse_view_addr("scripts/clarinet.rhai").is_err());
        // `primo run --view` without a value uses this literal (clap needs a literal there).
        assert_eq!(parse_view_addr("127.0.0.1:7420").map(|a| a.port()).ok(), Some(viewer::DEFAULT_PORT));
    }
}
