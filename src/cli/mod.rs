//! The command line: argument parsing and one module per subcommand.
//!
//! Exit status: 0 on success, 1 on a runtime error, 2 on a usage error. Errors print their whole
//! context chain, which names the file and the place.

mod accuracy;
mod bench;
pub mod calibrate;
mod check;
mod convert;
mod emulate;
mod eval;
mod inspect;
mod plot;
mod prior;
mod repair;
mod run;
mod sample;
mod summary;
pub mod view;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(name = "primo", version, about = "Configurable motion capture with prioritized inverse kinematics")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a recipe on a recording (no arguments: the bundled clarinet recipe and sample).
    Run(run::RunArgs),
    /// Load a recipe and print its constraints by priority level.
    Check(check::CheckArgs),
    /// Summary of a recording, motion clip or skeleton (rate, frames, markers, gaps, joints, DOFs).
    Inspect(inspect::InspectArgs),
    /// Convert between marker formats, motion formats, or from motion to virtual markers.
    Convert(convert::ConvertArgs),
    /// Plot a run's report (PNG or SVG) and write its HTML report.
    Plot(plot::PlotArgs),
    /// Play a recording out as a live device (serial port, pseudo-terminal or OSC).
    Emulate(emulate::EmulateArgs),
    /// Measure what a sensor setup loses: a recipe on virtual sensors of a ground-truth clip.
    Eval(eval::EvalArgs),
    /// Fit marker offsets and segment scales to a calibration trial; write a subject skeleton.
    Calibrate(calibrate::CalibrateArgs),
    /// Every sparse recipe on every ground-truth clip: the table of docs/accuracy.md.
    Accuracy(accuracy::AccuracyArgs),
    /// Benchmark the solver on a clarinet-shaped constraint set.
    Bench(bench::BenchArgs),
    /// Regenerate the bundled synthetic clarinet recording.
    Sample(sample::SampleArgs),
    /// A finished run in the browser viewer (its BVH, report and recording), with a timeline.
    View(view::ViewArgs),
    /// Close JSON reports left unfinished by a killed run (in place).
    Repair(repair::RepairArgs),
    /// Pose priors learned from motion clips: `primo prior build`.
    Prior(prior::PriorArgs),
    /// Merge the shards of a batch (`primo run --out-dir DIR --shard K/N`) into one summary.
    Summary(summary::SummaryArgs),
}

/// Parses the command line, runs the command and returns the exit status.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    let result = match cli.command {
        Command::Run(args) => run::run(args),
        Command::Check(args) => check::run(args),
        Command::Inspect(args) => inspect::run(args),
        Command::Convert(args) => convert::run(args),
        Command::Plot(args) => plot::run(args),
        Command::Emulate(args) => emulate::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Summary(args) => summary::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::Accuracy(args) => accuracy::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Sample(args) => sample::run(args),
        Command::View(args) => view::run(args),
        Command::Repair(args) => repair::run(args),
        Command::Prior(args) => prior::run(args),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {}", chain_text(&e));
            1
        }
    }
}

/// `--up X|Y|Z`, the up axis of a recording, overriding what its file says or implies.
pub fn parse_up_arg(text: &str) -> Result<crate::skeleton::UpAxis, String> {
    crate::recordings::parse_up_axis(text).ok_or_else(|| format!("'{text}' is not an up axis (X, Y or Z)"))
}

/// An error and its causes on one line, each said once: a cause whose text the line already holds
/// (an error that prints its source, wrapped in a context that names it again) is left out, and so
/// is a cause's leading `PATH: ` when the line already ends with that path.
fn chain_text(error: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in error.chain() {
        let mut text = cause.to_string();
        if text.is_empty() || line.contains(&text) {
            continue;
        }
        if let Some((head, rest)) = text.split_once(": ") {
            if !head.is_empty() && line.ends_with(head) {
                text = rest.to_string();
                if line.contains(&text) {
                    continue;
                }
            }
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}

pub use crate::recordings::skeleton_files::{load_skeleton, load_skeleton_with_aliases, map_names, project_dir};

/// Parses a `--units` value (m, cm, mm, in, ft or metres per unit).
pub fn parse_units_arg(units: Option<&str>) -> anyhow::Result<Option<f64>> {
    match units {
        None => Ok(None),
        Some(u) => crate::recordings::parse_units(u)
            .map(Some)
            .ok_or_else(|| anyhow::anyhow!("--units '{u}': use m, cm, mm, in, ft or a number of metres per unit")),
    }
}

#[cfg(test)]
mod tests {
    use super::chain_text;

    #[test]
    fn each_cause_is_said_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory (os error 2)");
        // A context that repeats its cause's text, and a cause that names the path again.
        let e = anyhow::Error::new(io).context("/x.prior: No such file or directory (os error 2)");
        assert_eq!(chain_text(&e), "/x.prior: No such file or directory (os error 2)");
        let e =
            anyhow::anyhow!("/x.bvh: No such file or directory (os error 2)").context("reading the truth clip /x.bvh");
        assert_eq!(chain_text(&e), "reading the truth clip /x.bvh: No such file or directory (os error 2)");
        // Distinct causes are all kept, in order.
        let e = anyhow::anyhow!("bad header").context("frame 12").context("take.c3d");
        assert_eq!(chain_text(&e), "take.c3d: frame 12: bad header");
    }
}
