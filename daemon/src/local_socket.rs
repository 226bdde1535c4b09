//! The daemon's local Unix stream sockets (payload ingest, control): bound with a directory
//! made on demand, a stale socket file replaced but a live one refused, the configured
//! permissions, and removed at shutdown only while still ours.

use std::io;
use std::os::unix::fs::{DirBuilderExt, FileTypeExt, MetadataExt, PermissionsExt};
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
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        let meta =
            std::fs::metadata(dir).map_err(|e| format!("cannot inspect the directory {}: {e}", dir.display()))?;
        // Anyone could replace our socket there (or put theirs first), and clients would talk to
        // them.
        if writable_by_anyone(&meta) {
            return Err(format!(
                "the directory {} is writable by anyone (mode {:o}): use one of the service's own",
                dir.display(),
                meta.mode() & 0o7777
            ));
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
    // Bound and given its mode under a name of its own, then renamed into place: the socket
    // appears at `path` listening, with its mode (between bind and listen a client gets
    // ECONNREFUSED; between bind and chmod the file has the umask's permissions).
    let file_name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let staging = path.with_file_name(format!(".{file_name}.{}", std::process::id()));
    let _ = std::fs::remove_file(&staging);
    let listener = std::os::unix::net::UnixListener::bind(&staging)
        .map_err(|e| format!("cannot bind {}: {e}", staging.display()))?;
    let placed = std::fs::set_permissions(&staging, std::fs::Permissions::from_mode(mode))
        .map_err(|e| format!("cannot set permissions {mode:#o}: {e}"))
        .and_then(|()| {
            std::fs::rename(&staging, path).map_err(|e| format!("cannot move the bound socket in place: {e}"))
        });
    if let Err(e) = placed {
        let _ = std::fs::remove_file(&staging);
        return Err(e);
    }
    listener.set_nonblocking(true).map_err(|e| format!("cannot make non-blocking: {e}"))?;
    let meta = std::fs::symlink_metadata(path).map_err(|e| format!("cannot inspect after bind: {e}"))?;
    Ok((listener, SocketFile { path: path.to_path_buf(), identity: (meta.dev(), meta.ino()) }))
}

/// Where a user's (not the service's) sockets go: `$XDG_RUNTIME_DIR`, else a per-user directory
/// `/tmp/rascene-<uid>` made 0700 (`rascened --sim` puts its payload and control sockets under
/// `<this>/<prefix>/`). Either must be the user's own and writable by nobody else: a directory
/// another user made could hold a socket of theirs in place of the daemon's.
pub fn user_runtime_dir() -> Result<PathBuf, String> {
    let dir = match std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        Some(dir) => PathBuf::from(dir),
        None => {
            let dir = std::env::temp_dir().join(format!("rascene-{}", nix::unistd::Uid::current()));
            match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(format!("cannot create {}: {e}", dir.display())),
            }
            dir
        }
    };
    check_private_dir(&dir)?;
    Ok(dir)
}

/// `dir` is a directory (not a link to one) of this user that no other user can write into.
pub fn check_private_dir(dir: &Path) -> Result<(), String> {
    let meta = std::fs::symlink_metadata(dir).map_err(|e| format!("cannot inspect {}: {e}", dir.display()))?;
    let me = nix::unistd::Uid::current().as_raw();
    if !meta.file_type().is_dir() {
        return Err(format!("{} is not a directory (a link?): remove it, or set XDG_RUNTIME_DIR", dir.display()));
    }
    if meta.uid() != me {
        return Err(format!(
            "{} belongs to uid {}, not to you (uid {me}): another user may have made it to stand in for your \
             sockets; remove it, or set XDG_RUNTIME_DIR",
            dir.display(),
            meta.uid()
        ));
    }
    if meta.mode() & 0o022 != 0 {
        return Err(format!(
            "{} is writable by group or others (mode {:o}): chmod 700 it, or set XDG_RUNTIME_DIR",
            dir.display(),
            meta.mode() & 0o7777
        ));
    }
    Ok(())
}

/// A directory in which anyone may replace anyone's files: writable by others and not sticky (a
/// sticky one such as /tmp only lets owners remove their files).
fn writable_by_anyone(dir: &std::fs::Metadata) -> bool {
    dir.mode() & 0o002 != 0 && dir.mode() & 0o1000 == 0
}

/// The uid at the other end of a connected Unix socket (SO_PEERCRED).
pub fn peer_uid(stream: &std::os::unix::net::UnixStream) -> io::Result<u32> {
    let credentials = nix::sys::socket::getsockopt(stream, nix::sys::socket::sockopt::PeerCredentials)?;
    Ok(credentials.uid())
}

/// A client's check of the daemon it connected to at `socket`: the server must run as root or as
/// the owner of the socket's directory, and that directory must be writable by nobody else.
/// Otherwise another user may have put a socket of theirs in the daemon's place, and an answer
/// (`rf_off: ok`) would come from them.
pub fn check_server(stream: &std::os::unix::net::UnixStream, socket: &Path) -> Result<(), String> {
    let server =
        peer_uid(stream).map_err(|e| format!("{}: cannot read the server's credentials: {e}", socket.display()))?;
    let dir = socket.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let meta = std::fs::metadata(dir).map_err(|e| format!("cannot inspect {}: {e}", dir.display()))?;
    if server != 0 && server != meta.uid() {
        return Err(format!(
            "{}: the server runs as uid {server}, but {} belongs to uid {}: not the daemon's socket, refusing to talk \
             to it",
            socket.display(),
            dir.display(),
            meta.uid()
        ));
    }
    if writable_by_anyone(&meta) {
        return Err(format!(
            "{}: {} is writable by anyone (mode {:o}): anyone could have put this socket there, refusing to talk to it",
            socket.display(),
            dir.display(),
            meta.mode() & 0o7777
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> tempfile::TempDir {
        tempfile::Builder::new().prefix(name).tempdir().expect("a scratch directory")
    }

    #[test]
    fn a_runtime_directory_others_can_write_is_refused_with_the_fix() {
        let root = scratch("rascene-private");
        let dir = root.path().join("run");
        std::fs::DirBuilder::new().mode(0o700).create(&dir).unwrap();
        check_private_dir(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_private_dir(&dir).unwrap_err();
        assert!(e.contains("writable by group or others (mode 777)") && e.contains("chmod 700"), "{e}");
        let link = root.path().join("link");
        std::os::unix::fs::symlink(&dir, &link).unwrap();
        let e = check_private_dir(&link).unwrap_err();
        assert!(e.contains("is not a directory (a link?)"), "{e}");
    }

    #[test]
    fn a_client_talks_to_its_own_daemon_and_not_through_a_world_writable_directory() {
        let root = scratch("rascene-server");
        let socket = root.path().join("control.sock");
        let (listener, _file) = bind(&socket, 0o600, "control.socket_path").unwrap();
        let client = std::os::unix::net::UnixStream::connect(&socket).unwrap();
        assert_eq!(peer_uid(&client).unwrap(), nix::unistd::Uid::current().as_raw());
        check_server(&client, &socket).unwrap();
        // A directory anyone may write into: whoever answers may not be the daemon.
        std::fs::set_permissions(root.path(), std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_server(&client, &socket).unwrap_err();
        assert!(e.contains("writable by anyone") && e.contains("refusing"), "{e}");
        drop(listener);
        std::fs::remove_file(&socket).unwrap();
        let e = bind(&socket, 0o600, "control.socket_path").unwrap_err();
        assert!(e.contains("writable by anyone (mode 777)"), "{e}");
    }
}
