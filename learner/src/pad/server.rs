//! The HTTP side of the pad (axum): the embedded page and its JSON API.
//!
//! | route | what |
//! |---|---|
//! | `GET /` | the page (`assets/index.html`, with `pad.js`, `pad.css`) |
//! | `GET /api/config` | the views (name, size, image?), the model's style, problems found at start |
//! | `GET /api/image/{view}` | `<images>/<camera>.png`, read now |
//! | `GET /api/sketch` | the saved `<out>/sketch.json` (else `--sketch`) |
//! | `POST /api/sketch` | validate and save a sketch (user-sketch JSON) |
//! | `POST /api/validate` | validate only (a file the page loads) |
//! | `POST /api/dot` | `{camera, points, dot: "start"\|"end", to: [u, v]}`: the stroke with that dot moved onto `to` ([`move_dot`]; the magnifier's click) |
//! | `POST /api/generate` | sketch → [`Preview`](super::preview::Preview); writes `<out>/generated.json` |
//! | `POST /api/record` | `{id, confirm: true}`: run `collect run` on generation `id` |
//! | `POST /api/stop` | SIGINT to the running `collect run` |
//! | `GET /api/events` | server-sent events: `{controller, record}` on every change |
//!
//! Every refusal is a 4xx with `{"error": "<what was wrong>"}` and changes
//! nothing on disk.
use super::live::{self, Live};
use super::preview::{self, GenOptions};
use super::record::{self, CollectOptions, Recorder};
use super::{PadError, PadOptions};
use crate::formats::sketch::SketchFile;
use crate::generator::model::Generator;
use crate::generator::sketch::{DOT_ZOOM, Dot, move_dot};
use crate::support::camera::Calibration;
use axum::extract::{Path as UrlPath, State};
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::json;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::watch;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::WatchStream;

const INDEX_HTML: &str = include_str!("assets/index.html");
const PAD_JS: &str = include_str!("assets/pad.js");
const PAD_CSS: &str = include_str!("assets/pad.css");

/// The last successful generation (what "record demos" executes).
struct Generated {
    id: u64,
    sketch: String,
    file: String,
    m: usize,
}

/// Everything the routes share.
pub struct AppState {
    cal: Calibration,
    cal_name: String,
    model: Mutex<(tch::nn::VarStore, Generator)>,
    model_dir: PathBuf,
    problems: Vec<String>,
    images: Option<PathBuf>,
    out: PathBuf,
    gen_opts: GenOptions,
    initial_sketch: Option<SketchFile>,
    namespace: Option<String>,
    collect: CollectOptions,
    exe: PathBuf,
    live: watch::Receiver<Live>,
    recorder: Recorder,
    last: Mutex<Option<Generated>>,
    next_id: Mutex<u64>,
}

type Shared = Arc<AppState>;

fn learner_io(p: &std::path::Path) -> impl FnOnce(std::io::Error) -> PadError + '_ {
    move |source| {
        PadError::Learner(crate::LearnerError::Io {
            path: p.to_path_buf(),
            source,
        })
    }
}

impl AppState {
    /// Loads the calibration, the model and the starting sketch; starts the
    /// controller watcher. A model trained for other cameras, or images of
    /// another size than the calibration's, do not stop the pad: they are
    /// shown on the page (and generation is refused with the reason).
    pub fn open(a: &PadOptions) -> Result<Shared, PadError> {
        preview::validate(&a.generation)?;
        let cal_path = a.calibration.clone().or_else(|| {
            a.images
                .as_ref()
                .map(|d| d.join("calibration.json"))
                .filter(|p| p.is_file())
        });
        let (cal, cal_name) = match &cal_path {
            Some(p) => (
                Calibration::load(p).map_err(crate::support::error::LearnerError::from)?,
                p.display().to_string(),
            ),
            None => (
                Calibration::default_ur3e(),
                "the stand-in calibration".to_string(),
            ),
        };
        let model_dir = a.model.clone().unwrap_or_else(super::shipped_model);
        let (vs, g) = Generator::load(&model_dir)?;
        let mut problems = Vec::new();
        if let Err(e) = g.cfg.check_calibration(&cal, &cal_name) {
            problems.push(format!("model {}: {e}", model_dir.display()));
        }
        if let Some(dir) = &a.images {
            for c in cal.sketch_views() {
                let p = dir.join(format!("{}.png", c.name));
                match crate::generator::raster::read_png(&p) {
                    Ok((w, h, _)) if (w, h) != (c.width as usize, c.height as usize) => problems
                        .push(format!(
                            "{}: a {w}x{h} image, but camera {:?} is {}x{} in {cal_name}",
                            p.display(),
                            c.name,
                            c.width,
                            c.height
                        )),
                    _ => {}
                }
            }
        }
        let initial_sketch = a.sketch.as_deref().map(SketchFile::load).transpose()?;
        std::fs::create_dir_all(&a.out).map_err(learner_io(&a.out))?;
        let exe =
            std::env::current_exe().map_err(learner_io(std::path::Path::new("/proc/self/exe")))?;
        for p in &problems {
            tracing::warn!("{p}");
        }
        Ok(Arc::new(AppState {
            cal,
            cal_name,
            model: Mutex::new((vs, g)),
            model_dir,
            problems,
            images: a.images.clone(),
            out: a.out.clone(),
            gen_opts: a.generation.clone(),
            initial_sketch,
            namespace: a.namespace.clone(),
            collect: a.collect.clone(),
            exe,
            live: live::start(a.namespace.clone())?,
            recorder: Recorder::default(),
            last: Mutex::new(None),
            next_id: Mutex::new(0),
        }))
    }
}

/// A refusal: 400 (or `code`) with `{"error": …}`.
struct Refused(StatusCode, String);

impl IntoResponse for Refused {
    fn into_response(self) -> Response {
        (self.0, Json(json!({ "error": self.1 }))).into_response()
    }
}

impl From<PadError> for Refused {
    fn from(e: PadError) -> Self {
        Refused(StatusCode::BAD_REQUEST, e.to_string())
    }
}

fn bad(msg: impl Into<String>) -> Refused {
    Refused(StatusCode::BAD_REQUEST, msg.into())
}

/// Parses a request body as a user sketch, naming what is wrong.
fn parse_sketch(body: &str) -> Result<SketchFile, Refused> {
    let f: SketchFile =
        serde_json::from_str(body).map_err(|e| bad(format!("not a sketch JSON: {e}")))?;
    if f.views.iter().all(|v| v.points.is_empty()) {
        return Err(bad(
            "nothing drawn: draw one stroke in each of the two views",
        ));
    }
    Ok(f)
}

/// The router (public so that tests can serve it on their own listener).
pub fn router(state: Shared) -> Router {
    Router::new()
        .route("/", get(|| async { Html(INDEX_HTML) }))
        .route(
            "/pad.js",
            get(|| async { ([(header::CONTENT_TYPE, "text/javascript")], PAD_JS) }),
        )
        .route(
            "/pad.css",
            get(|| async { ([(header::CONTENT_TYPE, "text/css")], PAD_CSS) }),
        )
        .route("/api/config", get(config))
        .route("/api/image/{view}", get(image))
        .route("/api/sketch", get(get_sketch).post(save_sketch))
        .route("/api/validate", post(validate))
        .route("/api/dot", post(place_dot))
        .route("/api/generate", post(generate))
        .route("/api/record", post(record_start))
        .route("/api/stop", post(record_stop))
        .route("/api/events", get(events))
        .with_state(state)
}

/// Serves the pad on `addr` until SIGINT/SIGTERM.
pub async fn serve(addr: SocketAddr, state: Shared) -> Result<(), PadError> {
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|source| PadError::Serve { addr, source })?;
    let local = listener
        .local_addr()
        .map_err(|source| PadError::Serve { addr, source })?;
    if !local.ip().is_loopback() {
        tracing::warn!("the pad is reachable from the network on {local} (--listen)");
    }
    // The ready line tests and people wait for.
    println!("s2s-learner pad ready: http://{local}/");
    let recorder = state.recorder.clone();
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(|source| PadError::Serve { addr, source })?;
    // Not a graceful shutdown: the pages' event streams never end on their
    // own; dropping the server closes them.
    tokio::select! {
        r = axum::serve(listener, router(state)) => r.map_err(|source| PadError::Serve { addr, source })?,
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    // A running recording stops with the pad (SIGINT: the controller holds).
    if recorder.stop().is_ok() {
        for _ in 0..100 {
            if !recorder.state().running {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    Ok(())
}

async fn config(State(s): State<Shared>) -> impl IntoResponse {
    let g = s.model.lock().unwrap_or_else(|e| e.into_inner());
    let views: Vec<_> = s
        .cal
        .sketch_views()
        .iter()
        .map(|c| {
            json!({
                "camera": c.name, "width": c.width, "height": c.height,
                "image": s.images.as_ref().is_some_and(|d| d.join(format!("{}.png", c.name)).is_file()),
            })
        })
        .collect();
    Json(json!({
        "views": views,
        "gradient": g.1.cfg.gradient,
        "model": s.model_dir.display().to_string(),
        "calibration": s.cal_name,
        "fingerprint": s.cal.fingerprint(),
        "problems": s.problems,
        "namespace": s.namespace,
        "m": s.gen_opts.m,
        "anchor": s.gen_opts.anchor,
        "dot_zoom": DOT_ZOOM,
        "out": s.out.display().to_string(),
    }))
}

async fn image(State(s): State<Shared>, UrlPath(view): UrlPath<usize>) -> Response {
    let Some(cam) = s.cal.sketch_views().get(view).map(|c| c.name.clone()) else {
        return Refused(
            StatusCode::NOT_FOUND,
            format!("no view {view}: views are 0 and 1"),
        )
        .into_response();
    };
    let Some(dir) = &s.images else {
        return Refused(StatusCode::NOT_FOUND, "no --images folder".into()).into_response();
    };
    let p = dir.join(format!("{cam}.png"));
    match std::fs::read(&p) {
        Ok(bytes) => (
            [
                (header::CONTENT_TYPE, "image/png"),
                (header::CACHE_CONTROL, "no-store"),
            ],
            bytes,
        )
            .into_response(),
        Err(e) => Refused(StatusCode::NOT_FOUND, format!("{}: {e}", p.display())).into_response(),
    }
}

async fn get_sketch(State(s): State<Shared>) -> Response {
    let p = s.out.join("sketch.json");
    match SketchFile::load(&p) {
        Ok(f) => Json(f).into_response(),
        Err(_) => match &s.initial_sketch {
            Some(f) => Json(f.clone()).into_response(),
            None => Refused(
                StatusCode::NOT_FOUND,
                format!("no sketch saved yet ({} does not exist)", p.display()),
            )
            .into_response(),
        },
    }
}

async fn validate(State(s): State<Shared>, body: String) -> Result<Response, Refused> {
    let f = parse_sketch(&body)?;
    f.validate(&s.cal).map_err(|e| bad(e.to_string()))?;
    Ok(Json(f).into_response())
}

/// `POST /api/dot`: one stroke and where its start or end dot goes.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DotRequest {
    camera: String,
    points: Vec<[f64; 2]>,
    dot: Dot,
    to: [f64; 2],
}

async fn place_dot(State(s): State<Shared>, body: String) -> Result<Response, Refused> {
    let r: DotRequest = serde_json::from_str(&body).map_err(|e| {
        bad(format!(
            "not a dot request ({{camera, points, dot: \"start\"|\"end\", to: [u, v]}}): {e}"
        ))
    })?;
    let Some(cam) = s
        .cal
        .sketch_views()
        .into_iter()
        .find(|c| c.name == r.camera)
    else {
        return Err(bad(format!(
            "{:?} is not a sketch view (views are {:?} and {:?})",
            r.camera,
            s.cal.sketch_views()[0].name,
            s.cal.sketch_views()[1].name
        )));
    };
    if r.points.is_empty() {
        return Err(bad(format!(
            "view {:?} has no stroke: draw one before placing its dots",
            r.camera
        )));
    }
    let (w, h) = (cam.width as f64 - 0.5, cam.height as f64 - 0.5);
    let inside = |p: [f64; 2]| {
        p[0].is_finite()
            && p[1].is_finite()
            && p[0] >= -0.5
            && p[1] >= -0.5
            && p[0] <= w
            && p[1] <= h
    };
    if !inside(r.to) {
        return Err(bad(format!(
            "the dot ({}, {}) lies outside the {}x{} image of {:?}",
            r.to[0], r.to[1], cam.width, cam.height, r.camera
        )));
    }
    if let Some(i) = r.points.iter().position(|p| !inside(*p)) {
        return Err(bad(format!(
            "view {:?}: point {i} ({}, {}) lies outside the {}x{} image",
            r.camera, r.points[i][0], r.points[i][1], cam.width, cam.height
        )));
    }
    let mut points = r.points;
    move_dot(&mut points, r.dot, r.to);
    // A tail pulled across the border is kept inside the image.
    for p in points.iter_mut() {
        p[0] = p[0].clamp(-0.5, w);
        p[1] = p[1].clamp(-0.5, h);
    }
    Ok(Json(json!({ "points": points })).into_response())
}

async fn save_sketch(State(s): State<Shared>, body: String) -> Result<Response, Refused> {
    let f = parse_sketch(&body)?;
    f.validate(&s.cal).map_err(|e| bad(e.to_string()))?;
    let p = s.out.join("sketch.json");
    let text = serde_json::to_string_pretty(&f).map_err(|e| bad(e.to_string()))?;
    write_atomic(&p, &text).map_err(Refused::from)?;
    Ok(Json(json!({ "saved": p.display().to_string() })).into_response())
}

fn write_atomic(p: &std::path::Path, text: &str) -> Result<(), PadError> {
    let tmp = p.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(learner_io(&tmp))?;
    std::fs::rename(&tmp, p).map_err(learner_io(p))
}

async fn generate(State(s): State<Shared>, body: String) -> Result<Response, Refused> {
    let f = parse_sketch(&body)?;
    let s2 = s.clone();
    let preview = tokio::task::spawn_blocking(move || {
        let g = s2.model.lock().unwrap_or_else(|e| e.into_inner());
        preview::generate(&g.1, &s2.cal, &s2.cal_name, &f, &s2.gen_opts).map(|p| (p, f))
    })
    .await
    .map_err(|e| Refused(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))??;
    let (p, f) = preview;
    let file_text = serde_json::to_string_pretty(&p.file).map_err(|e| bad(e.to_string()))?;
    let sketch_text = serde_json::to_string_pretty(&f).map_err(|e| bad(e.to_string()))?;
    write_atomic(&s.out.join("generated.json"), &file_text)?;
    let id = {
        let mut n = s.next_id.lock().unwrap_or_else(|e| e.into_inner());
        *n += 1;
        *n
    };
    *s.last.lock().unwrap_or_else(|e| e.into_inner()) = Some(Generated {
        id,
        sketch: sketch_text,
        file: file_text,
        m: p.file.trajectories.len(),
    });
    let mut v = serde_json::to_value(&p).map_err(|e| bad(e.to_string()))?;
    v["id"] = json!(id);
    v["written"] = json!(s.out.join("generated.json").display().to_string());
    Ok(Json(v).into_response())
}

#[derive(Deserialize)]
struct RecordReq {
    id: u64,
    #[serde(default)]
    confirm: bool,
}

async fn record_start(
    State(s): State<Shared>,
    Json(r): Json<RecordReq>,
) -> Result<Response, Refused> {
    if !r.confirm {
        return Err(bad(
            "recording moves the arm: confirm it first (\"confirm\": true)",
        ));
    }
    let Some(ns) = s.namespace.clone() else {
        return Err(bad(
            "the pad was started without --namespace: there is no controller to record with",
        ));
    };
    let live = s.live.borrow().clone();
    if !live.running {
        return Err(bad(live.message.unwrap_or_else(|| {
            format!("the controller on namespace {ns:?} is not running")
        })));
    }
    if let Some(w) = &live.way_out {
        return Err(bad(format!(
            "the controller is in {}: {w}",
            live.state.as_deref().unwrap_or("fault")
        )));
    }
    let (sketch, file, m) = {
        let last = s.last.lock().unwrap_or_else(|e| e.into_inner());
        match &*last {
            Some(g) if g.id == r.id => (g.sketch.clone(), g.file.clone(), g.m),
            Some(g) => {
                return Err(bad(format!(
                    "generation {} is not the latest ({}): generate again and look at the preview",
                    r.id, g.id
                )));
            }
            None => return Err(bad("nothing generated yet: press generate first")),
        }
    };
    let threads = tch::get_num_threads();
    let st = s.recorder.start(
        |dir| record::collect_command(&s.exe, &ns, dir, &s.collect, threads),
        &s.out,
        &sketch,
        &file,
        m,
    )?;
    Ok(Json(st).into_response())
}

async fn record_stop(State(s): State<Shared>) -> Result<Response, Refused> {
    Ok(Json(s.recorder.stop()?).into_response())
}

async fn events(
    State(s): State<Shared>,
) -> Sse<impl tokio_stream::Stream<Item = Result<Event, std::convert::Infallible>>> {
    // One small task per page: the controller's state and the recorder's,
    // sampled every 100 ms, sent when they change.
    let (tx, rx) = watch::channel(String::new());
    let live = s.live.clone();
    let recorder = s.recorder.clone();
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        loop {
            tokio::select! {
                _ = tick.tick() => {}
                _ = tx.closed() => return,
            }
            let msg =
                json!({ "controller": &*live.borrow(), "record": recorder.state() }).to_string();
            tx.send_if_modified(|cur| {
                if *cur != msg {
                    *cur = msg;
                    true
                } else {
                    false
                }
            });
        }
    });
    let stream = WatchStream::from_changes(rx).map(|m| Ok(Event::default().data(m)));
    Sse::new(stream).keep_alive(KeepAlive::default())
}
