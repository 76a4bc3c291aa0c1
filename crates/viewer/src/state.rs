//! What the server holds for one run and the work behind each API call, as blocking functions
//! (the HTTP layer runs them off the async threads): rendering at a camera the browser sends,
//! grounding (cached per query), planning a grasp on the grounding the page shows, sending a
//! query to the robot.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use clipgrasp_core::{rigid_from_rows, Aabb, Camera};
use clipgrasp_field::{
    open_rgb, render_view, FeatureScene, LoadedRgb, MarchParams, Occupancy, Opacity, RenderedView,
    FEATURE_CONFIG,
};
use clipgrasp_grasp::{Calibration, PickConfig, PickPlanFile};
use clipgrasp_pipeline::grasp::{calibration_path, pick_config, Geometry};
use clipgrasp_query::{blend_relevancy, GroundRequest, Grounding, QueryEngine};
use image::ImageEncoder;
use serde::{Deserialize, Serialize};

use crate::display::{box_corners, gripper_segments, tcp_path};
use crate::{ApiError, RobotLink, ViewerError};

/// Largest image side the server renders.
pub const MAX_SIDE: u32 = 1024;
/// Longest text of a query field (CLIP reads 77 tokens; this is generous).
pub const MAX_TEXT: usize = 300;
/// Points returned for drawing, the most relevant first.
pub const MAX_POINTS: usize = 4000;
/// Groundings kept per server (least recently used dropped).
const GROUNDING_CACHE: usize = 32;
/// Colour renders kept (a new query at an unchanged camera reuses its render).
const RENDER_CACHE: usize = 4;
/// Relevancy overlays of views larger than this (longest side) are rendered at half
/// resolution and upsampled: relevancy is smooth at that scale, and the feature field costs
/// as much per ray as the colour.
pub const HEATMAP_FULL_SIDE: u32 = 200;

/// How the viewer marches rays: `exact` as the run renders (`clipgrasp render`), `display`
/// coarser for interactive use (see [`RenderQuality::march`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RenderQuality {
    Exact,
    #[default]
    Display,
}

/// The display march: 3x the run's step, samples of weight below 1e-3 skipped (and cells
/// that cannot reach it culled), rays stopped at transmittance 1e-2. On the demo's run this
/// renders 3.2-3.7x faster than `exact`, 49 dB PSNR against it (docs/BENCHMARKS.md).
pub const DISPLAY_STEP: f32 = 3.0;
pub const DISPLAY_WEIGHT: f32 = 1e-3;
pub const DISPLAY_STOP: f32 = 1e-2;

impl RenderQuality {
    /// The march parameters of this quality for a run marched with `exact`.
    pub fn march(self, exact: &MarchParams) -> MarchParams {
        match self {
            RenderQuality::Exact => *exact,
            RenderQuality::Display => MarchParams {
                step: exact.step * DISPLAY_STEP,
                weight_threshold: exact.weight_threshold.max(DISPLAY_WEIGHT),
                min_transmittance: exact.min_transmittance.max(DISPLAY_STOP),
                background: exact.background,
            },
        }
    }
}

/// The march the viewer renders with, and its occupancy.
struct Display {
    march: MarchParams,
    occupancy: Occupancy,
}

/// A camera as the page sends it (OpenGL convention, row-major `world_from_camera`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraJson {
    pub world_from_camera: [[f32; 4]; 4],
    pub width: u32,
    pub height: u32,
    pub fov_x_deg: f32,
}

impl CameraJson {
    /// The pinhole camera, or why the request is wrong.
    pub fn camera(&self) -> Result<Camera, ApiError> {
        let (w, h) = (self.width, self.height);
        if !(1..=MAX_SIDE).contains(&w) || !(1..=MAX_SIDE).contains(&h) {
            return Err(ApiError::bad(format!(
                "camera size {w}x{h}: width and height must be in 1..={MAX_SIDE}"
            )));
        }
        let f = self.fov_x_deg;
        if !(f.is_finite() && f > 0.0 && f < 180.0) {
            return Err(ApiError::bad(format!(
                "camera fov_x_deg {f}: expected degrees in (0, 180)"
            )));
        }
        let world_from_camera = rigid_from_rows(&self.world_from_camera)
            .map_err(|e| ApiError::bad(format!("camera world_from_camera: {e}")))?;
        Ok(Camera::from_fov_x(w, h, f.to_radians(), world_from_camera))
    }

    fn from_camera(name: &str, c: &Camera) -> NamedCamera {
        NamedCamera {
            name: name.to_string(),
            camera: CameraJson {
                world_from_camera: c.world_from_camera.transpose().to_cols_array_2d(),
                width: c.width,
                height: c.height,
                fov_x_deg: (2.0 * (0.5 * c.width as f32 / c.fx).atan()).to_degrees(),
            },
        }
    }
}

/// A training camera for the page's "view" list.
#[derive(Clone, Debug, Serialize)]
pub struct NamedCamera {
    pub name: String,
    #[serde(flatten)]
    pub camera: CameraJson,
}

/// A query as the API takes it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QueryBody {
    pub query: String,
    #[serde(default)]
    pub minus: Option<String>,
    #[serde(default)]
    pub within: Option<String>,
    #[serde(default)]
    pub level: Option<usize>,
    #[serde(default)]
    pub opacity: Option<Opacity>,
}

impl QueryBody {
    /// Trimmed texts, blank optional texts dropped; an error for a blank or huge text.
    pub fn normalised(&self) -> Result<QueryBody, ApiError> {
        let text = |name: &str, s: &str| -> Result<String, ApiError> {
            let t = s.trim();
            if t.chars().count() > MAX_TEXT {
                return Err(ApiError::bad(format!(
                    "{name}: {} characters, at most {MAX_TEXT}",
                    t.chars().count()
                )));
            }
            Ok(t.to_string())
        };
        let query = text("query", &self.query)?;
        if query.is_empty() {
            return Err(ApiError::bad("query: empty text"));
        }
        let opt = |name: &str, s: &Option<String>| -> Result<Option<String>, ApiError> {
            Ok(match s {
                Some(s) => Some(text(name, s)?).filter(|t| !t.is_empty()),
                None => None,
            })
        };
        Ok(QueryBody {
            query,
            minus: opt("minus", &self.minus)?,
            within: opt("within", &self.within)?,
            level: self.level,
            opacity: self.opacity,
        })
    }

    /// The message of the ROS node's `/clipgrasp/query` topic.
    pub fn message(&self) -> String {
        serde_json::json!({
            "query": self.query, "minus": self.minus, "within": self.within, "level": self.level
        })
        .to_string()
    }
}

/// `POST /api/render`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderBody {
    pub camera: CameraJson,
    #[serde(default)]
    pub query: Option<QueryBody>,
}

impl RenderBody {
    /// The checks that need no run: the camera, the query's texts.
    pub fn check(&self) -> Result<(), ApiError> {
        self.camera.camera()?;
        if let Some(q) = &self.query {
            q.normalised()?;
        }
        Ok(())
    }
}

/// A rendered PNG and what the response headers say about it.
pub struct Rendered {
    pub png: Vec<u8>,
    pub ms: f64,
    /// `(lo, hi, level)` of a query overlay.
    pub relevancy: Option<(f32, f32, usize)>,
}

/// `GET /api/scene`.
#[derive(Clone, Debug, Serialize)]
pub struct SceneInfo {
    pub run: String,
    pub aabb: Aabb,
    pub up: [f32; 3],
    pub cameras: Vec<NamedCamera>,
    pub features: bool,
    pub levels: Vec<String>,
    pub opacity_modes: Vec<Opacity>,
    pub grasp: bool,
    /// Why grasps cannot be planned, when they cannot.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grasp_unavailable: Option<String>,
    pub robot: bool,
    pub sizes: Sizes,
}

/// Image sizes of the page (longest side, pixels).
#[derive(Clone, Debug, Serialize)]
pub struct Sizes {
    pub full: u32,
    pub preview: u32,
    pub max: u32,
}

/// What the page draws of a grounding.
#[derive(Clone, Debug, Serialize)]
pub struct GroundingDisplay {
    pub points: Vec<[f32; 4]>,
    pub range: [f32; 2],
    #[serde(rename = "box")]
    pub obb: Option<[[f32; 3]; 8]>,
    pub centroid: Option<[f32; 3]>,
    pub level: Option<usize>,
}

/// `POST /api/query`.
#[derive(Clone, Debug, Serialize)]
pub struct QueryAnswer {
    pub grounding: Grounding,
    pub display: GroundingDisplay,
    pub elapsed_ms: f64,
}

/// What the page draws of a grasp.
#[derive(Clone, Debug, Serialize)]
pub struct GraspDisplay {
    pub gripper: Vec<[[f32; 3]; 2]>,
    pub path: Vec<[f32; 3]>,
    pub tcp: [f32; 3],
    pub width: f64,
}

/// `POST /api/grasp`.
#[derive(Clone, Debug, Serialize)]
pub struct GraspAnswer {
    pub summary: String,
    pub target: String,
    pub display: GraspDisplay,
    pub plan: PickPlanFile,
    pub elapsed_ms: f64,
}

/// The planner's side: geometry, calibration, settings.
struct Planner {
    geometry: Geometry,
    calib: Calibration,
    cfg: PickConfig,
}

/// One run, loaded once.
pub struct Viewer {
    dir: PathBuf,
    rgb_only: Option<LoadedRgb>,
    engine: Option<QueryEngine>,
    planner: Result<Planner, String>,
    cameras: Vec<NamedCamera>,
    aabb: Aabb,
    groundings: Mutex<VecDeque<(QueryBody, Arc<Grounding>)>>,
    renders: Mutex<VecDeque<(CameraJson, Arc<RenderedView>)>>,
    display: Display,
    robot: Option<Box<dyn RobotLink>>,
    sizes: Sizes,
}

impl Viewer {
    /// Loads `run` (a radiance field, and its feature field when there is one); `robot` is
    /// the link `/api/send` uses.
    pub fn open(
        run: &Path,
        quality: RenderQuality,
        robot: Option<Box<dyn RobotLink>>,
    ) -> Result<Viewer, ViewerError> {
        let load = |e: String| ViewerError::Load {
            run: run.to_path_buf(),
            cause: e,
        };
        let (rgb_only, engine) = if run.join(FEATURE_CONFIG).is_file() {
            let e = QueryEngine::open(run, None).map_err(|e| load(e.to_string()))?;
            (None, Some(e))
        } else {
            (Some(open_rgb(run).map_err(|e| load(e.to_string()))?), None)
        };
        let rgb = engine.as_ref().map_or_else(
            || rgb_only.as_ref().expect("one of the two is loaded"),
            |e| &e.run.rgb,
        );
        let aabb = rgb.config.scene_aabb;
        let march = quality.march(&rgb.march);
        let display = Display {
            occupancy: rgb.field.occupancy(march.step, march.weight_threshold),
            march,
        };
        let data =
            clipgrasp_data::load_transforms(&rgb.config.data).map_err(|e| load(e.to_string()))?;
        let cameras = data
            .frames
            .iter()
            .map(|f| CameraJson::from_camera(&f.stem, &f.camera))
            .collect();
        let planner = match &engine {
            None => Err("the run has no feature field to ground text".to_string()),
            Some(_) => Self::planner(run).map_err(|e| e.to_string()),
        };
        if let Err(why) = &planner {
            tracing::warn!("grasps off: {why}");
        }
        Ok(Viewer {
            dir: run.to_path_buf(),
            rgb_only,
            engine,
            planner,
            cameras,
            aabb,
            groundings: Mutex::new(VecDeque::new()),
            renders: Mutex::new(VecDeque::new()),
            display,
            robot,
            sizes: Sizes {
                full: 400,
                preview: 96,
                max: MAX_SIDE,
            },
        })
    }

    fn planner(run: &Path) -> clipgrasp_pipeline::Result<Planner> {
        let (calib, table) = Calibration::load_with_table(&calibration_path(None, Some(run))?)?;
        let cfg = pick_config(None)?;
        let geometry = Geometry::load(Some(run), None, &calib, table, &cfg.field)?;
        Ok(Planner {
            geometry,
            calib,
            cfg,
        })
    }

    fn rgb(&self) -> &LoadedRgb {
        match (&self.engine, &self.rgb_only) {
            (Some(e), _) => &e.run.rgb,
            (None, Some(r)) => r,
            (None, None) => unreachable!("Viewer::open loads one of the two"),
        }
    }

    fn engine(&self) -> Result<&QueryEngine, ApiError> {
        self.engine.as_ref().ok_or_else(|| {
            ApiError::unprocessable(format!(
                "{} has no feature field: train one with `clipgrasp train feature` to query it",
                self.dir.display()
            ))
        })
    }

    /// `GET /api/scene`.
    pub fn scene(&self) -> SceneInfo {
        SceneInfo {
            run: self.dir.file_name().map_or_else(
                || self.dir.display().to_string(),
                |n| n.to_string_lossy().into(),
            ),
            aabb: self.aabb,
            up: [0.0, 0.0, 1.0],
            cameras: self.cameras.clone(),
            features: self.engine.is_some(),
            levels: self.engine.as_ref().map_or_else(Vec::new, |e| {
                (0..e.run.level_count())
                    .map(|k| e.run.level_name(k))
                    .collect()
            }),
            opacity_modes: vec![Opacity::Product, Opacity::Feature, Opacity::Rgb],
            grasp: self.planner.is_ok(),
            grasp_unavailable: self.planner.as_ref().err().cloned(),
            robot: self.robot.is_some(),
            sizes: self.sizes.clone(),
        }
    }

    /// The grounding of `q` (normalised), from the cache or computed.
    pub fn grounding(&self, q: &QueryBody) -> Result<Arc<Grounding>, ApiError> {
        let engine = self.engine()?;
        {
            let mut cache = self.groundings.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(i) = cache.iter().position(|(k, _)| k == q) {
                let hit = cache.remove(i).expect("index in range");
                let g = hit.1.clone();
                cache.push_back(hit);
                return Ok(g);
            }
        }
        if let Some(level) = q.level {
            engine
                .check_level(level)
                .map_err(|e| ApiError::bad(e.to_string()))?;
        }
        let mut req = GroundRequest::new(&q.query);
        req.minus = q.minus.clone();
        req.within = q.within.clone();
        req.level = q.level;
        req.opacity = q.opacity.unwrap_or(Opacity::Product);
        let g = Arc::new(
            engine
                .ground(&req)
                .map_err(|e| ApiError::unprocessable(e.to_string()))?,
        );
        let mut cache = self.groundings.lock().unwrap_or_else(|e| e.into_inner());
        if cache.len() >= GROUNDING_CACHE {
            cache.pop_front();
        }
        cache.push_back((q.clone(), g.clone()));
        Ok(g)
    }

    /// `POST /api/query`.
    pub fn query(&self, q: &QueryBody) -> Result<QueryAnswer, ApiError> {
        let t = Instant::now();
        let q = q.normalised()?;
        let g = self.grounding(&q)?;
        let best = g.clusters.first();
        let display = GroundingDisplay {
            points: g.points.iter().take(MAX_POINTS).copied().collect(),
            range: g.relevancy_range,
            obb: best.map(|c| box_corners(&c.obb)),
            centroid: best.map(|c| c.centroid),
            level: g.level.as_ref().map(|l| l.index),
        };
        Ok(QueryAnswer {
            grounding: (*g).clone(),
            display,
            elapsed_ms: t.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// `POST /api/render`.
    pub fn render(&self, body: &RenderBody) -> Result<Rendered, ApiError> {
        let t = Instant::now();
        let camera = body.camera.camera()?;
        let (w, h) = (camera.width, camera.height);
        let query = body.query.as_ref().map(QueryBody::normalised).transpose()?;
        let scored = match &query {
            None => None,
            Some(q) => {
                let engine = self.engine()?;
                let g = self.grounding(q)?;
                let level = g.level.as_ref().map_or(0, |l| l.index);
                let e = engine
                    .embed(&q.query, q.minus.as_deref(), &[])
                    .map_err(|e| ApiError::unprocessable(e.to_string()))?;
                let score = engine.score_or_default(g.score);
                let scorer = engine
                    .scorer_at(&e, score, level)
                    .map_err(|e| ApiError::unprocessable(e.to_string()))?;
                let mode = q.opacity.unwrap_or(Opacity::Product);
                let d = &self.display;
                let scene = FeatureScene {
                    rgb_occ: &d.occupancy,
                    rgb_step: d.march.step,
                    weight_threshold: d.march.weight_threshold,
                    min_transmittance: d.march.min_transmittance,
                    ..engine.run.scene()
                };
                let scores = if w.max(h) > HEATMAP_FULL_SIDE {
                    let half = camera.downscaled(2);
                    let s = engine.heatmap_in(&scene, &half, &scorer, mode);
                    upsample(&s, half.width, half.height, w, h)
                } else {
                    engine.heatmap_in(&scene, &camera, &scorer, mode)
                };
                Some((scores, level, score.neutral(q.minus.is_some())))
            }
        };
        let view = self.rgb_view(&body.camera, &camera);
        let (img, relevancy) = match scored {
            // The colours turn at the score's "no preference" (LERF: 0.5, no better than the
            // negatives).
            Some((scores, level, neutral)) => {
                let (img, lo, hi) = blend_relevancy(&view.rgb, &scores, w, h, neutral);
                (img, Some((lo, hi, level)))
            }
            None => (
                image::RgbImage::from_fn(w, h, |x, y| {
                    image::Rgb(view.rgb[(y * w + x) as usize].map(clipgrasp_data::quantize8))
                }),
                None,
            ),
        };
        let mut png = Vec::with_capacity((w * h) as usize);
        image::codecs::png::PngEncoder::new_with_quality(
            &mut png,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Sub,
        )
        .write_image(img.as_raw(), w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| ApiError::internal(format!("PNG encoding: {e}")))?;
        Ok(Rendered {
            png,
            ms: t.elapsed().as_secs_f64() * 1e3,
            relevancy,
        })
    }

    /// The colour render of `camera` (from the cache when the same camera was rendered lately).
    fn rgb_view(&self, key: &CameraJson, camera: &Camera) -> Arc<RenderedView> {
        {
            let cache = self.renders.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((_, v)) = cache.iter().find(|(k, _)| k == key) {
                return v.clone();
            }
        }
        let d = &self.display;
        let v = Arc::new(render_view(
            &self.rgb().field,
            &d.occupancy,
            camera,
            &d.march,
        ));
        let mut cache = self.renders.lock().unwrap_or_else(|e| e.into_inner());
        if cache.len() >= RENDER_CACHE {
            cache.pop_front();
        }
        cache.push_back((key.clone(), v.clone()));
        v
    }

    /// `POST /api/grasp`: plans on the grounding `/api/query` shows for the same body.
    pub fn grasp(&self, q: &QueryBody) -> Result<GraspAnswer, ApiError> {
        let t = Instant::now();
        let q = q.normalised()?;
        let p = self
            .planner
            .as_ref()
            .map_err(|why| ApiError::unprocessable(format!("grasps are off: {why}")))?;
        let g = self.grounding(&q)?;
        let Some(best) = g.clusters.first() else {
            return Err(ApiError::unprocessable(format!(
                "{:?} grounds nothing: no surface point is relevant to it",
                q.query
            )));
        };
        let (plan, targets) =
            clipgrasp_pipeline::grasp::plan(p.geometry.scene(), &g, &p.calib, &p.cfg)
                .map_err(|e| ApiError::unprocessable(e.to_string()))?;
        let chosen = &plan.grasps[plan.chosen];
        let nerf_from_world = p.calib.world_from_nerf.inverse();
        let tcp = nerf_from_world.point(&chosen.world_from_tcp.translation.vector.into());
        let c = best.centroid;
        let target_name = format!("cluster at ({:.3}, {:.3}, {:.3})", c[0], c[1], c[2]);
        let b = chosen.base_from_tcp.translation.vector;
        let summary = format!(
            "ok: {:?} -> {target_name}: grasp at ({:.3}, {:.3}, {:.3}) in panda_link0, width {:.3} m",
            q.query, b.x, b.y, b.z, chosen.width
        );
        let mut file = PickPlanFile::new(&plan, &q.query, q.minus.as_deref());
        file.target_points = Some(targets);
        file.geometry = Some(p.geometry.record());
        Ok(GraspAnswer {
            summary,
            target: target_name,
            display: GraspDisplay {
                gripper: gripper_segments(&nerf_from_world, &chosen.world_from_tcp, chosen.opening),
                path: tcp_path(&plan, &p.calib),
                tcp: [tcp.x as f32, tcp.y as f32, tcp.z as f32],
                width: chosen.width,
            },
            plan: file,
            elapsed_ms: t.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// `POST /api/send`: the robot link's answer (the node's status line).
    pub fn send(&self, q: &QueryBody) -> Result<String, ApiError> {
        let q = q.normalised()?;
        let robot = self.robot.as_ref().ok_or_else(|| ApiError {
            status: 503,
            message: "the robot link is off: start `clipgrasp serve --ros` (built with the ros feature) with the ROS node `clipgrasp ros` running".into(),
        })?;
        robot.send(&q.message()).map_err(|e| ApiError {
            status: 503,
            message: e,
        })
    }
}

/// Bilinear upsampling of a `sw x sh` map to `w x h` (pixel centres aligned; NaN-free input).
pub fn upsample(src: &[f32], sw: u32, sh: u32, w: u32, h: u32) -> Vec<f32> {
    let (sw, sh) = (sw.max(1) as usize, sh.max(1) as usize);
    let at = |x: usize, y: usize| src[y.min(sh - 1) * sw + x.min(sw - 1)];
    let mut out = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        let fy = ((y as f32 + 0.5) * sh as f32 / h as f32 - 0.5).max(0.0);
        let (y0, ty) = (fy as usize, fy.fract());
        for x in 0..w {
            let fx = ((x as f32 + 0.5) * sw as f32 / w as f32 - 0.5).max(0.0);
            let (x0, tx) = (fx as usize, fx.fract());
            let top = at(x0, y0) * (1.0 - tx) + at(x0 + 1, y0) * tx;
            let bottom = at(x0, y0 + 1) * (1.0 - tx) + at(x0 + 1, y0 + 1) * tx;
            out.push(top * (1.0 - ty) + bottom * ty);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upsampling_keeps_constants_and_interpolates_between_centres() {
        assert_eq!(upsample(&[2.0; 4], 2, 2, 4, 4), vec![2.0; 16]);
        // 2x1 -> 4x1: centres of the source at x = 0.5 and 1.5 of 2; output centres at
        // source coordinates -0.25 (clamped to 0), 0.25, 0.75, 1.25 (clamped past the edge).
        let u = upsample(&[0.0, 1.0], 2, 1, 4, 1);
        assert_eq!(u, vec![0.0, 0.25, 0.75, 1.0]);
    }

    fn camera_json() -> CameraJson {
        CameraJson {
            world_from_camera: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 1.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            width: 40,
            height: 30,
            fov_x_deg: 60.0,
        }
    }

    #[test]
    fn cameras_are_checked_and_round_trip() {
        let c = camera_json().camera().expect("a valid camera");
        assert_eq!((c.width, c.height), (40, 30));
        // fx = 20 / tan(30 deg)
        assert!((c.fx - 20.0 / 30f32.to_radians().tan()).abs() < 1e-4);
        let back = CameraJson::from_camera("x", &c).camera;
        assert!((back.fov_x_deg - 60.0).abs() < 1e-3);
        assert_eq!(back.world_from_camera, camera_json().world_from_camera);
        let bad = |f: &dyn Fn(&mut CameraJson), needle: &str| {
            let mut j = camera_json();
            f(&mut j);
            let e = j.camera().expect_err("refused");
            assert_eq!(e.status, 400);
            assert!(e.message.contains(needle), "{}", e.message);
        };
        bad(&|j| j.width = 0, "width and height");
        bad(&|j| j.height = MAX_SIDE + 1, "width and height");
        bad(&|j| j.fov_x_deg = f32::NAN, "fov_x_deg");
        bad(&|j| j.fov_x_deg = 180.0, "fov_x_deg");
        bad(&|j| j.world_from_camera[0][0] = f32::NAN, "non-finite");
        bad(&|j| j.world_from_camera[0][0] = 2.0, "not orthonormal");
        bad(&|j| j.world_from_camera[3][3] = 0.0, "last row");
        bad(
            &|j| {
                j.world_from_camera[0][0] = -1.0;
            },
            "reflection",
        );
    }

    #[test]
    fn query_texts_are_trimmed_and_bounded() {
        let q = QueryBody {
            query: "  a mug ".into(),
            minus: Some(" ".into()),
            within: Some(" a table ".into()),
            ..QueryBody::default()
        };
        let n = q.normalised().expect("valid");
        assert_eq!(n.query, "a mug");
        assert_eq!(n.minus, None);
        assert_eq!(n.within.as_deref(), Some("a table"));
        assert_eq!(
            n.message(),
            r#"{"level":null,"minus":null,"query":"a mug","within":"a table"}"#
        );
        let empty = QueryBody {
            query: " \n".into(),
            ..QueryBody::default()
        };
        assert_eq!(empty.normalised().expect_err("empty").status, 400);
        let huge = QueryBody {
            query: "a".repeat(MAX_TEXT + 1),
            ..QueryBody::default()
        };
        assert!(huge
            .normalised()
            .expect_err("huge")
            .message
            .contains("at most"));
    }
}
