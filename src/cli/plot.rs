//! `primo plot REPORT.json [--out FILE.png|svg] [--html OUT.html] [--bvh RUN.bvh]`: the figure and the
//! HTML report of a run (see [`crate::plot`]).

use crate::plot::{html_report_with, plot_report, JointAngles, PlotOptions, Report};
use crate::skeleton::UpAxis;
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct PlotArgs {
    /// The JSON report written by `primo run --report` (an unfinished one is read too).
    pub report: PathBuf,
    /// The figure: .png or .svg. Default: REPORT with .png, unless only --html is given.
    #[arg(long, value_name = "FILE.png|svg")]
    pub out: Option<PathBuf>,
    /// Plot only the constraints whose name contains one of these words (comma-separated).
    #[arg(long, value_delimiter = ',', value_name = "NAMES")]
    pub constraints: Vec<String>,
    /// Also write a self-contained HTML report (tables, the figure, stick-figure snapshots).
    #[arg(long, value_name = "OUT.html")]
    pub html: Option<PathBuf>,
    /// The run's solved motion (`primo run --bvh`): joint angles in the figure, snapshots in the HTML.
    #[arg(long, value_name = "FILE.bvh")]
    pub bvh: Option<PathBuf>,
    /// Metres per BVH unit (m, cm, mm, in, ft or a number); primo writes metres.
    #[arg(long)]
    pub units: Option<String>,
    /// Joints whose angles to plot (comma-separated); default: the six degrees of freedom that move most.
    #[arg(long, value_delimiter = ',', value_name = "JOINTS")]
    pub joints: Vec<String>,
    /// The world up axis of the motion for the stick figures (x, y or z); default: guessed from the BVH.
    #[arg(long, value_name = "AXIS")]
    pub up: Option<String>,
    /// Figure width in pixels.
    #[arg(long, default_value_t = 1400)]
    pub width: u32,
    /// Figure height in pixels (default: from the panels shown).
    #[arg(long)]
    pub height: Option<u32>,
}

pub fn run(args: PlotArgs) -> anyhow::Result<()> {
    super::repair::repair_before_reading(&args.report);
    let report = Report::from_path(&args.report)?;
    if report.repaired && report.summary.is_none() {
        eprintln!(
            "note: {} was cut short; it holds {} complete frames and no summary",
            args.report.display(),
            report.frames.len()
        );
    }
    let motion = match &args.bvh {
        None => None,
        Some(path) => {
            let units = super::parse_units_arg(args.units.as_deref())?.unwrap_or(1.0);
            let mut clip = crate::recordings::bvh::read_bvh(path, units)
                .with_context(|| format!("reading motion {}", path.display()))?;
            clip.skeleton.up = match args.up.as_deref().map(|s| s.trim().to_ascii_lowercase()) {
                Some(a) if a == "x" => UpAxis::X,
                Some(a) if a == "y" => UpAxis::Y,
                Some(a) if a == "z" => UpAxis::Z,
                Some(other) => anyhow::bail!("--up '{other}': use x, y or z"),
                None => match clip.postures.first() {
                    Some(p) => crate::rig::guess_up_axis(&clip.skeleton, p),
                    None => clip.skeleton.up,
                },
            };
            if clip.postures.len() != report.frames.len() {
                eprintln!(
                    "note: {} has {} frames and the report {}; frame i of one is matched with frame i of the other",
                    path.display(),
                    clip.postures.len(),
                    report.frames.len()
                );
            }
            Some(clip)
        }
    };
    let options = PlotOptions {
        width: args.width,
        height: args.height,
        constraints: args.constraints.clone(),
        title: None,
        angles: motion.as_ref().map(|c| JointAngles {
            skeleton: c.skeleton.clone(),
            postures: c.postures.clone(),
            joints: args.joints.clone(),
        }),
    };
    let out = match (&args.out, &args.html) {
        (Some(o), _) => Some(o.clone()),
        (None, None) => Some(args.report.with_extension("png")),
        (None, Some(_)) => None,
    };
    if let Some(out) = &out {
        plot_report(&report, out, &options)?;
        println!("figure       {}", out.display());
    }
    if let Some(html) = &args.html {
        let postures = motion.as_ref().map(|c| (&c.skeleton, c.postures.as_slice()));
        html_report_with(&report, postures, &options, html)?;
        println!("HTML report  {}", html.display());
    }
    Ok(())
}
