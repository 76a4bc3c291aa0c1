//! clipgrasp-viewer: the interactive web viewer of one trained run (`clipgrasp serve`).
//!
//! As nerfstudio's viewer does for LERF and F3RM, the browser owns an orbit camera and the
//! server renders the fields at the pose it sends; a text box grounds a phrase, the relevancy
//! is blended over the render and the grounded points, box and grasp are drawn in 3D over it.
//! The page (`assets/`) is embedded in the binary: no CDN, no file served from disk. The JSON
//! API it calls is documented in `docs/viewer.md` and usable from scripts.
//!
//! Layers: [`state::Viewer`] holds the run and does the work as blocking functions;
//! [`router`] is the HTTP layer (axum) that parses and checks requests, runs the work on
//! tokio's blocking pool under limits of concurrent jobs, and answers errors as JSON with a
//! 4xx code; [`Server`] binds and runs it on its own runtime.

mod assets;
pub mod display;
mod http;
pub mod state;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

pub use http::router;
pub use state::{CameraJson, Viewer};

/// Why the viewer could not start.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    #[error("cannot load the run {run}: {cause}")]
    Load {
        run: PathBuf,
        cause: Box<clipgrasp_pipeline::PipelineError>,
    },
    /// The robot link's failure (the ROS client's message).
    #[error("{0}")]
    Robot(String),
    #[error("cannot listen on {addr}: {cause}")]
    Bind { addr: String, cause: std::io::Error },
    #[error("the viewer's runtime failed: {0}")]
    Runtime(std::io::Error),
}

/// An API error: the HTTP status and a one-line message (`{"error": message}`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ApiError {
    pub status: u16,
    pub message: String,
}

impl ApiError {
    /// 400: malformed or invalid input.
    pub fn bad(m: impl Into<String>) -> Self {
        Self {
            status: 400,
            message: m.into(),
        }
    }
    /// 422: a valid request the run cannot answer.
    pub fn unprocessable(m: impl Into<String>) -> Self {
        Self {
            status: 422,
            message: m.into(),
        }
    }
    /// 500: a fault of the server.
    pub fn internal(m: impl Into<String>) -> Self {
        Self {
            status: 500,
            message: m.into(),
        }
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({})", self.message, self.status)
    }
}

impl std::error::Error for ApiError {}

/// Sends a query message to the robot (the ROS node's `/clipgrasp/query`) and returns the
/// node's status line; the error is one line.
pub trait RobotLink: Send + Sync {
    fn send(&self, message: &str) -> Result<String, ViewerError>;
}

/// Where to listen and how much work to run at once.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// Host to bind (`127.0.0.1` unless the user asks for more).
    pub host: String,
    /// Port (0: any free port; [`Server::addr`] says which).
    pub port: u16,
    /// Renders run at once (the others wait their turn), and as many queries, grasps and sends
    /// besides; 0: one per core.
    pub jobs: usize,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".into(),
            port: 8080,
            jobs: 0,
        }
    }
}

/// A running server (its own tokio runtime on a thread).
pub struct Server {
    addr: SocketAddr,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<Result<(), ViewerError>>>,
}

impl Server {
    /// Binds `opts.host:opts.port` and serves `viewer` until [`Server::stop`] or drop.
    pub fn start(viewer: Viewer, opts: &ServeOptions) -> Result<Server, ViewerError> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("viewer-http")
            .enable_all()
            .build()
            .map_err(ViewerError::Runtime)?;
        let addr = format!("{}:{}", opts.host, opts.port);
        let listener = rt
            .block_on(tokio::net::TcpListener::bind(&addr))
            .map_err(|cause| ViewerError::Bind {
                addr: addr.clone(),
                cause,
            })?;
        let local = listener
            .local_addr()
            .map_err(|cause| ViewerError::Bind { addr, cause })?;
        let jobs = if opts.jobs == 0 {
            std::thread::available_parallelism().map_or(2, |n| n.get())
        } else {
            opts.jobs
        };
        let app = router(Arc::new(viewer), jobs);
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("viewer".into())
            .spawn(move || {
                rt.block_on(async move {
                    axum::serve(listener, app)
                        .with_graceful_shutdown(async move {
                            let _ = rx.await;
                        })
                        .await
                        .map_err(ViewerError::Runtime)
                })
            })
            .map_err(ViewerError::Runtime)?;
        Ok(Server {
            addr: local,
            shutdown: Some(tx),
            thread: Some(thread),
        })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Serves until the process gets Ctrl-C (SIGINT) or SIGTERM.
    pub fn wait_for_signal(mut self) -> Result<(), ViewerError> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(ViewerError::Runtime)?;
        rt.block_on(async {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    .map_err(ViewerError::Runtime)?;
            tokio::select! {
                r = tokio::signal::ctrl_c() => r.map_err(ViewerError::Runtime),
                _ = term.recv() => Ok(()),
            }
        })?;
        self.stop()
    }

    /// Stops accepting, lets requests in flight finish, joins the server thread.
    pub fn stop(&mut self) -> Result<(), ViewerError> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(ViewerError::Runtime(std::io::Error::other(
                "the server thread panicked",
            ))),
            None => Ok(()),
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}
