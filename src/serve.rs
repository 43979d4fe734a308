//! The operator panel: `northbench serve` runs procedures from a browser at the bench. One
//! process per bench, one run at a time; the pages are served by the binary itself (plain
//! HTML, CSS and a small script, SVG plots; nothing fetched from elsewhere), on a JSON API that
//! scripts can use too (`api.rs` lists it). See `docs/operator-panel.md`.
//!
//! | file | what |
//! |---|---|
//! | `bench.rs` | the bench ([`Bench`]): one run at a time ([`PanelRun`]), each a procedure on its own thread |
//! | `status.rs` | where a run stands ([`RunStatus`], what `GET /api/runs/{id}` answers) |
//! | `api.rs` | the JSON API's handlers |
//! | `events.rs` | the status as Server-Sent Events |
//! | `auth.rs` | the access rules: loopback, or a token on every request |
//! | `files.rs` | profiles and device files by bare name, reports by record id, nothing else |
//! | `assets/` | the panel and history pages |
//!
//! Safety: the procedure never waits on a client; a panic in a handler asks the run to stop
//! (the table is commanded to stop, as after a panic in processing) and answers 500.

mod api;
mod auth;
mod bench;
mod events;
mod files;
mod status;

pub use crate::procedure::emergency::TableStop;
pub use auth::{Access, TOKEN_COOKIE};
pub use bench::{Bench, BenchConfig, PanelRun, StartRequest};
pub use files::{is_plain_toml_name, list_profiles, ProfileEntry, Refusal};
pub use status::{Live, MeasurementResult, Progress, Prompt, RunResult, RunStatus};

use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use std::sync::Arc;

/// The largest request body accepted (a start request is ~200 bytes).
pub const MAX_BODY_BYTES: usize = 16 * 1024;

fn page(body: &'static str, content_type: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

/// The panel's routes on `bench`, behind `access`.
pub fn router(bench: Arc<Bench>, access: Access) -> Router {
    router_with(bench, access, Router::new())
}

/// [`router`] with `extra` routes of the caller's (a lab's own pages), behind the same
/// access rules, body limit and panic guard.
pub fn router_with(bench: Arc<Bench>, access: Access, extra: Router<Arc<Bench>>) -> Router {
    let on_panic = bench.clone();
    extra
        .route(
            "/",
            get(|| async {
                page(
                    include_str!("serve/assets/panel.html"),
                    "text/html; charset=utf-8",
                )
            }),
        )
        .route(
            "/history",
            get(|| async {
                page(
                    include_str!("serve/assets/history.html"),
                    "text/html; charset=utf-8",
                )
            }),
        )
        .route(
            "/assets/panel.js",
            get(|| async {
                page(
                    include_str!("serve/assets/panel.js"),
                    "text/javascript; charset=utf-8",
                )
            }),
        )
        .route(
            "/assets/panel.css",
            get(|| async {
                page(
                    include_str!("serve/assets/panel.css"),
                    "text/css; charset=utf-8",
                )
            }),
        )
        .route("/api/profiles", get(api::profiles))
        .route("/api/runs", get(api::runs).post(api::start))
        .route("/api/runs/{id}", get(api::status))
        .route("/api/runs/{id}/events", get(events::events))
        .route("/api/runs/{id}/answer", post(api::answer))
        .route("/api/runs/{id}/abort", post(api::abort))
        .route("/api/runs/{id}/emergency-stop", post(api::emergency_stop))
        .route("/api/runs/{id}/report", get(api::run_report))
        .route("/api/records", get(api::records))
        .route("/records/{id}/report", get(api::record_report))
        .fallback(|| async {
            api::refuse(StatusCode::NOT_FOUND, "no such page or API route".into())
        })
        .with_state(bench)
        .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(axum::middleware::from_fn_with_state(
            Arc::new(access),
            auth::check,
        ))
        .layer(tower_http::catch_panic::CatchPanicLayer::custom(
            move |_panic: Box<dyn std::any::Any + Send>| {
                on_panic.stop_all("a panic in the operator panel's server");
                api::refuse(
                    StatusCode::INTERNAL_SERVER_ERROR,
                    "the server failed (a panic); the run in progress was asked to stop".into(),
                )
            },
        ))
}
