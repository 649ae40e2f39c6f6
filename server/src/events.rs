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

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, KeepAliveStream, Sse};
use tokio_stream::wrappers::ReceiverStream;

use crate::http::AppState;
use rlflow_api::Change;

/// The shortest time between two events to one client.
pub const MIN_GAP: Duration = Duration::from_millis(250);
/// A comment is sent after this long without an event, so that proxies and
/// browsers keep the connection open.
pub const KEEP_ALIVE: Duration = Duration::from_secs(15);
/// What browsers wait before reconnecting after the stream broke.
pub const RETRY: Duration = Duration::from_secs(3);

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
/// started). A `: keep-alive` comment every 15 s while quiet. Events carry
/// no state: clients refetch what they show. The stream ends when the
/// server shuts down.
#[utoipa::path(get, path = "/api/v1/events", tag = "events",
    responses((status = 200, description = "an endless event stream; the data of each event", content_type = "text/event-stream", body = Change)))]
pub async fn events(State(st): State<AppState>) -> Sse<KeepAliveStream<ReceiverStream<Result<Event, Infallible>>>> {
    let mut changes = st.queue.subscribe();
    let stop = st.shutdown.clone();
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    tokio::spawn(async move {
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
    Sse::new(ReceiverStream::new(rx)).keep_alive(KeepAlive::new().interval(KEEP_ALIVE).text("keep-alive"))
}
