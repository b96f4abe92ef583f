//! The one import resolver of both recipe languages: which file `import "lib/x"` (Rhai) or
//! `require("lib/x")` (Lua) names, and the bookkeeping every import does before the language
//! compiles it. What stays with each language is what differs: Rhai caches compiled modules and
//! guards cycles with a stack of files being loaded, Lua keeps `package.loaded`-like state in a table.

use super::host::{lock, SharedHost};
use std::path::{Component, Path, PathBuf};

/// Where imports may come from: the recipe's folder and the search folders, canonicalised.
#[derive(Debug, Clone)]
pub(crate) struct ImportPolicy {
    dirs: Vec<PathBuf>,
}

impl ImportPolicy {
    pub(crate) fn new(recipe: &Path, search_dirs: &[PathBuf]) -> Self {
        let mut dirs = Vec::new();
        let own = recipe.parent().map(|p| if p.as_os_str().is_empty() { Path::new(".") } else { p });
        for d in own.into_iter().chain(search_dirs.iter().map(PathBuf::as_path)) {
            if let Ok(c) = d.canonicalize() {
                if c.is_dir() && !dirs.contains(&c) {
                    dirs.push(c);
                }
            }
        }
        ImportPolicy { dirs }
    }

    /// The file an import names: `lib/x` is `lib/x.<ext>` inside one of the allowed folders (first
    /// match). Absolute paths, `..`, and anything that resolves (through links) outside the folders
    /// are refused.
    pub(crate) fn resolve(&self, spec: &str, ext: &str) -> Result<PathBuf, String> {
        if spec.is_empty() || spec.len() > 255 || spec.contains('\0') {
            return Err(format!("import \"{spec}\": not a module name"));
        }
        if spec.starts_with('/') || spec.starts_with('\\') || spec.contains('\\') || spec.contains(':') {
            return Err(format!(
                "import \"{spec}\" refused: recipes may import only relative names like \"lib/feet\" from their own folder or scripts/"
            ));
        }
        let rel = Path::new(spec);
        if rel.components().any(|c| !matches!(c, Component::Normal(_) | Component::CurDir)) {
            return Err(format!("import \"{spec}\" refused: '..' may not leave the recipe's folder or scripts/"));
        }
        let file = match rel.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case(ext) => rel.to_path_buf(),
            _ => {
                let mut s = rel.as_os_str().to_owned();
                s.push(".");
                s.push(ext);
                PathBuf::from(s)
            }
        };
        for dir in &self.dirs {
            let candidate = dir.join(&file);
            if !candidate.is_file() {
                continue;
            }
            let canonical = candidate.canonicalize().map_err(|e| format!("import \"{spec}\": {e}"))?;
            if !canonical.starts_with(dir) {
                return Err(format!("import \"{spec}\" refused: it resolves outside the allowed folders"));
            }
            return Ok(canonical);
        }
        let searched = self.dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ");
        Err(format!("module \"{spec}\" not found (looked for {} in {searched})", file.display()))
    }

    /// A short name for a file inside the allowed folders (for Lua chunk names).
    pub(crate) fn short_name(&self, file: &Path) -> String {
        for dir in &self.dirs {
            if let Ok(rel) = file.strip_prefix(dir) {
                return rel.display().to_string();
            }
        }
        file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| file.display().to_string())
    }
}

/// Records an imported `file` among the recipe's files (those the watcher follows, recorded before
/// compiling so that a library that fails to compile is still watched), refusing it past
/// `max_imports` files, then reads its text. `what` starts the error messages (`import "lib/x"`,
/// `require`).
pub(crate) fn register_and_read(
    host: &SharedHost,
    file: &Path,
    max_imports: usize,
    what: &str,
) -> Result<String, String> {
    {
        let mut h = lock(host);
        if !h.files.iter().any(|f| f == file) {
            if h.files.len() > max_imports {
                return Err(format!("{what}: more than {max_imports} imported files"));
            }
            h.files.push(file.to_path_buf());
            h.files_changed = true;
        }
    }
    std::fs::read_to_string(file).map_err(|e| format!("{what}: cannot read {}: {e}", file.display()))
}
