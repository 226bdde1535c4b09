//! The daemon and the simulated board as two processes: `hwsim serve` emulating the device's
//! Linux interfaces under a directory, `rascened` running on them as on the device.
//!
//! The binaries are not built by `cargo test` for this package: they come from
//! `$RASCENE_BIN_DIR` when set (test.sh points it at the release build), else from the target
//! directory of this test executable (`target/<profile>/`, filled by `cargo build -p rascened
//! -p rascene-hwsim --bins`).

use std::ffi::OsStr;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use rascene_hwsim::serve::{BoardStatus, DeviceTreeLayout};
use rascene_proto::radio_frame::{service_name, RADIO_FRAME_SERVICE};

/// Overrides where the `hwsim` and `rascened` binaries are.
pub const BIN_DIR_VARIABLE: &str = "RASCENE_BIN_DIR";

/// How often the tests look at the board's status file: far below the latencies they measure.
pub const STATUS_POLL: Duration = Duration::from_millis(1);

/// The path of the workspace binary `name`.
pub fn binary(name: &str) -> PathBuf {
    let dir = match std::env::var_os(BIN_DIR_VARIABLE) {
        Some(dir) => PathBuf::from(dir),
        None => {
            let exe = std::env::current_exe().expect("the test executable's path");
            // target/<profile>/deps/<test>-<hash>
            exe.parent()
                .and_then(Path::parent)
                .expect("the test executable lies in target/<profile>/deps")
                .to_path_buf()
        }
    };
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} does not exist: build it first (`cargo build -p rascened -p rascene-hwsim --bins`), or set {BIN_DIR_VARIABLE}",
        path.display()
    );
    path
}

/// A directory under the system's temporary directory, removed with everything in it on drop.
pub struct ScratchDir {
    path: PathBuf,
}

impl ScratchDir {
    pub fn new(test: &str) -> ScratchDir {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let name = format!("rascene-{test}-{}-{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed));
        let path = std::env::temp_dir().join(name);
        std::fs::create_dir_all(&path).unwrap_or_else(|e| panic!("cannot create {}: {e}", path.display()));
        ScratchDir { path }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// The last `lines` lines of a log file, for failure messages.
pub fn log_tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| format!("(cannot read {}: {e})", path.display()));
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Waits up to `timeout` for `child` to exit.
fn wait_with_timeout(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().expect("waitpid on our child") {
            return Some(status);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A running `hwsim serve`; killed (SIGKILL) on drop if still running.
pub struct HwsimServe {
    child: Child,
    pub layout: DeviceTreeLayout,
    log: PathBuf,
}

impl HwsimServe {
    /// Starts `hwsim serve --dir <scratch>/board <args>`, its log in `<scratch>/hwsim.log`, and
    /// waits up to `startup_timeout` for its `ready` line.
    pub fn start(scratch: &Path, args: &[&OsStr], startup_timeout: Duration) -> HwsimServe {
        let dir = scratch.join("board");
        let log = scratch.join("hwsim.log");
        let mut child = Command::new(binary("hwsim"))
            .arg("serve")
            .arg("--dir")
            .arg(&dir)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(File::create(&log).expect("hwsim log file"))
            .spawn()
            .expect("hwsim starts");
        let stdout = child.stdout.take().expect("piped stdout");
        let (lines_tx, lines_rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                if lines_tx.send(line).is_err() {
                    return;
                }
            }
        });
        let announced = lines_rx.recv_timeout(startup_timeout);
        let served =
            HwsimServe { child, layout: DeviceTreeLayout { dir: std::fs::canonicalize(&dir).unwrap_or(dir) }, log };
        match announced {
            Ok(Ok(line)) if line == "ready" => served,
            other => panic!(
                "hwsim serve did not print `ready` within {startup_timeout:?} (got {other:?}); its log:\n{}",
                log_tail(&served.log, 30)
            ),
        }
    }

    /// The board's status file, read now.
    pub fn status(&self) -> BoardStatus {
        match BoardStatus::read(&self.layout.status_file()) {
            Ok(Some(status)) => status,
            Ok(None) => panic!("{} is missing", self.layout.status_file().display()),
            Err(e) => panic!("{e}"),
        }
    }

    /// Polls the status file every [`STATUS_POLL`] until `accept` holds; returns that status
    /// and when it was read. Panics after `timeout`, naming `what`.
    pub fn wait_for_status(
        &self,
        what: &str,
        timeout: Duration,
        accept: impl Fn(&BoardStatus) -> bool,
    ) -> (BoardStatus, Instant) {
        let deadline = Instant::now() + timeout;
        loop {
            let status = self.status();
            let seen_at = Instant::now();
            if accept(&status) {
                return (status, seen_at);
            }
            assert!(seen_at < deadline, "hwsim status not {what} within {timeout:?}: {status:?}");
            std::thread::sleep(STATUS_POLL);
        }
    }

    pub fn log(&self) -> String {
        log_tail(&self.log, 30)
    }

    /// Sends one command line to the board's control socket (`fault = { kind = ... }`) and
    /// returns its answer line.
    pub fn control(&self, line: &str) -> String {
        use std::io::Write;
        let mut stream = std::os::unix::net::UnixStream::connect(self.layout.control_socket()).unwrap();
        writeln!(stream, "{line}").unwrap();
        let mut answer = String::new();
        BufReader::new(stream).read_line(&mut answer).unwrap();
        answer.trim().to_string()
    }

    /// SIGTERM, then waits up to `timeout` for the exit.
    pub fn terminate(mut self, timeout: Duration) -> ExitStatus {
        let sent = Command::new("kill").arg("-TERM").arg(self.child.id().to_string()).status().expect("kill runs");
        assert!(sent.success(), "kill -TERM {} failed", self.child.id());
        match wait_with_timeout(&mut self.child, timeout) {
            Some(status) => status,
            None => panic!("hwsim did not exit within {timeout:?} of SIGTERM; its log:\n{}", self.log()),
        }
    }
}

impl Drop for HwsimServe {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A running `rascened`; killed (SIGKILL) on drop if still running.
pub struct DaemonProcess {
    child: Child,
    log: PathBuf,
}

impl DaemonProcess {
    /// Starts `rascened --config <config> --service-prefix <prefix> <args>`, its log in
    /// `<scratch>/<log_name>`.
    pub fn start(scratch: &Path, log_name: &str, config: &Path, prefix: &str, args: &[&str]) -> DaemonProcess {
        Self::spawn(Command::new(binary("rascened")), scratch, log_name, config, prefix, args)
    }

    /// [`DaemonProcess::start`] with at most `limit` open file descriptors (RLIMIT_NOFILE, as
    /// systemd's `LimitNOFILE=` sets it; or the hard limit when lower), through `ulimit -n`.
    pub fn start_with_descriptor_limit(
        scratch: &Path,
        log_name: &str,
        config: &Path,
        prefix: &str,
        args: &[&str],
        limit: u32,
    ) -> DaemonProcess {
        let mut shell = Command::new("sh");
        // Where the hard limit is lower still, the lower one holds: stricter, not an error.
        shell.arg("-c").arg(format!("ulimit -n {limit} 2>/dev/null; exec \"$0\" \"$@\"")).arg(binary("rascened"));
        Self::spawn(shell, scratch, log_name, config, prefix, args)
    }

    fn spawn(
        mut command: Command,
        scratch: &Path,
        log_name: &str,
        config: &Path,
        prefix: &str,
        args: &[&str],
    ) -> DaemonProcess {
        let log = scratch.join(log_name);
        let child = command
            .arg("--config")
            .arg(config)
            .arg("--service-prefix")
            .arg(prefix)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(File::create(&log).expect("daemon log file"))
            .spawn()
            .expect("rascened starts");
        DaemonProcess { child, log }
    }

    pub fn log(&self) -> String {
        log_tail(&self.log, 30)
    }

    /// Waits up to `timeout` for the daemon to exit by itself.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        match wait_with_timeout(&mut self.child, timeout) {
            Some(status) => status,
            None => panic!("rascened did not exit within {timeout:?}; its log:\n{}", self.log()),
        }
    }

    /// Whether the daemon is still running.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Sends `signal` (a name `kill` knows: TERM, INT, ...); returns the instant just before.
    pub fn signal(&mut self, signal: &str) -> Instant {
        let sent_at = Instant::now();
        let status = Command::new("kill").arg(format!("-{signal}")).arg(self.child.id().to_string()).status();
        assert!(status.is_ok_and(|s| s.success()), "kill -{signal} of our own child");
        sent_at
    }

    /// SIGKILL (no clean-up runs in the daemon); returns the instant just before the signal.
    pub fn kill_9(&mut self) -> Instant {
        let sent_at = Instant::now();
        self.child.kill().expect("SIGKILL to our own child");
        self.child.wait().expect("reap the killed daemon");
        sent_at
    }
}

/// `rascened --sim` without the payload stream, its control socket at `<scratch>/control.sock`
/// with `control_keys` added to `[control]`; returns once `<prefix>/radio_frame` exists, with the
/// daemon, its prefix and the socket's path.
pub fn start_sim_with_control(scratch: &Path, test: &str, control_keys: &str) -> (DaemonProcess, String, PathBuf) {
    let socket = scratch.join("control.sock");
    let config = scratch.join("rascened.toml");
    std::fs::write(
        &config,
        format!("[payload]\nenabled = false\n[control]\nsocket_path = {:?}\n{control_keys}", socket.to_str().unwrap()),
    )
    .expect("the daemon's configuration");
    let prefix = crate::unique_prefix(test);
    let mut daemon = DaemonProcess::start(scratch, "rascened.log", &config, &prefix, &["--sim"]);
    wait_for_radio_frame_service(&prefix, Duration::from_secs(60), &mut daemon);
    (daemon, prefix, socket)
}

impl Drop for DaemonProcess {
    fn drop(&mut self) {
        if self.is_running() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Waits until `<prefix>/radio_frame` exists (the daemon creates it before the frame trigger
/// starts), so that a subscriber opened then sees the first frame.
pub fn wait_for_radio_frame_service(prefix: &str, timeout: Duration, daemon: &mut DaemonProcess) {
    // The look-up loads iceoryx2's global configuration, which warns when there is no file.
    set_log_level_from_env_or(LogLevel::Error);
    let name: ServiceName = service_name(prefix, RADIO_FRAME_SERVICE).as_str().try_into().expect("service name");
    let deadline = Instant::now() + timeout;
    loop {
        let exists = ipc::Service::does_exist(&name, Config::global_config(), MessagingPattern::PublishSubscribe);
        if matches!(exists, Ok(true)) {
            return;
        }
        assert!(daemon.is_running(), "rascened exited before creating its service; its log:\n{}", daemon.log());
        assert!(Instant::now() < deadline, "no {prefix}/radio_frame service within {timeout:?}");
        std::thread::sleep(Duration::from_millis(2));
    }
}
