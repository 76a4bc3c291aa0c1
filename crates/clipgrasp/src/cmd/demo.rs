//! `clipgrasp demo`: the whole mission offline, text to grasp, on a generated scene: generate
//! the scene, encode it with the bundled compact CLIP (or `--model`), train the radiance field
//! and the feature field, answer a few queries (an object, an attribute, a part), ground them
//! in 3D, plan a Franka Panda grasp for the object, measure everything against the scene's
//! ground truth and write `report.html`. Every stage prints where it is; a stage whose output
//! already exists in `--out` is reused, so an interrupted demo continues where it stopped.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use clipgrasp_core::Camera;
use clipgrasp_field::feature::Opacity;
use clipgrasp_field::run::write_json_atomic;
use clipgrasp_query::eval::{evaluate, markdown, EvalParams, EvalReport};
use clipgrasp_query::heatmap::{draw_box, draw_line, overlay};
use clipgrasp_query::ply::write_ply;
use clipgrasp_query::{GroundRequest, Grounding, QueryEngine, Score};
use clipgrasp_synth::gt::SceneGt;
use clipgrasp_synth::io::{read_scene, view_camera};
use serde::Serialize;
use serde_json::json;

use super::encode::{EncodeArgs, Mode};
use super::train::RgbArgs;
use super::train_feature::FeatureArgs;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder (reused stage by stage when it exists).
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// CLIP model folder or hub id (default: the bundled compact model).
    #[arg(long)]
    pub model: Option<String>,
    /// Extra queries; "X minus Y" is a part (difference) query.
    #[arg(long = "query")]
    pub queries: Vec<String>,
    /// Scene seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Training time of the radiance field in seconds.
    #[arg(long, default_value_t = 120.0)]
    pub rgb_seconds: f64,
    /// Training steps of the feature field.
    #[arg(long, default_value_t = 500)]
    pub feature_steps: u64,
    /// Encoder: window (the paper's sliding window) or dense (MaskCLIP, faster).
    #[arg(long, value_enum, default_value = "window")]
    pub mode: Mode,
}

/// The compact CLIP that ships with clipgrasp, written out of the binary on first use.
pub fn bundled_model_dir(out: &Path) -> Result<PathBuf> {
    let dir = out.join("model");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    for (name, bytes) in super::bundled::FILES {
        let p = dir.join(name);
        if std::fs::read(&p).map(|b| b != *bytes).unwrap_or(true) {
            let tmp = dir.join(format!("{name}.tmp"));
            std::fs::write(&tmp, bytes)
                .and_then(|_| std::fs::rename(&tmp, &p))
                .with_context(|| format!("writing {}", p.display()))?;
        }
    }
    Ok(dir)
}

/// One demo query.
#[derive(Clone, Debug, Serialize)]
struct DemoQuery {
    kind: &'static str,
    text: String,
    minus: Option<String>,
    /// Instance ids the query should find (from the scene's ground truth).
    targets: Vec<u16>,
    part: Option<String>,
}

fn split_minus(q: &str) -> (String, Option<String>) {
    match q.split_once(" minus ") {
        Some((a, b)) => (a.trim().to_string(), Some(b.trim().to_string())),
        None => (q.trim().to_string(), None),
    }
}

fn default_queries(gt: &SceneGt) -> Vec<DemoQuery> {
    let article = clipgrasp_synth::describe::with_article;
    let mut v = Vec::new();
    if let Some(o) = gt.objects.first() {
        v.push(DemoQuery {
            kind: "object",
            text: article(&format!("{} {}", o.colour, o.noun)),
            minus: None,
            targets: gt
                .objects
                .iter()
                .filter(|x| x.class == o.class && x.colour == o.colour)
                .map(|x| x.id)
                .collect(),
            part: None,
        });
    }
    if let Some(o) = gt.objects.get(1).or(gt.objects.first()) {
        v.push(DemoQuery {
            kind: "attribute",
            text: article(&format!("{} object", o.colour)),
            minus: None,
            targets: gt
                .objects
                .iter()
                .filter(|x| x.colour == o.colour)
                .map(|x| x.id)
                .collect(),
            part: None,
        });
    }
    if let Some((o, p)) = gt
        .objects
        .iter()
        .find_map(|o| o.parts.iter().find(|p| !p.main).map(|p| (o, p)))
    {
        v.push(DemoQuery {
            kind: "part",
            text: format!("the {} of {}", p.name, article(&o.noun)),
            minus: Some(article(&o.noun)),
            targets: gt
                .objects
                .iter()
                .filter(|x| x.class == o.class)
                .map(|x| x.id)
                .collect(),
            part: Some(p.name.clone()),
        });
    }
    v
}

fn slug(s: &str) -> String {
    let mut out: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect();
    out.truncate(48);
    out
}

fn stage(n: usize, total: usize, what: &str) -> Instant {
    eprintln!("[{n}/{total}] {what}");
    Instant::now()
}

fn save_png(img: &image::RgbImage, path: &Path) -> Result<()> {
    super::render::save_atomic(path, |p| img.save(p))
}

/// Does a target (object or its part) contain `p` (1 cm margin)?
fn in_target(gt: &SceneGt, q: &DemoQuery, p: [f32; 3]) -> bool {
    let p = clipgrasp_core::glam::Vec3::from_array(p);
    q.targets.iter().any(|&id| {
        gt.object(id).is_some_and(|o| match &q.part {
            None => o.obb.contains(p, 0.01),
            Some(name) => o
                .parts
                .iter()
                .any(|x| &x.name == name && x.obb.contains(p, 0.01)),
        })
    })
}

pub fn run(a: DemoArgs) -> Result<()> {
    let t_all = Instant::now();
    if a.rgb_seconds <= 0.0 || a.feature_steps == 0 {
        bail!("--rgb-seconds and --feature-steps must be positive");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let total = 8;
    let mut timings: Vec<(String, f64)> = Vec::new();
    let done = |name: &str, t: Instant, timings: &mut Vec<(String, f64)>| {
        let s = t.elapsed().as_secs_f64();
        eprintln!("      {name}: {s:.1}s");
        timings.push((name.to_string(), s));
    };

    // 1. Scene.
    let scene = a.out.join("scene");
    let t = stage(
        1,
        total,
        &format!("generating scene seed {} -> {}", a.seed, scene.display()),
    );
    let fresh_scene = match read_scene(&scene) {
        Ok(gt) if gt.seed == a.seed => false,
        Ok(_) => bail!(
            "{}: holds a scene of another seed; choose another --out",
            scene.display()
        ),
        Err(_) => true,
    };
    if fresh_scene {
        super::synth::run(super::synth::SynthArgs {
            seed: a.seed,
            out: scene.clone(),
            objects: 5,
            views: 60,
            size: 256,
            classes: None,
            spp: 4,
            force: false,
        })?;
    }
    let gt = read_scene(&scene)?;
    done("scene", t, &mut timings);

    // 2. Encoder.
    let model = match &a.model {
        Some(m) => m.clone(),
        None => bundled_model_dir(&a.out)?.display().to_string(),
    };
    let features = a.out.join("features");
    let t = stage(
        2,
        total,
        &format!("encoding 60 views with {model} ({:?} mode)", a.mode),
    );
    super::encode::run_encode(EncodeArgs {
        data: Some(scene.join("transforms.json")),
        scene: None,
        model: model.clone(),
        mode: a.mode,
        window: 40,
        stride: 8,
        scales: vec![],
        batch: 64,
        input_size: None,
        dense_size: 448,
        out: features.clone(),
    })?;
    done("encode", t, &mut timings);

    // 3. Radiance field.
    let run_dir = a.out.join("run");
    let t = stage(
        3,
        total,
        &format!("training the radiance field for {:.0}s", a.rgb_seconds),
    );
    let rgb_done = clipgrasp_field::run::open_rgb(&run_dir)
        .map(|r| {
            r.config.rgb.max_seconds == Some(a.rgb_seconds)
                && r.state.train_seconds >= a.rgb_seconds
        })
        .unwrap_or(false);
    if !rgb_done {
        let resume = run_dir.join("rgb.safetensors").exists();
        super::train::train_rgb(RgbArgs {
            data: Some(scene.join("transforms_train.json")),
            out: run_dir.clone(),
            downscale: None,
            max_seconds: Some(a.rgb_seconds),
            max_steps: None,
            seed: Some(a.seed),
            config: None,
            resume,
        })?;
    }
    done("radiance field", t, &mut timings);

    // 4. Feature field.
    let t = stage(
        4,
        total,
        &format!("training the feature field ({} steps)", a.feature_steps),
    );
    let feat_done = clipgrasp_field::feature_run::open_feature(&run_dir).is_ok();
    if !feat_done {
        let resume = run_dir.join("feature_config.json").exists();
        super::train_feature::train_feature(FeatureArgs {
            data: None,
            features: features.clone(),
            rgb: None,
            out: run_dir.clone(),
            max_seconds: None,
            max_steps: Some(a.feature_steps),
            components: None,
            train_opacity: None,
            seed: Some(a.seed),
            config: None,
            resume,
        })?;
    }
    done("feature field", t, &mut timings);

    // 5. Queries.
    let t = stage(5, total, "answering the queries");
    let engine = QueryEngine::open(&run_dir, Some(&model))?;
    let mut queries = default_queries(&gt);
    for q in &a.queries {
        let (text, minus) = split_minus(q);
        if text.is_empty() {
            bail!("--query {q:?}: empty text");
        }
        queries.push(DemoQuery {
            kind: "user",
            text,
            minus,
            targets: vec![],
            part: None,
        });
    }
    let test_views: Vec<usize> = (0..gt.views.len())
        .filter(|&k| gt.views[k].split == "test")
        .take(2)
        .collect();
    let cams: Vec<Camera> = test_views
        .iter()
        .map(|&k| view_camera(&gt, k))
        .collect::<Result<_, _>>()?;
    let renders: Vec<_> = cams.iter().map(|c| engine.render_rgb(c)).collect();
    let qdir = a.out.join("queries");
    std::fs::create_dir_all(&qdir).with_context(|| format!("creating {}", qdir.display()))?;
    let mut answered = Vec::new();
    for q in &queries {
        let unknown = clipgrasp_encoder::unknown_words(&engine.clip, &q.text);
        if !unknown.is_empty() {
            eprintln!(
                "warning: {:?}: words the model never saw in training: {}",
                q.text,
                unknown.join(", ")
            );
        }
        let mut req = GroundRequest::new(&q.text);
        req.minus = q.minus.clone();
        let g = engine.ground(&req)?;
        let dir = qdir.join(slug(&q.text));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        write_json_atomic(&dir.join("grounding.json"), &g)?;
        write_ply(&dir.join("points.ply"), &g.points)
            .with_context(|| format!("writing {}", dir.display()))?;
        let emb = engine.embed(&q.text, q.minus.as_deref(), &[])?;
        let scorer = engine.scorer(&emb, Score::Lerf)?;
        let mut images = Vec::new();
        for (k, (cam, rgb)) in cams.iter().zip(&renders).enumerate() {
            let scores = engine.heatmap(cam, &scorer, Opacity::Product);
            let mut img = overlay(&rgb.rgb, &scores, cam.width, cam.height, Some(0.5));
            if let Some(c) = g.clusters.first() {
                draw_box(
                    &mut img,
                    cam,
                    c.obb.center,
                    c.obb.axes,
                    c.obb.half_extents,
                    [0, 255, 0],
                );
            }
            let name = format!("heatmap_{k}.png");
            save_png(&img, &dir.join(&name))?;
            images.push(format!("queries/{}/{name}", slug(&q.text)));
        }
        let hit = g.best.as_ref().map(|b| in_target(&gt, q, b.point));
        eprintln!(
            "      {:?}{}: best point {:?}{}",
            q.text,
            q.minus
                .as_ref()
                .map_or(String::new(), |m| format!(" minus {m:?}")),
            g.best.as_ref().map(|b| b.point),
            match hit {
                Some(true) if !q.targets.is_empty() => " (on the target)",
                Some(false) if !q.targets.is_empty() => " (MISSED the target)",
                _ => "",
            }
        );
        answered.push((q.clone(), g, images, hit));
    }
    done("queries", t, &mut timings);

    // 6. Grasp for the object query.
    let t = stage(
        6,
        total,
        "planning a Franka Panda grasp for the object query",
    );
    let grasp = match answered.first() {
        Some((q, g, _, _)) => Some(super::grasp::demo_grasp(
            &run_dir, &scene, &gt, g, &q.targets, &a.out,
        )?),
        None => None,
    };
    done("grasp", t, &mut timings);

    // 7. Metrics against the ground truth.
    let t = stage(7, total, "evaluating grounding against the ground truth");
    let report = evaluate(&engine, &scene, None, &EvalParams::default(), |l| {
        eprintln!("      {l}")
    })?;
    write_json_atomic(&a.out.join("eval_grounding.json"), &report)?;
    done("evaluation", t, &mut timings);

    // 8. Report.
    let t = stage(8, total, "writing the report");
    let html = report_html(
        &a,
        &gt,
        &model,
        &answered,
        grasp.as_ref(),
        &report,
        &timings,
        &renders,
        &cams,
    )?;
    let path = a.out.join("report.html");
    let tmp = a.out.join("report.html.tmp");
    std::fs::write(&tmp, html)
        .and_then(|_| std::fs::rename(&tmp, &path))
        .with_context(|| format!("writing {}", path.display()))?;
    done("report", t, &mut timings);
    let summary = json!({
        "seed": a.seed, "model": model, "encoder_mode": format!("{:?}", a.mode).to_lowercase(),
        "timings_s": timings.iter().map(|(n, s)| json!({"stage": n, "seconds": s})).collect::<Vec<_>>(),
        "total_s": t_all.elapsed().as_secs_f64(),
        "queries": answered.iter().map(|(q, g, _, hit)| json!({
            "text": q.text, "minus": q.minus, "kind": q.kind, "best": g.best, "on_target": hit,
            "clusters": g.clusters.len(), "ground_ms": g.timing_ms.ground})).collect::<Vec<_>>(),
        "grasp": grasp,
        "eval": report.modes.iter().map(|m| json!({"opacity": m.opacity, "loc_3d": m.loc_3d, "loc_2d": m.loc_2d, "miou": m.miou})).collect::<Vec<_>>(),
    });
    write_json_atomic(&a.out.join("demo.json"), &summary)?;
    println!("{}", markdown(&report));
    println!(
        "demo done in {:.0}s: {}",
        t_all.elapsed().as_secs_f64(),
        path.display()
    );
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn report_html(
    a: &DemoArgs,
    gt: &SceneGt,
    model: &str,
    answered: &[(DemoQuery, Grounding, Vec<String>, Option<bool>)],
    grasp: Option<&super::grasp::DemoGrasp>,
    report: &EvalReport,
    timings: &[(String, f64)],
    renders: &[clipgrasp_field::run::RenderedView],
    cams: &[Camera],
) -> Result<String> {
    let mut h = String::new();
    let esc = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    let _ = write!(
        h,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>clipgrasp demo</title>\
         <style>body{{font-family:sans-serif;margin:2em;max-width:1100px}}img{{margin:4px;border:1px solid #ccc}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:3px 8px}}.miss{{color:#b00}}.hit{{color:#070}}</style>\
         </head><body><h1>clipgrasp demo</h1><p>Scene seed {} ({} objects: {}), model <code>{}</code>, encoder {:?}; \
         radiance field {:.0} s, feature field {} steps.</p>",
        a.seed,
        gt.objects.len(),
        esc(&gt.objects.iter().map(|o| format!("{} {}", o.colour, o.noun)).collect::<Vec<_>>().join(", ")),
        esc(model),
        a.mode,
        a.rgb_seconds,
        a.feature_steps
    );
    h += "<h2>Stages</h2><table><tr><th>stage</th><th>seconds</th></tr>";
    for (n, s) in timings {
        let _ = write!(h, "<tr><td>{}</td><td>{s:.1}</td></tr>", esc(n));
    }
    h += "</table><h2>Queries</h2><p>Heatmaps: LERF relevancy of the rendered features (product opacity \
          sigma1&middot;sigma2) on held-out views, green box: the best 3D cluster projected.</p>";
    for (q, g, imgs, hit) in answered {
        let verdict = match (hit, q.targets.is_empty()) {
            (Some(true), false) => "<span class=hit>best 3D point on the target</span>",
            (Some(false), false) => "<span class=miss>best 3D point missed the target</span>",
            _ => "",
        };
        let _ = write!(
            h,
            "<h3>{} &ldquo;{}&rdquo;{}</h3><p>{verdict}; {} clusters, grounding {:.1} ms",
            q.kind,
            esc(&q.text),
            q.minus.as_ref().map_or(String::new(), |m| format!(
                " minus &ldquo;{}&rdquo;",
                esc(m)
            )),
            g.clusters.len(),
            g.timing_ms.ground
        );
        if let Some(c) = g.clusters.first() {
            let _ = write!(
                h,
                "; best cluster centroid ({:.3}, {:.3}, {:.3}) m, {} points",
                c.centroid[0], c.centroid[1], c.centroid[2], c.points
            );
        }
        h += "</p>";
        for i in imgs {
            let _ = write!(h, "<img src=\"{i}\" width=304>");
        }
    }
    if let Some(gr) = grasp {
        h += "<h2>Grasp</h2>";
        let _ = write!(h, "<p>{}</p>", esc(&gr.summary));
        if let (Some(cam), Some(rgb)) = (cams.first(), renders.first()) {
            let mut img = overlay(
                &rgb.rgb,
                &vec![0.0; rgb.rgb.len()],
                cam.width,
                cam.height,
                Some(1.0),
            );
            for pair in gr.fingers_world.windows(2) {
                if let (Some((p, _)), Some((q, _))) = (
                    cam.project(clipgrasp_core::glam::Vec3::from_array(pair[0])),
                    cam.project(clipgrasp_core::glam::Vec3::from_array(pair[1])),
                ) {
                    draw_line(&mut img, p.to_array(), q.to_array(), [255, 0, 0], 3);
                }
            }
            if let (Some((p, _)), Some((q, _))) = (
                cam.project(clipgrasp_core::glam::Vec3::from_array(gr.tcp_world)),
                cam.project(clipgrasp_core::glam::Vec3::from_array(gr.pregrasp_world)),
            ) {
                draw_line(&mut img, p.to_array(), q.to_array(), [255, 255, 0], 2);
            }
            let path = a.out.join("grasp.png");
            save_png(&img, &path)?;
            h += "<p>Red: the fingers' contact line; yellow: approach from the pre-grasp.</p><img src=\"grasp.png\" width=608>";
        }
    }
    h += "<h2>Grounding against ground truth</h2><pre>";
    h += &esc(&markdown(report));
    h += "</pre></body></html>\n";
    Ok(h)
}
