//! `--model-file FILE.toml`: a robot defined by expressions, and optionally its scenario.
//!
//! In: the path of a TOML model file (`robust_core::expr::ModelFile`'s fields, plus an optional
//! `[scenario]` table). Out: the compiled [`RuntimeModel`] and that scenario, or a one-line error
//! naming the file, the place and what is wrong.

use crate::error::CliError;
use robust_core::expr::{ModelFile, RuntimeModel};
use robust_core::transcription::Scenario;
use std::path::Path;

/// A model file's robot and its default scenario.
pub struct Loaded {
    /// The robot.
    pub model: RuntimeModel,
    /// The file's `[scenario]` table, if it has one.
    pub scenario: Option<Scenario>,
}

/// Reads and compiles the model file at `path`.
pub fn load(path: &Path) -> Result<Loaded, CliError> {
    let file: ModelFile = crate::toml_file::read(path, "model")?;
    let model = RuntimeModel::new(&file.spec()).map_err(|source| CliError::ModelSpec {
        path: path.to_path_buf(),
        source: Box::new(source),
    })?;
    Ok(Loaded {
        model,
        scenario: file.scenario,
    })
}
