//! `rascened --check-config`: the documented example passes; bad values, unknown keys and the
//! regulatory guard's refusals name the key and the accepted range, without touching hardware.
//!
//! Needs the `rascened` binary built (see `rascene_tests::processes`).

use std::path::{Path, PathBuf};
use std::process::Command;

use rascene_tests::processes::{binary, ScratchDir};

fn check(args: &[&str], config: &Path) -> (bool, String) {
    let output =
        Command::new(binary("rascened")).args(args).arg("--check-config").arg(config).output().expect("rascened runs");
    let text = String::from_utf8_lossy(&output.stdout).into_owned() + &String::from_utf8_lossy(&output.stderr);
    (output.status.success(), text)
}

fn write(scratch: &ScratchDir, name: &str, text: &str) -> PathBuf {
    let path = scratch.path().join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn the_documented_example_is_valid_and_summarised() {
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/rascened.toml");
    let (ok, text) = check(&[], &example);
    assert!(ok, "{text}");
    assert!(text.contains("valid"), "{text}");
    assert!(text.contains("carrier 60.000 GHz, occupying 59.460 to 60.540 GHz inside 57.0 to 71.0 GHz"), "{text}");
    assert!(text.contains("worst-case EIRP 37.0 dBm of [regulatory] (limit 40.0 dBm)"), "{text}");
    let (ok, text) = check(&["--sim"], &example);
    assert!(ok && text.contains("of the simulated radio"), "{text}");
}

#[test]
fn refusals_name_the_key_and_the_accepted_range() {
    let scratch = ScratchDir::new("check-config");
    let cases = [
        (
            "carrier.toml",
            "[numerology]\ncarrier_hz = 72.0e9\n",
            &[][..],
            vec!["numerology.carrier_hz", "57.5400 to 70.4600 GHz"],
        ),
        (
            "band.toml",
            "[numerology]\ncarrier_hz = 70.6e9\n",
            &[],
            vec!["numerology.carrier_hz", "occupying 70.0600 to 71.1400 GHz"],
        ),
        (
            "eirp.toml",
            "[regulatory]\ntx_power_dbm = 25.0\n",
            &[],
            vec!["regulatory.max_eirp_dbm", "42.0 dBm of EIRP", "at most 40.0 dBm"],
        ),
        (
            "sim_power.toml",
            "[sim.rf]\ntx_power_dbm = 30.0\n",
            &["--sim"],
            vec!["sim.rf.tx_power_dbm", "47.0 dBm of EIRP"],
        ),
        ("unknown.toml", "[payload]\nmodulation_scheme = \"qpsk\"\n", &[], vec!["modulation_scheme"]),
        ("range.toml", "[payload]\nbeam_azimuth_deg = 75.0\n", &[], vec!["payload.beam_azimuth_deg", "-60 to 60"]),
    ];
    for (name, text, args, expected) in cases {
        let path = write(&scratch, name, text);
        let (ok, output) = check(args, &path);
        assert!(!ok, "{name} passed: {output}");
        for e in expected {
            assert!(output.contains(e), "{name}: {e:?} missing from:\n{output}");
        }
    }
    // A power the limit allows passes with the sim radio too.
    let path = write(&scratch, "ok.toml", "[sim.rf]\ntx_power_dbm = 22.0\n");
    let (ok, output) = check(&["--sim"], &path);
    assert!(ok, "{output}");
}

/// Without `XDG_RUNTIME_DIR` a user's sockets go under `$TMPDIR/rascene-<uid>`: one that another
/// user could have made (here: writable by anyone) is refused by the daemon and by the client,
/// naming the directory and the fix, before any socket is bound or trusted.
#[test]
fn a_runtime_directory_others_can_write_is_refused() {
    use std::os::unix::fs::PermissionsExt;
    let scratch = ScratchDir::new("runtime-dir");
    let uid = String::from_utf8(Command::new("id").arg("-u").output().expect("id runs").stdout).unwrap();
    let planted = scratch.path().join(format!("rascene-{}", uid.trim()));
    std::fs::create_dir(&planted).unwrap();
    std::fs::set_permissions(&planted, std::fs::Permissions::from_mode(0o777)).unwrap();
    for (program, args) in [
        // Would stop after one frame if it started.
        ("rascened", vec!["--sim", "--frames", "1", "--service-prefix", "runtime-dir-test"]),
        ("rascene", vec!["--prefix", "runtime-dir-test", "status"]),
    ] {
        let output = Command::new(binary(program))
            .args(&args)
            .env_remove("XDG_RUNTIME_DIR")
            .env("TMPDIR", scratch.path())
            .output()
            .expect("runs");
        let text = String::from_utf8_lossy(&output.stdout).into_owned() + &String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{program}: {text}");
        assert!(
            text.contains(&planted.display().to_string()) && text.contains("writable by group or others (mode 777)"),
            "{program}: {text}"
        );
    }
}

/// A file that never ends (`/dev/zero`) is refused after a bounded read, and a reader that stops
/// early (`| head -1`) is not an error of the report.
#[test]
fn an_endless_file_is_refused_and_a_closed_pipe_is_no_error() {
    let (ok, text) = check(&[], Path::new("/dev/zero"));
    assert!(!ok && text.contains("/dev/zero: cannot read: longer than 4194304 bytes"), "{text}");
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/rascened.toml");
    let mut child = Command::new(binary("rascened"))
        .arg("--check-config")
        .arg(&example)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("rascened runs");
    // The reader goes away before the report is written.
    drop(child.stdout.take());
    let output = child.wait_with_output().expect("rascened ends");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success() && !stderr.contains("panicked"), "{:?}: {stderr}", output.status);
}

/// A value of the wrong type names its dotted key, and the file once; a long echoed value is cut.
#[test]
fn type_errors_name_the_dotted_key_and_the_file_once() {
    let scratch = ScratchDir::new("check-config-types");
    let file = write(&scratch, "c7.toml", "[numerology]\nframe_rate_hz = \"x\"\n");
    let (ok, text) = check(&[], &file);
    let path = file.display().to_string();
    assert!(!ok && text.contains(&format!("{path}: numerology.frame_rate_hz: invalid type: string \"x\"")), "{text}");
    assert_eq!(text.matches(&path).count(), 1, "{text}");
    let long = "y".repeat(100_000);
    let file = write(
        &scratch,
        "long.toml",
        &format!("[publish]\nservice_prefix = 7\n[sim]\nscene = \"{long}\"\nnosuch = 1\n"),
    );
    let (ok, text) = check(&[], &file);
    assert!(!ok && text.contains("publish.service_prefix: invalid type: integer `7`"), "{text}");
    assert!(text.len() < 2000, "{} bytes of error", text.len());
}
