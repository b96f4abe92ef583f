//! `primo bench`: the solver benchmark (see `primo::bench`).

use crate::bench::{generated_skeleton, run_bench};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Benchmark another skeleton file (.ron, .bvh, .asf) instead of the default humanoid.
    #[arg(long, conflicts_with = "generated")]
    pub skeleton: Option<PathBuf>,
    /// Benchmark a generated chain-tree skeleton of about N degrees of freedom.
    #[arg(long)]
    pub generated: Option<usize>,
    /// Metres per file unit for BVH/ASF skeletons (m, cm, mm, in or a number).
    #[arg(long)]
    pub units: Option<String>,
    /// Joint name -> H-Anim name map (RON; or `alias = joint` lines) for the skeleton's names,
    /// applied before the built-in tables and the automatic mapping.
    #[arg(long)]
    pub aliases: Option<PathBuf>,
    /// Number of frames of the benchmark trajectory.
    #[arg(long, default_value_t = 2000)]
    pub frames: usize,
    /// Solve each frame of the per-iteration figures this many times from the same posture and
    /// keep the fastest (keeps a busy machine's slow spells out of the figures).
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// Print the figures as one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let units = match &args.units {
        Some(u) => Some(
            crate::recordings::parse_units(u)
                .ok_or_else(|| anyhow::anyhow!("--units '{u}': use m, cm, mm, in or a number"))?,
        ),
        None => None,
    };
    let skeleton = match args.generated {
        Some(n) => generated_skeleton(n),
        None => super::load_skeleton_with_aliases(args.skeleton.as_deref(), units, args.aliases.as_deref())?,
    };
    let figures = run_bench(skeleton, args.frames.max(10), args.repeat);
    if args.json {
        println!("{}", serde_json::to_string(&figures)?);
    } else {
        println!("skeleton                     {}", figures.skeleton);
        println!("degrees of freedom           {}", figures.dofs);
        println!("constraints / levels         {} / {}", figures.constraints, figures.levels);
        let fastest =
            if figures.repeat > 1 { format!(", fastest of {} per frame", figures.repeat) } else { String::new() };
        println!(
            "us per iteration (median)    {:.2}  (p90 {:.2}{fastest})",
            figures.us_per_iteration_median, figures.us_per_iteration_p90
        );
        println!(
            "iterations to converge (med) {:.0}  (converged in {:.0} % of frames)",
            figures.iterations_to_converge_median,
            figures.converged_share * 100.0
        );
        println!("frames per second, cap 20    {:.0}", figures.frames_per_second_cap20);
        println!("clamping passes / iteration  {:.2}", figures.clamp_passes_per_iteration);
        println!(
            "  one pass: us (median)      {:.2}  ({:.0} % of iterations)",
            figures.us_per_iteration_median_one_pass,
            figures.one_pass_share * 100.0
        );
    }
    Ok(())
}
