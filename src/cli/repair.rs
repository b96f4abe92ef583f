//! `primo repair REPORT.json...`: closes reports left unfinished by a run that was killed, in place.
//!
//! A killed run's BVH and positions CSV need no repair (their rows are written whole and the BVH's
//! frame count is patched after its rows; see `docs/outputs.md`); its JSON report lacks the end of
//! its frames array and its summary. `primo plot` and `primo view` repair a report they open the
//! same way ([`repair_before_reading`]).

use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Args, Debug)]
pub struct RepairArgs {
    /// Reports written by `primo run --report` (finished ones are left as they are).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
}

pub fn run(args: RepairArgs) -> anyhow::Result<()> {
    for path in &args.files {
        if crate::sinks::repair_report(path)? {
            println!("{}: repaired (closed after its last complete frame)", path.display());
        } else {
            println!("{}: complete, left as it is", path.display());
        }
    }
    Ok(())
}

/// A report changed this recently may belong to a run that is still writing it: rewriting it then
/// would interleave the run's next frames with the closing brackets. Ten flush intervals of a live
/// writer (see [`crate::sinks::FLUSH_INTERVAL`]).
const STILL_WRITTEN: Duration = Duration::from_secs(1);

/// Repairs `path` on disk when it is an unfinished report that no run seems to be writing, and says
/// so on stderr. Errors are left to the reader that comes next, which names the file (a report that
/// cannot be closed is then read as what it is).
pub fn repair_before_reading(path: &Path) {
    let age = std::fs::metadata(path).and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok());
    if age.is_some_and(|a| a < STILL_WRITTEN) {
        return;
    }
    if let Ok(true) = crate::sinks::repair_report(path) {
        eprintln!("note: {} was unfinished (a run cut short); closed after its last complete frame", path.display());
    }
}
