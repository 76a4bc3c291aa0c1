//! Per-model query defaults: `query_defaults.json` in a CLIP model's folder.
//!
//! Which relevancy score grounds best depends on the CLIP behind the feature field, so the
//! model says it, not the code. LERF's score (Kerr et al., ICCV 2023, Sec. 3.4) was designed
//! for real CLIPs, whose cosines crowd into a narrow band; it is the score of every model
//! folder without this file (hub models, the bag-of-words oracle). The bundled model
//! `models/clipgrasp-tiny-parts` names the raw cosine, measured to ground better with it
//! (`docs/BENCHMARKS.md`, "The score is the model's"). `--score` on the command line (or
//! [`crate::GroundRequest::score`]) overrides the model's choice.
//!
//! ```json
//! { "score": "raw", "nouns": ["toy airplane"] }
//! ```
//!
//! `nouns` are the model's names of things that take more than one word: an instruction such
//! as "grasp the red toy airplane by the tail" names its object by the longest of them it ends
//! with, else by its last word (`clipgrasp_pipeline::query::Query`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::QueryError;
use crate::relevancy::Score;

/// The file name in a model folder.
pub const QUERY_DEFAULTS_FILE: &str = "query_defaults.json";

/// A model's query defaults (serde defaults: those of a model without the file).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QueryDefaults {
    /// The relevancy score a query gets when it names none.
    pub score: Score,
    /// Names of things that take more than one word ("toy airplane"), for reading
    /// instructions; empty: an object's name is its last word.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub nouns: Vec<String>,
}

impl Default for QueryDefaults {
    /// LERF's score: the one designed for real CLIPs.
    fn default() -> Self {
        Self {
            score: Score::Lerf,
            nouns: Vec::new(),
        }
    }
}

impl QueryDefaults {
    /// Reads `<dir>/query_defaults.json`; the defaults when there is none.
    pub fn read(dir: &Path) -> Result<Self, QueryError> {
        let path = dir.join(QUERY_DEFAULTS_FILE);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(cause) => return Err(QueryError::DefaultsRead { path, cause }),
        };
        serde_json::from_slice(&bytes).map_err(|cause| QueryError::DefaultsJson { path, cause })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absent_file_gives_lerf_and_the_file_is_read() {
        let d = tempfile::tempdir().expect("tempdir");
        assert_eq!(
            QueryDefaults::read(d.path()).expect("absent").score,
            Score::Lerf
        );
        std::fs::write(d.path().join(QUERY_DEFAULTS_FILE), r#"{"score": "raw"}"#).expect("write");
        assert_eq!(
            QueryDefaults::read(d.path()).expect("raw").score,
            Score::Raw
        );
        std::fs::write(d.path().join(QUERY_DEFAULTS_FILE), "{}").expect("write");
        assert_eq!(
            QueryDefaults::read(d.path()).expect("empty").score,
            Score::Lerf
        );
    }

    #[test]
    fn bad_file_names_its_path() {
        let d = tempfile::tempdir().expect("tempdir");
        let p = d.path().join(QUERY_DEFAULTS_FILE);
        for bad in [r#"{"score": "cosine"}"#, r#"{"scor": "raw"}"#, "not json"] {
            std::fs::write(&p, bad).expect("write");
            let e = QueryDefaults::read(d.path()).expect_err(bad).to_string();
            assert!(e.contains(QUERY_DEFAULTS_FILE), "{e}");
        }
    }
}
