//! `GET /api/v1/events`: server-sent events that say "the queue changed".
//!
//! The queue bumps a `watch` channel after every committed write
//! ([`Queue::subscribe`](crate::queue::Queue::subscribe)); each client gets a
//! task that follows it and forwards the latest [`Change`] as one event, then
//! waits [`MIN_GAP`] before the next, so a burst of writes (a worker streaming
//! points, many jobs at once) reaches a client as at most one event per gap.
//! No change is lost: the event after a gap carries the latest `seq`. The
//! events carry no data beyond that; clients refetch what they show.
//!
//! Wire format (`text/event-stream`):
//!
//! ```text
//! event: hello            ← at once, on connecting: the current seq
//! id: 7
//! data: {"seq":7,"kind":"curve"}
//!
//! event: change           ← after each (coalesced) write
//! id: 8
//! data: {"seq":8,"kind":"submitted"}
//!
//! : keep-alive            ← a comment every KEEP_ALIVE while quiet
//! ```
//!
//! The stream ends when the server shuts down (so a graceful shutdown does
//! not wait on open dashboards) or when the client goes away.
//!
//! Open streams are bounded ([`Streams`], `rlflow-server --max-sse-streams`):
//! each holds a connection and a task for as long as the client stays, and
//! needs no token, so past the limit a new one is answered 503 (the
//! dashboard then polls). Their keep-alive comments are what keeps a quiet
//! stream from counting as idle: [`Streams::new`] sends them at least twice
//! per idle timeout of the connection.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, KeepAliveStream, Sse};
use axum::Extension;
use tokio::sync::Semaphore;
use tokio_stream::wrappers::ReceiverStream;

use crate::http::{ApiError, AppState};
use rlflow_api::{Change, ErrorBody};

/// The shortest time between two events to one client.
pub const MIN_GAP: Duration = Duration::from_millis(250);
/// A comment is sent after this long without an event, so that proxies and
/// browsers keep the connection open.
pub const KEEP_ALIVE: Duration = Duration::from_secs(15);
/// What browsers wait before reconnecting after the stream broke.
pub const RETRY: Duration = Duration::from_secs(3);

/// The bound on open event streams and the keep-alive they send; put into
/// the router as an [`Extension`] by [`crate::start`] (a router without it,
/// as in unit tests, serves streams unbounded at [`KEEP_ALIVE`]).
#[derive(Debug, Clone)]
pub struct Streams {
    permits: Arc<Semaphore>,
    max: usize,
    keep_alive: Duration,
}

impl Streams {
    /// At most `max` streams at once; their keep-alive comments come every
    /// [`KEEP_ALIVE`], or every half `idle_timeout` if that is shorter, so
    /// that a quiet stream is never taken for an idle connection.
    pub fn new(max: usize, idle_timeout: Duration) -> Self {
        Self { permits: Arc::new(Semaphore::new(max)), max, keep_alive: KEEP_ALIVE.min(idle_timeout / 2) }
    }
}

fn event(name: &str, c: Change) -> Event {
    let data = serde_json::to_string(&c).expect("a change serialises");
    Event::default().event(name).id(c.seq.to_string()).data(data)
}

/// The handler of `GET /api/v1/events`.
/// Server-sent events: one whenever the queue changed (experiment submitted
/// or cancelled, job state, progress, curve points, result, baseline), at
/// most one per 250 ms per client. On connecting, `event: hello` with the
/// current change; then `event: change` after writes, coalesced (the data
/// is the latest change; `seq` counts every write since the server
/// started). A `: keep-alive` comment every 15 s while quiet (more often
/// when the server's idle timeout is below 30 s). Events carry no state:
/// clients refetch what they show. The stream ends when the server shuts
/// down. Open streams are bounded (`rlflow-server --max-sse-streams`,
/// default 64): past the limit the answer is 503, and the client should
/// poll the REST routes instead.
#[utoipa::path(get, path = "/api/v1/events", tag = "events",
    responses(
        (status = 200, description = "an endless event stream; the data of each event", content_type = "text/event-stream", body = Change),
        (status = 503, description = "too many event streams are open", body = ErrorBody)))]
pub async fn events(
    State(st): State<AppState>,
    streams: Option<Extension<Streams>>,
) -> Result<Sse<KeepAliveStream<ReceiverStream<Result<Event, Infallible>>>>, ApiError> {
    let (permit, keep_alive) = match streams {
        Some(Extension(s)) => {
            let permit = s.permits.clone().try_acquire_owned().map_err(|_| {
                ApiError::Unavailable(format!("too many event streams (at most {}); poll the REST API instead", s.max))
            })?;
            (Some(permit), s.keep_alive)
        }
        None => (None, KEEP_ALIVE),
    };
    let mut changes = st.queue.subscribe();
    let stop = st.shutdown.clone();
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    tokio::spawn(async move {
        // Held while the stream lasts: the task ends when the client goes
        // away (its receiver is dropped) or the server shuts down.
        let _permit = permit;
        let first = *changes.borrow_and_update();
        if tx.send(Ok(event("hello", first).retry(RETRY))).await.is_err() {
            return;
        }
        loop {
            tokio::select! {
                _ = stop.cancelled() => return,
                _ = tx.closed() => return,
                r = changes.changed() => if r.is_err() { return },
            }
            let c = *changes.borrow_and_update();
            tokio::select! {
                _ = stop.cancelled() => return,
                sent = tx.send(Ok(event("change", c))) => if sent.is_err() { return },
            }
            // Coalesce: whatever is written meanwhile goes out as one event.
            tokio::select! {
                _ = stop.cancelled() => return,
                _ = tokio::time::sleep(MIN_GAP) => {}
            }
        }
    });
    Ok(Sse::new(ReceiverStream::new(rx)).keep_alive(KeepAlive::new().interval(keep_alive).text("keep-alive")))
}
