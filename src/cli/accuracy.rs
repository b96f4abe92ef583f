//! `primo accuracy`: runs the accuracy suite (every sparse recipe on every ground-truth clip, exact
//! and 5 % too small skeleton, prioritized and baseline) and writes `docs/accuracy.md`.

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct AccuracyArgs {
    /// The shared data folder (default: ../shared/data beside the project).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Write the Markdown table here (default: print it).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Evaluate at most this many frames of each clip.
    #[arg(long)]
    pub frames: Option<usize>,
}

pub fn run(args: AccuracyArgs) -> anyhow::Result<()> {
    let project = super::project_dir();
    let data = args.data.clone().unwrap_or_else(|| crate::eval::suite::default_data_dir(&project));
    if !data.join("bvh").is_dir() {
        anyhow::bail!("{}: no bvh/ folder of ground-truth clips here (give --data DIR)", data.display());
    }
    let (doc, rows) = crate::eval::suite::accuracy_document(&project, &data, args.frames)?;
    match &args.out {
        Some(path) => {
            std::fs::write(path, &doc).with_context(|| format!("writing {}", path.display()))?;
            println!("wrote {} ({} rows)", path.display(), rows.len());
        }
        None => print!("{doc}"),
    }
    Ok(())
}
