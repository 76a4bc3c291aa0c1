//! The viewer end to end on a small trained run (two cans and a mug; oracle features from the
//! bag-of-words test CLIP): the JSON API over real HTTP, its refusals (malformed JSON, bad
//! poses, empty and huge texts, huge bodies, unknown paths: a 4xx with a JSON message, and the
//! server keeps serving), 8 concurrent clients beside a slow reader (every answer well-formed,
//! the slow reader served; latency and memory under this load are `bench/viewer_load.sh`'s),
//! and the page in a real headless browser (chromium driven by playwright-core,
//! `tests/browser/viewer_test.cjs`; installed by `.ci/browser-setup.sh`).

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use clipgrasp_encoder::{DenseParams, WindowParams};
use clipgrasp_pipeline::encode::{encode, EncodeMode, EncodeOptions};
use clipgrasp_pipeline::train::{train_feature, train_rgb, Budget, FeatureOptions, RgbOptions};
use clipgrasp_pipeline::Silent;
use clipgrasp_synth::{read_scene, SceneGt, SynthConfig};
use clipgrasp_viewer::state::RenderQuality;
use clipgrasp_viewer::{ServeOptions, Server, Viewer};

struct Fixture {
    root: PathBuf,
    gt: SceneGt,
    server: Server,
}

const RGB_CONFIG: &str = r#"{"max_steps": 300, "batch_rays": 2048, "coarse_points": 32768,
    "coarse_steps": 100, "fine_points": [400000], "fine_at": [0.0], "log_every": 100}"#;

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        // A `static` is never dropped, so a `TempDir` here would leak its folder.
        let root = clipgrasp_query::testing::fresh_fixture_dir(
            &PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("viewer-fixture"),
        )
        .expect("fixture folder");
        let cfg = SynthConfig {
            seed: 3,
            objects: 3,
            views: 30,
            size: 96,
            classes: Some(vec!["can".into(), "mug".into()]),
            samples_per_pixel: 1,
            ..SynthConfig::default()
        };
        let scene = root.join("scene");
        clipgrasp_pipeline::scene::synth_scene(&cfg, &scene, false, &Silent).expect("synth");
        clipgrasp_query::testing::write_bag_of_words_clip(&root.join("bow"), 64, 7)
            .expect("bow clip");
        std::fs::write(root.join("rgb.json"), RGB_CONFIG).expect("config");
        train_rgb(
            &RgbOptions {
                data: Some(scene.join("transforms_train.json")),
                out: root.join("run"),
                budget: Budget {
                    config: Some(root.join("rgb.json")),
                    ..Budget::default()
                },
                ..RgbOptions::default()
            },
            &Silent,
        )
        .expect("train rgb");
        encode(
            &EncodeOptions {
                data: None,
                scene: Some(scene.clone()),
                model: root.join("bow").display().to_string(),
                mode: EncodeMode::Oracle,
                window: WindowParams {
                    stride: 4,
                    ..WindowParams::default()
                },
                dense: DenseParams::default(),
                regions: Default::default(),
                proposer: Default::default(),
                out: root.join("features"),
            },
            &Silent,
        )
        .expect("encode");
        train_feature(
            &FeatureOptions {
                features: root.join("features"),
                out: root.join("run"),
                budget: Budget {
                    max_steps: Some(200),
                    ..Budget::default()
                },
                ..FeatureOptions::default()
            },
            &Silent,
        )
        .expect("train feature");
        let viewer = Viewer::open(&root.join("run"), RenderQuality::Display, None).expect("viewer");
        let server = Server::start(
            viewer,
            &ServeOptions {
                port: 0,
                ..ServeOptions::default()
            },
        )
        .expect("server");
        Fixture {
            gt: read_scene(&scene).expect("scene.json"),
            root,
            server,
        }
    })
}

fn url(path: &str) -> String {
    format!("http://{}{path}", fixture().server.addr())
}

/// Status, content type, headers of interest and body of a request.
struct Reply {
    status: u16,
    content_type: String,
    header: std::collections::HashMap<String, String>,
    body: Vec<u8>,
}

impl Reply {
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "not JSON ({e}): {}",
                String::from_utf8_lossy(&self.body[..self.body.len().min(200)])
            )
        })
    }

    fn error(&self) -> String {
        assert_eq!(self.content_type, "application/json");
        self.json()["error"]
            .as_str()
            .expect("an error message")
            .to_string()
    }
}

fn reply(r: Result<ureq::Response, ureq::Error>) -> Reply {
    let resp = match r {
        Ok(r) => r,
        Err(ureq::Error::Status(_, r)) => r,
        Err(e) => panic!("transport error: {e}"),
    };
    let header = [
        "x-render-ms",
        "x-relevancy-min",
        "x-relevancy-max",
        "x-level",
    ]
    .iter()
    .filter_map(|h| resp.header(h).map(|v| (h.to_string(), v.to_string())))
    .collect();
    let status = resp.status();
    let content_type = resp.content_type().to_string();
    let mut body = Vec::new();
    resp.into_reader()
        .take(64 << 20)
        .read_to_end(&mut body)
        .expect("body");
    Reply {
        status,
        content_type,
        header,
        body,
    }
}

fn get(path: &str) -> Reply {
    reply(ureq::get(&url(path)).call())
}

fn post(path: &str, body: &str) -> Reply {
    reply(
        ureq::post(&url(path))
            .set("Content-Type", "application/json")
            .send_string(body),
    )
}

fn scene() -> serde_json::Value {
    let r = get("/api/scene");
    assert_eq!(r.status, 200);
    r.json()
}

/// The first training camera at `side` pixels, as the page sends it.
fn camera(side: u32) -> serde_json::Value {
    let mut c = scene()["cameras"][0].clone();
    c.as_object_mut().expect("object").remove("name");
    c["width"] = side.into();
    c["height"] = side.into();
    c
}

fn mug_query() -> String {
    let f = fixture();
    let mug =
        f.gt.objects
            .iter()
            .find(|o| o.class == "mug")
            .expect("a mug");
    format!("a {} mug", mug.colour)
}

fn png_size(bytes: &[u8]) -> (u32, u32) {
    let img = image::load_from_memory(bytes).expect("a PNG");
    (img.width(), img.height())
}

#[test]
fn the_api_renders_grounds_and_plans() {
    let s = scene();
    let train =
        clipgrasp_data::load_transforms(&fixture().root.join("scene/transforms_train.json"))
            .expect("transforms");
    assert_eq!(
        s["cameras"].as_array().map(Vec::len),
        Some(train.frames.len())
    );
    assert_eq!(
        (s["features"].as_bool(), s["grasp"].as_bool()),
        (Some(true), Some(true))
    );
    assert_eq!(s["robot"].as_bool(), Some(false));
    assert!(s["levels"].as_array().is_some_and(|l| !l.is_empty()));
    // A plain render at the training camera's pose.
    let cam = camera(64);
    let plain = post(
        "/api/render",
        &serde_json::json!({ "camera": cam }).to_string(),
    );
    assert_eq!(
        (plain.status, plain.content_type.as_str()),
        (200, "image/png")
    );
    assert_eq!(png_size(&plain.body), (64, 64));
    assert!(plain.header.contains_key("x-render-ms"));
    assert!(!plain.header.contains_key("x-relevancy-max"));
    // The query: a box around the mug, points, a level.
    let q = serde_json::json!({ "query": mug_query() });
    let a = post("/api/query", &q.to_string());
    assert_eq!(a.status, 200, "{}", String::from_utf8_lossy(&a.body));
    let a = a.json();
    let d = &a["display"];
    assert!(d["points"].as_array().is_some_and(|p| !p.is_empty()));
    let corners = d["box"].as_array().expect("a box");
    assert_eq!(corners.len(), 8);
    // The grounded box holds the mug's ground-truth centre (within 3 cm).
    let f = fixture();
    let mug =
        f.gt.objects
            .iter()
            .find(|o| o.class == "mug")
            .expect("a mug");
    let c = d["centroid"].as_array().expect("centroid");
    let (lo, hi) = (mug.aabb.min, mug.aabb.max);
    let inside = |p: &[serde_json::Value], margin: f32| {
        (0..3).all(|k| {
            let v = p[k].as_f64().expect("number") as f32;
            v >= lo[k] - margin && v <= hi[k] + margin
        })
    };
    assert!(
        inside(c, 0.01),
        "centroid {c:?} outside the mug's box {lo} {hi}"
    );
    assert_eq!(a["grounding"]["query"], q["query"]);
    // The same render with the query: another image, the relevancy headers.
    let lit = post(
        "/api/render",
        &serde_json::json!({ "camera": cam, "query": q }).to_string(),
    );
    assert_eq!(lit.status, 200);
    assert_eq!(png_size(&lit.body), (64, 64));
    assert_ne!(lit.body, plain.body);
    let hi: f32 = lit.header["x-relevancy-max"].parse().expect("a number");
    let lo: f32 = lit.header["x-relevancy-min"].parse().expect("a number");
    assert!(hi > lo, "{lo} {hi}");
    // A wide view: the overlay is computed at half resolution and upsampled to the size asked.
    let wide = post(
        "/api/render",
        &serde_json::json!({ "camera": camera(240), "query": q }).to_string(),
    );
    assert_eq!(png_size(&wide.body), (240, 240));
    // The grasp: a gripper near the mug and a path.
    let g = post("/api/grasp", &q.to_string());
    assert_eq!(g.status, 200, "{}", String::from_utf8_lossy(&g.body));
    let g = g.json();
    assert!(g["summary"].as_str().is_some_and(|s| s.starts_with("ok: ")));
    assert_eq!(g["display"]["gripper"].as_array().map(Vec::len), Some(4));
    assert!(g["display"]["path"].as_array().is_some_and(|p| p.len() > 2));
    let tcp = g["display"]["tcp"].as_array().expect("tcp");
    assert!(inside(tcp, 0.02), "tcp {tcp:?} not at the mug {lo} {hi}");
    assert_eq!(g["plan"]["frame"], "panda_link0");
    // The page itself.
    let page = get("/");
    assert_eq!(page.status, 200);
    assert!(page.content_type.starts_with("text/html"));
    assert!(String::from_utf8_lossy(&page.body).contains("viewer.js"));
    assert_eq!(get("/assets/viewer.js").status, 200);
    assert_eq!(get("/api/health").json()["ok"], true);
}

#[test]
fn bad_requests_get_a_4xx_with_a_message_and_the_server_keeps_serving() {
    let cam = camera(32);
    let with_pose = |rows: serde_json::Value| {
        let mut c = cam.clone();
        c["world_from_camera"] = rows;
        serde_json::json!({ "camera": c }).to_string()
    };
    let cases: Vec<(&str, String, u16, &str)> = vec![
        ("/api/query", "{not json".into(), 400, "request JSON"),
        ("/api/query", r#"{"query": 3}"#.into(), 400, "request JSON"),
        (
            "/api/query",
            r#"{"query": "a mug", "typo": 1}"#.into(),
            400,
            "unknown field",
        ),
        ("/api/query", r#"{"query": "   "}"#.into(), 400, "empty"),
        (
            "/api/query",
            format!(r#"{{"query": "{}"}}"#, "mug ".repeat(200)),
            400,
            "at most",
        ),
        (
            "/api/query",
            r#"{"query": "a mug", "level": 9}"#.into(),
            400,
            "level 9",
        ),
        (
            "/api/query",
            r#"{"query": "a mug", "opacity": "fog"}"#.into(),
            400,
            "unknown variant",
        ),
        (
            "/api/query",
            format!(r#"{{"query": "{}"}}"#, "x".repeat(70_000)),
            413,
            "over",
        ),
        ("/api/render", "{}".into(), 400, "missing field `camera`"),
        (
            "/api/render",
            with_pose(serde_json::json!([
                [2, 0, 0, 0],
                [0, 1, 0, 0],
                [0, 0, 1, 1],
                [0, 0, 0, 1]
            ])),
            400,
            "not orthonormal",
        ),
        (
            "/api/render",
            with_pose(serde_json::json!([
                [-1, 0, 0, 0],
                [0, 1, 0, 0],
                [0, 0, 1, 1],
                [0, 0, 0, 1]
            ])),
            400,
            "reflection",
        ),
        (
            "/api/render",
            with_pose(serde_json::json!([
                [1, 0, 0, 0],
                [0, 1, 0, 0],
                [0, 0, 1, 1],
                [0, 0, 1, 1]
            ])),
            400,
            "last row",
        ),
        // JSON has no NaN; a number that overflows is refused by the parser.
        (
            "/api/render",
            r#"{"camera": {"world_from_camera": [[1e999, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1],
                [0, 0, 0, 1]], "width": 8, "height": 8, "fov_x_deg": 50}}"#
                .into(),
            400,
            "request JSON",
        ),
        (
            "/api/send",
            r#"{"query": "a mug"}"#.into(),
            503,
            "robot link is off",
        ),
    ];
    for (path, body, status, needle) in &cases {
        let r = post(path, body);
        let e = r.error();
        assert_eq!(
            r.status,
            *status,
            "{path} {}: {e}",
            &body[..body.len().min(80)]
        );
        assert!(e.contains(needle), "{path}: expected {needle:?} in {e:?}");
        assert!(!e.contains('\n'), "one line: {e:?}");
    }
    let mut big = cam.clone();
    big["width"] = 5000.into();
    let r = post(
        "/api/render",
        &serde_json::json!({ "camera": big }).to_string(),
    );
    assert_eq!(r.status, 400);
    assert!(r.error().contains("width and height"), "{}", r.error());
    // Nothing outside the embedded page is served, however the path is spelled.
    for path in [
        "/api/nothing",
        "/../Cargo.toml",
        "/assets/../../Cargo.toml",
        "/%2e%2e/%2e%2e/etc/passwd",
        "/run/rgb_config.json",
        "/rgb.safetensors",
    ] {
        let r = get(path);
        assert_eq!(r.status, 404, "{path}");
        assert!(r.error().contains("not found"), "{path}");
    }
    let r = get("/api/render");
    assert_eq!(r.status, 405);
    assert!(
        r.content_type.starts_with("application/json"),
        "{}",
        r.content_type
    );
    assert_eq!(reply(ureq::post(&url("/")).send_string("")).status, 405);
    // Still serving.
    assert_eq!(get("/api/health").json()["ok"], true);
    let ok = post(
        "/api/query",
        &serde_json::json!({ "query": mug_query() }).to_string(),
    );
    assert_eq!(ok.status, 200);
}

/// Whether one answer of the load is what its request asks for: the status, the content type,
/// a PNG of the size asked or JSON of the right shape.
fn check_answer(kind: usize, side: u32, query: &str, r: &Reply) -> Result<(), String> {
    let want = match kind {
        0 | 1 => (200, "image/png"),
        2 => (200, "application/json"),
        _ => (400, "application/json"),
    };
    if (r.status, r.content_type.as_str()) != want {
        return Err(format!(
            "kind {kind}: {} {} (want {want:?}): {}",
            r.status,
            r.content_type,
            String::from_utf8_lossy(&r.body[..r.body.len().min(120)])
        ));
    }
    let json = || serde_json::from_slice::<serde_json::Value>(&r.body).map_err(|e| e.to_string());
    match kind {
        0 | 1 => {
            let img = image::load_from_memory(&r.body).map_err(|e| format!("not a PNG: {e}"))?;
            if (img.width(), img.height()) != (side, side) {
                return Err(format!("{}x{}, want {side}", img.width(), img.height()));
            }
            if kind == 1 && !r.header.contains_key("x-relevancy-max") {
                return Err("a render with the query without its relevancy range".into());
            }
        }
        2 => {
            let a = json()?;
            if a["grounding"]["query"] != query
                || a["display"]["points"]
                    .as_array()
                    .is_none_or(|p| p.is_empty())
            {
                return Err(format!("not the grounding of {query:?}: {a}"));
            }
        }
        _ => {
            let e = json()?;
            if !e["error"]
                .as_str()
                .is_some_and(|m| m.contains("request JSON"))
            {
                return Err(format!("not the parse error: {e}"));
            }
        }
    }
    Ok(())
}

/// The end of the head of a raw HTTP answer and its Content-Length.
fn head_of(raw: &[u8]) -> Option<(usize, Option<usize>)> {
    let end = raw.windows(4).position(|w| w == b"\r\n\r\n")? + 4;
    let head = String::from_utf8_lossy(&raw[..end]).to_ascii_lowercase();
    let len = head
        .lines()
        .find_map(|l| l.strip_prefix("content-length:"))
        .and_then(|v| v.trim().parse().ok());
    Some((end, len))
}

/// The load of `bench/viewer_load.sh` (which times it and watches the server's memory), held
/// to what does not depend on the machine's speed: 8 clients, each a fixed number of rounds of
/// a 48 px render, a 128 px render with the query, the query and a malformed query, all while
/// a slow reader holds a 512 px answer, at most half read; every answer well-formed, and the
/// slow reader, once the clients are done, gets all its bytes.
#[test]
fn eight_clients_and_a_slow_reader_all_get_well_formed_answers() {
    const CLIENTS: usize = 8;
    const ROUNDS: usize = 2;
    let _ = fixture();
    let text = mug_query();
    let q = serde_json::json!({ "query": text });
    let small = serde_json::json!({ "camera": camera(48) }).to_string();
    let full = serde_json::json!({ "camera": camera(128), "query": q }).to_string();
    // The slow reader: asks for a large image and reads 256 bytes every 100 ms, never past
    // half of the body while the clients run; then the rest.
    let addr = fixture().server.addr();
    let big = serde_json::json!({ "camera": camera(512) }).to_string();
    let clients_done = Arc::new(AtomicBool::new(false));
    let (started, answer_started) = std::sync::mpsc::channel::<()>();
    let slow = {
        let clients_done = clients_done.clone();
        std::thread::spawn(move || {
            let mut s = TcpStream::connect(addr).expect("connect");
            write!(
                s,
                "POST /api/render HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nConnection: close\r\nContent-Length: {}\r\n\r\n{big}",
                big.len()
            )
            .expect("send");
            let (mut raw, mut buf, mut limit) = (Vec::new(), [0u8; 256], None);
            while !clients_done.load(Ordering::Acquire) {
                if limit.is_none_or(|l| raw.len() < l) {
                    let n = s.read(&mut buf).expect("read");
                    assert!(n > 0, "the answer ended early: {} bytes", raw.len());
                    raw.extend_from_slice(&buf[..n]);
                    if limit.is_none() {
                        if let Some((end, len)) = head_of(&raw) {
                            limit = Some(end + len.unwrap_or(0) / 2);
                            started.send(()).expect("signal");
                        }
                    }
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            let pending = raw.len();
            s.read_to_end(&mut raw).expect("the rest of the answer");
            (pending, raw)
        })
    };
    // The clients start once the slow reader's answer has.
    answer_started
        .recv()
        .expect("the slow reader got the head of its answer");
    let clients: Vec<_> = (0..CLIENTS)
        .map(|i| {
            let (small, full, q, text) = (small.clone(), full.clone(), q.to_string(), text.clone());
            std::thread::spawn(move || {
                let mut failures = Vec::new();
                for k in i..i + 4 * ROUNDS {
                    let (r, side) = match k % 4 {
                        0 => (post("/api/render", &small), 48),
                        1 => (post("/api/render", &full), 128),
                        2 => (post("/api/query", &q), 0),
                        _ => (post("/api/query", "{broken"), 0),
                    };
                    if let Err(e) = check_answer(k % 4, side, &text, &r) {
                        failures.push(e);
                    }
                }
                failures
            })
        })
        .collect();
    let failures: Vec<String> = clients
        .into_iter()
        .flat_map(|c| c.join().expect("client"))
        .collect();
    clients_done.store(true, Ordering::Release);
    let (pending, raw) = slow.join().expect("slow reader");
    eprintln!(
        "load: {} answers to {CLIENTS} clients, {} wrong; the slow reader had {pending} of its {} bytes when they were done",
        CLIENTS * ROUNDS * 4,
        failures.len(),
        raw.len()
    );
    assert!(
        failures.is_empty(),
        "{} of {} answers wrong: {:?}",
        failures.len(),
        CLIENTS * ROUNDS * 4,
        &failures[..failures.len().min(5)]
    );
    // The slow reader: its answer was half taken while the clients were served, and whole now.
    let (end, len) = head_of(&raw).expect("an HTTP head");
    let head = String::from_utf8_lossy(&raw[..end]).to_ascii_lowercase();
    assert!(head.starts_with("http/1.1 200"), "{head}");
    assert!(head.contains("content-type: image/png"), "{head}");
    let body = &raw[end..];
    assert_eq!(len, Some(body.len()), "{head}");
    assert!(pending < raw.len(), "{pending} of {} bytes", raw.len());
    assert_eq!(png_size(body), (512, 512));
    assert_eq!(get("/api/health").json()["ok"], true);
}

fn browser_env() -> Option<(PathBuf, PathBuf)> {
    let chromium = std::env::var_os("CLIPGRASP_CHROMIUM").map(PathBuf::from)?;
    let playwright = std::env::var_os("CLIPGRASP_PLAYWRIGHT").map(PathBuf::from)?;
    Some((chromium, playwright))
}

#[test]
fn the_page_works_in_a_real_browser() {
    let Some((chromium, playwright)) = browser_env() else {
        // CI sources .ci/browser-setup.sh, which sets both and CLIPGRASP_REQUIRE_BROWSER=1.
        assert!(
            std::env::var_os("CLIPGRASP_REQUIRE_BROWSER").is_none(),
            "CLIPGRASP_REQUIRE_BROWSER is set but CLIPGRASP_CHROMIUM / CLIPGRASP_PLAYWRIGHT are not"
        );
        eprintln!("skipped: no browser (source .ci/browser-setup.sh to run it)");
        return;
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser/viewer_test.cjs");
    let out = std::process::Command::new("node")
        .arg(&script)
        .arg(url("/"))
        .arg(mug_query())
        .env("CLIPGRASP_CHROMIUM", &chromium)
        .env("CLIPGRASP_PLAYWRIGHT", &playwright)
        .output()
        .expect("run node");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stdout}");
    assert!(
        out.status.success(),
        "browser test failed: {stderr}\n{stdout}"
    );
    let _ = fixture().root.as_path();
}

/// A robot link that records what it is sent and answers as the node would.
struct Recording(Arc<std::sync::Mutex<Vec<String>>>);

impl clipgrasp_viewer::RobotLink for Recording {
    fn send(&self, message: &str) -> Result<String, clipgrasp_viewer::ViewerError> {
        self.0.lock().expect("lock").push(message.to_string());
        if message.contains("banana") {
            return Err(clipgrasp_viewer::ViewerError::Robot(
                "no status from the node within 30 s".into(),
            ));
        }
        Ok("ok: recorded".into())
    }
}

#[test]
fn send_to_robot_goes_through_the_robot_link() {
    let sent = Arc::new(std::sync::Mutex::new(Vec::new()));
    let viewer = Viewer::open(
        &fixture().root.join("run"),
        RenderQuality::Display,
        Some(Box::new(Recording(sent.clone()))),
    )
    .expect("viewer");
    let server = Server::start(
        viewer,
        &ServeOptions {
            port: 0,
            ..ServeOptions::default()
        },
    )
    .expect("server");
    let at = |p: &str| format!("http://{}{p}", server.addr());
    assert_eq!(
        reply(ureq::get(&at("/api/scene")).call()).json()["robot"],
        true
    );
    let r = reply(
        ureq::post(&at("/api/send"))
            .send_string(r#"{"query": " the handle of a mug ", "within": "a mug", "level": 1}"#),
    );
    assert_eq!(r.status, 200);
    assert_eq!(r.json()["status"], "ok: recorded");
    let r = reply(ureq::post(&at("/api/send")).send_string(r#"{"query": "a banana"}"#));
    assert_eq!(r.status, 503);
    assert!(r.error().contains("no status"), "{}", r.error());
    let sent = sent.lock().expect("lock").clone();
    assert_eq!(sent.len(), 2);
    // The node's query message (`clipgrasp_pipeline::query::Query`), texts trimmed.
    let m = clipgrasp_pipeline::query::Query::parse(&sent[0], &[]).expect("the node parses it");
    assert_eq!(m.text, "the handle of a mug");
    assert_eq!((m.within.as_deref(), m.level), (Some("a mug"), Some(1)));
}
