//! The serial links of the virtual hardware: pty pairs, the symlinks that name them, and the
//! garbage injected on them.

use super::{io_err, VirtualError};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use tokio_serial::SerialStream;

/// Open a pty pair for a served device: the slave end is kept open in `held` (so clients can
/// come and go), and linked from `link_to` when given. Returns the master end and the pty path.
pub(super) fn open_pty(
    held: &mut Vec<SerialStream>,
    link_to: Option<&str>,
    links: &mut Vec<(PathBuf, String)>,
) -> Result<(SerialStream, String), VirtualError> {
    let (master, slave) = SerialStream::pair().map_err(|e| VirtualError::Io {
        what: "pty pair".into(),
        message: e.to_string(),
    })?;
    let name = pty_name(&slave)?;
    held.push(slave);
    if let Some(p) = link_to {
        links.push((link(p, &name)?, name.clone()));
    }
    Ok((master, name))
}

fn pty_name(s: &SerialStream) -> Result<String, VirtualError> {
    use tokio_serial::SerialPort;
    s.name()
        .ok_or_else(|| VirtualError::Config("pty has no name".into()))
}

/// Create (or replace) a symlink `path` → `target`. An existing non-symlink is not touched.
fn link(path: &str, target: &str) -> Result<PathBuf, VirtualError> {
    let p = PathBuf::from(path);
    if let Ok(meta) = std::fs::symlink_metadata(&p) {
        if meta.file_type().is_symlink() {
            std::fs::remove_file(&p).map_err(io_err(format!("remove old link {path}")))?;
        } else {
            return Err(VirtualError::Config(format!(
                "{path} exists and is not a symlink; not replacing it"
            )));
        }
    }
    std::os::unix::fs::symlink(target, &p)
        .map_err(io_err(format!("symlink {path} -> {target}")))?;
    Ok(p)
}

/// Garbage: printable-looking noise and high bytes, never a valid line of either protocol.
pub(super) fn garbage(rng: &mut ChaCha8Rng) -> Vec<u8> {
    let n = rng.random_range(3..20);
    let mut v = vec![b'~'];
    v.extend((0..n).map(|_| {
        let b: u8 = rng.random();
        if b == b'\r' || b == b'\n' || b == 0x07 {
            b'#'
        } else {
            b
        }
    }));
    v
}
