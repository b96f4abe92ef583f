//! `primo check RECIPE`: load a recipe (syntax, names, sandbox) and print its constraints by level.

use crate::script::Recipe;
use crate::tasks::TaskSet;
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct CheckArgs {
    /// The recipe (.rhai or .lua).
    pub recipe: PathBuf,
    /// Skeleton file (.ron, .bvh or .asf). Default: skeletons/humanoid.ron.
    #[arg(long)]
    pub skeleton: Option<PathBuf>,
    /// Metres per file unit for BVH/ASF skeletons.
    #[arg(long)]
    pub units: Option<String>,
    /// Joint name -> H-Anim name map (RON; or `alias = joint` lines) for the skeleton's names,
    /// applied before the built-in tables and the automatic mapping.
    #[arg(long)]
    pub aliases: Option<PathBuf>,
}

pub fn run(args: CheckArgs) -> anyhow::Result<()> {
    let units = super::parse_units_arg(args.units.as_deref())?;
    let skeleton = super::load_skeleton_with_aliases(args.skeleton.as_deref(), units, args.aliases.as_deref())?;
    let dirs = vec![super::project_dir().join("scripts")];
    let mut recipe = Recipe::load(&args.recipe, &skeleton, &dirs)?;
    let mut tasks = TaskSet::new();
    recipe.install(&mut tasks, &skeleton);
    println!("{}: {} constraint(s)", args.recipe.display(), tasks.len());
    print!("{}", recipe.describe(&tasks, &skeleton));
    for log in recipe.take_logs() {
        println!("log: {log}");
    }
    Ok(())
}
