//! The semantic checks of a device file, after serde has checked the keys and the types: every
//! number finite and within a physically sensible range (the unit in the message), what each
//! `kind` needs, and the cross-checks between keys. Each error names the file and the dotted
//! key; the loader ([`super::DeviceFile::parse`]) adds the line where the file defines it.
//!
//! The ranges are wide enough for any bench this driver is for and narrow enough that a typo
//! (`1e-308`, `inf`, a baud of 0) is caught here, at load, by every command, before anything
//! is opened or moves.

use super::{DeviceFile, FrameLayout, RlgKind, TurntableKind};
use crate::device::SyncMode;
use crate::input::{check_latitude, check_range, fmt_num, InputError};
use std::path::Path;

/// Serial line speeds accepted, bit/s (inclusive).
pub const BAUD_RANGE: (f64, f64) = (300.0, 4_000_000.0);
/// RLG sample rates accepted, Hz.
pub const SAMPLE_RATE_RANGE_HZ: (f64, f64) = (1.0, 100_000.0);

/// All the checks, in file order; the first problem is returned.
pub(super) fn validate(f: &DeviceFile, path: &Path) -> Result<(), InputError> {
    turntable(f, path)?;
    rlg(f, path)?;
    sim(f, path)?;
    faults(f, path)?;
    instrument(f, path)?;
    inclinometer(f, path)
}

fn err(path: &Path, key: &str, message: impl Into<String>) -> InputError {
    InputError::key(path, key, message)
}

fn baud(path: &Path, key: &str, baud: u32) -> Result<(), InputError> {
    check_range(
        path,
        key,
        f64::from(baud),
        BAUD_RANGE.0,
        BAUD_RANGE.1,
        "bit/s",
    )
}

fn non_empty(path: &Path, key: &str, v: &str) -> Result<(), InputError> {
    if v.trim().is_empty() {
        return Err(err(path, key, "must not be empty"));
    }
    Ok(())
}

fn stop_bits(path: &Path, key: &str, v: u8) -> Result<(), InputError> {
    if !(1..=2).contains(&v) {
        return Err(err(path, key, format!("stop_bits = {v}: must be 1 or 2")));
    }
    Ok(())
}

/// What a Modbus link (turntable or inclinometer) is reached by.
struct ModbusLink<'a> {
    address: Option<&'a str>,
    path: Option<&'a str>,
    slave_id: u8,
    baud: u32,
    stop_bits: u8,
    data_bits: u8,
}

/// The checks of a Modbus link under `section` (`turntable.modbus`, `inclinometer.modbus`):
/// `host:port` for TCP; a path and a slave address 1..=247 for RTU; the line framing.
fn modbus_link(p: &Path, section: &str, tcp: bool, m: ModbusLink<'_>) -> Result<(), InputError> {
    let key = |k: &str| format!("{section}.{k}");
    if tcp {
        let Some(a) = m.address else {
            return Err(err(
                p,
                &key("address"),
                "modbus-tcp needs `address = \"host:port\"`",
            ));
        };
        let port = a.rsplit_once(':').map(|(h, port)| (h, port.parse::<u16>()));
        if !matches!(port, Some((h, Ok(1..))) if !h.is_empty()) {
            return Err(err(
                p,
                &key("address"),
                format!("`{a}` is not `host:port` (e.g. \"192.168.0.10:502\")"),
            ));
        }
    } else {
        match m.path {
            None => {
                return Err(err(
                    p,
                    &key("path"),
                    "modbus-rtu needs `path` (the serial device)",
                ))
            }
            Some(s) => non_empty(p, &key("path"), s)?,
        }
        if !(1..=247).contains(&m.slave_id) {
            return Err(err(
                p,
                &key("slave_id"),
                format!(
                    "slave_id = {}: a Modbus RTU slave address is 1..=247 (0 is broadcast, which no slave answers)",
                    m.slave_id
                ),
            ));
        }
    }
    baud(p, &key("baud"), m.baud)?;
    stop_bits(p, &key("stop_bits"), m.stop_bits)?;
    if m.data_bits != 8 {
        return Err(err(
            p,
            &key("data_bits"),
            format!(
                "data_bits = {}: Modbus RTU frames are 8-bit bytes, so 8 is the only value (7 data bits is Modbus ASCII, which this adapter does not speak)",
                m.data_bits
            ),
        ));
    }
    Ok(())
}

/// An ASCII serial line (turntable or inclinometer).
struct SerialLine<'a> {
    path: &'a str,
    baud: u32,
    stop_bits: u8,
    data_bits: u8,
    terminator: &'a str,
}

/// The checks of an ASCII serial line under `section`: a path, the framing (7 or 8 data bits)
/// and a terminator.
fn serial_line(p: &Path, section: &str, l: SerialLine<'_>) -> Result<(), InputError> {
    let key = |k: &str| format!("{section}.{k}");
    non_empty(p, &key("path"), l.path)?;
    baud(p, &key("baud"), l.baud)?;
    stop_bits(p, &key("stop_bits"), l.stop_bits)?;
    if !(7..=8).contains(&l.data_bits) {
        return Err(err(
            p,
            &key("data_bits"),
            format!("data_bits = {}: must be 7 or 8", l.data_bits),
        ));
    }
    if l.terminator.is_empty() {
        return Err(err(p, &key("terminator"), "must not be empty"));
    }
    Ok(())
}

/// A command/response template, parsed (its error at `key`).
fn serial_template(
    p: &Path,
    key: &str,
    tpl: &str,
) -> Result<crate::device::turntable::serial_template::Template, InputError> {
    crate::device::turntable::serial_template::Template::parse(tpl).map_err(|m| err(p, key, m))
}

fn inclinometer(f: &DeviceFile, p: &Path) -> Result<(), InputError> {
    use super::InclinometerKind as K;
    let Some(i) = &f.inclinometer else {
        return Ok(());
    };
    check_range(
        p,
        "inclinometer.x_axis_toward_encoder_deg",
        i.x_axis_toward_encoder_deg,
        -360.0,
        360.0,
        "deg",
    )?;
    check_range(
        p,
        "inclinometer.max_change_arcsec",
        i.max_change_arcsec,
        0.01,
        3600.0,
        "arcsec",
    )?;
    check_range(
        p,
        "inclinometer.readings",
        f64::from(i.readings),
        1.0,
        1000.0,
        "readings",
    )?;
    check_range(
        p,
        "inclinometer.request_timeout_s",
        i.request_timeout_s,
        0.01,
        60.0,
        "s",
    )?;
    match i.kind {
        K::Sim => {
            if f.turntable.kind != TurntableKind::Sim && f.rlg.kind != RlgKind::Sim {
                return Err(err(
                    p,
                    "inclinometer.kind",
                    "kind = \"sim\" reads the simulated bench, and neither the turntable nor the RLG is `sim`: name the inclinometer's real link (modbus-tcp, modbus-rtu or serial)",
                ));
            }
        }
        K::ModbusTcp | K::ModbusRtu => {
            let Some(m) = &i.modbus else {
                return Err(err(
                    p,
                    "inclinometer.modbus",
                    format!(
                        "kind = \"{}\" needs an [inclinometer.modbus] table",
                        i.kind.as_str()
                    ),
                ));
            };
            modbus_link(
                p,
                "inclinometer.modbus",
                i.kind == K::ModbusTcp,
                ModbusLink {
                    address: m.address.as_deref(),
                    path: m.path.as_deref(),
                    slave_id: m.slave_id,
                    baud: m.baud,
                    stop_bits: m.stop_bits,
                    data_bits: m.data_bits,
                },
            )?;
            super::inclinometer::validate_registers(&m.registers)
                .map_err(|(k, m)| err(p, &k, m))?;
        }
        K::Serial => {
            let Some(s) = &i.serial else {
                return Err(err(
                    p,
                    "inclinometer.serial",
                    "kind = \"serial\" needs an [inclinometer.serial] table",
                ));
            };
            serial_line(
                p,
                "inclinometer.serial",
                SerialLine {
                    path: &s.path,
                    baud: s.baud,
                    stop_bits: s.stop_bits,
                    data_bits: s.data_bits,
                    terminator: &s.terminator,
                },
            )?;
            serial_template(p, "inclinometer.serial.read.send", &s.read.send)?;
            let fields = serial_template(p, "inclinometer.serial.read.expect", &s.read.expect)?
                .field_names();
            let has = |n: &str| fields.iter().any(|f| f == n);
            let arcsec = has("x_arcsec") && has("y_arcsec");
            let deg = has("x_deg") && has("y_deg");
            if arcsec == deg {
                return Err(err(
                    p,
                    "inclinometer.serial.read.expect",
                    "must capture either {x_arcsec} and {y_arcsec}, or {x_deg} and {y_deg}",
                ));
            }
            if let Some(id) = &s.identify {
                serial_template(p, "inclinometer.serial.identify.send", &id.send)?;
                serial_template(p, "inclinometer.serial.identify.expect", &id.expect)?;
            }
        }
    }
    Ok(())
}

fn turntable(f: &DeviceFile, path: &Path) -> Result<(), InputError> {
    let t = &f.turntable;
    let p = path;
    check_range(
        p,
        "turntable.max_rate_dps",
        t.max_rate_dps,
        1e-3,
        3600.0,
        "deg/s",
    )?;
    check_range(
        p,
        "turntable.max_accel_dps2",
        t.max_accel_dps2,
        1e-3,
        1e5,
        "deg/s^2",
    )?;
    check_range(
        p,
        "turntable.request_timeout_s",
        t.request_timeout_s,
        1e-3,
        60.0,
        "s",
    )?;
    check_range(
        p,
        "turntable.reconnect_attempts",
        f64::from(t.reconnect_attempts),
        0.0,
        100.0,
        "attempts",
    )?;
    check_range(
        p,
        "turntable.reconnect_backoff_s",
        t.reconnect_backoff_s,
        0.0,
        60.0,
        "s",
    )?;
    check_range(
        p,
        "turntable.rate_tolerance_dps",
        t.rate_tolerance_dps,
        1e-6,
        t.max_rate_dps,
        "deg/s (at most max_rate_dps)",
    )?;
    check_range(
        p,
        "turntable.settle_timeout_s",
        t.settle_timeout_s,
        0.1,
        3600.0,
        "s",
    )?;
    match t.kind {
        TurntableKind::Sim => {}
        TurntableKind::ModbusTcp | TurntableKind::ModbusRtu => {
            let Some(m) = &t.modbus else {
                return Err(err(
                    p,
                    "turntable.modbus",
                    format!(
                        "kind = \"{}\" needs a [turntable.modbus] table",
                        t.kind.as_str()
                    ),
                ));
            };
            modbus_link(
                p,
                "turntable.modbus",
                t.kind == TurntableKind::ModbusTcp,
                ModbusLink {
                    address: m.address.as_deref(),
                    path: m.path.as_deref(),
                    slave_id: m.slave_id,
                    baud: m.baud,
                    stop_bits: m.stop_bits,
                    data_bits: m.data_bits,
                },
            )?;
            if m.zero_pulse_bit > 15 {
                return Err(err(
                    p,
                    "turntable.modbus.zero_pulse_bit",
                    format!(
                        "zero_pulse_bit = {}: the status register has bits 0..=15",
                        m.zero_pulse_bit
                    ),
                ));
            }
            super::turntable::validate_registers(m).map_err(|(k, m)| err(p, &k, m))?;
            for (name, reg) in &m.registers {
                let key = format!("turntable.modbus.registers.{name}");
                if !(1e-12..=1e12).contains(&reg.scale.abs()) {
                    return Err(err(
                        p,
                        &key,
                        format!(
                            "scale = {}: |scale| must be in [1e-12, 1e12] (physical value = raw × scale)",
                            fmt_num(reg.scale)
                        ),
                    ));
                }
            }
        }
        TurntableKind::Serial => {
            let Some(s) = &t.serial else {
                return Err(err(
                    p,
                    "turntable.serial",
                    "kind = \"serial\" needs a [turntable.serial] table",
                ));
            };
            serial_line(
                p,
                "turntable.serial",
                SerialLine {
                    path: &s.path,
                    baud: s.baud,
                    stop_bits: s.stop_bits,
                    data_bits: s.data_bits,
                    terminator: &s.terminator,
                },
            )?;
            if s.error_prefix.is_empty() {
                return Err(err(
                    p,
                    "turntable.serial.error_prefix",
                    "must not be empty (every response would start with it and be taken for an error)",
                ));
            }
            let mut templates = vec![
                ("identify", &s.commands.identify),
                ("set_rate", &s.commands.set_rate),
                ("stop", &s.commands.stop),
                ("status", &s.commands.status),
            ];
            if let Some(a) = &s.commands.set_accel {
                templates.push(("set_accel", a));
            }
            for (name, tpl) in templates {
                serial_template(
                    p,
                    &format!("turntable.serial.commands.{name}.send"),
                    &tpl.send,
                )?;
                serial_template(
                    p,
                    &format!("turntable.serial.commands.{name}.expect"),
                    &tpl.expect,
                )?;
            }
        }
        TurntableKind::Replay => match &t.replay {
            None => return Err(err(
                p,
                "turntable.replay",
                "kind = \"replay\" needs a [turntable.replay] table with `path` (a turntable log)",
            )),
            Some(r) => non_empty(p, "turntable.replay.path", &r.path.to_string_lossy())?,
        },
    }
    Ok(())
}

fn rlg(f: &DeviceFile, path: &Path) -> Result<(), InputError> {
    let r = &f.rlg;
    let p = path;
    check_range(
        p,
        "rlg.sample_rate_hz",
        r.sample_rate_hz,
        SAMPLE_RATE_RANGE_HZ.0,
        SAMPLE_RATE_RANGE_HZ.1,
        "Hz",
    )?;
    check_range(
        p,
        "rlg.receive_timeout_s",
        r.receive_timeout_s,
        1e-3,
        60.0,
        "s",
    )?;
    let two_periods = 2.0 / r.sample_rate_hz;
    if r.receive_timeout_s < two_periods {
        return Err(err(
            p,
            "rlg.receive_timeout_s",
            format!(
                "{} s is shorter than two sample periods at {} Hz ({} s): every sample would time out",
                fmt_num(r.receive_timeout_s),
                fmt_num(r.sample_rate_hz),
                fmt_num(two_periods)
            ),
        ));
    }
    let needs_frame = |kind: &str| {
        err(
            p,
            "rlg.frame",
            format!("kind = \"{kind}\" needs a [rlg.frame] layout"),
        )
    };
    match r.kind {
        RlgKind::Sim => {}
        RlgKind::Slcan => {
            let Some(s) = &r.slcan else {
                return Err(err(
                    p,
                    "rlg.slcan",
                    "kind = \"slcan\" needs a [rlg.slcan] table",
                ));
            };
            non_empty(p, "rlg.slcan.path", &s.path)?;
            baud(p, "rlg.slcan.baud", s.baud)?;
            if s.bitrate_code > 8 {
                return Err(err(
                    p,
                    "rlg.slcan.bitrate_code",
                    format!(
                        "bitrate_code = {}: the Lawicel codes are 0..=8 (0 = 10 kbit/s … 6 = 500 kbit/s, 8 = 1 Mbit/s)",
                        s.bitrate_code
                    ),
                ));
            }
            if r.frame.is_none() {
                return Err(needs_frame("slcan"));
            }
        }
        RlgKind::Socketcan => {
            let Some(s) = &r.socketcan else {
                return Err(err(
                    p,
                    "rlg.socketcan",
                    "kind = \"socketcan\" needs a [rlg.socketcan] table",
                ));
            };
            if s.interface.is_empty() || s.interface.len() > 15 || s.interface.contains('/') {
                return Err(err(
                    p,
                    "rlg.socketcan.interface",
                    format!(
                        "`{}` is not a network interface name (1 to 15 characters, e.g. \"can0\")",
                        s.interface
                    ),
                ));
            }
            if r.frame.is_none() {
                return Err(needs_frame("socketcan"));
            }
        }
        RlgKind::Replay => {
            let Some(s) = &r.replay else {
                return Err(err(
                    p,
                    "rlg.replay",
                    "kind = \"replay\" needs a [rlg.replay] table with `path` (a candump -L log)",
                ));
            };
            non_empty(p, "rlg.replay.path", &s.path.to_string_lossy())?;
            if r.frame.is_none() {
                return Err(needs_frame("replay"));
            }
            if f.turntable.kind == TurntableKind::Sim {
                return Err(err(
                    p,
                    "rlg.kind",
                    "a replayed RLG cannot go with turntable.kind = \"sim\": the simulated table moves only with the simulated RLG; use turntable.kind = \"replay\" (the recorded run's turntable.log) or a real turntable",
                ));
            }
        }
    }
    if let Some(frame) = &r.frame {
        frame_layout(frame, p)?;
        if r.sync == SyncMode::Latched
            && frame.latched_angle.is_none()
            && !f
                .turntable
                .modbus
                .as_ref()
                .is_some_and(|m| m.registers.contains_key("capture_data"))
        {
            return Err(err(
                p,
                "rlg.sync",
                "sync = \"latched\" needs [rlg.frame.latched_angle] or a Modbus capture buffer (capture_select + capture_data)",
            ));
        }
    }
    Ok(())
}

fn frame_layout(frame: &FrameLayout, p: &Path) -> Result<(), InputError> {
    frame.validate().map_err(|(k, m)| err(p, &k, m))
}

fn sim(f: &DeviceFile, p: &Path) -> Result<(), InputError> {
    let s = &f.sim;
    check_latitude(p, "sim.latitude_deg", s.latitude_deg)?;
    check_range(p, "sim.tilt_deg", s.tilt_deg, 1.0, 89.0, "deg")?;
    check_range(p, "sim.azimuth_deg", s.azimuth_deg, -360.0, 720.0, "deg")?;
    check_range(
        p,
        "sim.axis_lean_arcsec",
        s.axis_lean_arcsec,
        0.0,
        crate::session::MAX_TILT_ARCSEC,
        "arcsec",
    )?;
    check_range(
        p,
        "sim.axis_lean_azimuth_deg",
        s.axis_lean_azimuth_deg,
        -360.0,
        720.0,
        "deg",
    )?;
    check_range(
        p,
        "sim.scale_arcsec_per_count",
        s.scale_arcsec_per_count,
        1e-6,
        1e3,
        "arcsec/count",
    )?;
    check_range(
        p,
        "sim.arw_deg_per_sqrt_h",
        s.arw_deg_per_sqrt_h,
        0.0,
        10.0,
        "deg/sqrt(h)",
    )?;
    check_range(
        p,
        "sim.initial_angle_deg",
        s.initial_angle_deg,
        -360.0,
        360.0,
        "deg",
    )?;
    s.encoder.validate().map_err(|m| err(p, "sim.encoder", m))
}

fn faults(f: &DeviceFile, p: &Path) -> Result<(), InputError> {
    let x = &f.faults;
    check_range(p, "faults.jitter_max_s", x.jitter_max_s, 0.0, 10.0, "s")?;
    check_range(
        p,
        "faults.inclinometer_drift_arcsec_per_s",
        x.inclinometer_drift_arcsec_per_s,
        -100.0,
        100.0,
        "arcsec/s",
    )?;
    if let Some(d) = x.disconnect_after_s {
        check_range(p, "faults.disconnect_after_s", d, 0.0, 1e6, "s")?;
    }
    if let Some(d) = x.unresponsive_after_s {
        check_range(p, "faults.unresponsive_after_s", d, 0.0, 1e6, "s")?;
    }
    for (key, n, what) in [
        (
            "faults.drop_every_n",
            x.drop_every_n,
            "every frame would be dropped",
        ),
        (
            "faults.garbage_every_n",
            x.garbage_every_n,
            "every line would be garbage",
        ),
    ] {
        if n == 1 {
            return Err(err(p, key, format!("1: {what}; use 0 (off) or 2 and up")));
        }
    }
    Ok(())
}

fn instrument(f: &DeviceFile, p: &Path) -> Result<(), InputError> {
    let Some(i) = &f.instrument else {
        return Ok(());
    };
    check_latitude(p, "instrument.latitude_deg", i.latitude_deg)?;
    check_range(
        p,
        "instrument.scale_factor_arcsec_per_pulse",
        i.scale_factor_arcsec_per_pulse,
        1e-6,
        1e3,
        "arcsec/pulse",
    )?;
    check_range(
        p,
        "instrument.sensitive_axis_elevation_deg",
        i.sensitive_axis_elevation_deg,
        1.0,
        89.0,
        "deg",
    )?;
    if let Some(az) = i.reference_azimuth_deg {
        check_range(
            p,
            "instrument.reference_azimuth_deg",
            az,
            -360.0,
            720.0,
            "deg",
        )?;
    }
    if let Some(n) = i.angle_random_walk_deg_per_sqrt_h {
        check_range(
            p,
            "instrument.angle_random_walk_deg_per_sqrt_h",
            n,
            0.0,
            10.0,
            "deg/sqrt(h)",
        )?;
    }
    Ok(())
}
