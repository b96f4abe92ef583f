//! `primo prior build`: a pose prior from motion clips (see `docs/prior.md`).

use crate::prior::build::{build, BuildOptions};
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct PriorArgs {
    #[command(subcommand)]
    pub command: PriorCommand,
}

#[derive(Subcommand, Debug)]
pub enum PriorCommand {
    /// Build a prior from motion clips (BVH; AMC with --asf) for one skeleton.
    Build(BuildArgs),
}

#[derive(Args, Debug)]
pub struct BuildArgs {
    /// The prior file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Retarget every clip onto this skeleton (.ron, .bvh or .asf; `humanoid` for the default
    /// humanoid). Without it the prior is for the clips' own skeleton, which they must share.
    #[arg(long)]
    pub skeleton: Option<String>,
    /// Metres per file unit of the BVH clips (m, cm, mm, in, ft or a number). Default: 1.
    #[arg(long)]
    pub units: Option<String>,
    /// The ASF skeleton of AMC clips.
    #[arg(long)]
    pub asf: Option<PathBuf>,
    /// Joint name -> H-Anim name map (RON) for the --skeleton file's names.
    #[arg(long)]
    pub aliases: Option<PathBuf>,
    /// The motion clips.
    #[arg(required = true)]
    pub clips: Vec<PathBuf>,
}

pub fn run(args: PriorArgs) -> anyhow::Result<()> {
    match args.command {
        PriorCommand::Build(b) => run_build(b),
    }
}

fn run_build(args: BuildArgs) -> anyhow::Result<()> {
    let units = super::parse_units_arg(args.units.as_deref())?;
    let target = match args.skeleton.as_deref() {
        None => None,
        Some("humanoid") => Some(super::load_skeleton_with_aliases(None, None, args.aliases.as_deref())?),
        Some(path) => {
            Some(super::load_skeleton_with_aliases(Some(std::path::Path::new(path)), units, args.aliases.as_deref())?)
        }
    };
    let provenance = format!(
        "primo prior build{}{} over {} clip(s). Motion data from the CMU Graphics Lab Motion Capture Database \
         (mocap.cs.cmu.edu) where the clips come from it: that database was created with funding from NSF \
         EIA-0196217.",
        args.skeleton.as_deref().map(|s| format!(" --skeleton {s}")).unwrap_or_default(),
        args.units.as_deref().map(|u| format!(" --units {u}")).unwrap_or_default(),
        args.clips.len()
    );
    let options = BuildOptions { units_m: units, asf: args.asf.clone(), target, provenance };
    let bar = indicatif::ProgressBar::new(args.clips.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} clips {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(if options.target.is_some() { "retargeting" } else { "reading" });
    let t0 = std::time::Instant::now();
    let data = build(&args.clips, &options, &|done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let bytes = data.save(&args.out)?;
    let frames = data.frame_count();
    let seconds: f64 = data.header.clips.iter().map(|c| c.frames as f64 / c.rate_hz.max(1e-9)).sum();
    let mut subjects: Vec<&str> = data.header.clips.iter().filter_map(|c| c.subject.as_deref()).collect();
    subjects.sort();
    subjects.dedup();
    println!(
        "prior for skeleton '{}' ({} joints, {} degrees of freedom)",
        data.header.skeleton.name,
        data.header.skeleton.joints.len(),
        data.dof_count()
    );
    println!(
        "learned {} clip(s), {frames} frames ({:.1} minutes of motion), subjects: {}",
        data.header.clips.len(),
        seconds / 60.0,
        if subjects.is_empty() { "-".to_string() } else { subjects.join(", ") }
    );
    println!("wrote {} ({:.2} MB) in {:.1} s", args.out.display(), bytes as f64 / 1e6, t0.elapsed().as_secs_f64());
    Ok(())
}
