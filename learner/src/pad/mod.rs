//! The sketch pad (`s2s-learner pad`): a person draws the path on the two
//! camera views in a browser, previews what the generator makes of it, and
//! records the demos through the controller.
//!
//! One offline page (HTML, JS and CSS embedded in the binary, no external
//! asset) served by axum on tokio, on `127.0.0.1:8765` unless `--listen`
//! says otherwise:
//!
//! * the two sketch views side by side, each over its camera image
//!   (`--images DIR`: `DIR/<camera>.png`, re-read on every request, so the
//!   simulator's snapshots — rewritten at start and on every scene reset —
//!   or a real camera's latest frame show as they are; no image: a black
//!   canvas of the camera's size);
//! * drawing with pointer events (mouse, pen, touch), one stroke per view,
//!   the start (green) and end (red) dots and the path colour (yellow, or
//!   green→yellow→red when the model was trained with `gradient`) as the
//!   rasteriser draws them; undo, clear; save/load in the user-sketch JSON
//!   format (`learner/FORMATS.md`), validated by [`crate::generator::sketch`];
//! * **generate**: the model's m trajectories ([`preview`]: exactly
//!   `s2s-learner generate --sketch` with the same options, end-point
//!   anchoring included), projected onto both views, with their 3D spread and
//!   their start/end error against the triangulated dots;
//! * **record demos** (after a confirmation): the trajectories executed by a
//!   child `s2s-learner collect run` ([`record`]), so the demo files are the
//!   ones `collect run` writes; **stop** sends it SIGINT (the controller then
//!   holds the arm). The controller's state (hold/servo/fault, fault and limit
//!   flags) streams to the page as server-sent events ([`live`]). The page
//!   can never clear a fault or change a limit: it sends the controller no
//!   command of its own, and a fault shows the operator's way out,
//!   `s2s-controller ctl clear-fault`.
//!
//! # Layout
//! * [`preview`] — sketch → trajectories, overlays, spread and end errors.
//! * [`live`] — a thread reading the controller's status and step records.
//! * [`record`] — the `collect run` child: start, stop, outcome.
//! * [`server`] — the HTTP routes and the embedded page (`pad/assets/`).
pub mod live;
pub mod preview;
pub mod record;
pub mod server;

use std::net::SocketAddr;
use std::path::PathBuf;

/// What the pad serves, generates with and records with (see `s2s-learner pad --help`).
#[derive(Debug, Clone)]
pub struct PadOptions {
    /// Address to serve the page on.
    pub listen: SocketAddr,
    /// Folder of the camera images, `<camera>.png` per sketch view (the simulator's
    /// `--out-dir`, or where the real cameras' frames are saved).
    pub images: Option<PathBuf>,
    /// calibration.json (default: `<images>/calibration.json` where it exists, else the
    /// stand-in calibration).
    pub calibration: Option<PathBuf>,
    /// Generator model folder (default: the shipped `learner/models/sim-reach-v1`).
    pub model: Option<PathBuf>,
    /// Output folder: `sketch.json`, `generated.json`, `demos-NNN/`.
    pub out: PathBuf,
    /// A sketch JSON to start with (the page's "load" reads `<out>/sketch.json` once one is
    /// saved).
    pub sketch: Option<PathBuf>,
    /// Generation: options of `s2s-learner generate`.
    pub generation: preview::GenOptions,
    /// Controller namespace (iceoryx2 services `<ns>/…`); without it the pad only draws and
    /// previews.
    pub namespace: Option<String>,
    /// Demo recording: options handed to `s2s-learner collect run`.
    pub collect: record::CollectOptions,
}

/// The shipped generator, trained for the simulator's cameras.
pub fn shipped_model() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/sim-reach-v1")
}

/// Errors of the sketch pad.
#[derive(Debug, thiserror::Error)]
pub enum PadError {
    /// A learner file error (calibration, model, sketch, I/O).
    #[error(transparent)]
    Learner(#[from] crate::LearnerError),
    /// Bad input, with what was wrong.
    #[error("{0}")]
    Invalid(String),
    /// The controller watcher's thread could not start.
    #[error("cannot start the pad-live thread: {0}")]
    Thread(std::io::Error),
    /// The HTTP server could not start.
    #[error("serve {addr}: {source}")]
    Serve {
        /// The address.
        addr: SocketAddr,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
}

/// Runs the pad until SIGINT/SIGTERM (Ctrl-C).
pub fn main(args: PadOptions) -> Result<(), PadError> {
    let state = server::AppState::open(&args)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|source| PadError::Serve {
            addr: args.listen,
            source,
        })?;
    rt.block_on(server::serve(args.listen, state))
}
