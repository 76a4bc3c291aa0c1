//! The pipeline's one query type, [`Query`]: what every front end hands over (plain text,
//! "X minus Y" as the paper's part difference, "X within Y" as LERF-TOGO's object-conditioned
//! query, an instruction such as "grasp the pink mug by the handle", or JSON), read into one
//! shape and turned into the query crate's `GroundRequest` by [`Query::request`], the only
//! builder of one outside that crate. [`ground`] grounds it in an opened run (with a warning
//! for words the model never saw); [`heatmap_scorer`] scores its relevancy heatmaps.

use clipgrasp_core::Progress;
use clipgrasp_field::Opacity;
use clipgrasp_query::{GroundParams, GroundRequest, Grounding, QueryEngine, Score, Scorer};
use serde::{Deserialize, Serialize};

use crate::error::{invalid, Result};

/// Longest text of a query field, in characters (CLIP reads 77 tokens; this is generous).
pub const MAX_TEXT: usize = 300;

/// A query as every front end takes it (the CLI's flags, the viewer's JSON body, the ROS
/// node's message, the demo's `--query`, the bench and the evaluation): the text, and
/// optionally the paper's part difference (`minus`), an object to score within (`within`,
/// LERF-TOGO), a forced level and the grounding settings. [`Query::request`] is the only
/// builder of a [`GroundRequest`] outside the query crate.
///
/// Its JSON form is `{"query": "the handle of a mug", "within": "a mug", "level": 1}` (every
/// field but `query` optional).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Query {
    #[serde(rename = "query")]
    pub text: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub minus: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub within: Option<String>,
    /// Force a feature level (default: the level of highest relevancy).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<usize>,
    /// Opacity that renders features (default: product, sigma1 * sigma2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub opacity: Option<Opacity>,
    /// `None`: the model's score ([`clipgrasp_query::QueryDefaults`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<Score>,
    /// Negatives of the LERF score (empty: LERF's canonical ones).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub negatives: Vec<String>,
    /// Relative relevancy threshold of the kept 3D points, in `[0, 1]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keep: Option<f32>,
    /// Score the support plane's points too (default: the table is left out of the 3D
    /// grounding, `clipgrasp_query::fit_support_plane`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub keep_support: bool,
}

impl Query {
    /// Just a text, every setting at its default.
    pub fn new(text: &str) -> Self {
        Self {
            text: text.to_string(),
            ..Self::default()
        }
    }

    /// A message as a user or a program sends it: JSON (`{"query": ...}`, see [`Query`]) or
    /// free text, then [`Query::read`] with the model's multi-word `nouns`.
    pub fn parse(input: &str, nouns: &[String]) -> Result<Self> {
        let t = input.trim();
        let q = if t.starts_with('{') {
            serde_json::from_str(t).map_err(|e| invalid!("query JSON is invalid: {e}"))?
        } else {
            Self::new(t)
        };
        q.read(nouns)
    }

    /// The query as it is grounded: texts trimmed (at most [`MAX_TEXT`] characters), a blank
    /// `minus` or `within` dropped, the settings checked. When neither `minus` nor `within`
    /// is given, the text is read as a user types it: "X within Y", "X minus Y" (or both,
    /// "X minus Y within Z"), or an instruction such as "grasp the red mug by the handle"
    /// (also "pick up ... by its ...", "grab", "take", "hold"), which becomes the
    /// object-conditioned part query "the handle of a mug" within "a red mug"; the object's
    /// name is the longest of `nouns` it ends with, else its last word.
    pub fn read(mut self, nouns: &[String]) -> Result<Self> {
        let text = |name: &str, s: &str| -> Result<String> {
            let t = s.trim();
            let n = t.chars().count();
            if n > MAX_TEXT {
                return Err(invalid!("{name}: {n} characters, at most {MAX_TEXT}"));
            }
            Ok(t.to_string())
        };
        let optional = |name: &str, s: &Option<String>| -> Result<Option<String>> {
            Ok(match s {
                Some(s) => Some(text(name, s)?).filter(|t| !t.is_empty()),
                None => None,
            })
        };
        self.text = text("query", &self.text)?;
        self.minus = optional("minus", &self.minus)?;
        self.within = optional("within", &self.within)?;
        if self.minus.is_none() && self.within.is_none() {
            self.read_text_forms(nouns);
        }
        if self.text.is_empty()
            || self.minus.as_deref() == Some("")
            || self.within.as_deref() == Some("")
        {
            return Err(invalid!("empty query text"));
        }
        if let Some(k) = self.keep {
            if !(0.0..=1.0).contains(&k) {
                return Err(invalid!("keep {k}: expected a value in [0, 1]"));
            }
        }
        Ok(self)
    }

    /// "X within Y", "X minus Y", or an instruction (see [`Query::read`]).
    fn read_text_forms(&mut self, nouns: &[String]) {
        let split = |s: &str, word: &str| match s.split_once(word) {
            Some((a, b)) => (a.trim().to_string(), Some(b.trim().to_string())),
            None => (s.to_string(), None),
        };
        let (text, within) = split(&self.text, " within ");
        let (text, minus) = split(&text, " minus ");
        if within.is_some() || minus.is_some() {
            (self.text, self.minus, self.within) = (text, minus, within);
        } else if let Some((part, object)) = part_instruction(&self.text, nouns) {
            (self.text, self.within) = (part, Some(object));
        }
    }

    /// The grounding request, with the default grounding settings.
    pub fn request(&self) -> GroundRequest {
        self.request_with(GroundParams::default())
    }

    /// The grounding request on `params` (the query's `keep` and `keep_support` on top).
    pub fn request_with(&self, mut params: GroundParams) -> GroundRequest {
        if let Some(k) = self.keep {
            params.keep = k;
        }
        params.keep_support |= self.keep_support;
        GroundRequest {
            text: self.text.clone(),
            minus: self.minus.clone(),
            negatives: self.negatives.clone(),
            score: self.score,
            opacity: self.opacity.unwrap_or(Opacity::Product),
            params,
            level: self.level,
            within: self.within.clone(),
        }
    }

    /// The opacity mode it is grounded under.
    pub fn opacity(&self) -> Opacity {
        self.opacity.unwrap_or(Opacity::Product)
    }

    /// The texts to embed (for the unknown-word warning).
    pub fn texts(&self) -> impl Iterator<Item = &str> {
        std::iter::once(self.text.as_str())
            .chain(self.minus.as_deref())
            .chain(self.within.as_deref())
    }

    /// One line for logs: the text, and its minus or within text.
    pub fn describe(&self) -> String {
        format!(
            "{:?}{}",
            self.text,
            self.minus
                .as_ref()
                .map(|m| format!(" minus {m:?}"))
                .or(self.within.as_ref().map(|w| format!(" within {w:?}")))
                .unwrap_or_default()
        )
    }
}

/// "a" or "an" before `words`.
fn with_article(words: &str) -> String {
    let vowel = words
        .chars()
        .next()
        .is_some_and(|c| "aeiouAEIOU".contains(c));
    format!("{} {words}", if vowel { "an" } else { "a" })
}

/// "grasp the red mug by the handle" as `("the handle of a mug", "a red mug")`.
fn part_instruction(text: &str, nouns: &[String]) -> Option<(String, String)> {
    let lower = text.trim().trim_end_matches(['.', '!']).to_lowercase();
    let mut words: Vec<&str> = lower.split_whitespace().collect();
    for verb in [
        &["pick", "up"][..],
        &["grasp"],
        &["grab"],
        &["take"],
        &["hold"],
        &["pick"],
    ] {
        if words.starts_with(verb) {
            words.drain(..verb.len());
            break;
        }
    }
    let by = words.iter().position(|w| *w == "by")?;
    let (object, rest) = (&words[..by], &words[by + 1..]);
    let object = match object.first() {
        Some(&("the" | "a" | "an")) => &object[1..],
        _ => object,
    };
    let part = match rest.first() {
        Some(&("the" | "its" | "a" | "an")) => &rest[1..],
        _ => rest,
    };
    let last = object.last()?;
    if part.is_empty() {
        return None;
    }
    // The noun: the longest of the model's nouns the object ends with ("toy airplane" in "the
    // red toy airplane"), else its last word ("teapot").
    let phrase = object.join(" ");
    let noun = nouns
        .iter()
        .map(|n| n.to_lowercase())
        .filter(|n| {
            phrase
                .strip_suffix(n.as_str())
                .is_some_and(|r| r.is_empty() || r.ends_with(' '))
        })
        .max_by_key(|n| n.len())
        .unwrap_or_else(|| last.to_string());
    Some((
        format!("the {} of {}", part.join(" "), with_article(&noun)),
        with_article(&phrase),
    ))
}

/// Grounds `q` in the opened run and logs the words the text model never saw in training.
pub fn ground(engine: &QueryEngine, q: &Query, progress: &dyn Progress) -> Result<Grounding> {
    warn_unknown_words(engine, q.texts(), progress);
    Ok(engine.ground(&q.request())?)
}

/// Logs, for each text, the words the engine's text model never saw in training.
pub fn warn_unknown_words<'a>(
    engine: &QueryEngine,
    texts: impl IntoIterator<Item = &'a str>,
    progress: &dyn Progress,
) {
    for t in texts {
        let unknown = engine.clip.unknown_words(t);
        if !unknown.is_empty() {
            progress.log(&format!(
                "warning: {t:?}: words the model never saw in training: {}",
                unknown.join(", ")
            ));
        }
    }
}

/// The scorer of a grounded query's relevancy heatmaps (its level, the score it was grounded
/// with), the score, and the score's "no preference" value where the heatmap's colours turn.
pub fn heatmap_scorer(
    engine: &QueryEngine,
    q: &Query,
    g: &Grounding,
) -> Result<(Scorer, Score, Option<f32>)> {
    let emb = engine.embed(&q.text, q.minus.as_deref(), &q.negatives)?;
    let score = engine.score_or_default(q.score);
    let scorer = engine.scorer_at(&emb, score, g.level.as_ref().map_or(0, |l| l.index))?;
    Ok((scorer, score, score.neutral(q.minus.is_some())))
}

#[cfg(test)]
mod tests {
    use super::Query;

    fn read(t: &str) -> Query {
        Query::parse(t, &["toy airplane".to_string()]).expect("a query")
    }

    #[test]
    fn part_instructions_become_object_conditioned_queries() {
        let q = read("grasp the red mug by the handle");
        assert_eq!(q.text, "the handle of a mug");
        assert_eq!(q.within.as_deref(), Some("a red mug"));
        let q = read("Pick up the yellow banana by its stem.");
        assert_eq!(q.text, "the stem of a banana");
        assert_eq!(q.within.as_deref(), Some("a yellow banana"));
        let q = read("the orange bottle by the cap");
        assert_eq!(q.text, "the cap of a bottle");
        assert_eq!(q.within.as_deref(), Some("an orange bottle"));
        // A noun of two words the model names is kept whole; another noun is the last word.
        let q = read("grasp the purple toy airplane by the tail");
        assert_eq!(q.text, "the tail of a toy airplane");
        assert_eq!(q.within.as_deref(), Some("a purple toy airplane"));
        let q = Query::parse("grasp the purple toy airplane by the tail", &[]).expect("q");
        assert_eq!(q.text, "the tail of an airplane");
        let q = read("hold the blue china teapot by its spout");
        assert_eq!(q.text, "the spout of a teapot");
        // Not instructions: kept as typed.
        for t in ["the red mug", "grasp it by", "by the handle", "a mug"] {
            assert_eq!(read(t), Query::new(t), "{t}");
        }
    }

    #[test]
    fn every_text_form_and_json_reads_into_one_query() {
        let q = read("  the handle of a mug within a red mug ");
        assert_eq!(
            (q.text.as_str(), q.within.as_deref(), q.minus.as_deref()),
            ("the handle of a mug", Some("a red mug"), None)
        );
        let q = read("the handle of a mug minus a mug");
        assert_eq!(
            (q.text.as_str(), q.minus.as_deref()),
            ("the handle of a mug", Some("a mug"))
        );
        let q = read("the handle minus a mug within a red mug");
        assert_eq!(
            (q.text.as_str(), q.minus.as_deref(), q.within.as_deref()),
            ("the handle", Some("a mug"), Some("a red mug"))
        );
        let q = read(r#"{"query": "the handle of a mug", "within": "a mug", "level": 1}"#);
        assert_eq!(q.within.as_deref(), Some("a mug"));
        assert_eq!(q.level, Some(1));
        // A blank minus is dropped; the text forms are read only without minus and within.
        let q = read(r#"{"query": "a mug", "minus": " "}"#);
        assert_eq!(q, Query::new("a mug"));
        let q = read(r#"{"query": "x within y", "minus": "z"}"#);
        assert_eq!((q.text.as_str(), q.within), ("x within y", None));
        // The request carries every setting.
        let mut q =
            read(r#"{"query": "a mug", "opacity": "feature", "keep": 0.7, "keep_support": true}"#);
        let r = q.request();
        assert_eq!(r.opacity, clipgrasp_field::Opacity::Feature);
        assert_eq!(r.params.keep, 0.7);
        assert!(r.params.keep_support);
        q.keep = None;
        assert_eq!(
            q.request().params.keep,
            clipgrasp_query::GroundParams::default().keep
        );
        // JSON round trip.
        let back: Query =
            serde_json::from_str(&serde_json::to_string(&q).expect("json")).expect("back");
        assert_eq!(back, q);
        // Refused.
        for bad in [
            "",
            "  ",
            r#"{"query": " "}"#,
            "{not json",
            r#"{"minus": "x"}"#,
            r#"{"query": "a", "colour": "red"}"#,
            r#"{"query": "a", "keep": 2}"#,
        ] {
            assert!(Query::parse(bad, &[]).is_err(), "{bad}");
        }
        let huge = "a".repeat(super::MAX_TEXT + 1);
        let e = Query::parse(&huge, &[]).expect_err("huge");
        assert!(e.to_string().contains("at most"), "{e}");
    }
}
