//! Relevancy of a compressed feature to a text query.
//!
//! - `raw`: the cosine similarity of the decoded CLIP feature with the text embedding (the
//!   paper's heatmaps).
//! - `lerf`: LERF's relevancy (Kerr et al., "LERF: Language Embedded Radiance Fields", ICCV
//!   2023, Sec. 3.4): against canonical negatives ("object", "things", "stuff", "texture"),
//!   `min_i exp(tau s_q) / (exp(tau s_q) + exp(tau s_i))` with `s` the cosines and `tau` the
//!   softmax temperature (10), i.e. `min_i sigmoid(tau (s_q - s_i))`, in `[0, 1]`, 0.5 = no
//!   better than a negative.
//! - difference (part) queries, the paper's "a cup with a handle" minus "a cup": with `raw`,
//!   `cos(text) - cos(minus)` (the paper's formula); with
//!   `lerf`, the minus text joins the negatives, `min(lerf(text), sigmoid(tau (s_text -
//!   s_minus)))`: high only where the text beats both the canonical negatives and the minus
//!   text. A part lies on its object, and without a test of that a point of another object or
//!   of the table could win. In 3D, under either score, the test is object membership: the
//!   engine scores the difference only on the minus text's object, found as a `within`
//!   object is ([`crate::QueryEngine::score_cloud`]). Per pixel (heatmaps), and in 3D when the
//!   minus text grounds nothing, the difference is scored everywhere, and a LERF difference
//!   is gated pointwise by the minus text's own relevancy, `min(.., lerf(minus))` at the same
//!   level ([`Scorer::on_the_object`] drops that gate). Over 30 generated seeds the LERF
//!   difference localised 61 of 88 parts without a test, 66 with the pointwise gate (which
//!   loses the airplanes' thin wings, where "a toy airplane" hardly beats the negatives) and
//!   73 on the object; the raw difference 57 everywhere and 69 on the object
//!   (`docs/BENCHMARKS.md`; the gate at the coarsest level, or the highest over levels, gave
//!   45 and 43 of 65 on 20 of them). (The difference of two LERF scores would be largest on
//!   unrelated objects, where the minus score drops to 0 faster than the text's: measured,
//!   part localisation 50 % instead of 100 % on seed 101.)
//!
//! Every text is projected into the scene's PCA space once ([`Pca::project_query`]); scoring a
//! point costs a few `D`-dim dot products.

use clipgrasp_field::{FieldError, NormTerms, Pca, ProjectedQuery};
use serde::{Deserialize, Serialize};

use crate::error::QueryError;

/// LERF's canonical negatives.
pub const CANONICAL_NEGATIVES: [&str; 4] = ["object", "things", "stuff", "texture"];

/// Softmax temperature of the LERF score.
pub const LERF_TEMPERATURE: f32 = 10.0;

/// How a text scores a feature. Which one a query gets when it names none is the model's
/// ([`crate::QueryDefaults`]): LERF for models without a `query_defaults.json` (real CLIPs),
/// raw for the bundled model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Score {
    /// Cosine similarity (the paper). The bundled model's score (its `query_defaults.json`
    /// names it): with it, it grounds objects and parts in 3D better than with LERF's score
    /// (over 35 generated seeds class 124 against 113 of 130, parts within their object 94
    /// against 85 of 104; `docs/BENCHMARKS.md`).
    Raw,
    /// LERF's pairwise softmax against negatives, minimum over them (the score of models that
    /// name none).
    Lerf,
}

impl Score {
    /// The score of "no preference", where a heatmap's colours turn (`None`: the map's own
    /// range): 0.5 for LERF, 0 for a raw difference; a raw cosine has none.
    pub fn neutral(self, difference: bool) -> Option<f32> {
        match (self, difference) {
            (Score::Lerf, _) => Some(0.5),
            (Score::Raw, true) => Some(0.0),
            (Score::Raw, false) => None,
        }
    }
}

impl std::str::FromStr for Score {
    type Err = QueryError;
    fn from_str(s: &str) -> Result<Self, QueryError> {
        match s {
            "raw" => Ok(Score::Raw),
            "lerf" => Ok(Score::Lerf),
            _ => Err(QueryError::UnknownScore { text: s.into() }),
        }
    }
}

impl std::fmt::Display for Score {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Score::Raw => "raw",
            Score::Lerf => "lerf",
        })
    }
}

/// Text embeddings of one query (all normalised, CLIP dimension).
#[derive(Clone, Debug, PartialEq)]
pub struct QueryEmbeddings {
    pub text: Vec<f32>,
    pub minus: Option<Vec<f32>>,
    pub negatives: Vec<Vec<f32>>,
}

/// A query ready to score compressed features.
#[derive(Clone, Debug)]
pub struct Scorer {
    score: Score,
    text: ProjectedQuery,
    minus: Option<ProjectedQuery>,
    negatives: Vec<ProjectedQuery>,
    terms: NormTerms,
    /// The channels of the scored level in a feature (the whole feature for one level).
    channels: std::ops::Range<usize>,
    /// Whether a LERF difference takes the minus text's own relevancy as a pointwise gate
    /// (see the module header; off where the points scored are already the minus text's
    /// object, [`Scorer::on_the_object`]).
    gate: bool,
}

/// LERF's pairwise preference of cosine `s_query` over cosine `s_other`,
/// `sigmoid(tau (s_query - s_other))`.
#[inline]
fn preference(s_query: f32, s_other: f32) -> f32 {
    1.0 / (1.0 + (-LERF_TEMPERATURE * (s_query - s_other)).exp())
}

/// LERF relevancy from the query cosine and the negatives' cosines.
pub fn lerf_relevancy(s_query: f32, s_negatives: impl IntoIterator<Item = f32>) -> f32 {
    s_negatives
        .into_iter()
        .map(|s| preference(s_query, s))
        .fold(1.0f32, f32::min)
}

impl Scorer {
    /// A scorer of features compressed by `pca` alone (one level).
    pub fn new(pca: &Pca, q: &QueryEmbeddings, score: Score) -> Result<Self, FieldError> {
        Self::at_level(pca, q, score, 0..pca.components)
    }

    /// A scorer of the level whose PCA is `pca` and whose coordinates are `channels` of a
    /// multi-level feature.
    pub fn at_level(
        pca: &Pca,
        q: &QueryEmbeddings,
        score: Score,
        channels: std::ops::Range<usize>,
    ) -> Result<Self, FieldError> {
        if channels.len() != pca.components {
            return Err(FieldError::PcaDim {
                got: channels.len(),
                want: pca.components,
            });
        }
        Ok(Self {
            score,
            text: pca.project_query(&q.text)?,
            minus: q
                .minus
                .as_deref()
                .map(|m| pca.project_query(m))
                .transpose()?,
            negatives: q
                .negatives
                .iter()
                .map(|n| pca.project_query(n))
                .collect::<Result<_, _>>()?,
            terms: pca.norm_terms(),
            channels,
            gate: true,
        })
    }

    /// This scorer for points already known to lie on the minus text's object (the 3D
    /// grounding of a difference scores inside the minus text's grown cluster): a LERF
    /// difference drops its pointwise gate, `min(lerf(text), sigmoid(tau (s_text - s_minus)))`.
    /// Raw scores and plain queries are unchanged.
    pub fn on_the_object(mut self) -> Self {
        self.gate = false;
        self
    }

    /// Relevancy of the compressed feature `c`.
    #[inline]
    pub fn score(&self, c: &[f32]) -> f32 {
        let c = &c[self.channels.clone()];
        let s = self.text.cosine(c, &self.terms);
        let minus = self.minus.as_ref().map(|m| m.cosine(c, &self.terms));
        match self.score {
            Score::Raw => s - minus.unwrap_or(0.0),
            Score::Lerf => {
                // One pass over the negatives: the text against each, and for a difference
                // the minus text against each too (a part lies on its object: the minus text
                // must beat the negatives as well).
                let gated = minus.filter(|_| self.gate);
                let (mut text_r, mut minus_r) = (1.0f32, 1.0f32);
                for n in &self.negatives {
                    let s_n = n.cosine(c, &self.terms);
                    text_r = text_r.min(preference(s, s_n));
                    if let Some(m) = gated {
                        minus_r = minus_r.min(preference(m, s_n));
                    }
                }
                match minus {
                    Some(m) => text_r.min(preference(s, m)).min(minus_r),
                    None => text_r,
                }
            }
        }
    }

    /// Scores of `n` features laid out `n x D`.
    pub fn score_all(&self, features: &[f32], dim: usize) -> Vec<f32> {
        use rayon::prelude::*;
        features
            .par_chunks(dim.max(1))
            .map(|c| self.score(c))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A PCA that keeps all of R^3 with zero mean and identity basis, scale 1: compressed
    /// coordinates are the vectors themselves, so every score can be computed by hand.
    fn identity_pca() -> Pca {
        Pca {
            dim: 3,
            components: 3,
            mean: vec![0.0; 3],
            basis: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            scale: 1.0,
            variance: vec![1.0; 3],
            explained: 1.0,
        }
    }

    #[test]
    fn raw_lerf_and_difference_against_hand_computed_values() {
        let pca = identity_pca();
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let q = QueryEmbeddings {
            text: vec![1.0, 0.0, 0.0],
            minus: None,
            negatives: vec![vec![0.0, 1.0, 0.0], vec![0.0, 0.0, 1.0]],
        };
        let c = [1.0, 1.0, 0.0]; // cos with text = 1/sqrt2, with neg1 = 1/sqrt2, neg2 = 0
        let raw = Scorer::new(&pca, &q, Score::Raw).expect("scorer");
        assert!((raw.score(&c) - s).abs() < 1e-6);
        let lerf = Scorer::new(&pca, &q, Score::Lerf).expect("scorer");
        // min(sigmoid(10 (s - s)), sigmoid(10 (s - 0))) = min(0.5, 0.99915) = 0.5
        assert!((lerf.score(&c) - 0.5).abs() < 1e-6);
        let c2 = [2.0, 0.0, 2.0]; // cos text = 1/sqrt2, neg1 = 0, neg2 = 1/sqrt2
        assert!((lerf.score(&c2) - 0.5).abs() < 1e-6);
        let c3 = [1.0, 0.0, 0.0]; // cos text 1, negs 0: sigmoid(10) for both
        let want = 1.0 / (1.0 + (-10.0f32).exp());
        assert!((lerf.score(&c3) - want).abs() < 1e-6);
        // Difference: cos(c, x) - cos(c, y) for c = (1, 1, 0) is 0; for (3, 4, 0) it is -0.2.
        let d = QueryEmbeddings {
            minus: Some(vec![0.0, 1.0, 0.0]),
            ..q.clone()
        };
        let diff = Scorer::new(&pca, &d, Score::Raw).expect("scorer");
        assert!(diff.score(&c).abs() < 1e-6);
        assert!((diff.score(&[3.0, 4.0, 0.0]) + 0.2).abs() < 1e-6);
        assert_eq!(diff.score_all(&[3.0, 4.0, 0.0, 1.0, 1.0, 0.0], 3).len(), 2);
        // LERF difference: the minus text is one more negative, and the minus text's own
        // relevancy against the negatives gates it. Negatives y (given), z and y again as the
        // minus text; for (3, 0, 4): s_text 0.6, s_y 0, s_z 0.8, s_minus 0: text against
        // negatives and minus min(sigmoid(6), sigmoid(-2), sigmoid(6)) = sigmoid(-2); minus
        // against the negatives min(sigmoid(0), sigmoid(-8)) = sigmoid(-8), the result.
        let sigmoid = |x: f32| 1.0 / (1.0 + (-x).exp());
        let ld = Scorer::new(&pca, &d, Score::Lerf).expect("scorer");
        assert!((ld.score(&[3.0, 0.0, 4.0]) - sigmoid(-8.0)).abs() < 1e-6);
        // For (4, 3, 0): s_text 0.8, s_y = s_minus 0.6, s_z 0: the text gives sigmoid(2), the
        // minus text equals a negative, sigmoid(0) = 0.5.
        assert!((ld.score(&[4.0, 3.0, 0.0]) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn the_lerf_difference_is_gated_by_the_minus_texts_relevancy() {
        // Text x, minus y, one negative z.
        let pca = identity_pca();
        let q = QueryEmbeddings {
            text: vec![1.0, 0.0, 0.0],
            minus: Some(vec![0.0, 1.0, 0.0]),
            negatives: vec![vec![0.0, 0.0, 1.0]],
        };
        let sc = Scorer::new(&pca, &q, Score::Lerf).expect("scorer");
        let sigmoid = |x: f32| 1.0 / (1.0 + (-x).exp());
        // (3, 4, 0): s_text 0.6, s_minus 0.8, s_z 0. The minus text wins over the text:
        // min(sigmoid(6), sigmoid(-2)) = sigmoid(-2); the gate sigmoid(8) does not bind.
        assert!((sc.score(&[3.0, 4.0, 0.0]) - sigmoid(-2.0)).abs() < 1e-6);
        // (4, 0, 3): s_text 0.8, s_minus 0, s_z 0.6. The text beats both, min(sigmoid(2),
        // sigmoid(8)) = sigmoid(2), but the point is not the minus text's object at all:
        // the gate sigmoid(10 (0 - 0.6)) = sigmoid(-6) binds.
        assert!((sc.score(&[4.0, 0.0, 3.0]) - sigmoid(-6.0)).abs() < 1e-6);
        // (3, 2, 0): s_text 3/sqrt13, s_minus 2/sqrt13, s_z 0. The text beats the minus text
        // by 1/sqrt13 and the negative by 3/sqrt13, the minus text beats the negative by
        // 2/sqrt13: the smallest, sigmoid(10/sqrt13), is the score.
        let want = sigmoid(10.0 / 13.0f32.sqrt());
        assert!((sc.score(&[3.0, 2.0, 0.0]) - want).abs() < 1e-6);
        // Without a minus text there is no gate: (4, 0, 3) scores sigmoid(2).
        let plain = Scorer::new(
            &pca,
            &QueryEmbeddings {
                minus: None,
                ..q.clone()
            },
            Score::Lerf,
        )
        .expect("scorer");
        assert!((plain.score(&[4.0, 0.0, 3.0]) - sigmoid(2.0)).abs() < 1e-6);
        // The raw difference is the paper's and has no gate: 0.8 - 0 at (4, 0, 3) / 5.
        let raw = Scorer::new(&pca, &q, Score::Raw).expect("scorer");
        assert!((raw.score(&[4.0, 0.0, 3.0]) - 0.8).abs() < 1e-6);
        // On the object (the gate off), (4, 0, 3) scores min(sigmoid(2), sigmoid(8)) =
        // sigmoid(2) and (3, 2, 0) min(sigmoid(30/sqrt13), sigmoid(10/sqrt13)), the same as
        // with the gate, which did not bind there; (3, 4, 0) is still sigmoid(-2).
        let on = sc.clone().on_the_object();
        assert!((on.score(&[4.0, 0.0, 3.0]) - sigmoid(2.0)).abs() < 1e-6);
        assert!((on.score(&[3.0, 2.0, 0.0]) - want).abs() < 1e-6);
        assert!((on.score(&[3.0, 4.0, 0.0]) - sigmoid(-2.0)).abs() < 1e-6);
        let raw_on = raw.clone().on_the_object();
        assert!((raw_on.score(&[4.0, 0.0, 3.0]) - 0.8).abs() < 1e-6);
    }

    #[test]
    fn heatmaps_turn_at_no_preference() {
        assert_eq!(Score::Lerf.neutral(false), Some(0.5));
        assert_eq!(Score::Lerf.neutral(true), Some(0.5));
        // A raw difference of 0: the text and the minus text fit alike.
        assert_eq!(Score::Raw.neutral(true), Some(0.0));
        assert_eq!(Score::Raw.neutral(false), None);
    }

    #[test]
    fn wrong_dimension_is_an_error() {
        let q = QueryEmbeddings {
            text: vec![1.0, 0.0],
            minus: None,
            negatives: vec![],
        };
        assert!(Scorer::new(&identity_pca(), &q, Score::Raw).is_err());
    }
}
