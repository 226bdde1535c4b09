//! The bring-up script (`deploy/bringup.sh`) against `hwsim serve`, as on a bench: every check
//! passes on a healthy board; a Sivers chip whose beam-table read-back is corrupt fails the
//! board step, naming the check, and RF never goes on.
//!
//! Needs the `hwsim` and `rascened` binaries built (see `rascene_tests::processes`).

use std::ffi::OsStr;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use rascene_tests::processes::{binary, HwsimServe, ScratchDir};

fn bringup(board: &HwsimServe, soak_seconds: &str) -> (bool, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/bringup.sh");
    let output = Command::new("sh")
        .arg(script)
        .arg("--config")
        .arg(board.layout.daemon_config())
        .env("RASCENED", binary("rascened"))
        .env("SOAK_SECONDS", soak_seconds)
        .env_remove("REFLECTOR")
        .output()
        .expect("sh runs");
    let text = String::from_utf8_lossy(&output.stdout).into_owned() + &String::from_utf8_lossy(&output.stderr);
    (output.status.success(), text)
}

#[test]
fn the_bring_up_script_passes_on_a_healthy_board_and_names_a_broken_chip() {
    let scratch = ScratchDir::new("bringup");
    let board =
        HwsimServe::start(scratch.path(), &[OsStr::new("--pacing"), OsStr::new("real-time")], Duration::from_secs(60));
    let (ok, text) = bringup(&board, "3");
    assert!(ok, "{text}");
    for line in [
        "PASS bitstream: sensing core \"RSNS\", register map 1.2",
        "PASS communication stream",
        "PASS Sivers chip: id 0x02731803",
        "PASS board clock",
        "PASS beam tables: 2048 element words",
        "PASS Tx->Rx paths",
        "bring-up board: PASS",
        "PASS frame rate",
        "PASS drops: 0 frames",
        "bring-up soak: PASS",
        "bring-up: PASS",
    ] {
        assert!(text.contains(line), "{line:?} missing:\n{text}");
    }
    assert_rf_turned_off_by_the_daemon(&board);

    assert_eq!(board.control("fault = { kind = \"corrupt_beam_readback\" }"), "ok");
    let (ok, text) = bringup(&board, "3");
    assert!(!ok, "{text}");
    assert!(text.contains("FAIL beam tables") && text.contains("FAIL Tx->Rx paths: not measured"), "{text}");
    assert!(text.contains("bring-up board: FAIL (2 of 7 checks failed)") && !text.contains("== 3. soak"), "{text}");
    assert_rf_turned_off_by_the_daemon(&board);
}

/// DIR/status is a snapshot that `hwsim serve` refreshes every few milliseconds, so it may lag the
/// daemon's exit on a loaded machine; RF must go off, and by the daemon's drop guard (the
/// watchdog, 500 ms, did not expire).
fn assert_rf_turned_off_by_the_daemon(board: &HwsimServe) {
    let (status, _) = board.wait_for_status("RF off after the bring-up", Duration::from_secs(2), |s| !s.rf_on);
    assert!(!status.watchdog_expired, "the watchdog, not the daemon, turned RF off: {status:?}");
}
