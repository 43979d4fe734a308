//! `northbench check --devices FILE`: what a technician runs first at the bench. Connect,
//! identify, read the turntable status, one second of RLG samples and (when the bench has one)
//! the inclinometer's lean; one PASS/FAIL line per device with the reason.

use super::file::DeviceFile;
use super::{open_devices, SyncMode};
use std::time::Duration;

/// Result for one device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckLine {
    /// `turntable`, `rlg` or `inclinometer`.
    pub device: &'static str,
    pub pass: bool,
    pub detail: String,
}

impl std::fmt::Display for CheckLine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {}: {}",
            if self.pass { "PASS" } else { "FAIL" },
            self.device,
            self.detail
        )
    }
}

/// Check both devices of a device file, reading `window_s` seconds of RLG samples.
pub async fn check_devices(file: &DeviceFile, window_s: f64) -> Vec<CheckLine> {
    let mut lines = Vec::new();
    let mut devices = match open_devices(file) {
        Ok(d) => d,
        Err(e) => {
            let l = |device| CheckLine {
                device,
                pass: false,
                detail: format!("cannot create adapter: {e} [{}]", e.kind()),
            };
            return vec![l("turntable"), l("rlg")];
        }
    };
    let tt_kind = file.turntable.kind.as_str();
    let tt = &mut devices.turntable;
    let turntable = async {
        tt.connect().await?;
        let id = tt.identify().await?;
        let st = tt.status().await?;
        Ok::<_, super::BoxError>((id, st))
    }
    .await;
    lines.push(match turntable {
        Err(e) => CheckLine { device: "turntable", pass: false, detail: format!("{tt_kind}: {e} [{}]", e.kind()) },
        Ok((id, st)) => {
            let what = format!(
                "{tt_kind} {}: \"{}\"; rate {:.4} deg/s, angle {:.4} deg, zero pulse seen: {}, faults {:#06X}",
                id.endpoint,
                id.description,
                st.rate_dps,
                st.angle_deg,
                if st.zero_pulse_seen { "yes" } else { "no" },
                st.faults
            );
            CheckLine { device: "turntable", pass: st.faults == 0, detail: if st.faults == 0 { what } else { format!("fault bits set: {what}") } }
        }
    });

    let rlg_kind = file.rlg.kind.as_str();
    let expected = (file.rlg.sample_rate_hz * window_s).round().max(1.0) as u64;
    let capture = file
        .turntable
        .modbus
        .as_ref()
        .is_some_and(|m| m.registers.contains_key("capture_data"));
    let rlg = &mut devices.rlg;
    // Bound the whole read: window + receive timeout + margin.
    let limit = Duration::from_secs_f64(window_s + file.rlg.receive_timeout_s + 2.0);
    let res = tokio::time::timeout(limit, async {
        rlg.connect().await?;
        let id = rlg.identify().await?;
        let mut n: u64 = 0;
        let mut t_first = None;
        let mut no_angle = 0u64;
        let mut last_seq = 0u64;
        let t_wall = tokio::time::Instant::now();
        loop {
            let Some(s) = rlg.next_sample().await? else {
                break;
            };
            n += 1;
            last_seq = s.seq;
            if s.latched_angle_deg.is_none() {
                no_angle += 1;
            }
            let t0 = *t_first.get_or_insert(s.timestamp_s);
            if s.timestamp_s - t0 >= window_s
                || n >= expected
                || t_wall.elapsed().as_secs_f64() > window_s + 0.5
            {
                break;
            }
        }
        Ok::<_, super::BoxError>((id, n, no_angle, last_seq))
    })
    .await;
    // Latched through the capture buffer: the turntable must serve the samples just seen.
    let capture_check = match &res {
        Ok(Ok((_, n, no_angle, last_seq))) if *no_angle > 0 && capture && *n > 0 => {
            let count = (*n).min(10) as usize;
            let first = last_seq.saturating_sub(count as u64 - 1);
            Some(
                devices
                    .turntable
                    .read_capture(first, count)
                    .await
                    .map(|a| a.len()),
            )
        }
        _ => None,
    };
    let stats = rlg.stats();
    // Leave the adapter as found (an SLCAN dongle closed), whatever the read gave.
    if let Err(e) = rlg.close().await {
        tracing::warn!("{rlg_kind}: could not close the adapter after the check: {e}");
    }
    lines.push(match res {
        Err(_) => CheckLine { device: "rlg", pass: false, detail: format!("{rlg_kind}: no complete second of samples within {limit:?} [timeout]") },
        Ok(Err(e)) => CheckLine { device: "rlg", pass: false, detail: format!("{rlg_kind}: {e} [{}]", e.kind()) },
        Ok(Ok((id, n, no_angle, _))) => {
            let bad = stats.dropped + stats.duplicates + stats.out_of_order + stats.decode_errors;
            let mut reasons = Vec::new();
            if n * 10 < expected * 9 {
                reasons.push(format!("only {n} of {expected} expected samples"));
            }
            if bad * 100 > n.max(1) {
                reasons.push(format!(
                    "stream faults: {} dropped, {} duplicated, {} out of order, {} undecodable",
                    stats.dropped, stats.duplicates, stats.out_of_order, stats.decode_errors
                ));
            }
            if let Some(Err(e)) = &capture_check {
                reasons.push(format!("capture buffer: {e} [{}]", e.kind()));
            }
            if file.rlg.sync == SyncMode::Latched && no_angle > 0 && !capture {
                reasons.push(format!("sync = latched but {no_angle} samples carry no angle and no capture buffer is configured"));
            }
            let mut what = format!(
                "{rlg_kind} {}: \"{}\"; {n} samples ({} dropped, {} dup, {} late, {} undecodable), sync {:?}",
                id.endpoint, id.description, stats.dropped, stats.duplicates, stats.out_of_order, stats.decode_errors, file.rlg.sync
            );
            if let Some(Ok(k)) = capture_check {
                what.push_str(&format!(", angles from the capture buffer ({k} read back)"));
            }
            if reasons.is_empty() {
                CheckLine { device: "rlg", pass: true, detail: what }
            } else {
                CheckLine { device: "rlg", pass: false, detail: format!("{}; {what}", reasons.join("; ")) }
            }
        }
    });
    if let (Some(dev), Some(cfg)) = (devices.inclinometer.as_mut(), &file.inclinometer) {
        let kind = cfg.kind.as_str();
        let lean = super::inclinometer::measure(&mut **dev, cfg).await;
        let id = dev.identity();
        lines.push(match lean {
            Err(e) => CheckLine {
                device: "inclinometer",
                pass: false,
                detail: format!("{kind} {}: {e} [{}]", id.endpoint, e.kind()),
            },
            Ok(m) => CheckLine {
                device: "inclinometer",
                pass: true,
                detail: format!(
                    "{kind} {}: \"{}\"; lean {:.2}″ towards encoder {:.1}° (x {:.2}″, y {:.2}″ in the encoder frame; {} readings within {:.2}″)",
                    id.endpoint,
                    id.description,
                    m.x_arcsec.hypot(m.y_arcsec),
                    crate::model::wrap_deg_0_360(m.y_arcsec.atan2(m.x_arcsec).to_degrees()),
                    m.x_arcsec,
                    m.y_arcsec,
                    m.readings,
                    m.spread_arcsec
                ),
            },
        });
    }
    lines
}
