//! `[metrics]`: the status figures for Prometheus, as a textfile for node_exporter's textfile
//! collector (off by default).
//!
//! Once a second, with the status, the daemon writes the figures of `<prefix>/status` in the
//! Prometheus text format (0.0.4, encoded by the `prometheus` crate) to a temporary file beside
//! `textfile` and renames it over `textfile`, so that the collector never reads half a file.
//! Nothing listens on a port: node_exporter, already on many boards, serves the file (its
//! `node_textfile_mtime_seconds` says how fresh it is; the daemon removes the file when it
//! stops). Every metric carries the label `prefix`. Names, units and labels: README "Metrics".

use std::io::Write;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use prometheus::{CounterVec, Encoder, GaugeVec, Opts, Registry, TextEncoder};
use rascene_proto::status::{self, DaemonStatus};
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

/// `[metrics]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// Where to write the figures (a `*.prom` file in node_exporter's
    /// `--collector.textfile.directory`); none: no metrics.
    pub textfile: Option<PathBuf>,
}

impl MetricsConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let Some(path) = &self.textfile else { return Ok(()) };
        let named_prom = path.extension().is_some_and(|e| e == "prom") && path.file_stem().is_some();
        if !path.is_absolute() || !named_prom {
            return Err(ConfigError::out_of_range(
                "metrics.textfile",
                path.display(),
                "an absolute path of a file named *.prom (node_exporter's textfile collector reads only those)",
            ));
        }
        Ok(())
    }
}

/// A figure of the status: its metric, and the labels and value of each of its series.
struct Figure {
    name: &'static str,
    help: &'static str,
    counter: bool,
    label: Option<&'static str>,
    series: fn(&DaemonStatus) -> Vec<(&'static str, f64)>,
}

fn one(value: f64) -> Vec<(&'static str, f64)> {
    vec![("", value)]
}

fn bit(s: &DaemonStatus, flag: u64) -> f64 {
    f64::from(u8::from(s.flags & flag != 0))
}

/// Every metric written, in the order written.
const FIGURES: &[Figure] = &[
    Figure {
        name: "rascene_frames_published_total",
        help: "Radio frames published.",
        counter: true,
        label: None,
        series: |s| one(s.frames_published as f64),
    },
    Figure {
        name: "rascene_frames_per_second",
        help: "Radio frames published per second over the last second.",
        counter: false,
        label: None,
        series: |s| one(s.frames_per_s),
    },
    Figure {
        name: "rascene_frames_dropped_total",
        help: "Radio frames not published, by cause.",
        counter: true,
        label: Some("cause"),
        series: |s| {
            vec![
                ("processing_behind", s.dropped_processing_behind as f64),
                ("lost_in_sequence", s.lost_in_sequence as f64),
            ]
        },
    },
    Figure {
        name: "rascene_publish_errors_total",
        help: "Samples iceoryx2 did not publish.",
        counter: true,
        label: None,
        series: |s| one(s.publish_errors as f64),
    },
    Figure {
        name: "rascene_board_faults_total",
        help: "Frames lost to board faults, by kind.",
        counter: true,
        label: Some("kind"),
        series: |s| {
            vec![
                ("timeout", s.timeouts as f64),
                ("dma", s.dma_errors as f64),
                ("core", s.core_errors as f64),
                ("short_transfer", s.short_transfers as f64),
            ]
        },
    },
    Figure {
        name: "rascene_missed_interrupts_total",
        help: "Frame interrupts that fired unseen.",
        counter: true,
        label: None,
        series: |s| one(s.missed_interrupts as f64),
    },
    Figure {
        name: "rascene_dma_resets_total",
        help: "Resets of the AXI DMA.",
        counter: true,
        label: None,
        series: |s| one(s.dma_resets as f64),
    },
    Figure {
        name: "rascene_frame_latency_seconds",
        help:
            "Frame start to publish: median and maximum of the recent frames, p99, p99.9 and maximum since the start.",
        counter: false,
        label: Some("statistic"),
        series: |s| {
            vec![
                ("recent_p50", s.latency_p50_ms / 1e3),
                ("recent_max", s.latency_max_ms / 1e3),
                ("run_p99", s.run_latency_p99_ms / 1e3),
                ("run_p999", s.run_latency_p999_ms / 1e3),
                ("run_max", s.run_latency_max_ms / 1e3),
            ]
        },
    },
    Figure {
        name: "rascene_frame_processing_seconds",
        help: "Processing per frame: median and maximum of the recent frames, p99 and maximum since the start.",
        counter: false,
        label: Some("statistic"),
        series: |s| {
            vec![
                ("recent_p50", s.processing_p50_ms / 1e3),
                ("recent_max", s.processing_max_ms / 1e3),
                ("run_p99", s.run_processing_p99_ms / 1e3),
                ("run_max", s.run_processing_max_ms / 1e3),
            ]
        },
    },
    Figure {
        name: "rascene_rf_on",
        help: "1 while RF is on.",
        counter: false,
        label: None,
        series: |s| one(bit(s, status::FLAG_RF_ON)),
    },
    Figure {
        name: "rascene_rf_requested",
        help: "1 while the control socket asks for RF.",
        counter: false,
        label: None,
        series: |s| one(bit(s, status::FLAG_RF_REQUESTED)),
    },
    Figure {
        name: "rascene_sensing_stopped",
        help: "1 while sensing is stopped on request.",
        counter: false,
        label: None,
        series: |s| one(bit(s, status::FLAG_SENSING_STOPPED)),
    },
    Figure {
        name: "rascene_calibrated",
        help: "1 while a calibration is applied.",
        counter: false,
        label: None,
        series: |s| one(bit(s, status::FLAG_CALIBRATED)),
    },
    Figure {
        name: "rascene_simulated",
        help: "1 on the simulated board.",
        counter: false,
        label: None,
        series: |s| one(bit(s, status::FLAG_SIMULATED)),
    },
    Figure {
        name: "rascene_temperature_celsius",
        help: "Sivers die temperature (absent before the first reading).",
        counter: false,
        label: None,
        series: |s| if s.temperature_c.is_nan() { Vec::new() } else { one(s.temperature_c) },
    },
    Figure {
        name: "rascene_clock_synchronised",
        help: "1 while the kernel holds the system clock synchronised.",
        counter: false,
        label: None,
        series: |s| one(bit(s, status::FLAG_CLOCK_SYNCHRONISED)),
    },
    Figure {
        name: "rascene_clock_estimated_error_seconds",
        help: "The kernel's estimated error of the system clock (absent when unknown).",
        counter: false,
        label: None,
        series: |s| if s.clock_est_error_us.is_nan() { Vec::new() } else { one(s.clock_est_error_us / 1e6) },
    },
    Figure {
        name: "rascene_board_clock_settled",
        help: "1 while the board-to-system clock mapping is settled.",
        counter: false,
        label: None,
        series: |s| one(bit(s, status::FLAG_BOARD_CLOCK_SETTLED)),
    },
    Figure {
        name: "rascene_board_clock_jitter_seconds",
        help: "RMS of the board/system clock readings about the mapping's line.",
        counter: false,
        label: None,
        series: |s| one(s.board_clock_jitter_us / 1e6),
    },
    Figure {
        name: "rascene_board_clock_drift_ppm",
        help: "The board clock's rate against the system clock.",
        counter: false,
        label: None,
        series: |s| one(s.board_clock_drift_ppm),
    },
    Figure {
        name: "rascene_board_clock_steps_total",
        help: "Steps of the system clock the mapping restarted after.",
        counter: true,
        label: None,
        series: |s| one(s.board_clock_steps as f64),
    },
    Figure {
        name: "rascene_payload_bytes_total",
        help: "Payload stream bytes, accepted from the ingest and sent on air.",
        counter: true,
        label: Some("direction"),
        series: |s| vec![("accepted", s.payload_accepted_bytes as f64), ("sent", s.payload_sent_bytes as f64)],
    },
    Figure {
        name: "rascene_payload_refused_packets_total",
        help: "Payload packets the ingest refused.",
        counter: true,
        label: None,
        series: |s| one(s.payload_refused_packets as f64),
    },
];

enum Metric {
    Counter(CounterVec),
    Gauge(GaugeVec),
}

/// The textfile and the metrics written to it.
pub struct MetricsTextfile {
    path: PathBuf,
    registry: Registry,
    metrics: Vec<Metric>,
    /// The counters' values as last written: a counter only goes up by the difference.
    last: Option<DaemonStatus>,
    failing: bool,
}

impl MetricsTextfile {
    /// The metrics of the daemon publishing on `prefix`, to be written to `path`.
    pub fn new(path: &Path, prefix: &str) -> MetricsTextfile {
        let labels = [("prefix".to_string(), prefix.to_string())].into();
        let registry = Registry::new_custom(None, Some(labels)).expect("a valid constant label");
        let metrics = FIGURES
            .iter()
            .map(|f| {
                let opts = Opts::new(f.name, f.help);
                let labels: &[&str] = f.label.as_slice();
                let metric = if f.counter {
                    Metric::Counter(CounterVec::new(opts, labels).expect("a valid metric"))
                } else {
                    Metric::Gauge(GaugeVec::new(opts, labels).expect("a valid metric"))
                };
                match &metric {
                    Metric::Counter(c) => registry.register(Box::new(c.clone())),
                    Metric::Gauge(g) => registry.register(Box::new(g.clone())),
                }
                .expect("each name once");
                metric
            })
            .collect();
        MetricsTextfile { path: path.to_path_buf(), registry, metrics, last: None, failing: false }
    }

    /// The figures of `status`, in the text format.
    pub fn render(&mut self, status: &DaemonStatus) -> Vec<u8> {
        for (figure, metric) in FIGURES.iter().zip(&self.metrics) {
            let before = self.last.as_ref().map(|last| (figure.series)(last));
            for (i, (label, value)) in (figure.series)(status).into_iter().enumerate() {
                let labels: &[&str] = if figure.label.is_some() { &[label] } else { &[] };
                match metric {
                    Metric::Counter(c) => {
                        let was = before.as_ref().and_then(|b| b.get(i)).map_or(0.0, |&(_, v)| v);
                        c.with_label_values(labels).inc_by((value - was).max(0.0));
                    }
                    Metric::Gauge(g) => g.with_label_values(labels).set(value),
                }
            }
        }
        self.last = Some(*status);
        let mut text = Vec::new();
        TextEncoder::new().encode(&self.registry.gather(), &mut text).expect("encodes into memory");
        text
    }

    /// Writes the figures of `status`: a temporary file beside the textfile, renamed over it.
    /// A failure is logged once until a write succeeds again.
    pub fn write(&mut self, status: &DaemonStatus) {
        let text = self.render(status);
        match replace_file(&self.path, &text) {
            Ok(()) => self.failing = false,
            Err(e) if !self.failing => {
                self.failing = true;
                tracing::warn!("[metrics] textfile {}: {e}; retrying every second", self.path.display());
            }
            Err(_) => {}
        }
    }
}

impl Drop for MetricsTextfile {
    /// A stopped daemon leaves no figures that look current.
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn replace_file(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("/"));
    let mut file = tempfile::Builder::new().prefix(".rascened-metrics").tempfile_in(dir)?;
    file.write_all(contents)?;
    // node_exporter runs as a user of its own.
    file.as_file().set_permissions(std::fs::Permissions::from_mode(0o644))?;
    file.persist(path).map_err(|e| e.error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status() -> DaemonStatus {
        DaemonStatus {
            frames_published: 120,
            frames_per_s: 10.0,
            latency_p50_ms: 18.5,
            dma_errors: 2,
            flags: status::FLAG_RF_ON | status::FLAG_SIMULATED,
            clock_est_error_us: 250.0,
            ..DaemonStatus::default()
        }
    }

    /// The value of the series `name{prefix="bench", label}`, whatever the labels' order.
    fn value(text: &str, name: &str, label: Option<(&str, &str)>) -> f64 {
        let wanted: Vec<String> =
            [Some(("prefix", "bench")), label].into_iter().flatten().map(|(k, v)| format!("{k}=\"{v}\"")).collect();
        let line = text
            .lines()
            .find(|l| {
                l.strip_prefix(name)
                    .and_then(|rest| rest.strip_prefix('{'))
                    .and_then(|rest| rest.split_once('}'))
                    .is_some_and(|(labels, _)| {
                        let mut labels: Vec<&str> = labels.split(',').collect();
                        labels.sort();
                        let mut wanted: Vec<&str> = wanted.iter().map(String::as_str).collect();
                        wanted.sort();
                        labels == wanted
                    })
            })
            .unwrap_or_else(|| panic!("no {name} {label:?} in\n{text}"));
        line.rsplit(' ').next().unwrap().parse().unwrap()
    }

    #[test]
    fn the_status_figures_in_the_text_format_with_counters_that_follow_the_totals() {
        let dir = tempfile::tempdir().unwrap();
        let mut textfile = MetricsTextfile::new(&dir.path().join("rascened.prom"), "bench");
        let text = String::from_utf8(textfile.render(&status())).unwrap();
        assert!(text.contains("# TYPE rascene_frames_published_total counter"), "{text}");
        assert_eq!(value(&text, "rascene_frames_published_total", None), 120.0);
        assert_eq!(value(&text, "rascene_frames_per_second", None), 10.0);
        assert_eq!(value(&text, "rascene_board_faults_total", Some(("kind", "dma"))), 2.0);
        assert_eq!(value(&text, "rascene_frame_latency_seconds", Some(("statistic", "recent_p50"))), 0.0185);
        assert_eq!(value(&text, "rascene_rf_on", None), 1.0);
        assert_eq!(value(&text, "rascene_clock_estimated_error_seconds", None), 0.00025);
        assert!(!text.contains("rascene_temperature_celsius{"), "no temperature before the first reading");

        let later = DaemonStatus { frames_published: 130, dma_errors: 3, temperature_c: 45.5, ..status() };
        let text = String::from_utf8(textfile.render(&later)).unwrap();
        assert_eq!(value(&text, "rascene_frames_published_total", None), 130.0);
        assert_eq!(value(&text, "rascene_board_faults_total", Some(("kind", "dma"))), 3.0);
        assert_eq!(value(&text, "rascene_temperature_celsius", None), 45.5);
    }

    #[test]
    fn the_file_is_replaced_whole_readable_by_others_and_removed_at_the_end() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rascened.prom");
        let mut textfile = MetricsTextfile::new(&path, "bench");
        textfile.write(&status());
        textfile.write(&DaemonStatus { frames_published: 121, ..status() });
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(value(&text, "rascene_frames_published_total", None), 121.0);
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o644);
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["rascened.prom"], "no temporary file left");
        drop(textfile);
        assert!(!path.exists());
    }

    #[test]
    fn the_textfile_must_be_an_absolute_prom_file() {
        let config = |path: &str| MetricsConfig { textfile: Some(path.into()) };
        assert!(config("/var/lib/prometheus/node-exporter/rascened.prom").validate().is_ok());
        assert!(MetricsConfig::default().validate().is_ok());
        for bad in ["rascened.prom", "/var/lib/node-exporter/rascened.txt", "/var/lib/node-exporter/.prom"] {
            let error = config(bad).validate().unwrap_err().to_string();
            assert!(error.contains("metrics.textfile") && error.contains("*.prom"), "{bad}: {error}");
        }
    }
}
