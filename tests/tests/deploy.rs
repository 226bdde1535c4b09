//! The deploy/ pieces: the systemd unit passes `systemd-analyze verify` and keeps its
//! `systemd-analyze security` exposure at 2.1 or lower; so does the Zenoh tunnel's (1.5), which
//! bridges exactly the outputs, with a configuration that keeps peers' samples out; the udev rules and the
//! device-tree snippet name every device the driver opens, with buffers large enough; the
//! daemon speaks sd_notify (READY, STATUS, WATCHDOG while frames flow, STOPPING) and logs JSON
//! when asked.
//!
//! Needs the `rascened` binary built (see `rascene_tests::processes`) and `systemd-analyze`.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::regmap::{dma, linux};
use rascene_tests::processes::{binary, ScratchDir};
use rascene_tests::unique_prefix;

fn deploy(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy").join(file)
}

fn read(file: &str) -> String {
    std::fs::read_to_string(deploy(file)).unwrap_or_else(|e| panic!("deploy/{file}: {e}"))
}

#[test]
fn the_unit_passes_systemd_analyze_verify() {
    let scratch = ScratchDir::new("deploy-unit");
    // The unit names the installed binary; verify it against the one built here.
    let unit = read("rascened.service").replace("/usr/bin/rascened", binary("rascened").to_str().unwrap());
    let path = scratch.path().join("rascened.service");
    std::fs::write(&path, unit).unwrap();
    let output = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .expect("systemd-analyze runs (systemd's tools are part of the CI image)");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success() && stderr.trim().is_empty(), "systemd-analyze verify: {}\n{stderr}", output.status);
    let text = read("rascened.service");
    for needed in [
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "RemoveIPC=no",
        "DeviceAllow=char-uio rw",
        "DeviceAllow=char-u-dma-buf rw",
        "DeviceAllow=char-spidev rw",
        "User=rascene",
    ] {
        assert!(text.contains(needed), "the unit lacks {needed}");
    }
}

#[test]
fn the_unit_keeps_its_systemd_analyze_security_exposure_at_most_2_1() {
    // `--threshold` counts tenths: the exit status is 1 above an exposure of 2.1. The unit's is
    // 2.1: 1.7 and the read-only adjtimex the clock discipline needs, which the analysis counts
    // three times (@clock and @privileged allowed, no ProtectClock=, 0.2 each) though setting the
    // clock stays refused (no CAP_SYS_TIME in the bounding set).
    let output = Command::new("systemd-analyze")
        .args(["security", "--offline=yes", "--threshold=21"])
        .arg(deploy("rascened.service"))
        .output()
        .expect("systemd-analyze runs (systemd's tools are part of the CI image)");
    let table = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success() && table.contains("Overall exposure level"),
        "systemd-analyze security --threshold=21: {} (an exposure above 2.1?)\n{table}{stderr}",
        output.status
    );
    // A lower score must not cost the daemon what it needs on the device.
    let text = read("rascened.service");
    for needed in [
        "AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK",
        "LimitRTPRIO=90",
        "LimitMEMLOCK=infinity",
        "RestrictRealtime=no",
        "SystemCallFilter=sched_setscheduler sched_setparam sched_setattr sched_setaffinity setrlimit adjtimex",
        "CapabilityBoundingSet=CAP_SYS_NICE CAP_IPC_LOCK",
        "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6",
        "IPAddressAllow=localhost",
        "ReadWritePaths=/dev/shm",
        "RuntimeDirectory=rascene",
    ] {
        assert!(text.contains(needed), "the unit lacks {needed}");
    }
    // /sys is read-only but for the sync attributes of every u-dma-buf the driver opens, in either class.
    let writable: Vec<&str> =
        text.lines().filter_map(|l| l.strip_prefix("ReadWritePaths=")).flat_map(str::split_whitespace).collect();
    let config = rascene_driver::linux::LinuxBackendConfig::default();
    let buffers = std::iter::once(&config.tx_buffer).chain(&config.rx_buffers).chain(&config.comm_buffers);
    for name in buffers {
        for root in &config.sysfs_udmabuf_roots {
            let entry = format!("-{}/{name}", root.display());
            assert!(writable.contains(&entry.as_str()), "the unit lacks ReadWritePaths={entry}: {writable:?}");
        }
    }
}

/// The `-a` patterns of the tunnel unit's (or drop-in's) command: its last ExecStart=.
fn tunnel_allow_list(unit: &str) -> Vec<String> {
    let exec = unit
        .lines()
        .filter_map(|l| l.strip_prefix("ExecStart="))
        .rfind(|exec| !exec.is_empty())
        .expect("the tunnel unit has an ExecStart=");
    let words: Vec<&str> = exec.split_whitespace().collect();
    words.windows(2).filter(|w| w[0] == "-a" || w[0] == "--allow").map(|w| w[1].to_string()).collect()
}

#[test]
fn the_zenoh_tunnel_unit_verifies_bridges_exactly_the_outputs_and_is_hardened() {
    let scratch = ScratchDir::new("deploy-tunnel-unit");
    // Any executable stands in for the tunnel, which CI does not build; the daemon's unit is
    // beside it for BindsTo=.
    let unit = read("zenoh/rascene-zenoh-tunnel.service");
    let path = scratch.path().join("rascene-zenoh-tunnel.service");
    std::fs::write(&path, unit.replace("/usr/bin/iox2-link-tunnel-zenoh", binary("rascened").to_str().unwrap()))
        .unwrap();
    let daemon = read("rascened.service").replace("/usr/bin/rascened", binary("rascened").to_str().unwrap());
    std::fs::write(scratch.path().join("rascened.service"), daemon).unwrap();
    let output = Command::new("systemd-analyze").arg("verify").arg(&path).output().expect("systemd-analyze runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success() && stderr.trim().is_empty(), "systemd-analyze verify: {}\n{stderr}", output.status);
    let output = Command::new("systemd-analyze")
        .args(["security", "--offline=yes", "--threshold=15"])
        .arg(&path)
        .output()
        .expect("systemd-analyze runs");
    assert!(output.status.success(), "exposure above 1.5:\n{}", String::from_utf8_lossy(&output.stdout));

    // Each output by its full name: a wildcard would also bridge <prefix>/claim and the pose
    // input, and what is not an output must not leave the device.
    use rascene_proto::{points, radio_frame, scene, status, voxel_grid, window};
    let outputs = [
        radio_frame::RADIO_FRAME_SERVICE,
        voxel_grid::VOXEL_GRID_SERVICE,
        points::POINTS_SERVICE,
        window::WINDOW_SERVICE,
        scene::SCENE_SERVICE,
        status::STATUS_SERVICE,
    ];
    let expected: Vec<String> = outputs.iter().map(|s| radio_frame::service_name("rascene", s)).collect();
    assert_eq!(tunnel_allow_list(&unit), expected);
    // The slow link's drop-in: the same, less the radio frames.
    let slow = read("zenoh/slow-link.conf");
    assert!(slow.contains("ExecStart=\n"), "the drop-in resets ExecStart= before its own");
    let without_radio: Vec<String> = expected[1..].to_vec();
    assert_eq!(tunnel_allow_list(&slow), without_radio);
    for needed in
        ["User=rascene", "BindsTo=rascened.service", "IPAddressDeny=any", "-z /etc/rascene/zenoh-tunnel.json5"]
    {
        assert!(unit.contains(needed), "the tunnel unit lacks {needed}");
    }

    // Its zenoh configuration: no scouting, and the access rule that keeps peers' samples out.
    let config = read("zenoh/device.json5");
    let code: String = config.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n");
    for needed in [
        "multicast: { enabled: false }",
        "gossip: { enabled: false }",
        "access_control: {\n    enabled: true,",
        "messages: [\"put\", \"delete\"],\n        flows: [\"ingress\"],\n        permission: \"deny\",\n        key_exprs: [\"iox2/**\"],",
        "policies: [{ rules: [\"no-samples-from-peers\"], subjects: [\"every-peer\"] }]",
    ] {
        assert!(code.contains(needed), "deploy/zenoh/device.json5 lacks {needed:?}");
    }
    let consumer = read("zenoh/workstation.json5");
    assert!(consumer.contains("multicast: { enabled: false }") && consumer.contains("gossip: { enabled: false }"));
}

#[test]
fn udev_rules_and_device_tree_name_every_device_the_driver_opens() {
    let rules = read("99-rascene.rules");
    let dts = read("rascene-overlay.dtsi");
    for name in [linux::CORE_UIO_NAME, linux::DMA_UIO_NAME, linux::COMM_DMA_UIO_NAME] {
        assert!(rules.contains(&format!("ATTR{{name}}==\"{name}\"")), "udev rules lack the UIO device {name}");
        assert!(dts.contains(&format!("{name}@")), "device tree lacks the UIO node {name}");
    }
    assert!(rules.contains("SUBSYSTEM==\"u-dma-buf\", KERNEL==\"rascene-*\""), "udev rules lack the u-dma-bufs");
    let spidev = rascene_driver::linux::LinuxBackendConfig::default().spidev;
    let spidev = spidev.file_name().unwrap().to_str().unwrap();
    assert!(rules.contains(&format!("KERNEL==\"{spidev}\"")), "udev rules lack {spidev}");
    // Every buffer the driver opens, each holding a default frame burst (or 256 comm symbols).
    let n = OfdmNumerology::default();
    let burst = n.frame_samples() * dma::BYTES_PER_SAMPLE;
    let buffers = std::iter::once(linux::TX_BUFFER_NAME).chain(linux::RX_BUFFER_NAMES).chain(linux::COMM_BUFFER_NAMES);
    for name in buffers {
        let at = dts.find(&format!("device-name = \"{name}\";")).unwrap_or_else(|| panic!("device tree lacks {name}"));
        let size = dts[at..].split("size = <").nth(1).and_then(|s| s.split('>').next()).unwrap();
        let size = usize::from_str_radix(size.trim_start_matches("0x"), 16).unwrap();
        assert!(size >= burst, "{name}: {size} bytes, a frame burst needs {burst}");
    }
}

#[test]
fn the_daemon_notifies_systemd_and_logs_json_when_asked() {
    let scratch = ScratchDir::new("deploy-notify");
    let socket_path = scratch.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
    let config = scratch.path().join("rascened.toml");
    std::fs::write(&config, "[payload]\nenabled = false\n").unwrap();
    let stderr_path = scratch.path().join("rascened.log");
    let prefix = unique_prefix("deploy-notify");
    let mut child = Command::new(binary("rascened"))
        .args(["--sim", "--frames", "35", "--log-format", "json", "--service-prefix", &prefix, "--config"])
        .arg(&config)
        .env("NOTIFY_SOCKET", &socket_path)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&stderr_path).unwrap())
        .spawn()
        .unwrap();
    let mut messages = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut buffer = [0u8; 4096];
    while Instant::now() < deadline {
        if let Ok(n) = socket.recv(&mut buffer) {
            messages.push(String::from_utf8_lossy(&buffer[..n]).into_owned());
        }
        if child.try_wait().unwrap().is_some() {
            while let Ok(n) = socket.recv(&mut buffer) {
                messages.push(String::from_utf8_lossy(&buffer[..n]).into_owned());
            }
            break;
        }
    }
    let status = child.wait().unwrap();
    let log = std::fs::read_to_string(&stderr_path).unwrap();
    assert!(status.success(), "rascened: {status}\n{log}");
    let index = |what: &str| messages.iter().position(|m| m.lines().any(|l| l.starts_with(what)));
    let ready = index("READY=1").unwrap_or_else(|| panic!("no READY=1 in {messages:?}"));
    let stopping = index("STOPPING=1").unwrap_or_else(|| panic!("no STOPPING=1 in {messages:?}"));
    assert!(ready < stopping, "{messages:?}");
    let statuses: Vec<&String> = messages.iter().filter(|m| m.contains("STATUS=") && m.contains("frames/s")).collect();
    assert!(statuses.len() >= 2, "a STATUS line a second: {messages:?}");
    assert!(
        statuses.iter().all(|m| m.contains("WATCHDOG=1")),
        "frames flowed, so every status fed the watchdog: {messages:?}"
    );
    // JSON on stderr: one object per line.
    let lines: Vec<&str> = log.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(lines.len() >= 3, "{log}");
    for line in &lines {
        assert!(
            line.starts_with('{') && line.ends_with('}') && line.contains("\"level\":"),
            "not a JSON log line: {line}"
        );
    }
    assert!(lines.iter().any(|l| l.contains("frames/s")), "the status line is logged too: {log}");
    // ... with its figures as fields, under their DaemonStatus names.
    let statuses: Vec<serde_json::Value> = lines
        .iter()
        .filter(|l| l.contains("\"target\":\"rascened::status\""))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(statuses.len() >= 2, "a status record a second: {log}");
    let fields = &statuses.last().unwrap()["fields"];
    let rate = fields["frames_per_s"].as_f64().unwrap_or(f64::NAN);
    assert!((rate - 10.0).abs() < 1.0, "frames/s in board time: {fields}");
    assert!(fields["frames_published"].as_u64().is_some_and(|n| n >= 5), "{fields}");
    assert!(fields["latency_p50_ms"].as_f64().is_some_and(|ms| ms > 0.0), "{fields}");
    assert_eq!(
        (&fields["rf_on"], &fields["dma_errors"]),
        (&serde_json::json!(true), &serde_json::json!(0)),
        "{fields}"
    );
    assert!(fields["message"].as_str().is_some_and(|m| m.starts_with(&format!("{rate:.1} frames/s"))), "{fields}");
}

#[test]
fn journald_logging_falls_back_to_text_on_stderr_without_a_journal() {
    if Path::new("/run/systemd/journal/socket").exists() {
        eprintln!("skipped: this machine has a journal, the fallback cannot be seen");
        return;
    }
    let prefix = unique_prefix("deploy-journald");
    let output = Command::new(binary("rascened"))
        .args(["--sim", "--frames", "3", "--log-format", "journald", "--service-prefix", &prefix])
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{log}");
    assert!(log.contains("--log-format journald: the journal is not reachable"), "{log}");
    assert!(log.lines().any(|l| l.contains("INFO") && l.contains("board opened")), "{log}");
}
