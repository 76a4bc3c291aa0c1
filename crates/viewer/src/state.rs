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
    render_view, FeatureScene, LoadedRgb, MarchParams, Occupancy, Opacity, RenderedView,
};
use clipgrasp_grasp::PickPlanFile;
use clipgrasp_pipeline::query::{heatmap_scorer, Query};
use clipgrasp_pipeline::service::Service;
use clipgrasp_query::{blend_relevancy, Grounding, QueryEngine};
use image::ImageEncoder;
use serde::{Deserialize, Serialize};

use crate::display::{box_corners, gripper_segments, tcp_path};
use crate::{ApiError, RobotLink, ViewerError};

/// Largest image side the server renders.
pub const MAX_SIDE: u32 = 1024;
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

/// A query as the API takes it: the pipeline's [`Query`] (`{"query": ..., "minus": ...,
/// "within": ..., "level": ..., "opacity": ...}`), checked at once: texts trimmed, a blank
/// optional text dropped, a blank or huge text refused (400).
pub fn checked(q: Query) -> Result<Query, ApiError> {
    q.clone()
        .read(&[])
        .map_err(|e| ApiError::bad(e.to_string()))?;
    Ok(q)
}

/// `POST /api/render`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderBody {
    pub camera: CameraJson,
    #[serde(default)]
    pub query: Option<Query>,
}

impl RenderBody {
    /// The checks that need no run: the camera, the query's texts.
    pub fn check(&self) -> Result<(), ApiError> {
        self.camera.camera()?;
        if let Some(q) = &self.query {
            checked(q.clone())?;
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

/// One run, loaded once: the pipeline's [`Service`] (the radiance field, the feature field
/// with its text tower, the planner built from the same field) and what the page needs.
pub struct Viewer {
    dir: PathBuf,
    service: Service,
    /// Why grasps cannot be planned, when they cannot.
    grasp_unavailable: Option<String>,
    cameras: Vec<NamedCamera>,
    aabb: Aabb,
    groundings: Mutex<VecDeque<(Query, Arc<Grounding>)>>,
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
        let load = |cause: clipgrasp_pipeline::PipelineError| ViewerError::Load {
            run: run.to_path_buf(),
            cause: Box::new(cause),
        };
        let service = Service::open_run(run, None).map_err(load)?;
        let rgb = service.rgb().ok_or_else(|| {
            load(clipgrasp_pipeline::PipelineError::Invalid(
                "no radiance field".into(),
            ))
        })?;
        let aabb = rgb.config.scene_aabb;
        let march = quality.march(&rgb.march);
        let display = Display {
            occupancy: rgb.field.occupancy(march.step, march.weight_threshold),
            march,
        };
        let data = clipgrasp_data::load_transforms(&rgb.config.data).map_err(|e| load(e.into()))?;
        let cameras = data
            .frames
            .iter()
            .map(|f| CameraJson::from_camera(&f.stem, &f.camera))
            .collect();
        let grasp_unavailable = match service.engine() {
            None => Some("the run has no feature field to ground text".to_string()),
            Some(_) => match service.planner() {
                Err(clipgrasp_pipeline::PipelineError::GraspsOff(why)) => Some(why),
                Err(e) => Some(e.to_string()),
                Ok(_) => None,
            },
        };
        if let Some(why) = &grasp_unavailable {
            tracing::warn!("grasps off: {why}");
        }
        Ok(Viewer {
            dir: run.to_path_buf(),
            service,
            grasp_unavailable,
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

    fn rgb(&self) -> Option<&LoadedRgb> {
        self.service.rgb()
    }

    fn engine(&self) -> Result<&QueryEngine, ApiError> {
        self.service.engine().ok_or_else(|| {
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
            features: self.service.engine().is_some(),
            levels: self.service.engine().map_or_else(Vec::new, |e| {
                (0..e.run.level_count())
                    .map(|k| e.run.level_name(k))
                    .collect()
            }),
            opacity_modes: vec![Opacity::Product, Opacity::Feature, Opacity::Rgb],
            grasp: self.grasp_unavailable.is_none(),
            grasp_unavailable: self.grasp_unavailable.clone(),
            robot: self.robot.is_some(),
            sizes: self.sizes.clone(),
        }
    }

    /// `q` as the service reads it, and its grounding (cached by the read query), from the
    /// cache or computed.
    pub fn grounding(&self, q: &Query) -> Result<(Query, Arc<Grounding>), ApiError> {
        let engine = self.engine()?;
        let q = self
            .service
            .read(q.clone())
            .map_err(|e| ApiError::bad(e.to_string()))?;
        {
            let mut cache = self.groundings.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(i) = cache.iter().position(|(k, _)| *k == q) {
                let hit = cache.remove(i).expect("index in range");
                let g = hit.1.clone();
                cache.push_back(hit);
                return Ok((q, g));
            }
        }
        if let Some(level) = q.level {
            engine
                .check_level(level)
                .map_err(|e| ApiError::bad(e.to_string()))?;
        }
        let g = Arc::new(
            self.service
                .ground(&q, &clipgrasp_core::Silent)
                .map_err(|e| ApiError::unprocessable(e.to_string()))?,
        );
        let mut cache = self.groundings.lock().unwrap_or_else(|e| e.into_inner());
        if cache.len() >= GROUNDING_CACHE {
            cache.pop_front();
        }
        cache.push_back((q.clone(), g.clone()));
        Ok((q, g))
    }

    /// `POST /api/query`.
    pub fn query(&self, q: &Query) -> Result<QueryAnswer, ApiError> {
        let t = Instant::now();
        let (_, g) = self.grounding(q)?;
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
        let query = body.query.clone().map(checked).transpose()?;
        let scored = match &query {
            None => None,
            Some(q) => {
                let engine = self.engine()?;
                let (read, g) = self.grounding(q)?;
                let level = g.level.as_ref().map_or(0, |l| l.index);
                let (scorer, _, neutral) = heatmap_scorer(engine, &read, &g)
                    .map_err(|e| ApiError::unprocessable(e.to_string()))?;
                let mode = read.opacity();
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
                Some((scores, level, neutral))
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
        let Some(rgb) = self.rgb() else {
            unreachable!("Viewer::open checks that the run has a radiance field")
        };
        let v = Arc::new(render_view(&rgb.field, &d.occupancy, camera, &d.march));
        let mut cache = self.renders.lock().unwrap_or_else(|e| e.into_inner());
        if cache.len() >= RENDER_CACHE {
            cache.pop_front();
        }
        cache.push_back((key.clone(), v.clone()));
        v
    }

    /// `POST /api/grasp`: plans on the grounding `/api/query` shows for the same body.
    pub fn grasp(&self, q: &Query) -> Result<GraspAnswer, ApiError> {
        let t = Instant::now();
        if let Some(why) = &self.grasp_unavailable {
            return Err(ApiError::unprocessable(format!("grasps are off: {why}")));
        }
        let (read, g) = self.grounding(q)?;
        if g.clusters.is_empty() {
            return Err(ApiError::unprocessable(format!(
                "{:?} grounds nothing: no surface point is relevant to it",
                read.text
            )));
        }
        let a = self
            .service
            .plan(&g)
            .map_err(|e| ApiError::unprocessable(e.to_string()))?;
        let p = self
            .service
            .planner()
            .map_err(|e| ApiError::unprocessable(e.to_string()))?;
        let chosen = &a.plan.grasps[a.plan.chosen];
        let nerf_from_world = p.calib.world_from_nerf.inverse();
        let tcp = nerf_from_world.point(&chosen.world_from_tcp.translation.vector.into());
        Ok(GraspAnswer {
            display: GraspDisplay {
                gripper: gripper_segments(&nerf_from_world, &chosen.world_from_tcp, chosen.opening),
                path: tcp_path(&a.plan, &p.calib),
                tcp: [tcp.x as f32, tcp.y as f32, tcp.z as f32],
                width: chosen.width,
            },
            summary: a.summary,
            target: a.target,
            plan: a.file,
            elapsed_ms: t.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// `POST /api/send`: the robot link's answer (the node's status line).
    pub fn send(&self, q: &Query) -> Result<String, ApiError> {
        let robot = self.robot.as_ref().ok_or_else(|| ApiError {
            status: 503,
            message: "the robot link is off: start `clipgrasp serve --ros` (built with the ros feature) with the ROS node `clipgrasp ros` running".into(),
        })?;
        let message =
            serde_json::to_string(q).map_err(|e| ApiError::internal(format!("query JSON: {e}")))?;
        robot.send(&message).map_err(|e| ApiError {
            status: 503,
            message: e.to_string(),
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
    fn query_texts_are_checked_and_bounded() {
        let q = Query {
            text: "  a mug ".into(),
            minus: Some(" ".into()),
            within: Some(" a table ".into()),
            ..Query::default()
        };
        assert!(checked(q.clone()).is_ok());
        // The message the robot link sends is the query's JSON, which the node reads back.
        let back = Query::parse(&serde_json::to_string(&q).expect("json"), &[]).expect("read");
        assert_eq!(back.text, "a mug");
        assert_eq!(back.minus, None);
        assert_eq!(back.within.as_deref(), Some("a table"));
        let empty = Query::new(" \n");
        assert_eq!(checked(empty).expect_err("empty").status, 400);
        let huge = Query::new(&"a".repeat(clipgrasp_pipeline::query::MAX_TEXT + 1));
        assert!(checked(huge).expect_err("huge").message.contains("at most"));
    }
}
