//! `primo summary DIR`: the shards of a batch merged into one summary (`DIR/summary.json`) and one
//! table. See docs/batch.md.

use crate::session::batch;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct SummaryArgs {
    /// The batch's output folder (`primo run --out-dir DIR`), holding the shards' `batch/*.json`.
    pub dir: PathBuf,
    /// Where to write the merged summary. Default: DIR/summary.json.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: SummaryArgs) -> anyhow::Result<()> {
    let parts = batch::read_parts(&args.dir)?;
    let merged = batch::merge(&parts)?;
    let out = args.out.unwrap_or_else(|| args.dir.join("summary.json"));
    batch::write_json_atomically(&out, &merged)?;
    println!(
        "{}: {} recording(s) from {} shard(s), {} failed; {} frames in {:.1} s of run time",
        args.dir.display(),
        merged.recordings,
        merged.shards,
        merged.failed,
        merged.frames,
        merged.seconds
    );
    println!("  {:>6} {:>10} {:>14} {:>14} {:>12}", "level", "frames", "residual mean", "residual max", "within tol");
    for l in &merged.levels {
        println!(
            "  {:>6} {:>10} {:>14.6} {:>14.6} {:>11.1}%",
            l.priority,
            l.frames,
            l.residual_mean,
            l.residual_max,
            100.0 * l.within_tolerance_share
        );
    }
    for r in merged.runs.iter().filter(|r| r.error.is_some()) {
        println!("  failed: {}", r.error.as_deref().unwrap_or_default());
    }
    println!("  wrote {}", out.display());
    if merged.failed > 0 {
        anyhow::bail!("{} of {} recording(s) failed", merged.failed, merged.recordings);
    }
    Ok(())
}
