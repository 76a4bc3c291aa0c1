//! `clipgrasp clip text|image`: CLIP embeddings of texts or images, one JSON object per input
//! on stdout (`{"text", "ids", "embedding"}` / `{"image", "width", "height", "embedding"}`),
//! embeddings L2-normalised as `CLIPModel`'s `text_embeds` / `image_embeds`.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use clipgrasp_encoder::preprocess::load_rgb;
use clipgrasp_encoder::Clip;

/// `clipgrasp clip ...`
#[derive(Args, Debug)]
pub struct ClipArgs {
    #[command(subcommand)]
    pub what: ClipWhat,
}

/// What to embed.
#[derive(Subcommand, Debug)]
pub enum ClipWhat {
    /// Embed texts (one JSON line per text).
    Text {
        /// Model folder (HF layout) or hub id.
        #[arg(long)]
        model: String,
        /// Texts to embed.
        #[arg(required = true)]
        texts: Vec<String>,
    },
    /// Embed images (one JSON line per image).
    Image {
        /// Model folder (HF layout) or hub id.
        #[arg(long)]
        model: String,
        /// Image files.
        #[arg(required = true)]
        images: Vec<PathBuf>,
    },
}

fn load(model: &str) -> anyhow::Result<Clip> {
    Clip::load(model).with_context(|| format!("loading CLIP from {model}"))
}

pub fn run(args: ClipArgs) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    match args.what {
        ClipWhat::Text { model, texts } => {
            // validate every input before the (slow) model load
            if let Some(k) = texts.iter().position(|t| t.trim().is_empty()) {
                anyhow::bail!("text #{} is empty: nothing to encode", k + 1);
            }
            let clip = load(&model)?;
            for t in &texts {
                let unknown = clip.unknown_words(t);
                if !unknown.is_empty() {
                    eprintln!(
                        "warning: words never seen in training: {}",
                        unknown.join(", ")
                    );
                }
                let (ids, e) = clip.embed_text(t).with_context(|| format!("text {t:?}"))?;
                let j = serde_json::json!({"text": t, "ids": ids, "embedding": e});
                writeln!(out, "{j}")?;
            }
        }
        ClipWhat::Image { model, images } => {
            let imgs = images
                .iter()
                .map(|p| load_rgb(p))
                .collect::<Result<Vec<_>, _>>()?;
            let clip = load(&model)?;
            for (p, img) in images.iter().zip(&imgs) {
                let e = clip
                    .embed_images(std::slice::from_ref(img))
                    .with_context(|| format!("image {}", p.display()))?;
                let j = serde_json::json!({
                    "image": p.display().to_string(),
                    "width": img.width(),
                    "height": img.height(),
                    "embedding": e.first(),
                });
                writeln!(out, "{j}")?;
            }
        }
    }
    Ok(())
}
