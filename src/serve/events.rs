//! `GET /api/runs/{id}/events`: the run's status as Server-Sent Events, `event: status` with
//! the JSON of `GET /api/runs/{id}`, sent when it changes (at most every [`MIN_GAP`]), and the
//! stream ends after the finished status. Each client waits on the bench's change counter,
//! which the procedure bumps without ever waiting: a slow client only misses intermediate
//! states, it never holds the acquisition back.

use super::bench::{Bench, PanelRun};
use super::files::Refusal;
use super::status::RunStatus;
use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

/// The shortest time between two events of one stream.
const MIN_GAP: Duration = Duration::from_millis(100);
/// A status is also rebuilt this often without a change signal (the elapsed time, the ETA).
const REFRESH: Duration = Duration::from_secs(1);

struct Feed {
    run: Arc<PanelRun>,
    changes: tokio::sync::watch::Receiver<u64>,
    last: Option<String>,
    done: bool,
}

pub(super) async fn events(
    State(bench): State<Arc<Bench>>,
    super::api::Id(id): super::api::Id<u64>,
) -> Result<Response, Refusal> {
    let run = bench
        .run(id)
        .ok_or_else(|| Refusal::NotFound(format!("no run {id} on this bench")))?;
    let feed = Feed {
        run,
        changes: bench.subscribe(),
        last: None,
        done: false,
    };
    let stream = futures_util::stream::unfold(feed, |mut f| async move {
        if f.done {
            return None;
        }
        if f.last.is_some() {
            tokio::time::sleep(MIN_GAP).await;
        }
        loop {
            let status = RunStatus::of(&f.run);
            let finished = status.state == "finished" && !status.devices_busy;
            let json = serde_json::to_string(&status).unwrap_or_else(|e| {
                serde_json::json!({ "error": format!("status not serialized: {e}") }).to_string()
            });
            if f.last.as_deref() != Some(json.as_str()) {
                let event = Event::default().event("status").data(json.clone());
                f.last = Some(json);
                f.done = finished;
                return Some((Ok::<_, Infallible>(event), f));
            }
            if finished {
                return None;
            }
            let _ = tokio::time::timeout(REFRESH, f.changes.changed()).await;
        }
    });
    Ok(Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response())
}
