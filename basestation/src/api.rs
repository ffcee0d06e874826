//! The operators' HTTP API (JSON) and the embedded dashboard.
//!
//! `app(state)` builds the whole router so tests can drive it with `oneshot`
//! or a real listener. Every error is JSON `{"error": "..."}` with the right
//! status; writes need a session cookie, and decisions, missions and robot
//! commands need the operator role.

use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use axum::extract::{FromRequest, FromRequestParts, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use demine_common::protocol::{CommandAction, Decision};
use futures::Stream;
use serde::Deserialize;
use serde_json::{Value, json};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::BroadcastStream;

use crate::auth::{Role, SessionUser};
use crate::metrics::Metrics;
use crate::service::{self, BaseState, ServiceError, with_store};

/// Name of the session cookie.
pub const SESSION_COOKIE: &str = "demine_session";

/// An API error: status plus a message safe to show.
#[derive(Debug)]
pub struct AppError {
    status: StatusCode,
    message: String,
}

impl AppError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }
    fn not_found(what: &str) -> Self {
        Self::new(StatusCode::NOT_FOUND, format!("{what} not found"))
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        (self.status, Json(json!({"error": self.message}))).into_response()
    }
}

impl From<ServiceError> for AppError {
    fn from(e: ServiceError) -> Self {
        tracing::error!(error = %e, "request failed");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal error; see the base station log",
        )
    }
}

impl From<axum::extract::rejection::JsonRejection> for AppError {
    fn from(r: axum::extract::rejection::JsonRejection) -> Self {
        Self::new(r.status(), r.body_text())
    }
}

impl From<axum::extract::rejection::PathRejection> for AppError {
    fn from(r: axum::extract::rejection::PathRejection) -> Self {
        Self::new(r.status(), r.body_text())
    }
}

/// JSON body extractor whose rejections are [`AppError`]s.
#[derive(FromRequest)]
#[from_request(via(axum::Json), rejection(AppError))]
pub struct ApiJson<T>(pub T);

/// Path extractor whose rejections (e.g. `/api/targets/abc`) are [`AppError`]s.
#[derive(FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(AppError))]
pub struct ApiPath<T>(pub T);

type ApiResult<T> = Result<T, AppError>;

/// The whole HTTP surface.
pub fn app(state: Arc<BaseState>) -> Router {
    Router::new()
        .route("/", get(index))
        .route("/app.js", get(app_js))
        .route("/style.css", get(style_css))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .route("/api/login", post(login))
        .route("/api/logout", post(logout))
        .route("/api/me", get(me))
        .route("/api/robots", get(robots))
        .route("/api/robots/{id}/{action}", post(robot_command))
        .route("/api/missions", post(mission))
        .route("/api/targets", get(targets))
        .route("/api/targets/{id}", get(target))
        .route("/api/targets/{id}/image.png", get(target_image))
        .route("/api/targets/{id}/decision", post(decision))
        .route("/api/coverage", get(coverage))
        .route("/api/report", get(report))
        .route("/api/audit", get(audit))
        .route("/api/events", get(events))
        .route("/api/export.geojson", get(export_geojson))
        .fallback(|| async { AppError::new(StatusCode::NOT_FOUND, "no such route") })
        .method_not_allowed_fallback(|| async {
            AppError::new(
                StatusCode::METHOD_NOT_ALLOWED,
                "this route does not take that method",
            )
        })
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            count_requests,
        ))
        .layer(tower_http::trace::TraceLayer::new_for_http())
        .with_state(state)
}

async fn count_requests(
    State(state): State<Arc<BaseState>>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    Metrics::inc(&state.metrics.http_requests);
    next.run(req).await
}

const INDEX_HTML: &str = include_str!("../../web/index.html");
const APP_JS: &str = include_str!("../../web/app.js");
const STYLE_CSS: &str = include_str!("../../web/style.css");

async fn index() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
        INDEX_HTML,
    )
}
async fn app_js() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        APP_JS,
    )
}
async fn style_css() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/css; charset=utf-8")],
        STYLE_CSS,
    )
}

async fn healthz(State(state): State<Arc<BaseState>>) -> ApiResult<Json<Value>> {
    let version = with_store(&state.store, |s| s.schema_version()).await?;
    Ok(Json(
        json!({"status": "ok", "base_id": state.cfg.base_id, "schema_version": version}),
    ))
}

async fn metrics(State(state): State<Arc<BaseState>>) -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(),
    )
}

fn cookie_token(headers: &HeaderMap) -> Option<String> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == SESSION_COOKIE)
        .map(|(_, v)| v.to_string())
}

fn user_of(state: &BaseState, headers: &HeaderMap) -> Option<SessionUser> {
    state.auth.session(&cookie_token(headers)?)
}

fn require(state: &BaseState, headers: &HeaderMap, role: Role) -> ApiResult<SessionUser> {
    let user = user_of(state, headers)
        .ok_or_else(|| AppError::new(StatusCode::UNAUTHORIZED, "log in first"))?;
    if user.role < role {
        return Err(AppError::new(
            StatusCode::FORBIDDEN,
            format!("{} may not do this: needs the {role:?} role", user.username),
        ));
    }
    Ok(user)
}

#[derive(Deserialize)]
struct LoginBody {
    username: String,
    password: String,
}

async fn login(
    State(state): State<Arc<BaseState>>,
    ApiJson(body): ApiJson<LoginBody>,
) -> ApiResult<Response> {
    let auth_state = state.clone();
    let (u, p) = (body.username.clone(), body.password);
    // argon2 is deliberately slow: keep it off the async workers.
    let result = tokio::task::spawn_blocking(move || auth_state.auth.login(&u, &p))
        .await
        .map_err(|e| AppError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    let Some((token, user)) = result else {
        return Err(AppError::new(
            StatusCode::UNAUTHORIZED,
            "wrong user name or password",
        ));
    };
    let now = service::now_ms();
    let who = user.username.clone();
    with_store(&state.store, move |s| s.audit(&who, "login", "", now)).await?;
    let cookie = format!("{SESSION_COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/");
    Ok((
        [(header::SET_COOKIE, cookie)],
        Json(json!({"username": user.username, "role": user.role})).into_response(),
    )
        .into_response())
}

async fn logout(State(state): State<Arc<BaseState>>, headers: HeaderMap) -> ApiResult<Response> {
    let token = cookie_token(&headers)
        .ok_or_else(|| AppError::new(StatusCode::UNAUTHORIZED, "not logged in"))?;
    state.auth.logout(&token);
    let cookie = format!("{SESSION_COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0");
    Ok(([(header::SET_COOKIE, cookie)], Json(json!({"ok": true}))).into_response())
}

async fn me(State(state): State<Arc<BaseState>>, headers: HeaderMap) -> ApiResult<Json<Value>> {
    let user = user_of(&state, &headers)
        .ok_or_else(|| AppError::new(StatusCode::UNAUTHORIZED, "not logged in"))?;
    Ok(Json(json!({"username": user.username, "role": user.role})))
}

async fn robots(State(state): State<Arc<BaseState>>) -> ApiResult<Json<Value>> {
    let rows = with_store(&state.store, |s| {
        let robots = s.robots()?;
        let mut out = Vec::new();
        for r in robots {
            let track = s.track(&r.robot_id, 2000)?;
            let field = s.latest_mission_field(&r.robot_id)?;
            out.push((r, track, field));
        }
        Ok(out)
    })
    .await?;
    let now = service::now_ms();
    let list: Vec<Value> = rows
        .into_iter()
        .map(|(r, track, field)| {
            let online = state.is_online(&r.robot_id);
            let silent_s = (now - r.last_seen_ms) as f64 / 1000.0;
            json!({
                "robot_id": r.robot_id,
                "online": online,
                "link": if online && silent_s < state.cfg.offline_after_s { "up" } else if online { "stale" } else { "down" },
                "last_seen_ms": r.last_seen_ms,
                "first_seen_ms": r.first_seen_ms,
                "telemetry": r.last_telemetry,
                "track": track,
                "field": field,
            })
        })
        .collect();
    Ok(Json(json!({"robots": list})))
}

async fn robot_command(
    State(state): State<Arc<BaseState>>,
    headers: HeaderMap,
    ApiPath((id, action)): ApiPath<(String, String)>,
) -> ApiResult<Json<Value>> {
    let user = require(&state, &headers, Role::Operator)?;
    let action = match action.as_str() {
        "pause" => CommandAction::Pause,
        "resume" => CommandAction::Resume,
        "abort" => CommandAction::Abort,
        other => {
            return Err(AppError::new(
                StatusCode::BAD_REQUEST,
                format!("unknown robot command {other:?}: use pause, resume or abort"),
            ));
        }
    };
    if !demine_common::protocol::valid_robot_id(&id) {
        return Err(AppError::new(
            StatusCode::BAD_REQUEST,
            "robot id must be a short [A-Za-z0-9_-] name",
        ));
    }
    let cmd_id = service::send_command(&state, &id, action, &user.username).await?;
    Ok(Json(json!({"cmd_id": cmd_id, "robot_id": id})))
}

#[derive(Deserialize)]
struct MissionBody {
    robot_id: String,
    /// Field polygon in the local frame (m).
    field: Vec<[f64; 2]>,
}

async fn mission(
    State(state): State<Arc<BaseState>>,
    headers: HeaderMap,
    ApiJson(body): ApiJson<MissionBody>,
) -> ApiResult<Json<Value>> {
    let user = require(&state, &headers, Role::Operator)?;
    if !demine_common::protocol::valid_robot_id(&body.robot_id) {
        return Err(AppError::new(
            StatusCode::BAD_REQUEST,
            "robot_id must be a short [A-Za-z0-9_-] name",
        ));
    }
    if body.field.len() < 3
        || body.field.len() > 10_000
        || body
            .field
            .iter()
            .flatten()
            .any(|v| !v.is_finite() || v.abs() > 1.0e5)
    {
        return Err(AppError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "field must be a polygon of 3 to 10000 finite [x, y] vertices in metres",
        ));
    }
    let mission_id = service::now_ms() as u64;
    let cmd_id = service::start_mission(
        &state,
        &body.robot_id,
        mission_id,
        body.field,
        &user.username,
    )
    .await?;
    Ok(Json(json!({"cmd_id": cmd_id, "mission_id": mission_id})))
}

async fn targets(State(state): State<Arc<BaseState>>) -> ApiResult<Json<Value>> {
    let rows = service::targets_with_reports(&state).await?;
    let mut list = Vec::new();
    for (t, report) in rows {
        let outline = report
            .as_ref()
            .and_then(|r| r.shape.as_ref())
            .map(|s| s.outline.clone());
        list.push(json!({
            "target_id": t.target_id,
            "x_m": t.x_m,
            "y_m": t.y_m,
            "state": t.state,
            "class": t.class,
            "decision": t.decision,
            "confidence": report.as_ref().and_then(|r| r.shape.as_ref()).map(|s| s.confidence),
            "outline": outline,
        }));
    }
    Ok(Json(json!({"targets": list})))
}

async fn target(
    State(state): State<Arc<BaseState>>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    let report = service::target_report(&state, id)
        .await?
        .ok_or_else(|| AppError::not_found("target"))?;
    let (recon, decisions, alarms) = with_store(&state.store, move |s| {
        Ok((
            s.latest_reconstruction(id)?.map(|(j, _)| j),
            s.decisions(id)?,
            s.alarms_of_target(id)?,
        ))
    })
    .await?;
    Ok(Json(json!({
        "target_id": id,
        "state": report.state.as_str(),
        "x_m": report.x_m,
        "y_m": report.y_m,
        "shape": report.shape,
        "reconstruction": recon,
        "decision": report.decision.map(|d| d.as_str()),
        "decided_by": report.decided_by,
        "decisions": decisions,
        "alarms": alarms,
        "links": {"image": format!("/api/targets/{id}/image.png")},
    })))
}

async fn target_image(
    State(state): State<Arc<BaseState>>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Response> {
    let png = with_store(&state.store, move |s| s.latest_reconstruction(id)).await?;
    match png {
        Some((_, bytes)) if !bytes.is_empty() => {
            Ok(([(header::CONTENT_TYPE, "image/png")], bytes).into_response())
        }
        _ => Err(AppError::not_found("reconstruction image")),
    }
}

#[derive(Deserialize)]
struct DecisionBody {
    decision: String,
    #[serde(default)]
    note: String,
}

async fn decision(
    State(state): State<Arc<BaseState>>,
    headers: HeaderMap,
    ApiPath(id): ApiPath<i64>,
    ApiJson(body): ApiJson<DecisionBody>,
) -> ApiResult<Json<Value>> {
    let user = require(&state, &headers, Role::Operator)?;
    let decision = match body.decision.as_str() {
        "avoid" => Decision::Avoid,
        "ignore" => Decision::Ignore,
        other => {
            return Err(AppError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("decision {other:?} must be \"avoid\" or \"ignore\""),
            ));
        }
    };
    if body.note.len() > 2000 {
        return Err(AppError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "note is longer than 2000 characters",
        ));
    }
    if with_store(&state.store, move |s| s.target(id))
        .await?
        .is_none()
    {
        return Err(AppError::not_found("target"));
    }
    service::decide(&state, id, decision, &user.username, &body.note).await?;
    Ok(Json(
        json!({"target_id": id, "decision": decision.as_str(), "decided_by": user.username}),
    ))
}

async fn coverage(State(state): State<Arc<BaseState>>) -> Json<Value> {
    let cells = state.coverage_cells();
    Json(json!({"cell_m": service::COVERAGE_CELL_M, "cells": cells}))
}

/// The mission report from the store (`mission_report`), read over a connection
/// of its own so ingest goes on meanwhile: it reads every stored sample.
async fn report(State(state): State<Arc<BaseState>>) -> ApiResult<Json<Value>> {
    let path = state.cfg.db_path();
    let summary = tokio::task::spawn_blocking(move || {
        let store = crate::store::Store::open_read_only(&path)?;
        crate::mission_report::load(
            &store,
            None,
            &demine_common::geometry::RobotGeometry::default(),
        )
    })
    .await
    .map_err(|e| ServiceError::Task(e.to_string()))?
    .map_err(ServiceError::from)?;
    Ok(Json(json!(summary)))
}

async fn audit(State(state): State<Arc<BaseState>>) -> ApiResult<Json<Value>> {
    let rows = with_store(&state.store, |s| s.audit_log(200)).await?;
    Ok(Json(json!({"audit": rows})))
}

async fn events(
    State(state): State<Arc<BaseState>>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let rx = state.events.subscribe();
    let stream = BroadcastStream::new(rx)
        .filter_map(|msg| msg.ok().map(|v| Ok(Event::default().data(v.to_string()))));
    Sse::new(stream).keep_alive(KeepAlive::default())
}

async fn export_geojson(State(state): State<Arc<BaseState>>) -> ApiResult<Response> {
    let rows = service::targets_with_reports(&state).await?;
    let origin = state.cfg.origin;
    let ll = |x: f64, y: f64| {
        let (lat, lon) = origin.to_wgs84(x, y);
        json!([lon, lat])
    };
    let mut features = Vec::new();
    for (t, report) in rows {
        let props = json!({
            "target_id": t.target_id,
            "state": t.state,
            "class": t.class,
            "decision": t.decision,
            "x_m": t.x_m,
            "y_m": t.y_m,
        });
        features.push(json!({"type": "Feature", "geometry": {"type": "Point", "coordinates": ll(t.x_m, t.y_m)}, "properties": props}));
        if let Some(shape) = report.and_then(|r| r.shape) {
            if !shape.outline.is_empty() {
                let coords: Vec<Value> = shape
                    .outline
                    .iter()
                    .map(|poly| {
                        Value::Array(
                            poly.iter()
                                .map(|ring| {
                                    Value::Array(ring.iter().map(|p| ll(p[0], p[1])).collect())
                                })
                                .collect(),
                        )
                    })
                    .collect();
                let mut p = props.clone();
                p["kind"] = json!("outline");
                p["confidence"] = json!(shape.confidence);
                features.push(json!({"type": "Feature", "geometry": {"type": "MultiPolygon", "coordinates": coords}, "properties": p}));
            }
        }
    }
    let body = json!({"type": "FeatureCollection", "features": features});
    Ok((
        [(header::CONTENT_TYPE, "application/geo+json")],
        body.to_string(),
    )
        .into_response())
}

/// Requests served so far (for tests and logs).
pub fn requests_served(state: &BaseState) -> u64 {
    state.metrics.http_requests.load(Ordering::Relaxed)
}
