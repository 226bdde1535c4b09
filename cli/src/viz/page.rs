//! The live view's page: one HTML file shipped in the binary (no CDN: it works on an offline
//! bench), served over HTTP, with the frames and the status as server-sent events that the
//! browser's `EventSource` reconnects by itself.
//!
//! `GET /` the page; `GET /events` the event stream:
//! - `frame`: per radio frame, JSON `{sequence, sys_timestamp_ns, flags: [names], range_m:
//!   [start, step, n], azimuth_deg: [start, step, n], dynamic_range_db, levels, detections}`;
//!   `levels` is base64 of n_range x n_azimuth bytes, range-major from the nearest range, each
//!   0 (`dynamic_range_db` or more below the strongest cell beyond the near range) to 255 (it);
//!   `detections` is `[[x_m, y_m, z_m, intensity_db], ...]` of the points of the same frame.
//! - `status`: each `<prefix>/status` as JSON, every field by its `DaemonStatus` name.
//!
//! Events go to a bounded broadcast queue: a browser that falls behind skips frames, and
//! nothing is built while no browser listens.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::Arc;

use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::Html;
use axum::routing::get;
use axum::Router;
use base64::Engine as _;
use futures_util::Stream;
use rascene_proto::points::{Point, PointsHeader};
use rascene_proto::radio_frame::{RadioFrameHeader, FLAG_NAMES};
use tokio::sync::broadcast;

use crate::quicklook::DbScale;

static INDEX_HTML: &str = include_str!("../../assets/viz/index.html");

/// Events queued per browser before it skips some: half a second of frames.
const QUEUED_EVENTS: usize = 8;

#[derive(Clone)]
struct PageEvent {
    kind: &'static str,
    data: Arc<str>,
}

/// The feed of the page's event stream, from the view's thread.
#[derive(Clone)]
pub(crate) struct PageFeed {
    events: broadcast::Sender<PageEvent>,
    index: Arc<str>,
}

impl PageFeed {
    pub(crate) fn new(prefix: &str) -> Self {
        let (events, _) = broadcast::channel(QUEUED_EVENTS);
        PageFeed { events, index: INDEX_HTML.replace("{{PREFIX}}", &html_escape(prefix)).into() }
    }

    /// Whether a browser listens.
    pub(crate) fn has_clients(&self) -> bool {
        self.events.receiver_count() > 0
    }

    fn send(&self, kind: &'static str, data: String) {
        // No receiver is not an error: a browser may connect later.
        let _ = self.events.send(PageEvent { kind, data: data.into() });
    }

    pub(crate) fn status(&self, json: &[u8]) {
        self.send("status", String::from_utf8_lossy(json).into_owned());
    }
}

fn html_escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// The detections kept until their radio frame comes (a frame's outputs are published before
/// it).
#[derive(Default)]
pub(crate) struct PendingDetections {
    sequence: Option<u64>,
    points: Vec<[f32; 4]>,
}

impl PendingDetections {
    pub(crate) fn keep(&mut self, header: &PointsHeader, points: &[Point]) {
        self.sequence = Some(header.stamp.sequence);
        self.points.clear();
        self.points.extend(points.iter().map(|p| [p.x_m, p.y_m, p.z_m, super::intensity_db(p)]));
    }

    fn of(&self, sequence: u64) -> &[[f32; 4]] {
        if self.sequence == Some(sequence) {
            &self.points
        } else {
            &[]
        }
    }
}

/// Sends the `frame` event of a radio frame whose range-azimuth map (largest over elevation,
/// `n_azimuth` wide, nearest range first) is `range_azimuth` on `scale`.
pub(crate) fn send_frame(
    feed: &PageFeed,
    header: &RadioFrameHeader,
    range_azimuth: &[f32],
    scale: DbScale,
    detections: &PendingDetections,
) {
    let levels: Vec<u8> = range_azimuth.iter().map(|&v| (scale.level(v) * 255.0).round() as u8).collect();
    let flags: Vec<&str> =
        FLAG_NAMES.iter().filter(|(bit, _)| header.stamp.flags & bit != 0).map(|&(_, name)| name).collect();
    let event = serde_json::json!({
        "sequence": header.stamp.sequence,
        "sys_timestamp_ns": header.stamp.sys_timestamp_ns,
        "flags": flags,
        "range_m": [header.range_start_m, header.range_step_m, header.dims[0]],
        "azimuth_deg": [header.azimuth_start_deg, header.azimuth_step_deg, header.dims[2]],
        "dynamic_range_db": scale.dynamic_range_db,
        "levels": base64::engine::general_purpose::STANDARD.encode(&levels),
        "detections": detections.of(header.stamp.sequence),
    });
    feed.send("frame", event.to_string());
}

async fn index(State(feed): State<PageFeed>) -> Html<String> {
    Html(feed.index.to_string())
}

async fn events(State(feed): State<PageFeed>) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let receiver = feed.events.subscribe();
    let stream = futures_util::stream::unfold(receiver, |mut receiver| async move {
        loop {
            match receiver.recv().await {
                Ok(event) => return Some((Ok(Event::default().event(event.kind).data(&*event.data)), receiver)),
                // Behind: the skipped frames are gone, the next one is drawn.
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    });
    Sse::new(stream).keep_alive(KeepAlive::default())
}

/// Serves the page on `listen` (on the current tokio runtime) until the runtime ends; returns
/// the address bound.
pub(crate) async fn serve(listen: SocketAddr, feed: PageFeed) -> std::io::Result<SocketAddr> {
    let listener = tokio::net::TcpListener::bind(listen).await?;
    let address = listener.local_addr()?;
    let app = Router::new().route("/", get(index)).route("/events", get(events)).with_state(feed);
    tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app).await {
            tracing::warn!("the live view's page stopped serving: {e}");
        }
    });
    Ok(address)
}
