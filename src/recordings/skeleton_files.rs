//! Loading a skeleton from any of its file formats (RON, BVH, ASF) and giving it the recipes'
//! H-Anim names: what every command that takes `--skeleton` does first, and what tests use to get
//! the default humanoid as the command line sees it.

use crate::skeleton::{aliases, Skeleton};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// The project's folder of bundled data (skeletons, scripts, recordings): next to the executable's
/// crate when run from the source tree, else the current directory.
pub fn project_dir() -> PathBuf {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    if manifest.join("skeletons").is_dir() {
        manifest
    } else {
        PathBuf::from(".")
    }
}

/// Loads a skeleton from a `.ron`, `.bvh` or `.asf` file (`units_m` for BVH and ASF), or the default
/// humanoid when `path` is `None`.
pub fn load_skeleton(path: Option<&Path>, units_m: Option<f64>) -> anyhow::Result<Skeleton> {
    load_skeleton_with_aliases(path, units_m, None)
}

/// [`load_skeleton`] with a user's `--aliases` file, which goes before the built-in tables and the
/// automatic mapping.
pub fn load_skeleton_with_aliases(
    path: Option<&Path>,
    units_m: Option<f64>,
    aliases: Option<&Path>,
) -> anyhow::Result<Skeleton> {
    let mut skeleton = read_skeleton(path, units_m)?;
    map_names(&mut skeleton, aliases)?;
    Ok(skeleton)
}

/// Gives a skeleton the recipes' H-Anim names: the user's `--aliases` file when there is one, then
/// the built-in tables or the automatic mapping (`skeleton::aliases::map_names`); says what went where.
pub fn map_names(skeleton: &mut Skeleton, aliases: Option<&Path>) -> anyhow::Result<aliases::NameMapping> {
    let (pairs, source) = match aliases {
        Some(p) => (aliases::load_alias_file(p)?, p.display().to_string()),
        None => (Vec::new(), String::new()),
    };
    Ok(aliases::map_names(skeleton, &pairs, &source)?)
}

/// A skeleton as its file describes it, before any name mapping.
fn read_skeleton(path: Option<&Path>, units_m: Option<f64>) -> anyhow::Result<Skeleton> {
    let default = project_dir().join("skeletons/humanoid.ron");
    let path = path.unwrap_or(&default);
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let skeleton = match ext.as_str() {
        "ron" => crate::skeleton::file::load_skeleton_ron(path)?,
        "bvh" => {
            super::bvh::read_bvh(path, units_m.unwrap_or(1.0))
                .with_context(|| format!("loading skeleton {}", path.display()))?
                .skeleton
        }
        "asf" => super::asf::read_asf(path, units_m).with_context(|| format!("loading skeleton {}", path.display()))?,
        other => anyhow::bail!("{}: unknown skeleton format '.{other}' (use .ron, .bvh or .asf)", path.display()),
    };
    Ok(skeleton)
}
