//! The module graph follows the data flow: a module may import only modules on its own stage or on
//! an earlier one, and no modules import each other in a circle.
//!
//! The order is read from the stage table of `ARCHITECTURE.md` (the `| stage | where | ... |`
//! table, one stage per row, earliest first; the `src/<module>/` and `src/<module>.rs` names in its
//! `where` column are that stage's modules), so the document and the check cannot drift apart. The
//! imports are the `crate::<module>` paths of every file under `src/`, found by a plain text scan
//! after comments (doc comments included) and string and character literals are blanked out;
//! `use crate::{a::X, b::Y}` groups count each module they name. `super::` paths never leave a
//! top-level module in this crate, so they are not followed. `lib.rs` (which only declares the
//! modules) and `main.rs` (the binary, which sees the library as `primo::`) are not scanned.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One `crate::` reference: the file, its 1-based line, and the top-level module it names.
#[derive(Debug, Clone, PartialEq)]
struct Import {
    file: String,
    line: usize,
    target: String,
}

/// The stages of the data flow, earliest first, from the stage table of an ARCHITECTURE.md text.
fn stages_from_architecture(text: &str) -> Result<Vec<Vec<String>>, String> {
    let mut lines = text.lines().skip_while(|l| !l.trim_start().starts_with("| stage | where |"));
    if lines.next().is_none() {
        return Err("ARCHITECTURE.md has no `| stage | where | ... |` table".into());
    }
    let mut stages = Vec::new();
    for row in lines.skip(1).take_while(|l| l.trim_start().starts_with('|')) {
        let where_column = row.split('|').nth(2).unwrap_or("");
        let modules = module_names_in(where_column);
        if !modules.is_empty() {
            stages.push(modules);
        }
    }
    if stages.is_empty() {
        return Err("the stage table of ARCHITECTURE.md names no src/ module".into());
    }
    Ok(stages)
}

/// The module names in a table cell: `src/x/` and `src/x.rs` give `x`; `lib` and `main` are the
/// crate roots, not stages.
fn module_names_in(cell: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = cell;
    while let Some(at) = rest.find("src/") {
        rest = &rest[at + 4..];
        let name: String = rest.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
        let after = &rest[name.len()..];
        if !name.is_empty() && (after.starts_with('/') || after.starts_with(".rs")) && name != "lib" && name != "main" {
            out.push(name);
        }
    }
    out
}

/// The text with comments and string and character literals replaced by spaces (newlines kept, so
/// line numbers stay right).
fn code_only(text: &str) -> String {
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let blank = |c: char| if c == '\n' { '\n' } else { ' ' };
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < chars.len() && chars[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0;
            while i < chars.len() {
                if chars[i] == '/' && chars.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if chars[i] == '*' && chars.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    out.push(blank(chars[i]));
                    i += 1;
                }
            }
        } else if c == 'r' && (next == Some('"') || next == Some('#')) && !prev_is_ident(&chars, i) {
            // A raw string r"..." or r#"..."#: ends at a quote followed by as many hashes.
            let mut j = i + 1;
            let mut hashes = 0;
            while chars.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if chars.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                match chars.get(j) {
                    None => break,
                    Some('"') if (1..=hashes).all(|k| chars.get(j + k) == Some(&'#')) => {
                        j += 1 + hashes;
                        break;
                    }
                    Some(_) => j += 1,
                }
            }
            out.extend(chars[i..j.min(chars.len())].iter().map(|&c| blank(c)));
            i = j;
        } else if c == '"' {
            let mut j = i + 1;
            while j < chars.len() && chars[j] != '"' {
                j += if chars[j] == '\\' { 2 } else { 1 };
            }
            let end = (j + 1).min(chars.len());
            out.extend(chars[i..end].iter().map(|&c| blank(c)));
            i = end;
        } else if c == '\'' {
            // A character literal ('x', '\n', '\u{..}'); anything else is a lifetime.
            let end = if next == Some('\\') {
                (i + 2..chars.len()).find(|&k| chars[k] == '\'').map(|k| k + 1)
            } else if chars.get(i + 2) == Some(&'\'') {
                Some(i + 3)
            } else {
                None
            };
            match end {
                Some(end) => {
                    out.extend(chars[i..end].iter().map(|&c| blank(c)));
                    i = end;
                }
                None => {
                    out.push(c);
                    i += 1;
                }
            }
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

fn prev_is_ident(chars: &[char], i: usize) -> bool {
    i > 0 && (chars[i - 1].is_alphanumeric() || chars[i - 1] == '_')
}

fn ident_at(chars: &[char], i: usize) -> String {
    chars[i..].iter().take_while(|c| c.is_alphanumeric() || **c == '_').collect()
}

/// Every `crate::<name>` reference of one file, with `crate::{a::X, b}` groups expanded to the
/// names at their top level. `reexports` maps names the crate root re-exports (`pub use
/// posture::Posture` makes `crate::Posture` a use of `posture`).
fn imports_of(file: &str, text: &str, reexports: &BTreeMap<String, String>) -> Vec<Import> {
    let chars: Vec<char> = code_only(text).chars().collect();
    let line_at = |i: usize| 1 + chars[..i].iter().filter(|&&c| c == '\n').count();
    let resolve = |name: String| reexports.get(&name).cloned().unwrap_or(name);
    let key: Vec<char> = "crate::".chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i + key.len() <= chars.len() {
        if chars[i..i + key.len()] != key[..] || prev_is_ident(&chars, i) || (i > 0 && chars[i - 1] == '$') {
            i += 1;
            continue;
        }
        let mut j = i + key.len();
        if chars.get(j) == Some(&'{') {
            // A group: take the first identifier of each comma-separated item at depth 1.
            let mut depth = 0;
            let mut item_start = true;
            while j < chars.len() {
                match chars[j] {
                    '{' => {
                        depth += 1;
                        if depth == 1 {
                            item_start = true;
                        }
                    }
                    '}' => {
                        depth -= 1;
                        if depth == 0 {
                            break;
                        }
                    }
                    ',' if depth == 1 => item_start = true,
                    c if depth == 1 && item_start && (c.is_alphabetic() || c == '_') => {
                        let name = ident_at(&chars, j);
                        j += name.len();
                        item_start = false;
                        if name != "self" {
                            out.push(Import { file: file.to_string(), line: line_at(j - 1), target: resolve(name) });
                        }
                        continue;
                    }
                    _ => {}
                }
                j += 1;
            }
        } else {
            let name = ident_at(&chars, j);
            if !name.is_empty() {
                out.push(Import { file: file.to_string(), line: line_at(i), target: resolve(name.clone()) });
            }
            j += name.len();
        }
        i = j.max(i + 1);
    }
    out
}

/// The top-level module a file under `src/` belongs to (`src/tasks/points.rs` -> `tasks`,
/// `src/frame.rs` -> `frame`); `None` for the crate roots.
fn module_of(relative: &Path) -> Option<String> {
    let first = relative.components().next()?.as_os_str().to_str()?;
    let name = first.strip_suffix(".rs").unwrap_or(first);
    (name != "lib" && name != "main").then(|| name.to_string())
}

/// The names `lib.rs` re-exports at the crate root: `pub use module::Name;` maps `Name` to `module`.
fn reexports_of(lib_rs: &str) -> BTreeMap<String, String> {
    let mut map = BTreeMap::new();
    for line in code_only(lib_rs).lines() {
        let Some(path) = line.trim().strip_prefix("pub use ").and_then(|p| p.strip_suffix(';')) else { continue };
        let parts: Vec<&str> = path.split("::").map(str::trim).collect();
        if let (Some(first), Some(last)) = (parts.first(), parts.last()) {
            if parts.len() >= 2 && !last.contains('{') {
                map.insert(last.to_string(), first.to_string());
            }
        }
    }
    map
}

/// Every import that goes to a later stage, and every module that the table does not place, as
/// messages naming the file and line. `files` are (path relative to `src/`, text).
fn layer_violations(stages: &[Vec<String>], files: &[(PathBuf, String)], lib_rs: &str) -> Vec<String> {
    let rank: BTreeMap<&str, usize> =
        stages.iter().enumerate().flat_map(|(k, s)| s.iter().map(move |m| (m.as_str(), k))).collect();
    let reexports = reexports_of(lib_rs);
    let mut problems = Vec::new();
    let mut unplaced = BTreeSet::new();
    for (path, text) in files {
        let Some(module) = module_of(path) else { continue };
        let shown = format!("src/{}", path.display());
        let Some(&own) = rank.get(module.as_str()) else {
            if unplaced.insert(module.clone()) {
                problems.push(format!("{shown}: module `{module}` is not in the stage table of ARCHITECTURE.md"));
            }
            continue;
        };
        for import in imports_of(&shown, text, &reexports) {
            if import.target == module {
                continue;
            }
            match rank.get(import.target.as_str()) {
                Some(&other) if other > own => problems.push(format!(
                    "{}:{}: `{module}` (stage {}) imports `{}` (stage {}), a later stage of the data flow",
                    import.file,
                    import.line,
                    own + 1,
                    import.target,
                    other + 1
                )),
                Some(_) => {}
                None => problems.push(format!(
                    "{}:{}: `crate::{}` is not a module in the stage table of ARCHITECTURE.md",
                    import.file, import.line, import.target
                )),
            }
        }
    }
    problems
}

/// The module graph: module -> (imported module -> first file:line that imports it).
fn module_graph(files: &[(PathBuf, String)], lib_rs: &str) -> BTreeMap<String, BTreeMap<String, String>> {
    let reexports = reexports_of(lib_rs);
    let mut graph: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    for (path, text) in files {
        let Some(module) = module_of(path) else { continue };
        let shown = format!("src/{}", path.display());
        let edges = graph.entry(module.clone()).or_default();
        for import in imports_of(&shown, text, &reexports) {
            if import.target != module {
                edges.entry(import.target).or_insert_with(|| format!("{}:{}", import.file, import.line));
            }
        }
    }
    graph
}

/// The cycles of the module graph, each as `a -> b (file:line) -> ... -> a`, found by a depth-first
/// search (one cycle per back edge).
fn cycles(graph: &BTreeMap<String, BTreeMap<String, String>>) -> Vec<String> {
    fn visit(
        node: &str,
        graph: &BTreeMap<String, BTreeMap<String, String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
        found: &mut Vec<String>,
    ) {
        if done.contains(node) {
            return;
        }
        if let Some(start) = path.iter().position(|p| p == node) {
            let mut ring: Vec<String> = path[start..].to_vec();
            ring.push(node.to_string());
            let mut text = ring[0].clone();
            for w in ring.windows(2) {
                let at = graph.get(&w[0]).and_then(|e| e.get(&w[1])).cloned().unwrap_or_default();
                text.push_str(&format!(" -> {} ({at})", w[1]));
            }
            found.push(text);
            return;
        }
        path.push(node.to_string());
        for next in graph.get(node).map(|e| e.keys().cloned().collect::<Vec<_>>()).unwrap_or_default() {
            visit(&next, graph, path, done, found);
        }
        path.pop();
        done.insert(node.to_string());
    }
    let mut found = Vec::new();
    let mut done = BTreeSet::new();
    for node in graph.keys() {
        visit(node, graph, &mut Vec::new(), &mut done, &mut found);
    }
    found
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every `.rs` file under `src/`, as (path relative to `src/`, text), sorted by path.
fn source_files() -> Vec<(PathBuf, String)> {
    fn walk(dir: &Path, base: &Path, out: &mut Vec<(PathBuf, String)>) {
        let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()));
        for entry in entries {
            let path = entry.expect("directory entry").path();
            if path.is_dir() {
                walk(&path, base, out);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
                out.push((path.strip_prefix(base).expect("under src/").to_path_buf(), text));
            }
        }
    }
    let src = root().join("src");
    let mut out = Vec::new();
    walk(&src, &src, &mut out);
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn architecture_stages() -> Vec<Vec<String>> {
    let path = root().join("ARCHITECTURE.md");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    stages_from_architecture(&text).unwrap_or_else(|e| panic!("{e}"))
}

fn lib_rs() -> String {
    std::fs::read_to_string(root().join("src/lib.rs")).expect("reading src/lib.rs")
}

#[test]
fn no_module_imports_a_later_stage_of_the_data_flow() {
    let stages = architecture_stages();
    let problems = layer_violations(&stages, &source_files(), &lib_rs());
    assert!(
        problems.is_empty(),
        "imports against the data flow of ARCHITECTURE.md (stages in order: {}):\n{}",
        stages.iter().map(|s| s.join("+")).collect::<Vec<_>>().join(" < "),
        problems.join("\n")
    );
}

#[test]
fn the_module_graph_has_no_cycles() {
    let found = cycles(&module_graph(&source_files(), &lib_rs()));
    assert!(found.is_empty(), "module cycles:\n{}", found.join("\n"));
}

#[test]
fn every_stage_of_the_table_is_a_module_of_the_crate() {
    let modules: BTreeSet<String> = source_files().iter().filter_map(|(p, _)| module_of(p)).collect();
    for stage in architecture_stages() {
        for m in stage {
            assert!(modules.contains(&m), "ARCHITECTURE.md names src/{m}, which does not exist");
        }
    }
}

// The checker itself, on small in-memory crates.

fn crate_of(files: &[(&str, &str)]) -> Vec<(PathBuf, String)> {
    files.iter().map(|(p, t)| (PathBuf::from(p), t.to_string())).collect()
}

fn stages_of(names: &[&[&str]]) -> Vec<Vec<String>> {
    names.iter().map(|s| s.iter().map(|m| m.to_string()).collect()).collect()
}

#[test]
fn the_table_is_read_in_row_order_with_its_module_names() {
    let doc = "intro\n\n| stage | where | what |\n|---|---|---|\n| model | `src/skeleton/` | x |\n\
               | state | `src/posture.rs` | y |\n| top | `src/cli/`, `src/main.rs`, `src/bench.rs` | z |\n\nafter\n";
    let stages = stages_from_architecture(doc).expect("table found");
    assert_eq!(stages, stages_of(&[&["skeleton"], &["posture"], &["cli", "bench"]]));
    assert!(stages_from_architecture("no table here").is_err());
}

#[test]
fn a_planted_upward_import_is_reported_with_its_file_and_line() {
    let stages = stages_of(&[&["low"], &["high"]]);
    let files = crate_of(&[
        ("low/mod.rs", "//! Uses nothing.\nuse std::fmt;\n\nfn f() -> crate::high::Thing { todo() }\n"),
        ("high.rs", "use crate::low::Base;\n"),
    ]);
    let problems = layer_violations(&stages, &files, "");
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].starts_with("src/low/mod.rs:4: `low` (stage 1) imports `high` (stage 2)"), "{}", problems[0]);
}

#[test]
fn comments_strings_and_same_stage_imports_are_not_violations() {
    let stages = stages_of(&[&["low"], &["high"]]);
    let files = crate_of(&[(
        "low.rs",
        "/// See [`crate::high::Thing`].\n// crate::high\n/* crate::high /* nested */ crate::high */\n\
         const S: &str = \"crate::high\";\nconst R: &str = r#\"crate::\"high\"#;\nconst C: char = '\"';\n\
         fn f<'a>(x: &'a str) -> &'a str { x } // crate::high\nuse crate::low::Own;\n",
    )]);
    assert_eq!(layer_violations(&stages, &files, ""), Vec::<String>::new());
}

#[test]
fn grouped_imports_and_root_reexports_count() {
    let stages = stages_of(&[&["low"], &["mid"], &["high"]]);
    let files = crate_of(&[
        ("low.rs", "use crate::{\n    mid::A,\n    high::{B, C},\n};\n"),
        ("mid.rs", "fn f(p: crate::Top) {}\n"),
    ]);
    let lib = "pub mod low;\npub use high::Top;\n";
    let problems = layer_violations(&stages, &files, lib);
    assert_eq!(problems.len(), 3, "{problems:?}");
    assert!(problems[0].starts_with("src/low.rs:2: `low` (stage 1) imports `mid`"), "{}", problems[0]);
    assert!(problems[1].starts_with("src/low.rs:3: `low` (stage 1) imports `high`"), "{}", problems[1]);
    assert!(problems[2].starts_with("src/mid.rs:1: `mid` (stage 2) imports `high`"), "{}", problems[2]);
}

#[test]
fn a_module_missing_from_the_table_is_reported() {
    let problems = layer_violations(&stages_of(&[&["low"]]), &crate_of(&[("extra/mod.rs", "")]), "");
    assert_eq!(problems, vec!["src/extra/mod.rs: module `extra` is not in the stage table of ARCHITECTURE.md"]);
}

#[test]
fn a_planted_cycle_is_found_with_its_path() {
    let files = crate_of(&[
        ("a.rs", "use crate::b::X;\n"),
        ("b/mod.rs", "\nuse crate::c::Y;\n"),
        ("c.rs", "use crate::a::Z;\n"),
        ("d.rs", "use crate::a::Z;\n"),
    ]);
    let found = cycles(&module_graph(&files, ""));
    assert_eq!(found, vec!["a -> b (src/a.rs:1) -> c (src/b/mod.rs:2) -> a (src/c.rs:1)".to_string()]);
    let acyclic = crate_of(&[("a.rs", "use crate::b::X;\n"), ("b.rs", "")]);
    assert!(cycles(&module_graph(&acyclic, "")).is_empty());
}
