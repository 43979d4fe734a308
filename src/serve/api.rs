//! The JSON API the panel uses (so scripts can too). Errors are `{"error": "…"}` with the
//! status: 400 bad input, 401 no or wrong token, 404 unknown, 409 one bench one run, 500.
//!
//! | route | what |
//! |---|---|
//! | `GET /api/profiles` | `{"profiles": [{"file", "name", "kind", "error"}]}` |
//! | `GET /api/runs` | `{"active": id or null, "runs": [status…]}` |
//! | `POST /api/runs` | `{"profile", "dut_serial", "operator", "devices"}` → 202 `{"id"}` |
//! | `GET /api/runs/{id}` | the run's [`RunStatus`] |
//! | `GET /api/runs/{id}/events` | the status as Server-Sent Events (`event: status`) |
//! | `POST /api/runs/{id}/answer` | `{"prompt_id"}` (optional) answers the prompt waiting |
//! | `POST /api/runs/{id}/abort` | the graceful stop (the first Ctrl-C) |
//! | `POST /api/runs/{id}/emergency-stop` | the emergency stop (the second Ctrl-C's path) |
//! | `GET /api/runs/{id}/report` | the run's `report.html` |
//! | `GET /api/records?dut=&profile=&outcome=` | the results database's records |
//! | `GET /records/{id}/report` | a record's `report.html`, by its id in the database |

use super::bench::{Bench, StartRequest};
use super::files::{list_profiles, report_inside, Refusal};
use super::status::RunStatus;
use crate::results::{DbTarget, HistoryFilter, ResultsDb};
use axum::extract::{FromRequestParts, Path, Query, State};
use axum::http::request::Parts;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Deserialize;
use std::sync::Arc;

/// An error answer: `{"error": message}` with `status`.
pub(super) fn refuse(status: StatusCode, message: String) -> Response {
    (status, Json(serde_json::json!({ "error": message }))).into_response()
}

impl IntoResponse for Refusal {
    fn into_response(self) -> Response {
        match self {
            Refusal::BadRequest(m) => refuse(StatusCode::BAD_REQUEST, m),
            Refusal::Unauthorized(m) => refuse(StatusCode::UNAUTHORIZED, m),
            Refusal::NotFound(m) => refuse(StatusCode::NOT_FOUND, m),
            Refusal::Conflict(m) => refuse(StatusCode::CONFLICT, m),
            Refusal::Internal(m) => refuse(StatusCode::INTERNAL_SERVER_ERROR, m),
        }
    }
}

type Answer = Result<Response, Refusal>;

/// A path parameter (a run or record id) whose rejection is a JSON 400 like every other error.
pub(super) struct Id<T>(pub(super) T);

impl<S: Send + Sync, T: serde::de::DeserializeOwned + Send> FromRequestParts<S> for Id<T> {
    type Rejection = Refusal;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Refusal> {
        match Path::<T>::from_request_parts(parts, state).await {
            Ok(Path(v)) => Ok(Id(v)),
            Err(e) => Err(Refusal::BadRequest(format!(
                "{}: {}",
                parts.uri.path(),
                e.body_text()
            ))),
        }
    }
}

fn run_of(bench: &Bench, id: u64) -> Result<Arc<super::bench::PanelRun>, Refusal> {
    bench
        .run(id)
        .ok_or_else(|| Refusal::NotFound(format!("no run {id} on this bench")))
}

/// Blocking work (the database, the emergency stop) off the server's tasks.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, Refusal> + Send + 'static,
) -> Result<T, Refusal> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| Refusal::Internal(format!("the worker failed: {e}")))?
}

pub(super) async fn profiles(State(bench): State<Arc<Bench>>) -> Answer {
    let dir = bench.config().profiles_dir.clone();
    let list = blocking(move || {
        list_profiles(&dir).map_err(|e| {
            Refusal::Internal(format!(
                "cannot list the profiles in {}: {e}",
                dir.display()
            ))
        })
    })
    .await?;
    Ok(Json(serde_json::json!({ "profiles": list })).into_response())
}

pub(super) async fn runs(State(bench): State<Arc<Bench>>) -> Answer {
    let runs: Vec<RunStatus> = bench.all_runs().iter().map(|r| RunStatus::of(r)).collect();
    Ok(Json(serde_json::json!({
        "active": bench.active().map(|r| r.id),
        "runs": runs,
    }))
    .into_response())
}

pub(super) async fn start(
    State(bench): State<Arc<Bench>>,
    body: Result<Json<StartRequest>, axum::extract::rejection::JsonRejection>,
) -> Answer {
    let req = match body {
        Ok(Json(req)) => req,
        // 400 for bad JSON, 413 past MAX_BODY_BYTES, 415 without a JSON content type.
        Err(e) => {
            let status = match e.status() {
                StatusCode::UNPROCESSABLE_ENTITY => StatusCode::BAD_REQUEST,
                s => s,
            };
            return Ok(refuse(
                status,
                format!("the request body: {}", e.body_text()),
            ));
        }
    };
    let b = bench.clone();
    let run = blocking(move || b.start(req)).await?;
    Ok((
        StatusCode::ACCEPTED,
        Json(serde_json::json!({ "id": run.id, "record_dir": run.out.display().to_string() })),
    )
        .into_response())
}

pub(super) async fn status(State(bench): State<Arc<Bench>>, Id(id): Id<u64>) -> Answer {
    let run = run_of(&bench, id)?;
    Ok(Json(RunStatus::of(&run)).into_response())
}

/// `POST /api/runs/{id}/answer` body.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct AnswerRequest {
    prompt_id: Option<u64>,
}

pub(super) async fn answer(
    State(bench): State<Arc<Bench>>,
    Id(id): Id<u64>,
    body: Result<Json<AnswerRequest>, axum::extract::rejection::JsonRejection>,
) -> Answer {
    let run = run_of(&bench, id)?;
    let req =
        body.map_err(|e| Refusal::BadRequest(format!("the request body: {}", e.body_text())))?;
    run.answer(req.0.prompt_id)?;
    Ok(Json(RunStatus::of(&run)).into_response())
}

pub(super) async fn abort(State(bench): State<Arc<Bench>>, Id(id): Id<u64>) -> Answer {
    let run = run_of(&bench, id)?;
    if run.status_word() == "finished" {
        return Err(Refusal::Conflict(format!("run {id} has already finished")));
    }
    run.abort();
    Ok((StatusCode::ACCEPTED, Json(RunStatus::of(&run))).into_response())
}

pub(super) async fn emergency_stop(State(bench): State<Arc<Bench>>, Id(id): Id<u64>) -> Answer {
    let run = run_of(&bench, id)?;
    if run.status_word() == "finished" && !run.procedure_ended() {
        // Closed already (an earlier emergency stop): its procedure is still letting go.
        return Err(Refusal::Conflict(format!(
            "run {id} is already closed; its procedure has not yet let go of the devices"
        )));
    }
    if run.procedure_ended() {
        return Err(Refusal::Conflict(format!("run {id} has already finished")));
    }
    let r = run.clone();
    let stops = blocking(move || Ok(r.emergency_stop("the operator panel"))).await?;
    Ok(Json(serde_json::json!({ "tables": stops, "status": RunStatus::of(&run) })).into_response())
}

fn html_file(path: &std::path::Path) -> Answer {
    let body =
        std::fs::read(path).map_err(|e| Refusal::NotFound(format!("{}: {e}", path.display())))?;
    Ok(([(header::CONTENT_TYPE, "text/html; charset=utf-8")], body).into_response())
}

pub(super) async fn run_report(State(bench): State<Arc<Bench>>, Id(id): Id<u64>) -> Answer {
    let run = run_of(&bench, id)?;
    html_file(&report_inside(&bench.config().records_dir, &run.out)?)
}

/// `GET /api/records` filters.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RecordsQuery {
    dut: Option<String>,
    profile: Option<String>,
    outcome: Option<String>,
}

fn open_db(bench: &Bench) -> Result<ResultsDb, Refusal> {
    let target = DbTarget::resolve(bench.config().db.as_deref())
        .map_err(|e| Refusal::Internal(e.to_string()))?;
    ResultsDb::open(&target).map_err(|e| Refusal::Internal(e.to_string()))
}

pub(super) async fn records(
    State(bench): State<Arc<Bench>>,
    q: Result<Query<RecordsQuery>, axum::extract::rejection::QueryRejection>,
) -> Answer {
    let Query(q) = q.map_err(|e| Refusal::BadRequest(e.body_text()))?;
    let nonempty = |s: Option<String>| s.filter(|s| !s.trim().is_empty());
    let filter = HistoryFilter {
        dut_serial: nonempty(q.dut),
        profile_name: nonempty(q.profile),
        outcome: match nonempty(q.outcome).map(|o| o.to_uppercase()) {
            Some(o) if !["PASS", "MARGINAL", "FAIL", "ABORTED", "ERROR"].contains(&o.as_str()) => {
                return Err(Refusal::BadRequest(format!(
                    "outcome {o:?}: one of PASS, MARGINAL, FAIL, ABORTED, ERROR"
                )))
            }
            o => o,
        },
        ..HistoryFilter::default()
    };
    let b = bench.clone();
    let list = blocking(move || {
        open_db(&b)?
            .history(&filter)
            .map_err(|e| Refusal::Internal(e.to_string()))
    })
    .await?;
    let records: Vec<serde_json::Value> = list
        .into_iter()
        .map(|r| {
            let mut v = serde_json::to_value(&r).unwrap_or_default();
            v["report"] = format!("/records/{}/report", r.id).into();
            v
        })
        .collect();
    Ok(Json(serde_json::json!({ "records": records })).into_response())
}

pub(super) async fn record_report(State(bench): State<Arc<Bench>>, Id(id): Id<i64>) -> Answer {
    let b = bench.clone();
    let path = blocking(move || {
        let path = open_db(&b)?
            .record_path(id)
            .map_err(|e| Refusal::Internal(e.to_string()))?
            .ok_or_else(|| Refusal::NotFound(format!("no record {id} in the results database")))?;
        report_inside(&b.config().records_dir, std::path::Path::new(&path))
    })
    .await?;
    html_file(&path)
}
