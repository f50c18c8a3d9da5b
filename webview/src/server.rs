//! [`ViewServer`]: serves the page, the scene and the take over HTTP, and live frames over a
//! WebSocket, from a thread of its own, so the caller's loop only hands it frames
//! ([`ViewServer::publish`], which never blocks).
//!
//! Memory is bounded whatever pages do: each page's socket holds at most [`QUEUE`] frames, and a
//! page that reads slower than frames come skips the older ones (counted); what a page sends is
//! read, limited to [`MAX_PAGE_MESSAGE`] bytes, dropped and counted by reason.

use crate::assets;
use crate::scene::{Frame, Scene, Take};
use crate::ViewError;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use std::collections::BTreeMap;
use std::fmt;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use tokio::sync::{broadcast, oneshot};

/// Frames a page's socket may fall behind by before it skips to the newest.
pub const QUEUE: usize = 8;

/// The largest message a page may send; the page sends none, so anything is dropped.
pub const MAX_PAGE_MESSAGE: usize = 4096;

/// What the view counts.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ViewStats {
    /// Pages connected now.
    pub pages: u64,
    /// Pages that ever connected.
    pub pages_total: u64,
    /// Frames published.
    pub frames_published: u64,
    /// Frame messages sent, summed over pages.
    pub frames_sent: u64,
    /// Frames pages skipped because they read slower than frames came.
    pub frames_skipped: u64,
    /// What pages sent, dropped, by reason.
    pub dropped: BTreeMap<&'static str, u64>,
}

impl ViewStats {
    fn count_dropped(&mut self, reason: &'static str) {
        *self.dropped.entry(reason).or_default() += 1;
    }

    /// Everything pages sent that was dropped.
    pub fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }
}

impl fmt::Display for ViewStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = if self.pages == 1 { "" } else { "s" };
        write!(f, "view: {} page{s}, {} frames sent", self.pages, self.frames_sent)?;
        if self.frames_skipped > 0 {
            write!(f, ", {} skipped by slow pages", self.frames_skipped)?;
        }
        if !self.dropped.is_empty() {
            let reasons: Vec<String> = self.dropped.iter().map(|(r, n)| format!("{n} {r}")).collect();
            write!(f, ", dropped from pages: {}", reasons.join(", "))?;
        }
        Ok(())
    }
}

struct Shared {
    scene: Scene,
    scene_json: String,
    take: Option<Vec<u8>>,
    frames: broadcast::Sender<Arc<str>>,
    stats: Mutex<ViewStats>,
}

impl Shared {
    fn stats(&self) -> std::sync::MutexGuard<'_, ViewStats> {
        self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The page's server, running until dropped.
pub struct ViewServer {
    address: SocketAddr,
    shared: Arc<Shared>,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ViewServer {
    /// Serves `scene` on `address` (port 0: any free port): live frames from
    /// [`ViewServer::publish`], or, with `take`, the take for the page to play.
    pub fn start(address: SocketAddr, scene: Scene, take: Option<Take>) -> Result<ViewServer, ViewError> {
        if scene.heads.is_empty() || scene.plotted >= scene.heads.len() {
            return Err(ViewError::Plotted { plotted: scene.plotted, heads: scene.heads.len() });
        }
        let listener =
            std::net::TcpListener::bind(address).map_err(|source| ViewError::Bind { address, source })?;
        listener.set_nonblocking(true).map_err(|source| ViewError::Bind { address, source })?;
        let bound = listener.local_addr().map_err(|source| ViewError::Bind { address, source })?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()
            .map_err(ViewError::Runtime)?;
        let shared = Arc::new(Shared {
            scene_json: scene.to_json(take.as_ref()),
            take: take.as_ref().map(Take::encode),
            scene,
            frames: broadcast::channel(QUEUE).0,
            stats: Mutex::new(ViewStats::default()),
        });
        let app = Router::new()
            .route("/", get(|| async { page(assets::INDEX_HTML, "text/html; charset=utf-8") }))
            .route("/view.js", get(|| async { page(assets::VIEW_JS, "text/javascript; charset=utf-8") }))
            .route(
                "/three.module.min.js",
                get(|| async { page(assets::THREE_MODULE, "text/javascript; charset=utf-8") }),
            )
            .route(
                "/three.core.min.js",
                get(|| async { page(assets::THREE_CORE, "text/javascript; charset=utf-8") }),
            )
            .route("/scene.json", get(scene_json))
            .route("/head/{index}", get(head))
            .route("/take.bin", get(take_bin))
            .route("/ws", get(socket))
            .with_state(shared.clone());
        let (stop, stopped) = oneshot::channel::<()>();
        let listener = runtime
            .block_on(async { tokio::net::TcpListener::from_std(listener) })
            .map_err(|source| ViewError::Bind { address, source })?;
        let thread = std::thread::Builder::new()
            .name("view".into())
            .spawn(move || {
                runtime.block_on(async move {
                    tokio::select! {
                        _ = axum::serve(listener, app) => {}
                        _ = stopped => {}
                    }
                });
                // Dropping the runtime ends every page's socket task.
            })
            .map_err(ViewError::Runtime)?;
        Ok(ViewServer { address: bound, shared, stop: Some(stop), thread: Some(thread) })
    }

    /// Where the page is served.
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// The page's address for a browser (`http://127.0.0.1:PORT/` when bound to every
    /// interface).
    pub fn url(&self) -> String {
        let mut at = self.address;
        if at.ip().is_unspecified() {
            at.set_ip(std::net::Ipv4Addr::LOCALHOST.into());
        }
        format!("http://{at}/")
    }

    /// Sends `frame` to every page connected, after checking it against the scene; never
    /// blocks (a page behind by [`QUEUE`] frames skips the oldest).
    pub fn publish(&self, frame: &Frame) -> Result<(), ViewError> {
        self.shared.scene.check_weights(&frame.weights)?;
        if let Some(a) = frame.angles {
            if a.iter().any(|v| !v.is_finite()) {
                return Err(ViewError::NotFinite { head: "the head".into(), channel: "an angle".into() });
            }
        }
        self.shared.stats().frames_published += 1;
        // No page connected is not an error.
        let _ = self.shared.frames.send(frame.to_json().into());
        Ok(())
    }

    /// The counts so far.
    pub fn stats(&self) -> ViewStats {
        self.shared.stats().clone()
    }
}

impl Drop for ViewServer {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn page(body: &'static [u8], content_type: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

async fn scene_json(State(shared): State<Arc<Shared>>) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], shared.scene_json.clone()).into_response()
}

async fn head(State(shared): State<Arc<Shared>>, Path(index): Path<String>) -> Response {
    match index.parse::<usize>().ok().and_then(|i| shared.scene.heads.get(i)) {
        Some(h) => {
            ([(header::CONTENT_TYPE, "application/octet-stream")], h.encode().to_vec()).into_response()
        }
        None => (StatusCode::NOT_FOUND, "no such head").into_response(),
    }
}

async fn take_bin(State(shared): State<Arc<Shared>>) -> Response {
    match &shared.take {
        Some(t) => ([(header::CONTENT_TYPE, "application/octet-stream")], t.clone()).into_response(),
        None => (StatusCode::NOT_FOUND, "live: no take").into_response(),
    }
}

async fn socket(State(shared): State<Arc<Shared>>, upgrade: WebSocketUpgrade) -> Response {
    // Subscribed before the handshake's answer: a page gets every frame published after it
    // connected.
    let frames = shared.frames.subscribe();
    upgrade
        .max_message_size(MAX_PAGE_MESSAGE)
        .max_frame_size(MAX_PAGE_MESSAGE)
        .on_failed_upgrade(|_| {})
        .on_upgrade(move |ws| serve_page(ws, frames, shared))
}

/// Why a page's message or socket failed, for the counts.
fn failure_reason(error: axum::Error) -> &'static str {
    match error.into_inner().downcast::<tungstenite::Error>() {
        Ok(e) => match *e {
            tungstenite::Error::Capacity(_) => "message too large",
            tungstenite::Error::Utf8(_) => "text not UTF-8",
            tungstenite::Error::Protocol(_) => "protocol error",
            _ => "socket error",
        },
        Err(_) => "socket error",
    }
}

async fn serve_page(mut ws: WebSocket, mut frames: broadcast::Receiver<Arc<str>>, shared: Arc<Shared>) {
    {
        let mut stats = shared.stats();
        stats.pages += 1;
        stats.pages_total += 1;
    }
    loop {
        tokio::select! {
            frame = frames.recv() => match frame {
                Ok(text) => {
                    if ws.send(Message::Text(text.as_ref().into())).await.is_err() {
                        break;
                    }
                    shared.stats().frames_sent += 1;
                }
                Err(broadcast::error::RecvError::Lagged(n)) => shared.stats().frames_skipped += n,
                Err(broadcast::error::RecvError::Closed) => break,
            },
            message = ws.recv() => match message {
                None => break,
                Some(Ok(Message::Close(_))) => break,
                Some(Ok(Message::Ping(_) | Message::Pong(_))) => {}
                Some(Ok(Message::Text(_))) => shared.stats().count_dropped("text from a page"),
                Some(Ok(Message::Binary(_))) => shared.stats().count_dropped("binary from a page"),
                Some(Err(e)) => {
                    shared.stats().count_dropped(failure_reason(e));
                    break;
                }
            },
        }
    }
    shared.stats().pages -= 1;
}
