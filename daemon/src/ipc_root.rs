//! iceoryx2's root directory (its `global.root-path`: the node and service files) must be this
//! service's own. The first program to use a root creates it; under the default `/tmp/iceoryx2/`
//! any local user's iceoryx2 program can be that first one, and iceoryx2 then fails with a bare
//! `InternalError`. Checked before the first node, and again to explain a node that cannot be
//! created.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The fix, for every refusal.
const FIX: &str = "point iceoryx2's root at a directory of this service's own: deploy/iceoryx2.toml \
     (root-path = \"/run/rascene/iceoryx2/\", in the unit's RuntimeDirectory) installed as \
     /etc/iceoryx2/iceoryx2.toml, for the daemon and its subscribers alike";

/// The root path of iceoryx2's global configuration (`/etc/iceoryx2/iceoryx2.toml`,
/// `~/.config/iceoryx2/iceoryx2.toml` or `config/iceoryx2.toml`, else `/tmp/iceoryx2/`).
pub fn configured_root() -> PathBuf {
    PathBuf::from(iceoryx2::config::Config::global_config().global.root_path().to_string())
}

/// Refuses an existing root that another user owns or that every user can write to, naming the
/// path, the owner and the fix. A root that does not exist yet is fine: iceoryx2 creates it, the
/// caller's own, 0750 (checked again once a node exists).
pub fn check_root(root: &Path) -> Result<(), String> {
    let metadata = match std::fs::metadata(root) {
        Ok(metadata) => metadata,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(format!("iceoryx2 root {}: {e}; {FIX}", root.display())),
    };
    if !metadata.is_dir() {
        return Err(format!("iceoryx2 root {} is not a directory; {FIX}", root.display()));
    }
    let me = nix::unistd::geteuid().as_raw();
    if metadata.uid() != me {
        return Err(format!(
            "iceoryx2 root {} belongs to {}, not to {} who runs this: another user's iceoryx2 program \
             created it first, and iceoryx2 cannot use it; {FIX} (or remove {} as its owner)",
            root.display(),
            user_name(metadata.uid()),
            user_name(me),
            root.display()
        ));
    }
    let mode = metadata.permissions().mode() & 0o7777;
    if mode & 0o002 != 0 {
        return Err(format!(
            "iceoryx2 root {} is writable by every user (mode {mode:04o}): another user could replace its \
             files; chmod o-w {} (iceoryx2 creates it 0750), or {FIX}",
            root.display(),
            root.display()
        ));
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
