//! The HTTP layer: routes, request parsing and the checks that need no run (so every error is
//! JSON and a bad request never waits), the limits on concurrent jobs (renders; answers:
//! queries, grasps, sends), responses.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, State};
use axum::http::{header, HeaderValue, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use serde::de::DeserializeOwned;
use tokio::sync::Semaphore;

use clipgrasp_pipeline::query::Query;

use crate::state::{checked, RenderBody, Viewer};
use crate::ApiError;

/// Largest request body (bytes).
pub const MAX_BODY: usize = 64 * 1024;

#[derive(Clone)]
struct App {
    viewer: Arc<Viewer>,
    /// Renders running at once (the CPU-heavy jobs).
    renders: Arc<Semaphore>,
    /// Queries, grasps and sends running at once: milliseconds each once the surface cloud
    /// exists, so they do not queue behind renders.
    answers: Arc<Semaphore>,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = StatusCode::from_u16(self.status).unwrap_or(StatusCode::BAD_REQUEST);
        if status.is_server_error() {
            tracing::error!("{}: {}", status, self.message);
        }
        let body = serde_json::json!({ "error": self.message }).to_string();
        (status, [(header::CONTENT_TYPE, "application/json")], body).into_response()
    }
}

/// The router of `viewer`, running at most `jobs` renders and `jobs` answers at once.
pub fn router(viewer: Arc<Viewer>, jobs: usize) -> Router {
    let app = App {
        viewer,
        renders: Arc::new(Semaphore::new(jobs.max(1))),
        answers: Arc::new(Semaphore::new(jobs.max(1))),
    };
    Router::new()
        .route(
            "/api/health",
            get(|| async { json_ok(&serde_json::json!({"ok": true})) }),
        )
        .route("/api/scene", get(scene))
        .route("/api/render", post(render))
        .route("/api/query", post(query))
        .route("/api/grasp", post(grasp))
        .route("/api/send", post(send))
        .fallback(fallback)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .with_state(app)
}

fn json_ok<T: serde::Serialize>(v: &T) -> Response {
    match serde_json::to_vec(v) {
        Ok(b) => ([(header::CONTENT_TYPE, "application/json")], b).into_response(),
        Err(e) => ApiError::internal(format!("JSON encoding: {e}")).into_response(),
    }
}

/// The body as `T`, or a 400/413 with the reason.
fn parse<T: DeserializeOwned>(body: Result<Bytes, BytesRejection>) -> Result<T, ApiError> {
    let body = body.map_err(|r| {
        let status = r.status();
        if status == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError {
                status: 413,
                message: format!("request body over {MAX_BODY} bytes"),
            }
        } else {
            ApiError {
                status: status.as_u16(),
                message: r.body_text(),
            }
        }
    })?;
    serde_json::from_slice(&body).map_err(|e| ApiError::bad(format!("request JSON: {e}")))
}

/// Runs `job` on the blocking pool once a slot of `slots` is free.
async fn run_job<T: Send + 'static>(
    app: &App,
    slots: &Arc<Semaphore>,
    job: impl FnOnce(&Viewer) -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    let _permit = slots
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| ApiError::internal("the server is shutting down"))?;
    let viewer = app.viewer.clone();
    tokio::task::spawn_blocking(move || job(&viewer))
        .await
        .map_err(|e| ApiError::internal(format!("the job failed: {e}")))?
}

async fn scene(State(app): State<App>) -> Response {
    json_ok(&app.viewer.scene())
}

async fn render(State(app): State<App>, body: Result<Bytes, BytesRejection>) -> Response {
    let req: RenderBody = match parse(body) {
        Ok(r) => r,
        Err(e) => return e.into_response(),
    };
    // Cheap checks answer at once, without waiting for a job slot.
    if let Err(e) = req.check() {
        return e.into_response();
    }
    match run_job(&app, &app.renders, move |v| v.render(&req)).await {
        Ok(r) => {
            let mut resp = ([(header::CONTENT_TYPE, "image/png")], r.png).into_response();
            let h = resp.headers_mut();
            let mut put = |name: &'static str, v: String| {
                if let Ok(v) = HeaderValue::from_str(&v) {
                    h.insert(name, v);
                }
            };
            put("x-render-ms", format!("{:.1}", r.ms));
            if let Some((lo, hi, level)) = r.relevancy {
                put("x-relevancy-min", format!("{lo:.4}"));
                put("x-relevancy-max", format!("{hi:.4}"));
                put("x-level", level.to_string());
            }
            h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
            resp
        }
        Err(e) => e.into_response(),
    }
}

async fn query(State(app): State<App>, body: Result<Bytes, BytesRejection>) -> Response {
    answer(&app, body, |v, q| v.query(q)).await
}

async fn grasp(State(app): State<App>, body: Result<Bytes, BytesRejection>) -> Response {
    answer(&app, body, |v, q| v.grasp(q)).await
}

async fn send(State(app): State<App>, body: Result<Bytes, BytesRejection>) -> Response {
    answer(&app, body, |v, q| {
        v.send(q)
            .map(|status| serde_json::json!({ "status": status }))
    })
    .await
}

/// A query body checked at once, then `job` in the answers lane, its result as JSON.
async fn answer<T: serde::Serialize + Send + 'static>(
    app: &App,
    body: Result<Bytes, BytesRejection>,
    job: fn(&Viewer, &Query) -> Result<T, ApiError>,
) -> Response {
    let q: Query = match parse(body).and_then(checked) {
        Ok(q) => q,
        Err(e) => return e.into_response(),
    };
    match run_job(app, &app.answers, move |v| job(v, &q)).await {
        Ok(a) => json_ok(&a),
        Err(e) => e.into_response(),
    }
}

async fn method_not_allowed(method: Method, uri: Uri) -> Response {
    ApiError {
        status: 405,
        message: format!("{method} {}: not allowed (see docs/viewer.md)", uri.path()),
    }
    .into_response()
}

/// The embedded page for GET of its paths; a JSON 404 (or 405) for anything else.
async fn fallback(method: Method, uri: Uri) -> Response {
    let path = uri.path();
    match crate::assets::asset(path) {
        Some((content_type, body)) if method == Method::GET || method == Method::HEAD => (
            [
                (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
                (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
            ],
            body,
        )
            .into_response(),
        Some(_) => ApiError {
            status: 405,
            message: format!("{method} {path}: only GET"),
        }
        .into_response(),
        None => ApiError {
            status: 404,
            message: format!(
                "{method} {path}: not found (the viewer serves its page and /api/...)"
            ),
        }
        .into_response(),
    }
}
