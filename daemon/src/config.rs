//! The daemon's configuration file (TOML). Every key, its unit and range is documented in
//! `deploy/rascened.toml`; unknown keys and out-of-range values are errors naming the key.

use std::path::Path;
use std::time::Duration;

use rascene_proto::error::check_range;
use rascene_proto::geometry::ArrayGeometry;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::schedule::FrameSchedule;
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

use rascene_dsp::grid::{Grid, GridConfig};
use rascene_dsp::pipeline::Pipeline;
use rascene_dsp::point_spread::PointSpread;
use rascene_dsp::tx::SensingWaveform;
use rascene_dsp::window::RangeWindow;
use rascene_proto::calibration::CalibrationTable;

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonConfig {
    pub numerology: OfdmNumerology,
    pub sensing: SensingConfig,
    pub grid: GridConfig,
    /// Element positions; the default 8 x 4 layout when absent.
    pub geometry: Option<ArrayGeometry>,
    pub board: BoardSection,
    pub publish: PublishConfig,
    /// The outputs derived from each radio frame (`[outputs.*]`).
    pub outputs: crate::outputs::OutputsConfig,
    /// Where each frame's sensor pose comes from.
    pub pose: crate::pose::PoseConfig,
    /// The simulated board of `--sim` (`[sim]`).
    #[cfg(feature = "sim")]
    pub sim: crate::board::sim::config::SimSection,
    /// A build without the simulator accepts the `[sim]` of a configuration shared with
    /// development builds and ignores it (`--check-config` says so).
    #[cfg(not(feature = "sim"))]
    pub sim: Option<toml::Table>,
    /// Where the board's Linux interfaces are (UIO, u-dma-buf, spidev); used without `--sim`.
    pub linux: rascene_driver::linux::LinuxBackendConfig,
    pub realtime: crate::realtime::RealtimeConfig,
    /// The communication payload ingest sockets and queue (`[payload]`).
    pub payload: crate::payload::PayloadConfig,
    /// The band and EIRP limit no configuration may exceed (`[regulatory]`).
    pub regulatory: crate::regulatory::RegulatoryConfig,
    /// The control socket of `rascene status` (`[control]`).
    pub control: crate::control::ControlConfig,
    /// The status figures for Prometheus (`[metrics]`; off by default).
    pub metrics: crate::metrics::MetricsConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensingConfig {
    pub schedule: FrameSchedule,
    pub window: RangeWindow,
    /// Transmit while sensing. With `false` the receiver digitises noise only.
    pub rf: bool,
    /// Calibration file written by `rascened calibrate` (proto/CALIBRATION.md); none: the
    /// frames are uncalibrated (header bit 1 clear).
    pub calibration_file: Option<std::path::PathBuf>,
}

impl Default for SensingConfig {
    fn default() -> Self {
        SensingConfig { schedule: FrameSchedule::OneHot, window: RangeWindow::Hann, rf: true, calibration_file: None }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BoardSection {
    /// The FPGA turns RF off when the daemon has not kicked its watchdog for this long, ms.
    pub watchdog_timeout_ms: u64,
    /// How long to wait for a frame before declaring the DMA stuck, ms (0: 2 frame periods + 100 ms).
    pub frame_timeout_ms: u64,
    /// Rx DMA buffers of the simulated board in rotation between acquisition and processing
    /// (on the device, the u-dma-bufs named in `[linux] rx_buffers`).
    pub rx_buffers: usize,
    /// Consecutive failed frames after which the daemon gives up.
    pub max_consecutive_faults: u32,
}

impl Default for BoardSection {
    fn default() -> Self {
        BoardSection { watchdog_timeout_ms: 500, frame_timeout_ms: 0, rx_buffers: 3, max_consecutive_faults: 50 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PublishConfig {
    /// iceoryx2 service names are `<service_prefix>/radio_frame` etc.
    pub service_prefix: String,
    /// `[publish.qos.<service>]`: the subscribers each service admits and their buffers, which
    /// size its shared memory.
    pub qos: std::collections::BTreeMap<String, crate::publisher::QosConfig>,
}

impl Default for PublishConfig {
    fn default() -> Self {
        PublishConfig { service_prefix: "rascene".to_string(), qos: Default::default() }
    }
}

/// The sections the pipeline and its outputs are built from ([`DaemonConfig::processing_toml`]).
#[derive(Serialize)]
struct ProcessingSections<'a> {
    numerology: &'a OfdmNumerology,
    sensing: &'a SensingConfig,
    grid: &'a GridConfig,
    /// Always written, the default too: the default layout follows the carrier, and a reader of
    /// the recording should not have to know how.
    geometry: ArrayGeometry,
    outputs: &'a crate::outputs::OutputsConfig,
}

impl DaemonConfig {
    /// The sections the pipeline and its outputs are built from (numerology, sensing, grid,
    /// geometry, outputs), as TOML that [`DaemonConfig::from_toml_str`] reads back to the same
    /// values: what a raw recording needs to be reprocessed (`<prefix>/config`). `[geometry]` is
    /// the geometry in use ([`DaemonConfig::geometry`]), written out when it is the default.
    pub fn processing_toml(&self) -> String {
        let sections = ProcessingSections {
            numerology: &self.numerology,
            sensing: &self.sensing,
            grid: &self.grid,
            geometry: self.geometry(),
            outputs: &self.outputs,
        };
        toml::to_string(&sections).expect("the processing sections serialise to TOML")
    }

    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: DaemonConfig = serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
            let key = e.path().to_string();
            let e = e.into_inner();
            let reason = truncate_echo(e.message()) + &span_hint(text, e.span());
            // "." is the document itself: a syntax error, or an unknown section.
            match key.as_str() {
                "." => ConfigError::invalid("config", reason),
                _ => ConfigError::invalid(key, reason),
            }
        })?;
        config.validate()?;
        Ok(config)
    }

    pub fn from_path(path: &Path) -> Result<Self, ConfigError> {
        let text = rascene_proto::files::read_text(path)
            .map_err(|e| ConfigError::invalid(path.display().to_string(), format!("cannot read: {e}")))?;
        // Every error names the file once, then the key.
        let file = path.display().to_string();
        Self::from_toml_str(&text).map_err(|e| match e {
            ConfigError::Invalid { key, reason } if key == "config" => ConfigError::invalid(file, reason),
            ConfigError::Invalid { key, reason } => ConfigError::invalid(format!("{file}: {key}"), reason),
            ConfigError::OutOfRange { key, value, accepted } => {
                ConfigError::out_of_range(format!("{file}: {key}"), value, accepted)
            }
        })
    }

    /// The pipeline of this configuration on `grid` (`self.grid` resolved), keeping the pairs'
    /// CIRs when `[outputs.cir]` publishes them.
    pub fn pipeline(&self, grid: Grid, calibration: Option<&CalibrationTable>) -> Pipeline {
        let waveform = SensingWaveform::fill_pattern(&self.numerology);
        let mut pipeline = Pipeline::new(
            &self.numerology,
            self.sensing.schedule,
            &self.geometry(),
            &waveform,
            self.sensing.window,
            grid,
            calibration,
        );
        if self.outputs.cir.enabled {
            pipeline.keep_pair_cirs();
        }
        pipeline
    }

    /// The point spread of this configuration's frames on `grid`, with `[outputs.points]`'s
    /// sidelobe floor.
    pub fn point_spread(&self, grid: &Grid) -> PointSpread {
        let floor = self.outputs.points.sidelobe_floor();
        PointSpread::new(&self.geometry(), &self.numerology, self.sensing.window, grid, floor)
    }

    pub fn geometry(&self) -> ArrayGeometry {
        self.geometry.clone().unwrap_or_else(|| ArrayGeometry::default_for_wavelength(self.numerology.wavelength_m()))
    }

    pub fn watchdog_timeout(&self) -> Duration {
        Duration::from_millis(self.board.watchdog_timeout_ms)
    }

    pub fn frame_timeout(&self) -> Duration {
        if self.board.frame_timeout_ms == 0 {
            Duration::from_secs_f64(2.0 / self.numerology.frame_rate_hz) + Duration::from_millis(100)
        } else {
            Duration::from_millis(self.board.frame_timeout_ms)
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.numerology.validate()?;
        self.sensing.schedule.validate(self.numerology.symbols_per_frame)?;
        self.grid.resolve(&self.numerology)?;
        if let Some(g) = &self.geometry {
            g.validate()?;
        }
        check_range(
            "board.watchdog_timeout_ms",
            self.board.watchdog_timeout_ms,
            (rascene_proto::regmap::core::WATCHDOG_TIMEOUT_MIN_US / 1000) as u64,
            (rascene_proto::regmap::core::WATCHDOG_TIMEOUT_MAX_US / 1000) as u64,
            "ms",
        )?;
        let period_ms = 1000.0 / self.numerology.frame_rate_hz;
        if (self.board.watchdog_timeout_ms as f64) < 2.0 * period_ms {
            return Err(ConfigError::out_of_range(
                "board.watchdog_timeout_ms",
                self.board.watchdog_timeout_ms,
                format!("at least two frame periods ({:.0} ms) up to 10000 ms", 2.0 * period_ms),
            ));
        }
        check_range("board.frame_timeout_ms", self.board.frame_timeout_ms, 0, 60_000, "ms")?;
        check_range("board.rx_buffers", self.board.rx_buffers, 2, 16, "")?;
        check_range("board.max_consecutive_faults", self.board.max_consecutive_faults, 1, 100_000, "")?;
        check_service_prefix(&self.publish.service_prefix)?;
        crate::publisher::validate_qos(&self.publish.qos)?;
        self.outputs.validate()?;
        self.pose.validate(&self.numerology)?;
        #[cfg(feature = "sim")]
        self.sim.validate()?;
        self.linux.validate().map_err(|e| e.within("linux"))?;
        self.realtime.validate()?;
        self.payload.validate()?;
        self.control.validate()?;
        self.metrics.validate()?;
        let r = &self.regulatory;
        r.check(&self.numerology, r.tx_power_dbm, r.element_gain_dbi)?;
        if self.linux.rx_buffers.len() < 2 {
            return Err(ConfigError::out_of_range(
                "linux.rx_buffers",
                format!("{} buffer(s)", self.linux.rx_buffers.len()),
                "2 to 16 u-dma-buf names (one is filled while the other is processed)",
            ));
        }
        Ok(())
    }
}

/// " (line L, column C)" for a TOML error span.
/// A parser message with any echoed value cut to a readable length (a 1 MB string value is not
/// repeated back whole).
fn truncate_echo(message: &str) -> String {
    const MAX_CHARS: usize = 200;
    match message.char_indices().nth(MAX_CHARS) {
        Some((cut, _)) => format!("{}... ({} characters)", &message[..cut], message.chars().count()),
        None => message.to_string(),
    }
}

fn span_hint(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    let Some(span) = span else { return String::new() };
    let before = &text[..span.start.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    format!(" (line {line}, column {column})")
}

/// The service prefix names iceoryx2 services (`<prefix>/radio_frame`) and, under `--sim`, a
/// directory below the user's runtime directory: it must stay one relative path below it.
fn check_service_prefix(prefix: &str) -> Result<(), ConfigError> {
    let segment_ok = |segment: &str| {
        !segment.is_empty()
            && segment != "."
            && segment != ".."
            && segment.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
    };
    if prefix.len() > 200 || !prefix.split('/').all(segment_ok) {
        return Err(ConfigError::out_of_range(
            "publish.service_prefix",
            format!("{:?}", prefix.chars().take(60).collect::<String>()),
            "1 to 200 characters: letters, digits, '.', '_' and '-', in segments separated by '/' \
             (no empty, '.' or '..' segment, no leading or trailing '/')",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_default() {
        let c = DaemonConfig::from_toml_str("").unwrap();
        assert_eq!(format!("{c:?}"), format!("{:?}", DaemonConfig::default()));
    }

    #[test]
    fn the_processing_sections_read_back_to_the_same_values() {
        let text = "[grid]\nazimuth_step_deg = 2.5\nrange_max_m = 7.3\n[sensing]\nschedule = \"hadamard\"\n\
                    [outputs.points]\nthreshold_db = 17.25\n[outputs.raw]\nenabled = true\n[payload]\nenabled = false\n";
        let config = DaemonConfig::from_toml_str(text).unwrap();
        let back = DaemonConfig::from_toml_str(&config.processing_toml()).unwrap();
        assert_eq!(back.numerology, config.numerology);
        assert_eq!(back.sensing, config.sensing);
        assert_eq!(back.grid, config.grid);
        // The default geometry is written out, element by element.
        assert_eq!(config.geometry, None);
        assert_eq!(back.geometry, Some(config.geometry()));
        assert!(config.processing_toml().contains("[geometry]"));
        assert_eq!(back.outputs, config.outputs);
        assert_eq!(back.grid.azimuth_step_deg, 2.5);
        // What is not the pipeline's stays out.
        assert!(!config.processing_toml().contains("[payload]"));
    }

    #[test]
    fn documented_example_lists_the_defaults() {
        #[allow(unused_mut)]
        let mut c = DaemonConfig::from_toml_str(include_str!("../../deploy/rascened.toml")).unwrap();
        // Without the simulator its section is kept as written, not as defaults to compare.
        #[cfg(not(feature = "sim"))]
        assert!(c.sim.take().is_some());
        assert_eq!(format!("{c:?}"), format!("{:?}", DaemonConfig::default()));
    }

    #[test]
    fn unknown_key_is_named() {
        let e = DaemonConfig::from_toml_str("[grid]\nrange_maxx_m = 3.0\n").unwrap_err().to_string();
        assert!(e.contains("range_maxx_m") && e.contains("line 2"), "{e}");
    }

    #[test]
    fn out_of_range_names_key_and_range() {
        let e = DaemonConfig::from_toml_str("[board]\nrx_buffers = 1\n").unwrap_err().to_string();
        assert!(e.contains("board.rx_buffers") && e.contains("2 to 16"), "{e}");
        let e = DaemonConfig::from_toml_str("[board]\nwatchdog_timeout_ms = 150\n").unwrap_err().to_string();
        assert!(e.contains("board.watchdog_timeout_ms") && e.contains("200 ms"), "{e}");
        let e = DaemonConfig::from_toml_str("[numerology]\nfft_size = 1000\n").unwrap_err().to_string();
        assert!(e.contains("numerology.fft_size"), "{e}");
        let e = DaemonConfig::from_toml_str("[outputs.voxel_grid]\nvoxel_m = 20.0\n").unwrap_err().to_string();
        assert!(e.contains("outputs.voxel_grid.voxel_m") && e.contains("0.001 to 10 m"), "{e}");
        let e = DaemonConfig::from_toml_str("[pose]\nmax_gap_s = 20.0\n").unwrap_err().to_string();
        assert!(e.contains("pose.max_gap_s") && e.contains("0.001 to 10 s"), "{e}");
        let e = DaemonConfig::from_toml_str("[pose]\nsource = \"slam\"\n").unwrap_err().to_string();
        assert!(e.contains("slam") && e.contains("service"), "{e}");
        let e = DaemonConfig::from_toml_str("[outputs.window]\nframes = 17\n").unwrap_err().to_string();
        assert!(e.contains("outputs.window.frames") && e.contains("1 to 16"), "{e}");
        let e = DaemonConfig::from_toml_str("[outputs.window]\nperiod_s = 0.0\n").unwrap_err().to_string();
        assert!(e.contains("outputs.window.period_s") && e.contains("0.01 to 3600 s"), "{e}");
        let e = DaemonConfig::from_toml_str("[outputs.scene]\nmin_agreement = 2.0\n").unwrap_err().to_string();
        assert!(e.contains("outputs.scene.min_agreement") && e.contains("0 to 1"), "{e}");
        // The scene fuses voxel grids: asked for without them it is refused, with the way out;
        // left unset it follows them.
        let asked = "[outputs.voxel_grid]\nenabled = false\n[outputs.scene]\nenabled = true\n";
        let e = DaemonConfig::from_toml_str(asked).unwrap_err().to_string();
        assert!(e.contains("outputs.scene.enabled") && e.contains("[outputs.voxel_grid]"), "{e}");
        let unset = DaemonConfig::from_toml_str("[outputs.window]\nenabled = false\n").unwrap();
        assert!(!unset.outputs.scene_enabled());
        assert!(DaemonConfig::default().outputs.scene_enabled());
    }

    #[test]
    #[cfg(feature = "sim")]
    fn the_simulator_section_names_its_keys() {
        let e = DaemonConfig::from_toml_str(
            "[sim]\nimpairments_preset = \"uncalibrated\"\n[sim.rf.impairments]\nadc_bits = 12\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("sim.impairments_preset"), "{e}");
        let c = DaemonConfig::from_toml_str("[sim]\nimpairments_preset = \"uncalibrated\"\n").unwrap();
        assert!(c.sim.radio().impairments.element_phases_uniform);
        let e = DaemonConfig::from_toml_str("[sim.rf]\nnoise_figure_db = 45.0\n").unwrap_err().to_string();
        assert!(e.contains("sim.rf.noise_figure_db") && e.contains("0 to 30"), "{e}");
    }

    #[test]
    #[cfg(not(feature = "sim"))]
    fn a_build_without_the_simulator_ignores_its_section() {
        let c = DaemonConfig::from_toml_str("[sim]\npacing = \"fast\"\n[sim.rf]\nnoise_figure_db = 45.0\n").unwrap();
        assert!(c.sim.is_some());
    }

    #[test]
    fn a_service_prefix_stays_one_relative_path() {
        for good in ["rascene", "lab-2/rascene_a", "r.1"] {
            let config = DaemonConfig {
                publish: PublishConfig { service_prefix: good.into(), ..Default::default() },
                ..Default::default()
            };
            config.validate().unwrap_or_else(|e| panic!("{good}: {e}"));
        }
        for bad in ["", "/", "../x", "/etc", "a//b", "a/", "a/./b", "a b", "a\u{7}", "ä"] {
            let config = DaemonConfig {
                publish: PublishConfig { service_prefix: bad.into(), ..Default::default() },
                ..Default::default()
            };
            let e = config.validate().expect_err(bad).to_string();
            assert!(e.contains("publish.service_prefix") && e.contains("no empty, '.' or '..' segment"), "{bad}: {e}");
        }
    }
}
