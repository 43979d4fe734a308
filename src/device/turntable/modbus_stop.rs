//! The emergency stop of a Modbus turntable, outside the async adapter: raw Modbus TCP writes
//! on a fresh blocking connection, and Modbus RTU write frames (with their CRC) for a duplicate
//! of the serial port. See [`super::modbus::ModbusTurntable`]'s `emergency_stop`.

use super::modbus_map as regs;
use crate::device::file::RegisterConfig;

/// The emergency stop of a Modbus TCP turntable ([`crate::device::Turntable::emergency_stop`]): a fresh
/// blocking connection to `address` (no tokio, nothing shared with the async adapter, whose
/// link may be stuck) writing each `(name, register, value)` in turn as one request (function
/// 06 for a one-word register, 16 for more; values through [`regs::encode`]). Every wait ends by
/// `deadline`. All writes are attempted; the first error is returned.
pub(crate) fn blocking_tcp_write(
    address: &str,
    unit: u8,
    writes: &[(String, RegisterConfig, f64)],
    deadline: std::time::Instant,
) -> Result<(), String> {
    use std::io::{Read, Write};
    use std::net::{TcpStream, ToSocketAddrs};
    let left = || {
        deadline
            .checked_duration_since(std::time::Instant::now())
            .filter(|d| !d.is_zero())
            .ok_or_else(|| format!("Modbus TCP {address}: out of time"))
    };
    let sa = address
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {address}: {e}"))?
        .next()
        .ok_or_else(|| format!("{address} resolves to nothing"))?;
    let mut s = TcpStream::connect_timeout(&sa, left()?)
        .map_err(|e| format!("connect to {address}: {e}"))?;
    let _ = s.set_nodelay(true);
    let mut first_err = None;
    for (i, (name, reg, value)) in writes.iter().enumerate() {
        let mut one = || -> Result<(), String> {
            let words = regs::encode(reg, *value).ok_or_else(|| {
                format!(
                    "value {value} does not fit register `{name}` ({:?})",
                    reg.ty
                )
            })?;
            let mut pdu = Vec::with_capacity(6 + 2 * words.len());
            if words.len() == 1 {
                pdu.push(0x06);
                pdu.extend(reg.address.to_be_bytes());
                pdu.extend(words[0].to_be_bytes());
            } else {
                pdu.push(0x10);
                pdu.extend(reg.address.to_be_bytes());
                pdu.extend((words.len() as u16).to_be_bytes());
                pdu.push((2 * words.len()) as u8);
                for w in &words {
                    pdu.extend(w.to_be_bytes());
                }
            }
            let tid = 0xE500u16.wrapping_add(i as u16).to_be_bytes();
            let mut adu = Vec::with_capacity(7 + pdu.len());
            adu.extend(tid);
            adu.extend([0, 0]);
            adu.extend(((pdu.len() + 1) as u16).to_be_bytes());
            adu.push(unit);
            adu.extend(&pdu);
            let io = |e: std::io::Error| format!("writing register `{name}` on {address}: {e}");
            s.set_write_timeout(Some(left()?)).map_err(io)?;
            s.write_all(&adu).map_err(io)?;
            s.set_read_timeout(Some(left()?)).map_err(io)?;
            let mut head = [0u8; 7];
            s.read_exact(&mut head).map_err(io)?;
            let len = usize::from(u16::from_be_bytes([head[4], head[5]]));
            if !(2..=254).contains(&len) || head[..2] != tid {
                return Err(format!(
                    "writing register `{name}` on {address}: not an answer to the request (header {head:02X?})"
                ));
            }
            let mut body = vec![0u8; len - 1];
            s.read_exact(&mut body).map_err(io)?;
            match body.first() {
                Some(&f) if f == pdu[0] => Ok(()),
                Some(&f) if f == pdu[0] | 0x80 => Err(format!(
                    "exception {:#04X} writing register `{name}` (address {}) on {address}",
                    body.get(1).copied().unwrap_or(0),
                    reg.address
                )),
                _ => Err(format!(
                    "writing register `{name}` on {address}: unexpected answer {body:02X?}"
                )),
            }
        };
        if let Err(e) = one() {
            first_err.get_or_insert(e);
        }
    }
    first_err.map_or(Ok(()), Err)
}

/// A Modbus RTU request writing `words` at `address` of `slave` (function 06 for one word,
/// 16 for more), CRC appended.
pub(crate) fn rtu_write_frame(slave: u8, address: u16, words: &[u16]) -> Vec<u8> {
    let mut f = vec![slave];
    if words.len() == 1 {
        f.push(0x06);
        f.extend(address.to_be_bytes());
        f.extend(words[0].to_be_bytes());
    } else {
        f.push(0x10);
        f.extend(address.to_be_bytes());
        f.extend((words.len() as u16).to_be_bytes());
        f.push((2 * words.len()) as u8);
        for w in words {
            f.extend(w.to_be_bytes());
        }
    }
    let crc = crc16_modbus(&f);
    f.extend(crc.to_le_bytes());
    f
}

/// CRC-16/MODBUS (reflected polynomial 0xA001, initial value 0xFFFF).
pub(crate) fn crc16_modbus(bytes: &[u8]) -> u16 {
    let mut crc = 0xFFFFu16;
    for &b in bytes {
        crc ^= u16::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xA001
            } else {
                crc >> 1
            };
        }
    }
    crc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rtu_frames_carry_the_standard_crc() {
        // The specification's example: read 10 registers from 0x006B of slave 0x11 ends in
        // CRC 0x8776 (sent low byte first).
        assert_eq!(
            crc16_modbus(&[0x11, 0x03, 0x00, 0x6B, 0x00, 0x03]).to_le_bytes(),
            [0x76, 0x87]
        );
        let f = rtu_write_frame(1, 2, &[0, 0]);
        assert_eq!(&f[..7], &[1, 0x10, 0, 2, 0, 2, 4]);
        assert_eq!(crc16_modbus(&f), 0, "a frame with its CRC checks to 0");
    }
}
