//! `clipgrasp encode`: per-pixel CLIP feature maps of a dataset, cached
//! (`clipgrasp_pipeline::encode`); `clipgrasp heatmap2d`: the paper's window-size comparison.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};
use clipgrasp_encoder::{
    DenseParams, FelzenszwalbParams, RegionParams, SamParams, SamVariant, WindowParams,
};
use clipgrasp_pipeline::encode::{encode, heatmap2d, EncodeMode, EncodeOptions, Proposer};

use crate::progress::Bars;

/// Encoder mode.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum ModeArg {
    /// Sliding window (the paper): one CLIP forward per grid cell.
    Window,
    /// MaskCLIP dense features: one forward per image.
    Dense,
    /// Ground truth of a generated scene (`--scene`): each cell gets the normalised mean of
    /// the text embeddings of its ground-truth description's phrasings.
    Oracle,
    /// Region proposals at several levels (`--proposer`): each region cropped (outside
    /// pixels blanked), encoded once and painted on its pixels; one feature level each.
    Regions,
}

/// Region proposer of `--mode regions`.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum ProposerArg {
    /// Felzenszwalb-Huttenlocher graph segmentation at several scales (`--fh-scales`);
    /// needs no weights.
    Graph,
    /// Segment Anything (`--sam-weights`, `--sam-variant`), its three multimask outputs as
    /// levels (subpart, part, whole).
    Sam,
}

/// SAM image encoder of `--proposer sam`.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum SamVariantArg {
    /// SAM ViT-B.
    VitB,
    /// MobileSAM's TinyViT (faster).
    Tiny,
}

impl From<ModeArg> for EncodeMode {
    fn from(m: ModeArg) -> Self {
        match m {
            ModeArg::Window => EncodeMode::Window,
            ModeArg::Dense => EncodeMode::Dense,
            ModeArg::Oracle => EncodeMode::Oracle,
            ModeArg::Regions => EncodeMode::Regions,
        }
    }
}

/// `clipgrasp encode`
#[derive(Args, Debug)]
pub struct EncodeArgs {
    /// Dataset `transforms.json` (Blender or nerfstudio layout); window and dense modes.
    #[arg(long, required_unless_present = "scene")]
    pub data: Option<PathBuf>,
    /// Generated scene folder (with `scene.json`); oracle mode, every view is encoded.
    #[arg(long, conflicts_with = "data")]
    pub scene: Option<PathBuf>,
    /// Model folder (HF layout) or hub id.
    #[arg(long)]
    pub model: String,
    /// window (paper), dense (MaskCLIP), regions (region proposals as levels) or oracle
    /// (ground truth of a generated scene).
    #[arg(long, value_enum, default_value = "window")]
    pub mode: ModeArg,
    /// Regions mode: the region proposer.
    #[arg(long, value_enum, default_value = "graph")]
    pub proposer: ProposerArg,
    /// Regions mode, graph proposer: the scale k of each level (finest first, for a 256 px
    /// image), comma separated.
    #[arg(long, value_delimiter = ',', default_value = "100,400,1600")]
    pub fh_scales: Vec<f32>,
    /// Regions mode, SAM proposer: the weights (safetensors, PyTorch checkpoint names).
    #[arg(long, required_if_eq("proposer", "sam"))]
    pub sam_weights: Option<PathBuf>,
    /// Regions mode, SAM proposer: which image encoder the weights are for.
    #[arg(long, value_enum, default_value = "vit-b")]
    pub sam_variant: SamVariantArg,
    /// Regions mode, SAM proposer: point prompts per image side.
    #[arg(long, default_value_t = 16)]
    pub sam_points: usize,
    /// Window side in pixels.
    #[arg(long, default_value_t = 40)]
    pub window: usize,
    /// Grid stride in pixels (default: 8 in window mode, 4 in regions mode).
    #[arg(long)]
    pub stride: Option<usize>,
    /// Multi-scale window sides, comma separated (overrides --window): one feature level per
    /// side, for queries to choose from.
    #[arg(long, value_delimiter = ',')]
    pub scales: Vec<usize>,
    /// Average the --scales into one level (LERF-style multi-scale average) instead.
    #[arg(long)]
    pub average_scales: bool,
    /// Crops per forward pass.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Network input side per crop (default: the model's image_size).
    #[arg(long)]
    pub input_size: Option<usize>,
    /// Dense mode: shortest side of the network input.
    #[arg(long, default_value_t = 448)]
    pub dense_size: usize,
    /// Output folder (feature files + index.json).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run_encode(a: EncodeArgs) -> anyhow::Result<()> {
    let regions = RegionParams {
        stride: a.stride.unwrap_or(RegionParams::default().stride),
        batch: a.batch,
        input_size: a.input_size,
        ..RegionParams::default()
    };
    let proposer = match a.proposer {
        ProposerArg::Graph => Proposer::Felzenszwalb(FelzenszwalbParams {
            scales: a.fh_scales.clone(),
            ..FelzenszwalbParams::default()
        }),
        ProposerArg::Sam => Proposer::Sam(SamParams {
            weights: a.sam_weights.clone().unwrap_or_default(),
            variant: match a.sam_variant {
                SamVariantArg::VitB => SamVariant::VitB,
                SamVariantArg::Tiny => SamVariant::Tiny,
            },
            points_per_side: a.sam_points,
            ..SamParams::default()
        }),
    };
    let o = EncodeOptions {
        data: a.data,
        scene: a.scene,
        model: a.model.clone(),
        mode: a.mode.into(),
        window: WindowParams {
            window: a.window,
            stride: a.stride.unwrap_or(8),
            scales: a.scales,
            average_scales: a.average_scales,
            batch: a.batch,
            input_size: a.input_size,
        },
        dense: DenseParams { size: a.dense_size },
        regions,
        proposer,
        out: a.out,
    };
    let done = encode(&o, &Bars::new()).with_context(|| format!("encoding with {}", a.model))?;
    println!("{}", done.index.display());
    Ok(())
}

/// `clipgrasp heatmap2d`
#[derive(Args, Debug)]
pub struct Heatmap2dArgs {
    /// Model folder (HF layout) or hub id.
    #[arg(long)]
    pub model: String,
    /// Image to encode.
    #[arg(long)]
    pub image: PathBuf,
    /// Window sides to compare, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "20,30,40,50")]
    pub windows: Vec<usize>,
    /// Grid stride in pixels.
    #[arg(long, default_value_t = 8)]
    pub stride: usize,
    /// The text query.
    pub text: String,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run_heatmap2d(a: Heatmap2dArgs) -> anyhow::Result<()> {
    heatmap2d(&a.model, &a.image, &a.windows, a.stride, &a.text, &a.out)?;
    println!("{}", a.out.display());
    Ok(())
}
