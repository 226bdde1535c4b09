//! The daemon's local Unix stream sockets (payload ingest, control): bound with a directory
//! made on demand, a stale socket file replaced but a live one refused, the configured
//! permissions, and removed at shutdown only while still ours.

use std::io;
use std::os::unix::fs::{FileTypeExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

use tracing::{info, warn};

/// A socket file this daemon bound: removed on drop unless another process replaced it.
#[derive(Debug)]
pub struct SocketFile {
    path: PathBuf,
    /// (device, inode) of the file we bound.
    identity: (u64, u64),
}

impl SocketFile {
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for SocketFile {
    fn drop(&mut self) {
        match std::fs::symlink_metadata(&self.path) {
            Ok(meta) if (meta.dev(), meta.ino()) == self.identity => {
                if let Err(e) = std::fs::remove_file(&self.path) {
                    warn!("cannot remove the socket {}: {e}", self.path.display());
                }
            }
            _ => {}
        }
    }
}

/// Binds a non-blocking listener at `path` with permission bits `mode`; `key` is the
/// configuration key that names the path, for the hints. The error is a reason to show after
/// the key.
pub fn bind(path: &Path, mode: u32, key: &str) -> Result<(std::os::unix::net::UnixListener, SocketFile), String> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        if !dir.exists() {
            std::fs::create_dir_all(dir).map_err(|e| {
                let hint = if e.kind() == io::ErrorKind::PermissionDenied {
                    format!(" (create it with the daemon's user as owner, or point {key} elsewhere)")
                } else {
                    String::new()
                };
                format!("cannot create the directory {}: {e}{hint}", dir.display())
            })?;
        }
    }
    match std::fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_socket() => match std::os::unix::net::UnixStream::connect(path) {
            Ok(_) => return Err("another process is listening on this socket".into()),
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {
                std::fs::remove_file(path).map_err(|e| format!("cannot remove the stale socket file: {e}"))?;
                info!("removed the stale socket {}", path.display());
            }
            Err(e) => return Err(format!("exists and cannot be probed: {e}")),
        },
        Ok(_) => return Err("exists and is not a socket; not removing it".into()),
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(format!("cannot inspect: {e}")),
    }
    let listener = std::os::unix::net::UnixListener::bind(path).map_err(|e| format!("cannot bind: {e}"))?;
    // Between bind and chmod the file has the umask's permissions; the directory's
    // permissions are what guards that instant.
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .map_err(|e| format!("cannot set permissions {mode:#o}: {e}"))?;
    listener.set_nonblocking(true).map_err(|e| format!("cannot make non-blocking: {e}"))?;
    let meta = std::fs::symlink_metadata(path).map_err(|e| format!("cannot inspect after bind: {e}"))?;
    Ok((listener, SocketFile { path: path.to_path_buf(), identity: (meta.dev(), meta.ino()) }))
}

/// Where a user's (not the service's) sockets go: `$XDG_RUNTIME_DIR`, else a per-user directory
/// under /tmp (`rascened --sim` puts its payload and control sockets under `<this>/rascene/`).
pub fn user_runtime_dir() -> PathBuf {
    std::env::var_os("XDG_RUNTIME_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join(format!("rascene-{}", nix::unistd::Uid::current())))
}
