//! iceoryx2's root directory (its `global.root-path`: the node and service files) must be this
//! service's own. The first program to use a root creates it; under the default `/tmp/iceoryx2/`
//! any local user's iceoryx2 program can be that first one, and iceoryx2 then fails with a bare
//! `InternalError`. Checked before the first node, and again to explain a node that cannot be
//! created.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

use thiserror::Error;

/// The fix, for every refusal.
const FIX: &str = "point iceoryx2's root at a directory of this service's own: deploy/iceoryx2.toml \
     (root-path = \"/run/rascene/iceoryx2/\", in the unit's RuntimeDirectory) installed as \
     /etc/iceoryx2/iceoryx2.toml, for the daemon and its subscribers alike";

/// The root path of iceoryx2's global configuration (`/etc/iceoryx2/iceoryx2.toml`,
/// `~/.config/iceoryx2/iceoryx2.toml` or `config/iceoryx2.toml`, else `/tmp/iceoryx2/`).
pub fn configured_root() -> PathBuf {
    PathBuf::from(iceoryx2::config::Config::global_config().global.root_path().to_string())
}

/// Why a root is refused; each message names the path, the owner or the mode, and the fix.
#[derive(Debug, Error)]
pub enum RootError {
    #[error("iceoryx2 root {}: {source}; {}", .path.display(), FIX)]
    Unreadable { path: PathBuf, source: std::io::Error },
    #[error("iceoryx2 root {} is not a directory; {}", .path.display(), FIX)]
    NotADirectory { path: PathBuf },
    #[error(
        "iceoryx2 root {} belongs to {owner}, not to {caller} who runs this: another user's iceoryx2 \
         program created it first, and iceoryx2 cannot use it; {} (or remove {} as its owner)",
        .path.display(), FIX, .path.display()
    )]
    AnotherOwner { path: PathBuf, owner: String, caller: String },
    #[error(
        "iceoryx2 root {} is writable by every user (mode {mode:04o}): another user could replace its \
         files; chmod o-w {} (iceoryx2 creates it 0750), or {}",
        .path.display(), .path.display(), FIX
    )]
    WritableByEveryone { path: PathBuf, mode: u32 },
}

/// Refuses an existing root that another user owns or that every user can write to. A root
/// that does not exist yet is fine: iceoryx2 creates it, the caller's own, 0750 (checked again
/// once a node exists).
pub fn check_root(root: &Path) -> Result<(), RootError> {
    let path = root.to_path_buf();
    let metadata = match std::fs::metadata(root) {
        Ok(metadata) => metadata,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(source) => return Err(RootError::Unreadable { path, source }),
    };
    if !metadata.is_dir() {
        return Err(RootError::NotADirectory { path });
    }
    let me = nix::unistd::geteuid().as_raw();
    if metadata.uid() != me {
        return Err(RootError::AnotherOwner { path, owner: user_name(metadata.uid()), caller: user_name(me) });
    }
    let mode = metadata.permissions().mode() & 0o7777;
    if mode & 0o002 != 0 {
        return Err(RootError::WritableByEveryone { path, mode });
    }
    Ok(())
}

/// `alice (uid 1001)`, or the uid alone when it has no name.
fn user_name(uid: u32) -> String {
    match nix::unistd::User::from_uid(nix::unistd::Uid::from_raw(uid)) {
        Ok(Some(user)) => format!("{} (uid {uid})", user.name),
        _ => format!("uid {uid}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_missing_root_passes_a_file_or_a_directory_every_user_can_write_is_refused_with_the_fix() {
        let base = std::env::temp_dir().join(format!("rascene-root-check-{}", std::process::id()));
        std::fs::create_dir_all(&base).unwrap();
        assert!(check_root(&base.join("not-yet")).is_ok(), "iceoryx2 creates a missing root itself");

        let file = base.join("a-file");
        std::fs::write(&file, b"").unwrap();
        let refused = check_root(&file).unwrap_err();
        let said = refused.to_string();
        assert!(matches!(refused, RootError::NotADirectory { .. }), "{refused:?}");
        assert!(said.contains(&file.display().to_string()) && said.contains("deploy/iceoryx2.toml"), "{said}");

        let shared = base.join("shared");
        std::fs::create_dir_all(&shared).unwrap();
        std::fs::set_permissions(&shared, std::fs::Permissions::from_mode(0o777)).unwrap();
        let refused = check_root(&shared).unwrap_err();
        let said = refused.to_string();
        assert!(matches!(refused, RootError::WritableByEveryone { mode: 0o777, .. }), "{refused:?}");
        assert!(said.contains("mode 0777") && said.contains(&format!("chmod o-w {}", shared.display())), "{said}");
        std::fs::set_permissions(&shared, std::fs::Permissions::from_mode(0o750)).unwrap();
        assert!(check_root(&shared).is_ok(), "the caller's own 0750 root");
        std::fs::remove_dir_all(&base).unwrap();
    }
}
