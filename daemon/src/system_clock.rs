//! Whether the system clock (CLOCK_REALTIME, the clock of every `sys_timestamp_ns`) is
//! disciplined, as the kernel says, and which time daemons run.
//!
//! The kernel's NTP state (`adjtimex(2)` read-only: no privilege needed) is what chronyd, ntpd,
//! systemd-timesyncd and linuxptp's phc2sys all maintain: they clear `STA_UNSYNC` while they
//! hold the clock synchronised and set the estimated and maximum error. It does not name the
//! source, so the daemon also looks for those programs among the processes it can see
//! (`/proc/<pid>/comm`) and for the files they keep while they run (its unit's
//! `ProtectProc=invisible`, like a `/proc` mounted with `hidepid`, hides other users'
//! processes; phc2sys and timemaster keep no such file).

use std::path::Path;

use rascene_proto::status::CLOCK_SOURCES;

/// The system clock's discipline at one instant. The default: nothing known, unsynchronised.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SystemClockState {
    /// The kernel holds the clock synchronised (`STA_UNSYNC` clear, no `TIME_ERROR`).
    pub synchronised: bool,
    /// The kernel's estimated and maximum error of the clock, µs (`esterror`, `maxerror`);
    /// `None` when the kernel could not be asked.
    pub est_error_us: Option<f64>,
    pub max_error_us: Option<f64>,
    /// The offset the kernel's clock discipline is still slewing out, µs.
    pub offset_us: Option<f64>,
    /// `CLOCK_SOURCE_*` bits of the time daemons seen running.
    pub sources: u64,
}

impl SystemClockState {
    /// The state now: the kernel's view and the time daemons in `/proc`.
    pub fn read() -> SystemClockState {
        let mut state = kernel_state().unwrap_or_default();
        state.sources = running_sources(Path::new("/proc")) | marked_sources(Path::new("/"));
        state
    }

    /// The names of [`SystemClockState::sources`].
    pub fn source_names(&self) -> Vec<&'static str> {
        CLOCK_SOURCES.iter().filter(|s| self.sources & s.bit != 0).map(|s| s.name).collect()
    }
}

/// The kernel's NTP state; `None` when `adjtimex` fails (it does not, short of a seccomp filter).
fn kernel_state() -> Option<SystemClockState> {
    // SAFETY: `timex` is plain old data, for which all zeroes is a valid value.
    let mut timex: libc::timex = unsafe { std::mem::zeroed() };
    // modes 0: read only, permitted to any user.
    // SAFETY: `timex` is a valid, exclusively borrowed `struct timex` for the call's duration.
    let state = unsafe { libc::adjtimex(&mut timex) };
    (state >= 0).then(|| from_timex(state, timex.status, timex.esterror, timex.maxerror, timex.offset))
}

fn from_timex(state: i32, status: i32, est_error_us: i64, max_error_us: i64, offset: i64) -> SystemClockState {
    let offset_us = if status & libc::STA_NANO != 0 { offset as f64 / 1e3 } else { offset as f64 };
    SystemClockState {
        synchronised: state != libc::TIME_ERROR && status & libc::STA_UNSYNC == 0,
        est_error_us: Some(est_error_us as f64),
        max_error_us: Some(max_error_us as f64),
        offset_us: Some(offset_us),
        sources: 0,
    }
}

/// `CLOCK_SOURCE_*` bits of the time daemons among the processes under `proc`.
fn running_sources(proc: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(proc) else { return 0 };
    entries
        .flatten()
        .filter(|e| e.file_name().to_str().is_some_and(|n| n.bytes().all(|b| b.is_ascii_digit())))
        .filter_map(|e| std::fs::read_to_string(e.path().join("comm")).ok())
        .filter_map(|comm| CLOCK_SOURCES.iter().find(|s| s.comm == comm.trim_end()))
        .fold(0, |bits, s| bits | s.bit)
}

/// `CLOCK_SOURCE_*` bits of the time daemons whose marker file exists under `root`.
fn marked_sources(root: &Path) -> u64 {
    CLOCK_SOURCES
        .iter()
        .filter_map(|s| s.marker.map(|m| (s.bit, m)))
        .filter(|(_, marker)| root.join(marker.trim_start_matches('/')).exists())
        .fold(0, |bits, (bit, _)| bits | bit)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rascene_proto::status::{CLOCK_SOURCE_CHRONYD, CLOCK_SOURCE_PHC2SYS, CLOCK_SOURCE_TIMESYNCD};

    #[test]
    fn the_kernel_state_reads_as_synchronised_only_without_unsync_or_time_error() {
        // As chronyd leaves it: TIME_OK, PLL and nanosecond mode, 12 µs estimated error,
        // 3.5 µs still to slew.
        let synced = from_timex(libc::TIME_OK, libc::STA_PLL | libc::STA_NANO, 12, 340, 3_500);
        assert!(synced.synchronised);
        assert_eq!((synced.est_error_us, synced.max_error_us, synced.offset_us), (Some(12.0), Some(340.0), Some(3.5)));
        // A host no daemon disciplines (this container's own state): TIME_ERROR, STA_UNSYNC.
        let free = from_timex(libc::TIME_ERROR, libc::STA_UNSYNC | libc::STA_NANO, 16_000_000, 16_000_000, 0);
        assert!(!free.synchronised);
        assert!(!from_timex(libc::TIME_OK, libc::STA_UNSYNC, 0, 0, 0).synchronised);
        assert!(!from_timex(libc::TIME_ERROR, 0, 0, 0, 0).synchronised);
        assert_eq!(from_timex(libc::TIME_OK, 0, 0, 0, 7).offset_us, Some(7.0), "microseconds without STA_NANO");
    }

    #[test]
    fn the_time_daemons_are_found_by_their_process_names() {
        let proc = tempfile::tempdir().unwrap();
        for (pid, comm) in
            [("1", "systemd\n"), ("412", "chronyd\n"), ("413", "systemd-timesyn\n"), ("900", "phc2sys\n")]
        {
            std::fs::create_dir(proc.path().join(pid)).unwrap();
            std::fs::write(proc.path().join(pid).join("comm"), comm).unwrap();
        }
        // Not a process: ignored even though its comm names a daemon.
        std::fs::create_dir(proc.path().join("self-like")).unwrap();
        std::fs::write(proc.path().join("self-like").join("comm"), "ptp4l\n").unwrap();
        let sources = running_sources(proc.path());
        assert_eq!(sources, CLOCK_SOURCE_CHRONYD | CLOCK_SOURCE_TIMESYNCD | CLOCK_SOURCE_PHC2SYS);
        let state = SystemClockState { sources, ..SystemClockState::default() };
        assert_eq!(state.source_names(), ["chronyd", "systemd-timesyncd", "phc2sys"]);
        assert_eq!(running_sources(&proc.path().join("missing")), 0);
    }

    #[test]
    fn the_time_daemons_are_found_by_their_files_where_their_processes_are_hidden() {
        let root = tempfile::tempdir().unwrap();
        assert_eq!(marked_sources(root.path()), 0);
        std::fs::create_dir_all(root.path().join("run/chrony")).unwrap();
        std::fs::write(root.path().join("run/chrony/chronyd.pid"), "412\n").unwrap();
        std::fs::create_dir_all(root.path().join("var/run")).unwrap();
        std::fs::write(root.path().join("var/run/ptp4l"), "").unwrap();
        assert_eq!(
            marked_sources(root.path()),
            rascene_proto::status::CLOCK_SOURCE_CHRONYD | rascene_proto::status::CLOCK_SOURCE_PTP4L
        );
    }

    #[test]
    fn this_host_has_a_kernel_state() {
        let state = kernel_state().expect("adjtimex answers any user");
        assert!(state.est_error_us >= Some(0.0) && state.max_error_us >= Some(0.0), "{state:?}");
    }
}
