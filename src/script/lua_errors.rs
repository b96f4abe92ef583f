//! Lua errors as [`RecipeError`]s: the innermost cause of an mlua error, its message without
//! mlua's prefix or Lua's traceback, and the recipe file and line it names.
//!
//! Host errors are raised as `"chunk:line: message"` with the line of the recipe code that made the
//! call, like Lua's own errors, so one parser serves both; chunk names are mapped back to files
//! through the chunk table the loader fills (`recipe.lua`, `lib/feet.lua`).

use super::{Limits, RecipeError};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The error under mlua's callback and context wrappers.
/// The error under mlua's callback and context wrappers.
pub(crate) fn innermost(e: &mlua::Error) -> &mlua::Error {
    match e {
        mlua::Error::CallbackError { cause, .. } => innermost(cause),
        mlua::Error::BadArgument { cause, .. } => innermost(cause),
        mlua::Error::WithContext { cause, .. } => innermost(cause),
        other => other,
    }
}

/// The message of the innermost error, without mlua's prefix or Lua's traceback.
pub(crate) fn innermost_message(e: &mlua::Error) -> String {
    let mut msg = match innermost(e) {
        mlua::Error::RuntimeError(s) | mlua::Error::MemoryError(s) => s.clone(),
        mlua::Error::SyntaxError { message, .. } => message.clone(),
        other => other.to_string(),
    };
    if let Some(i) = msg.find("\nstack traceback:") {
        msg.truncate(i);
    }
    msg
}

/// Splits `"chunk:12: message"` into the chunk's file, the line and the message.
fn split_place(msg: &str, chunks: &HashMap<String, PathBuf>) -> Option<(PathBuf, usize, String)> {
    let mut names: Vec<(&String, &PathBuf)> = chunks.iter().collect();
    names.sort_by_key(|(n, _)| std::cmp::Reverse(n.len()));
    for (name, file) in names {
        if let Some(rest) = msg.strip_prefix(name.as_str()).and_then(|r| r.strip_prefix(':')) {
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            if let (Ok(line), Some(after)) = (digits.parse::<usize>(), rest[digits.len()..].strip_prefix(':')) {
                return Some((file.clone(), line, after.trim_start().to_string()));
            }
        }
    }
    None
}

pub(crate) fn convert_error(
    e: &mlua::Error,
    main: &Path,
    chunks: &HashMap<String, PathBuf>,
    last: Option<(String, usize)>,
    limits: &Limits,
) -> RecipeError {
    let inner = innermost(e);
    let msg = innermost_message(e);
    if let mlua::Error::MemoryError(_) = inner {
        let message = format!(
            "out of memory: the recipe used more than its {} MiB (a growing string or table?)",
            limits.lua_memory_bytes >> 20
        );
        return match last.and_then(|(c, l)| chunks.get(&c).map(|f| (f.clone(), l))) {
            Some((file, line)) => RecipeError::new(&file, Some(line), None, format!("{message}; near this line")),
            None => RecipeError::new(main, None, None, message),
        };
    }
    let syntax = matches!(inner, mlua::Error::SyntaxError { .. });
    match split_place(&msg, chunks) {
        Some((file, line, m)) => {
            let m = if syntax { format!("syntax error: {m}") } else { m };
            RecipeError::new(&file, Some(line), None, m)
        }
        None => RecipeError::new(main, None, None, if syntax { format!("syntax error: {msg}") } else { msg }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn places_are_split_off_messages() {
        let mut chunks = HashMap::new();
        chunks.insert("recipe.lua".to_string(), PathBuf::from("/r/recipe.lua"));
        chunks.insert("lib/feet.lua".to_string(), PathBuf::from("/r/lib/feet.lua"));
        let (f, l, m) = split_place("lib/feet.lua:12: boom", &chunks).unwrap();
        assert_eq!((f, l, m.as_str()), (PathBuf::from("/r/lib/feet.lua"), 12, "boom"));
        assert!(split_place("[string \"x\"]:1: boom", &chunks).is_none());
    }
}
