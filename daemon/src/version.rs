//! What this build is: the crate version and the git revision it was built from, for
//! `--version`, the logs and the files the tools write.

use std::sync::OnceLock;

/// `git describe --always --dirty=+` of the checkout it was built from, `unknown` outside one.
pub const GIT_REVISION: &str = git_version::git_version!(args = ["--always", "--dirty=+"], fallback = "unknown");

/// `0.1.0 (git 1a2b3c4)`.
pub fn long() -> &'static str {
    static LONG: OnceLock<String> = OnceLock::new();
    LONG.get_or_init(|| format!("{} (git {GIT_REVISION})", env!("CARGO_PKG_VERSION")))
}
