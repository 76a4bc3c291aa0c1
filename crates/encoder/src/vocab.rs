//! The training vocabulary of a model trained here (`clipgrasp train-clip`): the words its
//! training texts contained, stored next to the weights as `training_words.json` (a JSON
//! array of lower-case words). A model trained on a tiny generated world knows only those
//! words; [`unknown_words_in`] lists the words of a query it never saw, so the CLI can warn.
//! Real CLIP checkpoints have no such file and know every word (the list is empty).
//!
//! (Not `vocab.json`: in the Hugging Face layout that name is the tokenizer's vocabulary.)

use std::collections::BTreeSet;
use std::path::Path;

use crate::error::{io_err, EncoderError, Result};

/// File name of the training vocabulary inside a model folder.
pub const TRAINING_WORDS_FILE: &str = "training_words.json";

/// The words of `text` as the vocabulary counts them: lower case, split at every character
/// that is not alphanumeric (so "mug's" gives "mug", "s"), empty pieces dropped, in order.
pub fn text_words(text: &str) -> Vec<String> {
    text.to_lowercase()
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_string)
        .collect()
}

/// Read `<dir>/training_words.json` if it exists (`None` when absent).
pub fn read_training_words(dir: &Path) -> Result<Option<BTreeSet<String>>> {
    let p = dir.join(TRAINING_WORDS_FILE);
    if !p.is_file() {
        return Ok(None);
    }
    let s = std::fs::read_to_string(&p).map_err(io_err(&p))?;
    let words: Vec<String> = serde_json::from_str(&s).map_err(|e| EncoderError::Json {
        path: p.clone(),
        msg: format!("expected a JSON array of words: {e}"),
    })?;
    Ok(Some(words.iter().flat_map(|w| text_words(w)).collect()))
}

/// Words of `text` (see [`text_words`]) that are not in `vocab`, each once, in order of
/// first appearance.
pub fn unknown_words_in(vocab: &BTreeSet<String>, text: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for w in text_words(text) {
        if !vocab.contains(&w) && !out.contains(&w) {
            out.push(w);
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn splits_and_lists_unknown_words_once() {
        assert_eq!(
            text_words("The Handle, of a MUG!"),
            ["the", "handle", "of", "a", "mug"]
        );
        let vocab: BTreeSet<String> = ["a", "red", "mug", "the", "of"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        assert_eq!(
            unknown_words_in(&vocab, "a red teapot near the teapot's spout"),
            ["teapot", "near", "s", "spout"]
        );
        assert!(unknown_words_in(&vocab, "The RED mug").is_empty());
    }

    #[test]
    fn reads_the_file_or_nothing() {
        let d = tempfile::tempdir().unwrap();
        assert!(read_training_words(d.path()).unwrap().is_none());
        std::fs::write(d.path().join(TRAINING_WORDS_FILE), r#"["a", "Red", "mug"]"#).unwrap();
        let v = read_training_words(d.path()).unwrap().unwrap();
        assert_eq!(unknown_words_in(&v, "a red cup"), ["cup"]);
        std::fs::write(d.path().join(TRAINING_WORDS_FILE), "{").unwrap();
        let e = read_training_words(d.path()).unwrap_err().to_string();
        assert!(e.contains(TRAINING_WORDS_FILE), "{e}");
    }
}
