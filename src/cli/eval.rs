//! `primo eval`: run a recipe on virtual sensors read off a ground-truth clip and measure what the
//! sparse setup loses (position and rotation error, jitter, foot skating, levels met). See
//! `docs/eval.md`.

use crate::eval::{evaluate, EvalOptions, EvalResult, Metrics};
use anyhow::Context;
use clap::Args;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// The ground-truth motion clip (.bvh).
    #[arg(long)]
    pub truth: PathBuf,
    /// The recipe (.rhai or .lua).
    #[arg(long)]
    pub recipe: PathBuf,
    /// Virtual sensors, name=Joint[@x,y,z],... (e.g. head=Head,lhand=LeftHand,rhand=RightHand).
    #[arg(long)]
    pub sensors: String,
    /// Metres per file unit of the clip (m, cm, mm, in, ft or a number). Default: 1.
    #[arg(long)]
    pub units: Option<String>,
    /// Joint name -> H-Anim name map (RON; or `alias = joint` lines) for the skeleton's names,
    /// applied before the built-in tables and the automatic mapping.
    #[arg(long)]
    pub aliases: Option<PathBuf>,
    /// Gaussian noise added to each sensor position axis, millimetres (standard deviation).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Seed of the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Evaluate only the first N frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Iteration cap per frame (offline).
    #[arg(long, default_value_t = 20)]
    pub iterations: usize,
    /// Write the overall and per-joint figures as CSV.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Also run the one-level weighted baseline, side by side.
    #[arg(long)]
    pub baseline: bool,
    /// Solve on the clip's skeleton scaled by this factor (an avatar a few per cent off the
    /// performer's size, as in uncalibrated tracking). Default 1.
    #[arg(long, default_value_t = 1.0)]
    pub skeleton_scale: f64,
    /// Sensor filter for every sensor, replacing the recipe's filter(...) rules: none,
    /// lowpass[:cutoff=HZ] or one_euro[:mincutoff=HZ,beta=B,dcutoff=HZ]. With --noise the report adds
    /// a row with the other choice (unfiltered, or the default lowpass). See docs/filters.md.
    #[arg(long, value_name = "KIND")]
    pub filter: Option<String>,
    /// A pose prior (primo prior build) for the recipe's prior(...) call; `humanoid`: the shipped
    /// prior of the default humanoid.
    #[arg(long)]
    pub prior: Option<PathBuf>,
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let units = super::parse_units_arg(args.units.as_deref())?;
    let mut clip = crate::recordings::bvh::read_bvh(&args.truth, units.unwrap_or(1.0))
        .with_context(|| format!("reading the truth clip {}", args.truth.display()))?;
    super::map_names(&mut clip.skeleton, args.aliases.as_deref())?;
    let options = EvalOptions {
        sensors: args.sensors.clone(),
        noise_mm: args.noise,
        seed: args.seed,
        frames: args.frames,
        iterations: args.iterations,
        baseline: args.baseline,
        skeleton_scale: args.skeleton_scale,
        filter: super::run::filter_arg(args.filter.as_deref())?,
        prior: super::run::prior_arg(args.prior.as_deref())?,
    };
    let dirs = vec![super::project_dir().join("scripts")];
    let result = evaluate(&clip, &args.recipe, &dirs, &options)?;
    print!("{}", table(&result));
    if let Some(path) = &args.csv {
        std::fs::write(path, csv(&result)).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn runs(r: &EvalResult) -> Vec<&Metrics> {
    std::iter::once(&r.prioritized).chain(r.baseline.as_ref()).collect()
}

/// The runs, then the filter comparison run (a row after the solver rows, so the first table keeps
/// its contract: its first rows are the solvers).
fn runs_with_comparison(r: &EvalResult) -> Vec<&Metrics> {
    runs(r).into_iter().chain(r.filter_comparison.as_ref().map(|(m, _)| m)).collect()
}

fn skating(m: &Metrics) -> String {
    m.foot_skating_m_s.map(|v| format!("{v:.3}")).unwrap_or_else(|| "-".into())
}

/// The printed report: one overall row per solver mode, the levels, then one row per joint.
pub fn table(r: &EvalResult) -> String {
    let mut s = String::new();
    let sensors: Vec<&str> = r.sensors.iter().map(|x| x.name.as_str()).collect();
    let _ = writeln!(
        s,
        "{}: {} frames, sensors {}, up {:?}",
        r.recipe.display(),
        r.prioritized.frames,
        sensors.join(","),
        r.up
    );
    let _ = writeln!(
        s,
        "{:<12} {:>10} {:>10} {:>14} {:>14} {:>12} {:>8}",
        "solver", "MPJPE cm", "rot deg", "jitter m/s3", "truth m/s3", "skate m/s", "fps"
    );
    for m in runs_with_comparison(r) {
        let _ = writeln!(
            s,
            "{:<12} {:>10.2} {:>10.2} {:>14.1} {:>14.1} {:>12} {:>8.0}",
            m.solver,
            m.mpjpe_cm,
            m.rotation_deg,
            m.jitter_solved,
            m.jitter_truth,
            skating(m),
            m.fps
        );
    }
    match &r.filter_comparison {
        Some((m, other)) => {
            let _ = writeln!(s, "sensor filter: {} ({} row: {other})", r.filter, m.solver);
        }
        None => {
            let _ = writeln!(s, "sensor filter: {}", r.filter);
        }
    }
    if let Some(us) = r.prioritized.prior_query_us {
        let _ = writeln!(s, "pose prior: {us:.1} us per frame to query (features and model)");
    }
    for m in runs(r) {
        let levels: Vec<String> = m
            .levels
            .iter()
            .map(|l| {
                format!(
                    "{}: {:.0}% (worst {:.2} mm, mean {:.2} mm)",
                    l.priority,
                    l.within_tolerance * 100.0,
                    l.residual_max * 1e3,
                    l.residual_mean * 1e3
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "{} levels within tolerance: {}; truth foot contacts: {} foot-frames",
            m.solver,
            levels.join(", "),
            m.contact_frames
        );
        if m.recipe_errors > 0 {
            let _ = writeln!(s, "{}: {} recipe error(s)", m.solver, m.recipe_errors);
        }
    }
    let _ = write!(s, "{:<22} {:>10} {:>10} {:>12}", "joint", "pos cm", "rot deg", "jitter");
    if r.baseline.is_some() {
        let _ = write!(s, " {:>12} {:>12}", "base pos cm", "base rot deg");
    }
    s.push('\n');
    for (k, j) in r.prioritized.per_joint.iter().enumerate() {
        let _ = write!(s, "{:<22} {:>10.2} {:>10.2} {:>12.1}", j.name, j.position_cm, j.rotation_deg, j.jitter_solved);
        if let Some(b) = r.baseline.as_ref().and_then(|b| b.per_joint.get(k)) {
            let _ = write!(s, " {:>12.2} {:>12.2}", b.position_cm, b.rotation_deg);
        }
        s.push('\n');
    }
    s
}

/// CSV: `solver,joint,position_cm,rotation_deg,jitter_solved_m_s3,jitter_truth_m_s3`, with an `ALL`
/// row per solver holding the overall figures.
pub fn csv(r: &EvalResult) -> String {
    let mut s =
        String::from("solver,joint,position_cm,rotation_deg,jitter_solved_m_s3,jitter_truth_m_s3,foot_skating_m_s\n");
    for m in runs_with_comparison(r) {
        let skate = m.foot_skating_m_s.map(|v| format!("{v}")).unwrap_or_default();
        let _ = writeln!(
            s,
            "{},ALL,{},{},{},{},{}",
            m.solver, m.mpjpe_cm, m.rotation_deg, m.jitter_solved, m.jitter_truth, skate
        );
        for j in &m.per_joint {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},",
                m.solver, j.name, j.position_cm, j.rotation_deg, j.jitter_solved, j.jitter_truth
            );
        }
    }
    s
}
