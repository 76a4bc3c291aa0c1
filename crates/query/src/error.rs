//! The query crate's one error type ([`QueryError`]): the stage crates' errors passed through
//! unchanged (their messages already name the file or value at fault), plus what the query
//! stage checks itself, each variant with the file, text or value at fault. The evaluation
//! against generated ground truth keeps its own (`EvalError`).

use std::path::PathBuf;

use clipgrasp_field::FieldError;

/// Why a query, a grounding file, a model's query defaults or the test CLIP could not be
/// used.
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    // --- Opening a run and embedding text (`engine`).
    #[error(transparent)]
    Field(#[from] FieldError),
    #[error(transparent)]
    Encoder(#[from] clipgrasp_encoder::EncoderError),
    #[error(transparent)]
    Data(#[from] clipgrasp_data::DataError),
    #[error("empty query text")]
    EmptyText,
    #[error("model {model} embeds text in {got} dims but the feature field of {run} was trained on {want}-dim features (another model?)")]
    Dim {
        model: String,
        run: PathBuf,
        got: usize,
        want: usize,
    },
    #[error("level {level} requested, but the feature field of {run} has {levels} level(s) (0..{levels})")]
    Level {
        level: usize,
        levels: usize,
        run: PathBuf,
    },
    #[error("--within {text:?} grounds nothing in {run}: no surface point is relevant to it")]
    WithinNothing { text: String, run: PathBuf },

    // --- A model's `query_defaults.json` (`defaults`).
    /// The file exists but cannot be read.
    #[error("{path}: {cause}")]
    DefaultsRead {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// The file is not a valid `query_defaults.json`.
    #[error("{path}: not a valid query_defaults.json ({cause}; expected {{\"score\": \"raw\"}} or {{\"score\": \"lerf\"}})")]
    DefaultsJson {
        path: PathBuf,
        cause: serde_json::Error,
    },

    // --- Relevancy scores (`relevancy`).
    /// A score name other than `raw` or `lerf`.
    #[error("unknown score {text:?} (expected raw or lerf)")]
    UnknownScore { text: String },

    // --- `grounding.json` (`ground`).
    #[error("cannot read grounding {}: {cause}", path.display())]
    GroundingRead {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("grounding {} is not a valid grounding.json: {cause}", path.display())]
    GroundingJson {
        path: PathBuf,
        cause: serde_json::Error,
    },
    #[error("grounding {}: point {point:?} is not finite", path.display())]
    GroundingNotFinite { path: PathBuf, point: [f32; 4] },

    // --- The bag-of-words test CLIP (`testing`).
    /// A folder that could not be created.
    #[error("{path}: {cause}")]
    CreateDir {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error(transparent)]
    Write(#[from] clipgrasp_core::CoreError),
    #[error(transparent)]
    Tensor(#[from] candle_core::Error),
}
