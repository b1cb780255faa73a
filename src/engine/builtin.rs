//! The pipelines shipped in `pipelines/`, built into the library so the
//! command-line fronts (`mimic replay`, `mimic mirror`, `mimic bench`,
//! `mimic record`) work from any directory.

use std::path::Path;

use crate::engine::catalog::Catalog;
use crate::engine::config::{ConfigError, Override, Pipeline};

/// `(name, text)` of every built-in pipeline.
pub const BUILTIN: [(&str, &str); 4] = [
    ("mirror", include_str!("../../pipelines/mirror.toml")),
    ("replay", include_str!("../../pipelines/replay.toml")),
    ("bench", include_str!("../../pipelines/bench.toml")),
    ("record", include_str!("../../pipelines/record.toml")),
];

/// Why a pipeline could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("no built-in pipeline {0:?} (mirror, replay, bench, record)")]
    NoBuiltin(String),
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// Loads `builtin:NAME` or a pipeline file, applying `sets`.
pub fn load(
    catalog: &'static dyn Catalog,
    spec: &str,
    sets: &[Override],
) -> Result<Pipeline, LoadError> {
    if let Some(name) = spec.strip_prefix("builtin:") {
        let (_, text) = BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| LoadError::NoBuiltin(name.to_string()))?;
        return Ok(Pipeline::parse(
            catalog,
            text,
            Path::new(&format!("pipelines/{name}.toml")),
            sets,
        )?);
    }
    Ok(Pipeline::load(catalog, Path::new(spec), sets)?)
}

/// A TOML string literal (so paths with spaces or quotes survive `--set`).
pub fn toml_str(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}
