//! The Lua globals the sandbox replaces rather than removes, and the guard on Lua patterns.
//!
//! - `load` accepts source text only: the bytecode loader is not safe against crafted input;
//! - `require` loads `lib/x.lua` from the allowed folders only, through the import resolver both
//!   languages share (`imports.rs`), once per file, with cycles and nesting depth caught;
//! - `string.find/match/gmatch/gsub` match in C, where the instruction hook cannot stop them, so the
//!   prelude's wrappers ask [`pattern_cost`] first and refuse patterns whose backtracking could
//!   explode on the given subject.
//!
//! The rest of the sandbox (the libraries left out, the memory limit, the instruction and time
//! budget hook) is set up with the state in `lua_host.rs`.

use super::host::SharedHost;
use super::lua_errors::innermost_message;
use super::lua_host::{located, Chunks};
use super::{ImportPolicy, Limits};
use mlua::chunk::ChunkMode;
use mlua::{Function, Lua, Table, Value as LuaValue};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Nested `require`s.
const MAX_REQUIRE_DEPTH: usize = 16;
/// Estimated backtracking steps above which a pattern is refused.
pub(crate) const MAX_PATTERN_COST: f64 = 2e8;

/// Rough count of the backtracking steps a Lua pattern can take on a subject of `n` bytes: every
/// unbounded repetition (`*`, `+`, `-`) can multiply the work by up to `n`, every `?` by 2.
pub(crate) fn pattern_cost(pattern: &[u8], n: usize) -> f64 {
    let (mut unbounded, mut optional) = (0i32, 0i32);
    let mut i = 0;
    let mut in_set = false;
    while i < pattern.len() {
        let c = pattern[i];
        if c == b'%' {
            i += 2;
            continue;
        }
        if in_set {
            if c == b']' {
                in_set = false;
            }
        } else {
            match c {
                b'[' => {
                    in_set = true;
                    // A ']' right after '[' or '[^' is a literal.
                    if pattern.get(i + 1) == Some(&b'^') {
                        i += 1;
                    }
                    if pattern.get(i + 1) == Some(&b']') {
                        i += 1;
                    }
                }
                b'*' | b'+' | b'-' if i > 0 => unbounded += 1,
                b'?' if i > 0 => optional += 1,
                _ => {}
            }
        }
        i += 1;
    }
    if unbounded == 0 && optional == 0 {
        return 0.0;
    }
    let n = n as f64 + 1.0;
    let mut factorial = 1.0;
    for k in 2..=(unbounded + 1) {
        factorial *= k as f64;
    }
    n.powi(unbounded + 1) / factorial * 2f64.powi(optional)
}

/// `load(chunk [, chunkname [, mode [, env]]])` for source text only.
pub(crate) fn safe_load(lua: &Lua) -> mlua::Result<Function> {
    lua.create_function(|lua, (chunk, name, mode, env): (LuaValue, Option<String>, Option<String>, Option<Table>)| {
        let LuaValue::String(text) = chunk else {
            return Err(located(lua, "load: only strings can be loaded in a recipe"));
        };
        let bytes = text.as_bytes().to_vec();
        if bytes.starts_with(b"\x1bLua") || mode.as_deref() == Some("b") {
            return Err(located(lua, "load: binary chunks are not allowed in recipes (load source text)"));
        }
        // User chunk names are shown, never taken for file names.
        let chunk_name = format!("={}", name.as_deref().map(|n| n.trim_start_matches(['@', '='])).unwrap_or("(load)"));
        let mut c = lua.load(bytes).set_name(chunk_name).set_mode(ChunkMode::Text);
        if let Some(env) = env {
            c = c.set_environment(env);
        }
        match c.into_function() {
            Ok(f) => Ok((LuaValue::Function(f), LuaValue::Nil)),
            Err(e) => Ok((LuaValue::Nil, LuaValue::String(lua.create_string(innermost_message(&e))?))),
        }
    })
}

/// `require("lib/feet")` (or `"lib.feet"`): `lib/feet.lua` from the allowed folders, run once.
pub(crate) fn safe_require(
    lua: &Lua,
    host: &SharedHost,
    chunks: &Chunks,
    policy: ImportPolicy,
    limits: &Limits,
) -> mlua::Result<Function> {
    let loaded = lua.create_table()?;
    let depth = Arc::new(AtomicU64::new(0));
    let host = host.clone();
    let chunks = chunks.clone();
    let max_imports = limits.max_imports;
    lua.create_function(move |lua, name: LuaValue| {
        let LuaValue::String(name) = name else {
            return Err(located(lua, "require: the module name must be a string like \"lib/feet\""));
        };
        let mut spec = name.to_string_lossy();
        if !spec.contains('/') && !spec.ends_with(".lua") {
            spec = spec.replace('.', "/");
        }
        let file = policy.resolve(&spec, "lua").map_err(|m| located(lua, &format!("require: {m}")))?;
        let key = file.display().to_string();
        match loaded.raw_get::<LuaValue>(key.as_str())? {
            LuaValue::Nil => {}
            LuaValue::Boolean(false) => {
                return Err(located(lua, &format!("require: \"{spec}\" requires itself (a cycle)")))
            }
            done => return Ok(done),
        }
        if depth.load(Ordering::Relaxed) as usize >= MAX_REQUIRE_DEPTH {
            return Err(located(lua, &format!("require: more than {MAX_REQUIRE_DEPTH} nested requires")));
        }
        let text =
            super::imports::register_and_read(&host, &file, max_imports, "require").map_err(|m| located(lua, &m))?;
        let chunk = {
            let mut map = chunks.lock().unwrap_or_else(|p| p.into_inner());
            let mut short = policy.short_name(&file);
            if map.get(&short).is_some_and(|f| f != &file) {
                short = key.clone();
            }
            map.insert(short.clone(), file.clone());
            short
        };
        let f = lua.load(text).set_name(format!("@{chunk}")).set_mode(ChunkMode::Text).into_function()?;
        loaded.raw_set(key.as_str(), false)?;
        depth.fetch_add(1, Ordering::Relaxed);
        let result = f.call::<LuaValue>(spec.as_str());
        depth.fetch_sub(1, Ordering::Relaxed);
        let value = match result {
            Ok(LuaValue::Nil) => LuaValue::Boolean(true),
            Ok(v) => v,
            Err(e) => {
                loaded.raw_set(key.as_str(), LuaValue::Nil)?;
                return Err(e);
            }
        };
        loaded.raw_set(key.as_str(), value.clone())?;
        Ok(value)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_cost_counts_repetitions() {
        assert_eq!(pattern_cost(b"abc", 1000), 0.0);
        assert_eq!(pattern_cost(b"%*%+", 1000), 0.0);
        assert_eq!(pattern_cost(b"[*+-]", 1000), 0.0);
        assert!(pattern_cost(b"(%w+)%s*=%s*(%w+)", 80) < MAX_PATTERN_COST);
        assert!(pattern_cost(b"a*a*a*a*a*a*a*a*b", 1000) > MAX_PATTERN_COST);
    }
}
