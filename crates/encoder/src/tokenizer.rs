//! The OpenAI CLIP byte-level BPE tokenizer (Radford et al. 2021, openai/CLIP
//! `simple_tokenizer.py`), matching transformers' `CLIPTokenizer` (v5, tokenizers backend, no
//! ftfy): NFC, lower case, CLIP's word regex, each word byte-encoded and merged by merge rank
//! with `</w>` marking the end of a word; `<|startoftext|>` + ids + `<|endoftext|>`, truncated
//! to the context length (77). (The legacy slow tokenizer without ftfy also dropped control
//! characters and split CJK ideographs into single words; we follow the current one.)
//!
//! Vocabulary: the bundled `bpe_simple_vocab_16e6.txt` (the file the `instant-clip-tokenizer`
//! crate ships, first 48 894 merges, gzipped), or `vocab.json` + `merges.txt`, or a
//! `tokenizer.json` found in the model folder.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use regex::Regex;
use unicode_normalization::UnicodeNormalization;

use crate::error::{io_err, EncoderError, Result};

static BUNDLED_BPE_GZ: &[u8] = include_bytes!("../assets/bpe_simple_vocab_16e6.txt.gz");
/// Number of merges of the OpenAI vocabulary (49408 - 256 - 256 - 2).
const OPENAI_MERGES: usize = 49152 - 256 - 2;
const SOT: &str = "<|startoftext|>";
const EOT: &str = "<|endoftext|>";

/// GPT-2 / CLIP mapping of bytes to printable unicode characters.
fn bytes_to_unicode() -> [char; 256] {
    let mut out = ['\0'; 256];
    let mut n = 0u32;
    for b in 0..=255u32 {
        let printable =
            (33..=126).contains(&b) || (161..=172).contains(&b) || (174..=255).contains(&b);
        out[b as usize] = if printable {
            char::from_u32(b).unwrap_or('\0')
        } else {
            let c = char::from_u32(256 + n).unwrap_or('\0');
            n += 1;
            c
        };
    }
    out
}

/// A CLIP BPE tokenizer.
#[derive(Debug, Clone)]
pub struct ClipTokenizer {
    encoder: HashMap<String, u32>,
    ranks: HashMap<(String, String), usize>,
    byte_encoder: [char; 256],
    word_re: Regex,
    /// Id of `<|startoftext|>`.
    pub sot: u32,
    /// Id of `<|endoftext|>`.
    pub eot: u32,
    /// Context length (ids per text, start and end included).
    pub context_length: usize,
}

impl ClipTokenizer {
    /// The OpenAI vocabulary bundled in this crate.
    pub fn bundled() -> Result<Self> {
        let mut text = String::new();
        flate2::read::GzDecoder::new(BUNDLED_BPE_GZ)
            .read_to_string(&mut text)
            .map_err(io_err("<bundled bpe vocabulary>"))?;
        let merges: Vec<(String, String)> = text
            .lines()
            .skip(1)
            .take(OPENAI_MERGES)
            .filter_map(|l| {
                let mut it = l.split_whitespace();
                Some((it.next()?.to_string(), it.next()?.to_string()))
            })
            .collect();
        let byte_encoder = bytes_to_unicode();
        // OpenAI order: the printable bytes first (33..=126, 161..=172, 174..=255), then the rest
        let printable = |b: usize| (33..=126).contains(&b) || (161..=172).contains(&b) || b >= 174;
        let order: Vec<char> = (0..256)
            .filter(|&b| printable(b))
            .chain((0..256).filter(|&b| !printable(b)))
            .map(|b| byte_encoder[b])
            .collect();
        let mut vocab: Vec<String> = order.iter().map(|c| c.to_string()).collect();
        vocab.extend(order.iter().map(|c| format!("{c}</w>")));
        vocab.extend(merges.iter().map(|(a, b)| format!("{a}{b}")));
        vocab.push(SOT.into());
        vocab.push(EOT.into());
        let encoder = vocab
            .into_iter()
            .enumerate()
            .map(|(i, s)| (s, i as u32))
            .collect();
        Self::from_parts(encoder, merges)
    }

    /// Load `tokenizer.json` (Hugging Face tokenizers, BPE model) or `vocab.json` +
    /// `merges.txt` from `dir`; the bundled vocabulary when neither exists.
    pub fn from_model_dir(dir: &Path) -> Result<Self> {
        let tj = dir.join("tokenizer.json");
        if tj.is_file() {
            return Self::from_tokenizer_json(&tj);
        }
        let vj = dir.join("vocab.json");
        let mt = dir.join("merges.txt");
        if vj.is_file() && mt.is_file() {
            let vs = std::fs::read_to_string(&vj).map_err(io_err(&vj))?;
            let encoder: HashMap<String, u32> =
                serde_json::from_str(&vs).map_err(|e| EncoderError::Json {
                    path: vj.clone(),
                    msg: e.to_string(),
                })?;
            let ms = std::fs::read_to_string(&mt).map_err(io_err(&mt))?;
            let merges = parse_merges(ms.lines().filter(|l| !l.starts_with("#version")));
            return Self::from_parts(encoder, merges);
        }
        Self::bundled()
    }

    fn from_tokenizer_json(path: &Path) -> Result<Self> {
        let s = std::fs::read_to_string(path).map_err(io_err(path))?;
        let v: serde_json::Value = serde_json::from_str(&s).map_err(|e| EncoderError::Json {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })?;
        let bad = |m: &str| EncoderError::Json {
            path: path.to_path_buf(),
            msg: m.to_string(),
        };
        let model = v.get("model").ok_or_else(|| bad("no `model`"))?;
        let vocab = model
            .get("vocab")
            .and_then(|v| v.as_object())
            .ok_or_else(|| bad("no `model.vocab` object (not a BPE tokenizer?)"))?;
        let mut encoder: HashMap<String, u32> = vocab
            .iter()
            .filter_map(|(k, v)| Some((k.clone(), v.as_u64()? as u32)))
            .collect();
        if let Some(added) = v.get("added_tokens").and_then(|a| a.as_array()) {
            for t in added {
                if let (Some(c), Some(id)) = (
                    t.get("content").and_then(|c| c.as_str()),
                    t.get("id").and_then(|i| i.as_u64()),
                ) {
                    encoder.insert(c.to_string(), id as u32);
                }
            }
        }
        let merges_v = model
            .get("merges")
            .and_then(|m| m.as_array())
            .ok_or_else(|| bad("no `model.merges` array"))?;
        let mut merges = Vec::with_capacity(merges_v.len());
        for m in merges_v {
            if let Some(s) = m.as_str() {
                merges.extend(parse_merges(std::iter::once(s)));
            } else if let Some(a) = m.as_array() {
                if let (Some(x), Some(y)) = (
                    a.first().and_then(|x| x.as_str()),
                    a.get(1).and_then(|x| x.as_str()),
                ) {
                    merges.push((x.to_string(), y.to_string()));
                }
            }
        }
        Self::from_parts(encoder, merges)
    }

    fn from_parts(encoder: HashMap<String, u32>, merges: Vec<(String, String)>) -> Result<Self> {
        let sot = *encoder
            .get(SOT)
            .ok_or_else(|| EncoderError::Config(format!("vocabulary lacks {SOT}")))?;
        let eot = *encoder
            .get(EOT)
            .ok_or_else(|| EncoderError::Config(format!("vocabulary lacks {EOT}")))?;
        let ranks = merges
            .into_iter()
            .enumerate()
            .map(|(i, p)| (p, i))
            .collect();
        let word_re = Regex::new(r"'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+")
            .map_err(|e| EncoderError::Config(e.to_string()))?;
        Ok(Self {
            encoder,
            ranks,
            byte_encoder: bytes_to_unicode(),
            word_re,
            sot,
            eot,
            context_length: 77,
        })
    }

    /// Size of the id space (largest id + 1).
    pub fn vocab_size(&self) -> usize {
        self.encoder
            .values()
            .copied()
            .max()
            .map_or(0, |m| m as usize + 1)
    }

    /// The normaliser of transformers' `CLIPTokenizer` (tokenizers backend): NFC, then
    /// per-character lower case (no final-sigma rule, as the tokenizers `Lowercase`).
    /// Whitespace needs no replacement: the word regex never matches it.
    fn normalize(text: &str) -> String {
        text.nfc().flat_map(char::to_lowercase).collect()
    }

    fn bpe(&self, word: &str, out: &mut Vec<u32>) {
        let mut parts: Vec<String> = Vec::with_capacity(word.len());
        for b in word.bytes() {
            parts.push(self.byte_encoder[b as usize].to_string());
        }
        if let Some(last) = parts.last_mut() {
            last.push_str("</w>");
        } else {
            return;
        }
        loop {
            if parts.len() < 2 {
                break;
            }
            let mut best: Option<(usize, usize)> = None; // (rank, index)
            for i in 0..parts.len() - 1 {
                let key = (parts[i].clone(), parts[i + 1].clone());
                if let Some(&r) = self.ranks.get(&key) {
                    if best.is_none_or(|(br, _)| r < br) {
                        best = Some((r, i));
                    }
                }
            }
            let Some((_, bi)) = best else { break };
            let (first, second) = (parts[bi].clone(), parts[bi + 1].clone());
            let mut merged = Vec::with_capacity(parts.len());
            let mut i = 0;
            while i < parts.len() {
                if i + 1 < parts.len() && parts[i] == first && parts[i + 1] == second {
                    merged.push(format!("{first}{second}"));
                    i += 2;
                } else {
                    merged.push(std::mem::take(&mut parts[i]));
                    i += 1;
                }
            }
            parts = merged;
        }
        for p in &parts {
            // every byte symbol is in the vocabulary, so unknown pieces cannot occur with a
            // consistent vocabulary; skip rather than panic if one does
            if let Some(&id) = self.encoder.get(p) {
                out.push(id);
            }
        }
    }

    /// Ids of `text` without start/end tokens and without truncation. The special tokens
    /// `<|startoftext|>` / `<|endoftext|>` are recognised in the raw text (case-sensitive) as
    /// transformers does; everything between them is normalised, split and merged.
    pub fn encode_raw(&self, text: &str) -> Vec<u32> {
        let mut out = Vec::new();
        let mut rest = text;
        loop {
            let next = [(SOT, self.sot), (EOT, self.eot)]
                .into_iter()
                .filter_map(|(s, id)| rest.find(s).map(|p| (p, s.len(), id)))
                .min_by_key(|x| x.0);
            let (seg, special) = match next {
                Some((p, len, id)) => {
                    let seg = &rest[..p];
                    let tail = &rest[p + len..];
                    let r = (seg, Some(id));
                    rest = tail;
                    r
                }
                None => (rest, None),
            };
            let norm = Self::normalize(seg);
            for m in self.word_re.find_iter(&norm) {
                self.bpe(m.as_str(), &mut out);
            }
            match special {
                Some(id) => out.push(id),
                None => break,
            }
        }
        out
    }

    /// `<|startoftext|>` ids `<|endoftext|>`, truncated to the context length (no padding).
    /// Empty or whitespace-only text is an error.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        if text.trim().is_empty() {
            return Err(EncoderError::Invalid(
                "empty text: nothing to encode".into(),
            ));
        }
        let mut ids = vec![self.sot];
        let raw = self.encode_raw(text);
        ids.extend(raw.into_iter().take(self.context_length - 2));
        ids.push(self.eot);
        Ok(ids)
    }
}

fn parse_merges<'a>(lines: impl Iterator<Item = &'a str>) -> Vec<(String, String)> {
    lines
        .filter_map(|l| {
            let mut it = l.split(' ');
            let a = it.next()?;
            let b = it.next()?;
            if a.is_empty() || b.is_empty() {
                return None;
            }
            Some((a.to_string(), b.to_string()))
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn known_ids() {
        // ids from the OpenAI tokenizer (also the instant-clip-tokenizer docs)
        let t = ClipTokenizer::bundled().unwrap();
        assert_eq!(t.vocab_size(), 49408);
        assert_eq!(t.encode("Hi there").unwrap(), vec![49406, 1883, 997, 49407]);
        assert_eq!(
            t.encode("How are you?").unwrap(),
            vec![49406, 829, 631, 592, 286, 49407]
        );
    }

    #[test]
    fn truncates_and_rejects_empty() {
        let t = ClipTokenizer::bundled().unwrap();
        let long = "word ".repeat(200);
        let ids = t.encode(&long).unwrap();
        assert_eq!(ids.len(), 77);
        assert_eq!(ids[76], t.eot);
        assert!(t.encode("  \n").is_err());
    }
}
