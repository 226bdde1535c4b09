//! The daemon's local Unix stream sockets (payload ingest, control): bound with a directory
//! made on demand, a stale socket file replaced but a live one refused, the configured
//! permissions, and removed at shutdown only while still ours.

use std::io;
use std::os::unix::fs::{DirBuilderExt, FileTypeExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

use thiserror::Error;
use tracing::{info, warn};

/// Why a local socket or its directory is refused; each message names the path and the fix.
#[derive(Debug, Error)]
pub enum LocalSocketError {
    #[error("cannot create the directory {}: {source}{}", dir.display(), match permission_key {
        Some(key) => format!(" (create it with the daemon's user as owner, or point {key} elsewhere)"),
        None => String::new(),
    })]
    CreateDirectory { dir: PathBuf, source: io::Error, permission_key: Option<String> },
    /// `what`: "the directory " or "".
    #[error("cannot inspect {what}{}: {source}", path.display())]
    Inspect { what: &'static str, path: PathBuf, source: io::Error },
    #[error("the directory {} is writable by anyone (mode {mode:o}): use one of the service's own", dir.display())]
    DirectoryWritableByAnyone { dir: PathBuf, mode: u32 },
    #[error("another process is listening on this socket")]
    InUse,
    #[error("exists and is not a socket; not removing it")]
    NotASocket,
    #[error("{what}: {source}")]
    Socket { what: &'static str, source: io::Error },
    #[error("cannot bind {}: {source}", path.display())]
    Bind { path: PathBuf, source: io::Error },
    #[error("cannot set permissions {mode:#o}: {source}")]
    Permissions { mode: u32, source: io::Error },
    #[error("{} is not a directory (a link?): remove it, or set XDG_RUNTIME_DIR", dir.display())]
    NotADirectory { dir: PathBuf },
    #[error(
        "{} belongs to uid {owner}, not to you (uid {me}): another user may have made it to stand in for your \
         sockets; remove it, or set XDG_RUNTIME_DIR",
        dir.display()
    )]
    NotYours { dir: PathBuf, owner: u32, me: u32 },
    #[error("{} is writable by group or others (mode {mode:o}): chmod 700 it, or set XDG_RUNTIME_DIR", dir.display())]
    NotPrivate { dir: PathBuf, mode: u32 },
    #[error("{}: cannot read the server's credentials: {source}", socket.display())]
    Credentials { socket: PathBuf, source: io::Error },
    #[error(
        "{}: the server runs as uid {server}, but {} belongs to uid {owner}: not the daemon's socket, refusing to talk \
         to it",
        socket.display(),
        dir.display()
    )]
    ForeignServer { socket: PathBuf, server: u32, dir: PathBuf, owner: u32 },
    #[error(
        "{}: {} is writable by anyone (mode {mode:o}): anyone could have put this socket there, refusing to talk to it",
        socket.display(),
        dir.display()
    )]
    ServerDirectoryWritableByAnyone { socket: PathBuf, dir: PathBuf, mode: u32 },
}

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
pub fn bind(
    path: &Path,
    mode: u32,
    key: &str,
) -> Result<(std::os::unix::net::UnixListener, SocketFile), LocalSocketError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        if !dir.exists() {
            std::fs::create_dir_all(dir).map_err(|e| LocalSocketError::CreateDirectory {
                dir: dir.to_path_buf(),
                permission_key: (e.kind() == io::ErrorKind::PermissionDenied).then(|| key.to_string()),
                source: e,
            })?;
        }
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        let meta = std::fs::metadata(dir).map_err(|e| LocalSocketError::Inspect {
            what: "the directory ",
            path: dir.to_path_buf(),
            source: e,
        })?;
        // Anyone could replace our socket there (or put theirs first), and clients would talk to
        // them.
        if writable_by_anyone(&meta) {
            return Err(LocalSocketError::DirectoryWritableByAnyone {
                dir: dir.to_path_buf(),
                mode: meta.mode() & 0o7777,
            });
        }
    }
    match std::fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_socket() => match std::os::unix::net::UnixStream::connect(path) {
            Ok(_) => return Err(LocalSocketError::InUse),
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {
                std::fs::remove_file(path)
                    .map_err(|e| LocalSocketError::Socket { what: "cannot remove the stale socket file", source: e })?;
                info!("removed the stale socket {}", path.display());
            }
            Err(e) => return Err(LocalSocketError::Socket { what: "exists and cannot be probed", source: e }),
        },
        Ok(_) => return Err(LocalSocketError::NotASocket),
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(LocalSocketError::Inspect { what: "", path: path.to_path_buf(), source: e }),
    }
    // Bound and given its mode under a name of its own, then renamed into place: the socket
    // appears at `path` listening, with its mode (between bind and listen a client gets
    // ECONNREFUSED; between bind and chmod the file has the umask's permissions).
    let file_name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let staging = path.with_file_name(format!(".{file_name}.{}", std::process::id()));
    let _ = std::fs::remove_file(&staging);
    let listener = std::os::unix::net::UnixListener::bind(&staging)
        .map_err(|e| LocalSocketError::Bind { path: staging.clone(), source: e })?;
    let placed = std::fs::set_permissions(&staging, std::fs::Permissions::from_mode(mode))
        .map_err(|e| LocalSocketError::Permissions { mode, source: e })
        .and_then(|()| {
            std::fs::rename(&staging, path)
                .map_err(|e| LocalSocketError::Socket { what: "cannot move the bound socket in place", source: e })
        });
    if let Err(e) = placed {
        let _ = std::fs::remove_file(&staging);
        return Err(e);
    }
    listener
        .set_nonblocking(true)
        .map_err(|e| LocalSocketError::Socket { what: "cannot make non-blocking", source: e })?;
    let meta = std::fs::symlink_metadata(path).map_err(|e| LocalSocketError::Inspect {
        what: "",
        path: path.to_path_buf(),
        source: e,
    })?;
    Ok((listener, SocketFile { path: path.to_path_buf(), identity: (meta.dev(), meta.ino()) }))
}

/// Where a user's (not the service's) sockets go: `$XDG_RUNTIME_DIR`, else a per-user directory
/// `/tmp/rascene-<uid>` made 0700 (`rascened --sim` puts its payload and control sockets under
/// `<this>/<prefix>/`). Either must be the user's own and writable by nobody else: a directory
/// another user made could hold a socket of theirs in place of the daemon's.
pub fn user_runtime_dir() -> Result<PathBuf, LocalSocketError> {
    let dir = match std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        Some(dir) => PathBuf::from(dir),
        None => {
            let dir = std::env::temp_dir().join(format!("rascene-{}", nix::unistd::Uid::current()));
            match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(LocalSocketError::CreateDirectory { dir, source: e, permission_key: None }),
            }
            dir
        }
    };
    check_private_dir(&dir)?;
    Ok(dir)
}

/// `dir` is a directory (not a link to one) of this user that no other user can write into.
pub fn check_private_dir(dir: &Path) -> Result<(), LocalSocketError> {
    let meta = std::fs::symlink_metadata(dir).map_err(|e| LocalSocketError::Inspect {
        what: "",
        path: dir.to_path_buf(),
        source: e,
    })?;
    let me = nix::unistd::Uid::current().as_raw();
    if !meta.file_type().is_dir() {
        return Err(LocalSocketError::NotADirectory { dir: dir.to_path_buf() });
    }
    if meta.uid() != me {
        return Err(LocalSocketError::NotYours { dir: dir.to_path_buf(), owner: meta.uid(), me });
    }
    if meta.mode() & 0o022 != 0 {
        return Err(LocalSocketError::NotPrivate { dir: dir.to_path_buf(), mode: meta.mode() & 0o7777 });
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
pub fn check_server(stream: &std::os::unix::net::UnixStream, socket: &Path) -> Result<(), LocalSocketError> {
    let server =
        peer_uid(stream).map_err(|e| LocalSocketError::Credentials { socket: socket.to_path_buf(), source: e })?;
    let dir = socket.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let meta = std::fs::metadata(dir).map_err(|e| LocalSocketError::Inspect {
        what: "",
        path: dir.to_path_buf(),
        source: e,
    })?;
    if server != 0 && server != meta.uid() {
        return Err(LocalSocketError::ForeignServer {
            socket: socket.to_path_buf(),
            server,
            dir: dir.to_path_buf(),
            owner: meta.uid(),
        });
    }
    if writable_by_anyone(&meta) {
        return Err(LocalSocketError::ServerDirectoryWritableByAnyone {
            socket: socket.to_path_buf(),
            dir: dir.to_path_buf(),
            mode: meta.mode() & 0o7777,
        });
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
        let e = check_private_dir(&dir).unwrap_err().to_string();
        assert!(e.contains("writable by group or others (mode 777)") && e.contains("chmod 700"), "{e}");
        let link = root.path().join("link");
        std::os::unix::fs::symlink(&dir, &link).unwrap();
        let e = check_private_dir(&link).unwrap_err().to_string();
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
        let e = check_server(&client, &socket).unwrap_err().to_string();
        assert!(e.contains("writable by anyone") && e.contains("refusing"), "{e}");
        drop(listener);
        std::fs::remove_file(&socket).unwrap();
        let e = bind(&socket, 0o600, "control.socket_path").unwrap_err().to_string();
        assert!(e.contains("writable by anyone (mode 777)"), "{e}");
    }
}
