//! The view's HTTP server (axum): the page and its scripts at `/`, the frames at `/ws`.
//!
//! Each WebSocket connection gets `meta`, then frames and table pages on its own clock: a live
//! one at 20 Hz (10 Hz above [`LARGE_SWARM`] vehicles) from the newest published snapshot,
//! skipping what it could not send in time; a replay one at 10 Hz from its own play head, which
//! the page moves with `{"cmd": "play" | "pause" | "seek" | "speed" | "page", ...}`.
//! The server of a live run stops when the run's [`super::Publisher`] is gone.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::http::header;
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tracing::{info, warn};

use super::replay::{Replay, ReplayError};
use super::snapshot::{encode_frame, meta_json, table_json, Meta, PlayState, Snapshot};

/// Above this many vehicles a live view sends 10 frames a second instead of 20.
pub const LARGE_SWARM: usize = 1000;
/// A replay's frame period (its play head moves by this times the speed each frame).
pub const REPLAY_PERIOD: Duration = Duration::from_millis(100);
/// The table is sent every this many frames.
const TABLE_EVERY: u32 = 5;

const INDEX_HTML: &str = include_str!("assets/index.html");
const VIEW_JS: &str = include_str!("assets/view.js");
const THREE_JS: &[u8] = include_bytes!("assets/vendor/three.module.min.js");
const THREE_LICENSE: &str = include_str!("assets/vendor/LICENSE");

#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("view: cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("view: {0}")]
    Replay(#[from] ReplayError),
}

/// What a server shows.
#[derive(Clone)]
pub enum Source {
    /// A running flight: its newest snapshot.
    Live {
        meta: Arc<Meta>,
        rx: watch::Receiver<Arc<Snapshot>>,
        /// Pages connected now: the run builds no snapshot without one.
        watchers: Arc<AtomicUsize>,
    },
    /// A finished run.
    Replay(Arc<Replay>),
}

impl Source {
    pub(super) fn live(
        meta: Meta,
        rx: watch::Receiver<Arc<Snapshot>>,
        watchers: Arc<AtomicUsize>,
    ) -> Source {
        Source::Live {
            meta: Arc::new(meta),
            rx,
            watchers,
        }
    }

    fn meta(&self) -> &Meta {
        match self {
            Source::Live { meta, .. } => meta,
            Source::Replay(r) => &r.meta,
        }
    }
}

/// A running server.
pub struct Server {
    /// The address it listens on (the port chosen when 0 was asked).
    pub addr: SocketAddr,
    task: JoinHandle<()>,
}

impl Server {
    /// Listen on `addr` and serve `source` until `stop` resolves (for a live source, also
    /// when its publisher is gone). Logs the address it listens on.
    pub async fn start(
        addr: SocketAddr,
        source: Source,
        stop: impl Future<Output = ()> + Send + 'static,
    ) -> Result<Server, ViewError> {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .map_err(|source| ViewError::Bind { addr, source })?;
        let addr = listener
            .local_addr()
            .map_err(|source| ViewError::Bind { addr, source })?;
        super::warn_if_exposed(addr);
        let ended = ended(&source);
        let app = Router::new()
            .route("/", get(|| async { Html(INDEX_HTML) }))
            .route("/view.js", get(|| async { js(VIEW_JS.as_bytes()) }))
            .route(
                "/vendor/three.module.min.js",
                get(|| async { js(THREE_JS) }),
            )
            .route("/vendor/LICENSE", get(|| async { THREE_LICENSE }))
            .route("/ws", get(ws))
            .with_state(source);
        let task = tokio::spawn(async move {
            let shutdown = async move {
                tokio::select! {
                    _ = stop => {}
                    _ = ended => {}
                }
            };
            if let Err(e) = axum::serve(listener, app)
                .with_graceful_shutdown(shutdown)
                .await
            {
                warn!("view: the server stopped: {e}");
            }
        });
        info!("view: serving http://{addr}/");
        Ok(Server { addr, task })
    }

    /// Wait until it has stopped.
    pub async fn join(self) {
        let _ = self.task.await;
    }
}

/// Resolves when a live source's publisher is gone (never for a replay).
fn ended(source: &Source) -> impl Future<Output = ()> + Send + 'static {
    let rx = match source {
        Source::Live { rx, .. } => Some(rx.clone()),
        Source::Replay(_) => None,
    };
    async move {
        match rx {
            Some(mut rx) => while rx.changed().await.is_ok() {},
            None => std::future::pending().await,
        }
    }
}

fn js(body: &'static [u8]) -> Response {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        body,
    )
        .into_response()
}

async fn ws(upgrade: WebSocketUpgrade, State(source): State<Source>) -> Response {
    upgrade.on_upgrade(move |socket| async move {
        let meta = meta_json(source.meta());
        let r = match source {
            Source::Live {
                meta: m,
                rx,
                watchers,
            } => {
                watchers.fetch_add(1, Ordering::Relaxed);
                let r = live(socket, meta, &m, rx).await;
                watchers.fetch_sub(1, Ordering::Relaxed);
                r
            }
            Source::Replay(r) => replay(socket, meta, &r).await,
        };
        if let Err(e) = r {
            tracing::debug!("view: connection closed: {e}");
        }
    })
}

/// What the page asks for.
#[derive(Debug, Default, PartialEq)]
struct Commands {
    page: Option<usize>,
    play: Option<bool>,
    seek: Option<f64>,
    speed: Option<f64>,
}

/// Parse one message of the page; anything else is ignored.
fn command(text: &str, into: &mut Commands) {
    let Ok(v) = serde_json::from_str::<serde_json::Value>(text) else {
        return;
    };
    let num = |k: &str| v[k].as_f64().filter(|x| x.is_finite());
    match v["cmd"].as_str() {
        Some("page") => into.page = num("page").map(|p| p.max(0.0) as usize),
        Some("play") => into.play = Some(true),
        Some("pause") => into.play = Some(false),
        Some("seek") => into.seek = num("t"),
        Some("speed") => into.speed = num("x").map(|x| x.clamp(0.05, 100.0)),
        _ => {}
    }
}

/// Read what the page sent, until `deadline`; `Err` when it has gone.
async fn read_until(
    socket: &mut WebSocket,
    deadline: tokio::time::Instant,
    cmds: &mut Commands,
) -> Result<(), axum::Error> {
    loop {
        tokio::select! {
            _ = tokio::time::sleep_until(deadline) => return Ok(()),
            m = socket.recv() => match m {
                Some(Ok(Message::Text(t))) => command(t.as_str(), cmds),
                Some(Ok(Message::Close(_))) | None => return Err(axum::Error::new("closed")),
                Some(Ok(_)) => {}
                Some(Err(e)) => return Err(e),
            },
        }
    }
}

async fn live(
    mut socket: WebSocket,
    meta_text: String,
    meta: &Meta,
    mut rx: watch::Receiver<Arc<Snapshot>>,
) -> Result<(), axum::Error> {
    socket.send(Message::Text(meta_text.into())).await?;
    let period = match meta.names.len() > LARGE_SWARM {
        true => Duration::from_millis(100),
        false => Duration::from_millis(50),
    };
    let (mut cmds, mut page, mut k) = (Commands::default(), 0, 0u32);
    let mut next = tokio::time::Instant::now();
    loop {
        next += period;
        read_until(&mut socket, next, &mut cmds).await?;
        page = cmds.page.take().unwrap_or(page);
        match rx.has_changed() {
            Err(_) => return Ok(()),
            Ok(false) => continue,
            Ok(true) => {}
        }
        let s = rx.borrow_and_update().clone();
        if s.vehicles.len() != meta.names.len() {
            continue; // the placeholder before the run's first snapshot
        }
        socket
            .send(Message::Binary(encode_frame(&s).into()))
            .await?;
        if k.is_multiple_of(TABLE_EVERY) {
            let table = table_json(&s, meta, page, None);
            socket.send(Message::Text(table.into())).await?;
        }
        k += 1;
        // Behind by more than a period (a slow page): catch up instead of bursting.
        next = next.max(tokio::time::Instant::now() - period);
    }
}

async fn replay(mut socket: WebSocket, meta_text: String, r: &Replay) -> Result<(), axum::Error> {
    socket.send(Message::Text(meta_text.into())).await?;
    let range = r.meta.replay.unwrap_or_default();
    let mut play = PlayState {
        playing: true,
        speed: 1.0,
    };
    let (mut t, mut page, mut k) = (range.t0, 0, 0u32);
    let mut cmds = Commands::default();
    let mut next = tokio::time::Instant::now();
    loop {
        let s = r.snapshot_at(t);
        socket
            .send(Message::Binary(encode_frame(&s).into()))
            .await?;
        if k.is_multiple_of(TABLE_EVERY) || cmds != Commands::default() {
            let table = table_json(&s, &r.meta, page, Some(play));
            socket.send(Message::Text(table.into())).await?;
        }
        k += 1;
        cmds = Commands::default();
        next = next.max(tokio::time::Instant::now() - REPLAY_PERIOD) + REPLAY_PERIOD;
        read_until(&mut socket, next, &mut cmds).await?;
        page = cmds.page.unwrap_or(page);
        play.speed = cmds.speed.unwrap_or(play.speed);
        if play.playing {
            t += REPLAY_PERIOD.as_secs_f64() * play.speed;
        }
        if let Some(p) = cmds.play {
            // Play at the end starts again from the beginning.
            if p && t >= range.t1 {
                t = range.t0;
            }
            play.playing = p;
        }
        if let Some(x) = cmds.seek {
            t = x.clamp(range.t0, range.t1);
        }
        if t >= range.t1 {
            t = range.t1;
            play.playing = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_commands_parse_and_junk_is_ignored() {
        let mut c = Commands::default();
        for m in [
            r#"{"cmd":"page","page":3}"#,
            r#"{"cmd":"seek","t":4.5}"#,
            r#"{"cmd":"speed","x":1000}"#,
            r#"{"cmd":"pause"}"#,
            r#"{"cmd":"seek","t":"soon"}"#,
            "not json",
            r#"{"cmd":"rm -rf"}"#,
        ] {
            command(m, &mut c);
        }
        assert_eq!(
            c,
            Commands {
                page: Some(3),
                play: Some(false),
                seek: None,
                speed: Some(100.0),
            }
        );
    }
}
