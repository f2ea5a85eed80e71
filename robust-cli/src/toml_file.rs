//! TOML files read into typed values, with errors a user can act on.
//!
//! In: a path and the type the file holds (a scenario, a model file). Out: the value, or a
//! one-line message with the line and column, the key path (`robust.form`) and what was
//! expected there.

use crate::error::CliError;
use serde::de::DeserializeOwned;
use std::path::Path;

/// Reads `path` as a `T`; `what` names the kind of file in the error (`scenario`, `model`).
pub fn read<T: DeserializeOwned>(path: &Path, what: &'static str) -> Result<T, CliError> {
    let text = std::fs::read_to_string(path).map_err(|source| CliError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text).map_err(|message| CliError::File {
        what,
        path: path.to_path_buf(),
        message,
    })
}

/// `text` as a `T`, or the message: `line L, column C: at `key.path`: what is wrong`.
pub fn parse<T: DeserializeOwned>(text: &str) -> Result<T, String> {
    let deserializer = toml::Deserializer::parse(text).map_err(|e| locate(text, &e, ""))?;
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let key = e.path().to_string();
        let key = if key == "." { String::new() } else { key };
        locate(text, e.inner(), &key)
    })
}

fn locate(text: &str, error: &toml::de::Error, key: &str) -> String {
    let mut out = String::new();
    if let Some(span) = error.span() {
        let before = &text[..span.start.min(text.len())];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        out.push_str(&format!("line {line}, column {column}: "));
    }
    if !key.is_empty() {
        out.push_str(&format!("at `{key}`: "));
    }
    out.push_str(error.message().trim());
    out.replace('\n', " ")
}
