//! Inclinometer on a serial line: an ASCII query (`read.send` + terminator) answered by one
//! line matching `read.expect`, whose `{x_arcsec}`/`{y_arcsec}` (or `{x_deg}`/`{y_deg}`)
//! fields are the reading. Lines that do not match (noise on the line, an echo) are skipped
//! until the request timeout (awake time, [`within_awake`]); a timed-out or failed query
//! closes the port, so the next read reopens it and a late answer is not taken for the next.

use super::{Inclinometer, InclinometerError, LeanReading};
use crate::device::awake_timeout::within_awake;
use crate::device::file::{InclinometerConfig, InclinometerSerialConfig};
use crate::device::turntable::serial_template::Template;
use crate::device::{BoxError, Identity};
use async_trait::async_trait;
use std::collections::BTreeMap;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_serial::SerialStream;

/// An inclinometer on a serial line.
pub struct SerialInclinometer {
    cfg: InclinometerSerialConfig,
    read: (Template, Template),
    identify: Option<(Template, Template)>,
    timeout: Duration,
    port: Option<SerialStream>,
    buf: Vec<u8>,
    description: String,
    /// The identity was asked for (once: a device that cannot say costs one request).
    identified: bool,
    /// Lines skipped because they did not match the expected answer.
    pub skipped_lines: u64,
}

impl SerialInclinometer {
    pub fn from_config(cfg: &InclinometerConfig) -> Result<Self, InclinometerError> {
        let s = cfg
            .serial
            .clone()
            .ok_or_else(|| InclinometerError::Config("missing [inclinometer.serial]".into()))?;
        let t = |x: &str| Template::parse(x).map_err(InclinometerError::Config);
        let read = (t(&s.read.send)?, t(&s.read.expect)?);
        let identify = match &s.identify {
            Some(i) => Some((t(&i.send)?, t(&i.expect)?)),
            None => None,
        };
        Ok(Self {
            cfg: s,
            read,
            identify,
            timeout: Duration::from_secs_f64(cfg.request_timeout_s),
            port: None,
            buf: Vec::new(),
            description: String::new(),
            identified: false,
            skipped_lines: 0,
        })
    }

    fn open(&self) -> Result<SerialStream, InclinometerError> {
        use tokio_serial::SerialPortBuilderExt;
        crate::device::turntable::serial::with_framing(
            tokio_serial::new(&self.cfg.path, self.cfg.baud),
            self.cfg.framing(),
        )
        .open_native_async()
        .map_err(|e| InclinometerError::Unreachable {
            endpoint: self.cfg.path.clone(),
            message: e.to_string(),
        })
    }

    /// Send `send` and return the fields of the first line matching `expect`.
    async fn query(
        &mut self,
        what: &str,
        send: &Template,
        expect: &Template,
    ) -> Result<BTreeMap<String, String>, InclinometerError> {
        let r = self.query_once(what, send, expect).await;
        if r.is_err() {
            self.port = None;
        }
        r
    }

    async fn query_once(
        &mut self,
        what: &str,
        send: &Template,
        expect: &Template,
    ) -> Result<BTreeMap<String, String>, InclinometerError> {
        if self.port.is_none() {
            self.port = Some(self.open()?);
        }
        let term = self.cfg.terminator.clone().into_bytes();
        let line = send
            .format(&BTreeMap::new())
            .map_err(InclinometerError::Config)?;
        let lost = |e: std::io::Error| InclinometerError::Unreachable {
            endpoint: self.cfg.path.clone(),
            message: e.to_string(),
        };
        let Some(port) = self.port.as_mut() else {
            return Err(InclinometerError::Config("no port".into()));
        };
        // Nothing that arrived before this query is its answer.
        self.buf.clear();
        {
            use tokio_serial::SerialPort;
            let _ = port.clear(tokio_serial::ClearBuffer::Input);
        }
        let mut out = line.into_bytes();
        out.extend_from_slice(&term);
        port.write_all(&out).await.map_err(lost)?;
        port.flush().await.map_err(lost)?;
        let (buf, skipped) = (&mut self.buf, &mut self.skipped_lines);
        let mut last = String::new();
        let wait = async {
            let mut chunk = [0u8; 256];
            loop {
                while let Some(pos) = buf.windows(term.len()).position(|w| w == term.as_slice()) {
                    let raw: Vec<u8> = buf.drain(..pos + term.len()).take(pos).collect();
                    let text = String::from_utf8_lossy(&raw)
                        .trim_matches(['\r', '\n'])
                        .to_string();
                    if let Some(f) = expect.capture(&text) {
                        return Ok(f
                            .into_iter()
                            .map(|(k, v)| (k, v.to_string()))
                            .collect::<BTreeMap<_, _>>());
                    }
                    *skipped += 1;
                    last = text;
                }
                let n = port.read(&mut chunk).await?;
                if n == 0 {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::UnexpectedEof,
                        "the port closed",
                    ));
                }
                buf.extend_from_slice(&chunk[..n]);
                if buf.len() > 4096 {
                    buf.clear();
                }
            }
        };
        match within_awake(self.timeout, wait).await {
            Ok(Ok(f)) => Ok(f),
            Ok(Err(e)) => Err(InclinometerError::Unreachable {
                endpoint: self.cfg.path.clone(),
                message: e.to_string(),
            }),
            Err(_) if !last.is_empty() => Err(InclinometerError::Garbled {
                what: what.into(),
                message: format!(
                    "no line matching {:?} within {} s; the last line was {last:?}",
                    self.cfg.read.expect,
                    self.timeout.as_secs_f64()
                ),
            }),
            Err(_) => Err(InclinometerError::Timeout {
                what: what.into(),
                after_s: self.timeout.as_secs_f64(),
            }),
        }
    }
}

/// The number in field `name` of an answer, when it is there.
fn number(fields: &BTreeMap<String, String>, name: &str) -> Option<Result<f64, InclinometerError>> {
    let v = fields.get(name)?;
    Some(
        v.trim()
            .parse::<f64>()
            .map_err(|_| InclinometerError::Garbled {
                what: "reading the lean".into(),
                message: format!("field `{name}` = {v:?} is not a number"),
            }),
    )
}

#[async_trait]
impl Inclinometer for SerialInclinometer {
    async fn read(&mut self) -> Result<LeanReading, BoxError> {
        if let (false, Some((send, expect))) = (self.identified, self.identify.clone()) {
            self.identified = true;
            match self.query("identifying", &send, &expect).await {
                Ok(f) => self.description = f.get("id").cloned().unwrap_or_default(),
                Err(e) => tracing::warn!("inclinometer {}: {e}", self.cfg.path),
            }
        }
        let (send, expect) = self.read.clone();
        let f = self.query("reading the lean", &send, &expect).await?;
        let pair = match (number(&f, "x_arcsec"), number(&f, "y_arcsec")) {
            (Some(x), Some(y)) => (x?, y?),
            _ => match (number(&f, "x_deg"), number(&f, "y_deg")) {
                (Some(x), Some(y)) => (x? * 3600.0, y? * 3600.0),
                _ => {
                    return Err(Box::new(InclinometerError::Config(
                        "read.expect captures neither x_arcsec/y_arcsec nor x_deg/y_deg".into(),
                    )))
                }
            },
        };
        Ok(LeanReading {
            x_arcsec: pair.0,
            y_arcsec: pair.1,
        })
    }

    fn identity(&self) -> Identity {
        Identity {
            adapter: "serial".into(),
            endpoint: self.cfg.path.clone(),
            description: self.description.clone(),
        }
    }
}
