//! Who may talk to the panel. Bound to loopback, anyone on this machine (and a request's `Host`
//! must name loopback, so a web page elsewhere cannot reach the bench through the browser by
//! DNS rebinding). Bound to any other address, `--token` is required and every request must
//! carry it: `Authorization: Bearer TOKEN` (scripts), or the `northbench_token` cookie the
//! panel sets when opened once as `/?token=TOKEN` (the browser).

use axum::extract::{Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::SocketAddr;
use std::sync::Arc;

/// The cookie that carries the token in the browser.
pub const TOKEN_COOKIE: &str = "northbench_token";

/// The access rules of one server.
#[derive(Debug, Clone)]
pub struct Access {
    token: Option<String>,
    /// Bound to loopback: the `Host` header must name it.
    loopback_port: Option<u16>,
}

impl Access {
    /// The rules for a server bound to `bind` with `token`; a non-loopback address without a
    /// token is refused. The error names the flag at fault and says what to give.
    pub fn new(bind: SocketAddr, token: Option<String>) -> Result<Self, (&'static str, String)> {
        if let Some(t) = &token {
            if t.len() < 16 || !t.bytes().all(|b| b.is_ascii_graphic()) {
                return Err((
                    "--token",
                    "at least 16 printable ASCII characters, no spaces".into(),
                ));
            }
        }
        if !bind.ip().is_loopback() && token.is_none() {
            return Err(("--bind", format!(
                "{bind} is not a loopback address: anyone on the network could move the table; give --token TOKEN (every request must then carry it)"
            )));
        }
        Ok(Access {
            token,
            loopback_port: bind.ip().is_loopback().then_some(bind.port()),
        })
    }

    /// The port actually bound (for `--bind 127.0.0.1:0`).
    pub fn bound_to(mut self, addr: SocketAddr) -> Self {
        if self.loopback_port.is_some() {
            self.loopback_port = Some(addr.port());
        }
        self
    }

    fn host_ok(&self, req: &Request) -> bool {
        let Some(port) = self.loopback_port else {
            return true;
        };
        let Some(host) = req
            .headers()
            .get(header::HOST)
            .and_then(|h| h.to_str().ok())
        else {
            return false;
        };
        ["127.0.0.1", "localhost", "[::1]"]
            .iter()
            .any(|h| host == *h || host == format!("{h}:{port}"))
    }

    /// The token the request carries, if any: header, cookie or `?token=`; and whether it came
    /// in the query (then the cookie is set).
    fn carried(req: &Request) -> (Option<String>, bool) {
        let h = req.headers();
        if let Some((scheme, b)) = h
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.trim().split_once(' '))
        {
            if scheme.eq_ignore_ascii_case("bearer") {
                return (Some(b.trim().to_string()), false);
            }
        }
        for c in h
            .get_all(header::COOKIE)
            .iter()
            .filter_map(|v| v.to_str().ok())
        {
            for part in c.split(';') {
                if let Some(v) = part
                    .trim()
                    .strip_prefix(TOKEN_COOKIE)
                    .and_then(|v| v.strip_prefix('='))
                {
                    return (Some(v.to_string()), false);
                }
            }
        }
        let q = req.uri().query().unwrap_or("");
        let t = q
            .split('&')
            .find_map(|kv| kv.strip_prefix("token="))
            .map(percent_decoded);
        let in_query = t.is_some();
        (t, in_query)
    }
}

/// A query value with `%XX` and `+` decoded (an undecodable value stays as it is).
fn percent_decoded(v: &str) -> String {
    let b = v.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = (b[i] == b'%')
            .then(|| b.get(i + 1..i + 3))
            .flatten()
            .and_then(|h| std::str::from_utf8(h).ok())
            .and_then(|h| u8::from_str_radix(h, 16).ok());
        match (b[i], hex) {
            (_, Some(x)) => {
                out.push(x);
                i += 3;
            }
            (b'+', None) => {
                out.push(b' ');
                i += 1;
            }
            (x, None) => {
                out.push(x);
                i += 1;
            }
        }
    }
    String::from_utf8(out).unwrap_or_else(|_| v.to_string())
}

/// A request that changes the bench (any method but GET and HEAD) must come from the panel's
/// own pages or a script: a JSON body (another site's form or no-cors fetch cannot send one)
/// and, when the browser says where it comes from (`Origin`), this server's origin.
fn cross_site_refusal(req: &Request) -> Option<String> {
    let m = req.method();
    if m == axum::http::Method::GET || m == axum::http::Method::HEAD {
        return None;
    }
    let h = req.headers();
    let json = h
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| {
            v.trim_start()
                .to_ascii_lowercase()
                .starts_with("application/json")
        });
    if !json {
        return Some(format!(
            "{m} needs a JSON body (Content-Type: application/json; `{{}}` when there is nothing to say)"
        ));
    }
    let origin = h.get(header::ORIGIN).and_then(|v| v.to_str().ok())?;
    let host = h
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let same = origin
        .strip_prefix("http://")
        .is_some_and(|o| o.eq_ignore_ascii_case(host));
    (!same).then(|| format!("a request from {origin} (another site) cannot change this bench"))
}

/// Equal in time independent of where they differ.
fn same(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

/// The middleware: 403 for a foreign `Host` on loopback, 401 without the right token.
pub(super) async fn check(State(access): State<Arc<Access>>, req: Request, next: Next) -> Response {
    if !access.host_ok(&req) {
        return super::api::refuse(
            StatusCode::FORBIDDEN,
            "the Host header does not name this machine's loopback address".into(),
        );
    }
    if let Some(why) = cross_site_refusal(&req) {
        return super::api::refuse(StatusCode::FORBIDDEN, why);
    }
    let Some(token) = &access.token else {
        return next.run(req).await;
    };
    let (carried, in_query) = Access::carried(&req);
    match carried {
        Some(c) if same(&c, token) => {
            let mut resp = next.run(req).await;
            if in_query {
                if let Ok(v) = HeaderValue::from_str(&format!(
                    "{TOKEN_COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict"
                )) {
                    resp.headers_mut().append(header::SET_COOKIE, v);
                }
            }
            resp
        }
        Some(_) => super::api::refuse(StatusCode::UNAUTHORIZED, "wrong token".into()),
        None => super::api::refuse(
            StatusCode::UNAUTHORIZED,
            "this panel needs its token: open /?token=TOKEN once, or send Authorization: Bearer TOKEN".into(),
        ),
    }
    .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_values_are_percent_decoded() {
        assert_eq!(percent_decoded("a%26b%2Bc+d"), "a&b+c d");
        assert_eq!(percent_decoded("100%"), "100%");
        assert_eq!(percent_decoded("%zz%4"), "%zz%4");
    }
}
