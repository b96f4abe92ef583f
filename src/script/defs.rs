//! Editor definitions of the recipe API, generated from the one description in [`super::api`]:
//! a Rhai definition file (`scripts/defs/primo.d.rhai`, the format of rhai's `Engine::definitions`)
//! and a LuaLS `---@meta` file (`scripts/defs/primo.lua`).
//!
//! Rhai's own `Engine::definitions()` would list our functions with `?` for every parameter (they
//! are registered with dynamic parameters so that the host can validate them with its own
//! messages), so both files are written from the table, which also has the parameter names, types
//! and documentation. `tests/recipes_api.rs` checks that the files in `scripts/defs/` are current;
//! `PRIMO_BLESS=1` rewrites them.

use super::api::{self, ApiFn, Group, Ty};
use std::fmt::Write;

const GROUPS: [Group; 6] = [Group::Create, Group::Modify, Group::Sensors, Group::Solver, Group::Math, Group::Misc];

fn doc_lines(out: &mut String, prefix: &str, text: &str) {
    for line in text.lines() {
        let _ = writeln!(out, "{prefix} {line}");
    }
}

/// The Rhai definitions (`module static;` global functions, types, operators and properties).
pub fn rhai_definitions() -> String {
    let mut out = String::new();
    out.push_str("// primo recipe API for Rhai: editor definitions.\n");
    out.push_str("// Generated from src/script/api.rs (primo::script::defs::rhai_definitions); do not edit.\n");
    out.push_str("// Regenerate with: PRIMO_BLESS=1 cargo test --test recipes_api\n//\n");
    out.push_str("// Callbacks a recipe may define:\n");
    for (sig, doc) in api::CALLBACKS {
        let _ = writeln!(out, "//   fn {sig}: {doc}");
    }
    out.push_str(
        "// Reach constraints from callbacks by name: position(\"l_wrist\", #{ name: \"lhand\" }) at the top\n",
    );
    out.push_str("// level, constraint(\"lhand\") in on_frame. Top-level constants are global::NAME in functions.\n");
    out.push_str("// Options of the creation functions (opts map): ");
    out.push_str(&api::OPTION_KEYS.iter().map(|(k, _, _)| *k).collect::<Vec<_>>().join(", "));
    out.push_str(".\n\nmodule static;\n");
    for group in GROUPS {
        let _ = writeln!(out, "\n// ----- {}\n", group.title());
        for f in api::FUNCTIONS.iter().filter(|f| f.group == group) {
            rhai_fn(&mut out, f, None);
        }
    }
    out.push_str("\n// ----- The frame passed to on_frame\n\n");
    for (name, ty, doc) in api::FRAME_FIELDS {
        doc_lines(&mut out, "///", doc);
        let _ = writeln!(out, "fn get {name}(frame: Frame) -> {};\n", ty.rhai());
    }
    for m in api::FRAME_METHODS {
        rhai_fn(&mut out, m, Some(("frame", "Frame")));
    }
    out.push_str("// ----- Vec3 and Quat\n\n");
    for c in ["x", "y", "z"] {
        let _ = writeln!(out, "/// Component {c} of a vector.\nfn get {c}(v: Vec3) -> float;\n");
        let _ = writeln!(out, "fn set {c}(v: Vec3, value: float);\n");
    }
    for c in ["w", "x", "y", "z"] {
        let _ = writeln!(out, "/// Component {c} of a quaternion.\nfn get {c}(q: Quat) -> float;\n");
    }
    for (doc, sig) in OPERATORS {
        let _ = writeln!(out, "/// {doc}\nop {sig};\n");
    }
    out.push_str("/// The script-level id of a constraint handle.\nfn get id(h: Handle) -> int;\n");
    out
}

/// Operators on vectors and rotations: (doc, Rhai signature).
const OPERATORS: &[(&str, &str)] = &[
    ("Vector sum.", "+(Vec3, Vec3) -> Vec3"),
    ("Vector difference.", "-(Vec3, Vec3) -> Vec3"),
    ("Negated vector.", "-(Vec3) -> Vec3"),
    ("Vector scaled.", "*(Vec3, float) -> Vec3"),
    ("Vector scaled.", "*(float, Vec3) -> Vec3"),
    ("Vector divided by a number.", "/(Vec3, float) -> Vec3"),
    ("The vector rotated.", "*(Quat, Vec3) -> Vec3"),
    ("Rotations composed (the right one first).", "*(Quat, Quat) -> Quat"),
];

/// One definition per arity (Rhai definitions have no optional parameters).
fn rhai_fn(out: &mut String, f: &ApiFn, receiver: Option<(&str, &str)>) {
    for arity in f.required()..=f.params.len() {
        doc_lines(out, "///", f.doc);
        for p in &f.params[..arity] {
            if !p.doc.is_empty() {
                let _ = writeln!(out, "/// - {}: {}", p.name, p.doc);
            }
        }
        let mut params: Vec<String> = Vec::new();
        if let Some((name, ty)) = receiver {
            params.push(format!("{name}: {ty}"));
        }
        params.extend(f.params[..arity].iter().map(|p| format!("{}: {}", p.name, p.ty.rhai())));
        let _ = writeln!(out, "fn {}({}) -> {};\n", f.name, params.join(", "), f.ret.rhai());
    }
    if f.is_variadic() {
        doc_lines(out, "///", f.doc);
        let _ = writeln!(out, "fn {}(message: ?, more: ?) -> {};\n", f.name, f.ret.rhai());
    }
}

/// The LuaLS definitions: a `---@meta` file declaring the `primo` table, its classes and functions.
pub fn lua_definitions() -> String {
    let mut out = String::new();
    out.push_str("---@meta primo\n");
    out.push_str("-- primo recipe API for Lua: LuaLS definitions.\n");
    out.push_str("-- Generated from src/script/api.rs (primo::script::defs::lua_definitions); do not edit.\n");
    out.push_str("-- Regenerate with: PRIMO_BLESS=1 cargo test --test recipes_api\n--\n");
    out.push_str("-- Callbacks a recipe may define as globals:\n");
    for (sig, doc) in api::CALLBACKS {
        let _ = writeln!(out, "--   function {sig}: {doc}");
    }
    out.push_str(
        "-- Reach constraints from callbacks by name: primo.position(\"l_wrist\", { name = \"lhand\" }) at the\n",
    );
    out.push_str("-- top level, primo.constraint(\"lhand\") in on_frame.\n\n");

    out.push_str("---A vector (metres for positions). Operators: + - (vectors), * / (numbers), unary -.\n");
    out.push_str("---@class primo.Vec3\n---@field x number\n---@field y number\n---@field z number\n");
    out.push_str("---@operator add(primo.Vec3): primo.Vec3\n---@operator sub(primo.Vec3): primo.Vec3\n");
    out.push_str("---@operator mul(number): primo.Vec3\n---@operator div(number): primo.Vec3\n");
    out.push_str("---@operator unm: primo.Vec3\n\n");
    out.push_str("---A rotation (unit quaternion). q * v rotates a vector, q1 * q2 composes.\n");
    out.push_str(
        "---@class primo.Quat\n---@field w number\n---@field x number\n---@field y number\n---@field z number\n",
    );
    out.push_str("---@operator mul(primo.Vec3): primo.Vec3\n---@operator mul(primo.Quat): primo.Quat\n\n");
    out.push_str("---A goal source made by primo.sensor(name).\n---@class primo.Sensor\n---@field name string\n\n");
    out.push_str("---A constraint handle. The constraint functions are also methods: h:set_goal(v).\n");
    out.push_str("---@class primo.Handle\n---@field id integer\n");
    for f in api::FUNCTIONS.iter().filter(|f| f.params.first().is_some_and(|p| p.name == "h")) {
        let params: Vec<String> = f.params[1..]
            .iter()
            .map(|p| format!("{}{}: {}", p.name, if p.optional { "?" } else { "" }, p.ty.lua()))
            .collect();
        let ret = if f.ret == Ty::Unit { String::new() } else { format!(": {}", f.ret.lua()) };
        let _ = writeln!(
            out,
            "---@field {} fun(self: primo.Handle{}{}){ret}",
            f.name,
            if params.is_empty() { "" } else { ", " },
            params.join(", ")
        );
    }
    out.push('\n');
    out.push_str("---Options of the creation functions.\n---@class primo.Options\n");
    for (key, ty, doc) in api::OPTION_KEYS {
        let _ = writeln!(out, "---@field {key}? {ty} {doc}");
    }
    out.push('\n');
    out.push_str("---Options of primo.solver.\n---@class primo.SolverOptions\n");
    for (key, ty, doc) in api::SOLVER_KEYS {
        let _ = writeln!(out, "---@field {key}? {ty} {doc}");
    }
    out.push('\n');
    out.push_str("---Options of primo.filter.\n---@class primo.FilterOptions\n");
    for (key, ty, doc) in api::FILTER_KEYS {
        let _ = writeln!(out, "---@field {key}? {ty} {doc}");
    }
    out.push('\n');
    out.push_str("---Options of primo.prior.\n---@class primo.PriorOptions\n");
    for (key, ty, doc) in api::PRIOR_KEYS {
        let _ = writeln!(out, "---@field {key}? {ty} {doc}");
    }
    out.push('\n');
    out.push_str("---Options of primo.calibrate.\n---@class primo.CalibrateOptions\n");
    for (key, ty, doc) in api::CALIBRATE_KEYS {
        let _ = writeln!(out, "---@field {key}? {ty} {doc}");
    }
    out.push('\n');
    out.push_str("---The frame passed to on_frame. Methods work as frame.sensor(name) and frame:sensor(name).\n");
    out.push_str("---@class primo.Frame\n");
    for (name, ty, doc) in api::FRAME_FIELDS {
        let _ = writeln!(out, "---@field {name} {} {doc}", ty.lua());
    }
    for m in api::FRAME_METHODS {
        let params: Vec<String> = m.params.iter().map(|p| format!("{}: {}", p.name, p.ty.lua())).collect();
        let _ = writeln!(out, "---@field {} fun({}): {} {}", m.name, params.join(", "), m.ret.lua(), m.doc);
    }
    out.push_str("\n---The recipe API.\nprimo = {}\n");
    for group in GROUPS {
        let _ = writeln!(out, "\n-- ----- {}\n", group.title());
        for f in api::FUNCTIONS.iter().filter(|f| f.group == group) {
            doc_lines(&mut out, "---", f.doc);
            for p in f.params {
                let opt = if p.optional { "?" } else { "" };
                let doc = if p.doc.is_empty() { String::new() } else { format!(" {}", p.doc) };
                let _ = writeln!(out, "---@param {}{opt} {}{doc}", p.name, p.ty.lua());
            }
            if f.is_variadic() {
                out.push_str("---@param ... any more values\n");
            }
            if f.ret != Ty::Unit {
                let _ = writeln!(out, "---@return {}", f.ret.lua());
            }
            let mut names: Vec<&str> = f.params.iter().map(|p| p.name).collect();
            if f.is_variadic() {
                names.push("...");
            }
            let _ = writeln!(out, "function primo.{}({}) end\n", f.name, names.join(", "));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_mention_every_function() {
        let rhai = rhai_definitions();
        let lua = lua_definitions();
        for f in api::FUNCTIONS {
            assert!(rhai.contains(&format!("fn {}(", f.name)), "{}", f.name);
            assert!(lua.contains(&format!("function primo.{}(", f.name)), "{}", f.name);
        }
        assert!(rhai.contains("module static;"));
        assert!(lua.starts_with("---@meta"));
    }
}
