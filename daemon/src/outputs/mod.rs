//! The outputs derived from each radio frame, each on its own iceoryx2 service with the radio
//! frame's QoS (layouts in `proto/MESSAGES.md`). Their arithmetic is `rascene-dsp`'s; this
//! module publishes it:
//! - [`rascene_dsp::voxel_grid`]: `<prefix>/voxel_grid`, the frame resampled onto a Cartesian grid;
//! - [`rascene_dsp::points`]: `<prefix>/points`, the frame's CFAR detections as a point cloud;
//! - [`rascene_dsp::keyframe_window`]: `<prefix>/window`, at every keyframe the last keyframes' voxel grids (or radio
//!   frames) with their poses and relative transforms;
//! - [`rascene_dsp::fusion`]: `<prefix>/scene`, each window fused into the newest keyframe's
//!   frame, on a thread of its own ([`scene`]);
//! - `<prefix>/cir` (off by default, `[outputs.cir]`): every pair's CIR;
//! - `<prefix>/raw`, `<prefix>/calibration` and `<prefix>/config` (off by default,
//!   `[outputs.raw]`): every frame's Rx burst with the exact X it sent (payload or fill pattern),
//!   the calibration in effect and the processing configuration, for bit-exact offline
//!   reprocessing.
//!
//! Tables and the window's ring are built once at start; per frame nothing allocates.

pub mod scene;

use rascene_proto::calibration::CalibrationTable;
use rascene_proto::cir::{CirHeader, CIR_SERVICE};
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::points::{Point, PointsHeader, POINTS_SERVICE};
use rascene_proto::radio_frame::{OutputQos, RadioFrameHeader};
use rascene_proto::raw::{
    CalibrationHeader, ConfigHeader, RawFrameHeader, CALIBRATION_QOS, CALIBRATION_SERVICE, CONFIG_SERVICE, RAW_QOS,
    RAW_SERVICE,
};
use rascene_proto::schedule::FrameSchedule;
use rascene_proto::voxel_grid::{VoxelGridHeader, VOXEL_GRID_SERVICE};
use rascene_proto::window::{WindowHeader, CONTENT_VOXEL_GRID, WINDOW_SERVICE};
use std::mem::MaybeUninit;

use rascene_proto::{Complex32, ConfigError};
use serde::{Deserialize, Serialize};

use crate::publisher::Publishing;
use rascene_dsp::fusion::{FusionConfig, SceneFusion};
use rascene_dsp::grid::Grid;
use rascene_dsp::keyframe_window::{FrameLayout, KeyframeWindow, WindowConfig};
use rascene_dsp::point_spread::PointSpread;
use rascene_dsp::points::{PointDetector, PointsConfig};
use rascene_dsp::voxel_grid::{VoxelGridConfig, VoxelResampler};
use rascene_proto::ipc::{PublishError, SamplePublisher};
use scene::SceneOutput;

/// `[outputs]` in the config file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputsConfig {
    pub voxel_grid: VoxelGridConfig,
    pub points: PointsConfig,
    pub window: WindowConfig,
    pub scene: FusionConfig,
    pub cir: CirConfig,
    pub raw: RawConfig,
}

/// Tx/Rx pairs of the array.
use rascene_proto::geometry::PAIRS;

/// `[outputs.cir]`: `<prefix>/cir`, every pair's CIR per frame (for research consumers).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CirConfig {
    /// Publish `<prefix>/cir` (off by default: 256 more IFFTs per one-hot frame and one copy of
    /// 2 x 256 x n_range floats, 168 KiB for the default grid, into the sample).
    pub enabled: bool,
}

/// `[outputs.raw]`: `<prefix>/raw` and `<prefix>/calibration`, for `rascene record --raw`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawConfig {
    /// Publish them (off by default: one copy of the Rx burst and of the X, 3.17 MB with the
    /// default numerology, per frame).
    pub enabled: bool,
}

impl OutputsConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.voxel_grid.validate()?;
        self.points.validate()?;
        self.window.validate()?;
        self.scene.validate()?;
        if self.scene.enabled == Some(true) && !self.scene_possible() {
            return Err(ConfigError::invalid(
                "outputs.scene.enabled",
                "the scene fuses the window's voxel grids: it needs [outputs.window] and [outputs.voxel_grid] \
                 enabled (or leave outputs.scene.enabled unset, or false)",
            ));
        }
        Ok(())
    }

    fn scene_possible(&self) -> bool {
        self.window.enabled && self.voxel_grid.enabled
    }

    /// Whether `<prefix>/scene` is published: as configured, by default whenever it can be.
    pub fn scene_enabled(&self) -> bool {
        self.scene.enabled.unwrap_or(true) && self.scene_possible()
    }
}

/// The enabled outputs' tables, built at start (on any thread).
pub struct OutputTables {
    cir: Option<CirHeader>,
    voxel_grid: Option<(VoxelResampler, VoxelGridHeader)>,
    points: Option<(PointDetector, PointsHeader)>,
    window: Option<KeyframeWindow>,
    scene: Option<SceneFusion>,
    raw: Option<RawFrameHeader>,
    /// The fill pattern's X as a raw frame carries it ([`x_bytes`]), encoded once.
    fill_x: Vec<u8>,
    calibration: Option<Vec<u8>>,
    /// The processing sections of the configuration, for `<prefix>/config`.
    processing_config: String,
}

impl OutputTables {
    /// The tables of the enabled outputs of frames `frame_period_ns` apart (board clock), whose
    /// point spread is `point_spread` (for the point detector).
    pub fn new(config: &OutputsConfig, grid: &Grid, frame_period_ns: u64, point_spread: PointSpread) -> Self {
        let voxel_grid = config
            .voxel_grid
            .enabled
            .then(|| (VoxelResampler::new(&config.voxel_grid, grid), config.voxel_grid.header_template()));
        let points = config.points.enabled.then(|| {
            let template = PointsHeader {
                threshold_db: config.points.threshold_db as f32,
                min_range_m: config.points.min_range_m as f32,
                ..PointsHeader::default()
            };
            (PointDetector::new(&config.points, grid, point_spread), template)
        });
        // The window carries what the network consumes, the voxel grids, when they are made.
        let window = config.window.enabled.then(|| {
            let layout = match config.voxel_grid.enabled {
                true => FrameLayout::voxel_grid(&config.voxel_grid),
                false => FrameLayout::radio_frame(grid),
            };
            KeyframeWindow::new(&config.window, layout, frame_period_ns)
        });
        let scene = config
            .scene_enabled()
            .then(|| SceneFusion::new(&config.scene, &config.voxel_grid).expect("validated configuration"));
        let cir = config.cir.enabled.then(|| CirHeader {
            dims: [PAIRS as u32, grid.n_range as u32],
            number_of_elements: (PAIRS * grid.n_range) as u32,
            range_start_m: grid.range_start_m() as f32,
            range_step_m: grid.range_step_m as f32,
            ..CirHeader::default()
        });
        let raw = config.raw.enabled.then(RawFrameHeader::default);
        OutputTables {
            cir,
            voxel_grid,
            points,
            window,
            scene,
            raw,
            fill_x: Vec::new(),
            calibration: None,
            processing_config: String::new(),
        }
    }

    /// Tells the CIR and raw headers how the frames are measured, and the raw output the X of
    /// the fill pattern (`Pipeline::fill_pattern_x`: what the sensing symbols carry when no
    /// payload does), the calibration and the configuration (`DaemonConfig::processing_toml`)
    /// the daemon starts with.
    pub fn describe_measurement(
        &mut self,
        numerology: &OfdmNumerology,
        schedule: FrameSchedule,
        fill_x: &[Complex32],
        calibration: Option<&CalibrationTable>,
        processing_config: String,
    ) {
        self.processing_config = processing_config;
        let schedule = match schedule {
            FrameSchedule::OneHot => 0,
            FrameSchedule::Hadamard => 1,
        };
        if let Some(header) = &mut self.cir {
            header.schedule = schedule;
            header.valid_subcarriers = numerology.valid_subcarriers as u32;
        }
        if let Some(header) = &mut self.raw {
            header.rx_bytes = (numerology.frame_samples() * 4) as u32;
            header.symbols = numerology.symbols_per_frame as u32;
            header.samples_per_symbol = numerology.symbol_len() as u32;
            header.valid_subcarriers = numerology.valid_subcarriers as u32;
            header.schedule = schedule;
            assert_eq!(fill_x.len(), numerology.symbols_per_frame * numerology.valid_subcarriers, "one X per symbol");
            self.fill_x = x_bytes(fill_x).collect();
            self.calibration = calibration.map(CalibrationTable::to_bytes);
        }
    }

    /// Creates the publishers (on the thread that will publish).
    pub fn into_outputs(self, publishing: &Publishing) -> Result<Outputs, PublishError> {
        let voxel_grid = match self.voxel_grid {
            Some((resampler, template)) => {
                let publisher = publishing.create(VOXEL_GRID_SERVICE, resampler.voxels(), &OutputQos::RADIO_FRAME)?;
                Some(VoxelGridOutput { resampler, template, publisher })
            }
            None => None,
        };
        let points = match self.points {
            Some((detector, template)) => {
                let publisher = publishing.create(POINTS_SERVICE, detector.max_points(), &OutputQos::RADIO_FRAME)?;
                Some(PointsOutput { detector, template, publisher })
            }
            None => None,
        };
        let window = match self.window {
            Some(window) => {
                let publisher = publishing.create(WINDOW_SERVICE, window.max_len(), &rascene_proto::window::QOS)?;
                let scene = match self.scene {
                    Some(fusion) => Some(SceneOutput::start(fusion, window.max_len(), publishing)?),
                    None => None,
                };
                Some(WindowOutput { window, publisher, scene })
            }
            None => None,
        };
        let cir = match self.cir {
            Some(template) => {
                let publisher = publishing.create(
                    CIR_SERVICE,
                    2 * template.number_of_elements as usize,
                    &OutputQos::RADIO_FRAME,
                )?;
                Some(CirOutput { template, publisher })
            }
            None => None,
        };
        let raw = match self.raw {
            Some(template) => {
                let rx_bytes = template.rx_bytes as usize;
                let max_len = RawFrameHeader::payload_bytes(
                    rx_bytes,
                    template.symbols as usize,
                    template.valid_subcarriers as usize,
                );
                let frames = publishing.create(RAW_SERVICE, max_len, &RAW_QOS)?;
                let max_calibration = rascene_proto::calibration::max_file_bytes(
                    template.valid_subcarriers as usize,
                    rascene_proto::geometry::ELEMENTS_PER_ARRAY.pow(2),
                );
                let calibrations = publishing.create(CALIBRATION_SERVICE, max_calibration, &CALIBRATION_QOS)?;
                let config = self.processing_config.as_bytes();
                let configs = publishing.create(CONFIG_SERVICE, config.len().max(1), &CALIBRATION_QOS)?;
                let header = ConfigHeader {
                    sys_timestamp_ns: crate::stats::unix_time_ns(),
                    number_of_elements: config.len() as u32,
                    crc32: crc32fast::hash(config),
                    ..ConfigHeader::default()
                };
                configs.publish_len(config.len(), header, |out, _| copy_into(out, config))?;
                let mut raw = RawOutput {
                    template,
                    fill_x: self.fill_x,
                    frames,
                    calibrations,
                    configs,
                    calibrations_published: 0,
                };
                raw.publish_calibration(self.calibration.as_deref(), 0)?;
                Some(raw)
            }
            None => None,
        };
        Ok(Outputs { voxel_grid, points, window, cir, raw })
    }
}

struct RawOutput {
    /// Carries the crc of the calibration in effect.
    template: RawFrameHeader,
    /// [`OutputTables::fill_x`]: copied as it is into every frame without payload.
    fill_x: Vec<u8>,
    frames: SamplePublisher<u8, RawFrameHeader>,
    calibrations: SamplePublisher<u8, CalibrationHeader>,
    configs: SamplePublisher<u8, ConfigHeader>,
    calibrations_published: u64,
}

impl RawOutput {
    fn publish_calibration(&mut self, file: Option<&[u8]>, first_frame: u64) -> Result<(), PublishError> {
        let file = file.unwrap_or_default();
        let crc32 = if file.is_empty() { 0 } else { crc32fast::hash(file) };
        let header = CalibrationHeader {
            sequence: self.calibrations_published,
            sys_timestamp_ns: crate::stats::unix_time_ns(),
            first_frame,
            number_of_elements: file.len() as u32,
            crc32,
            ..CalibrationHeader::default()
        };
        self.calibrations.publish_len(file.len(), header, |out, _| copy_into(out, file))?;
        self.calibrations_published += 1;
        self.template.calibration_crc32 = crc32;
        Ok(())
    }
}

/// X as a raw frame carries it: per value f32 re then f32 im, little-endian (`proto/MESSAGES.md`).
fn x_bytes(x: &[Complex32]) -> impl Iterator<Item = u8> + '_ {
    x.iter().flat_map(|x| {
        let (re, im) = (x.re.to_le_bytes(), x.im.to_le_bytes());
        [re[0], re[1], re[2], re[3], im[0], im[1], im[2], im[3]]
    })
}

fn copy_into<T: Copy>(out: &mut [MaybeUninit<T>], values: &[T]) {
    for (slot, value) in out.iter_mut().zip(values) {
        slot.write(*value);
    }
}

struct VoxelGridOutput {
    resampler: VoxelResampler,
    template: VoxelGridHeader,
    publisher: SamplePublisher<f32, VoxelGridHeader>,
}

struct PointsOutput {
    detector: PointDetector,
    template: PointsHeader,
    publisher: SamplePublisher<Point, PointsHeader>,
}

struct WindowOutput {
    window: KeyframeWindow,
    publisher: SamplePublisher<f32, WindowHeader>,
    /// `<prefix>/scene`, fused from each window.
    scene: Option<SceneOutput>,
}

struct CirOutput {
    template: CirHeader,
    publisher: SamplePublisher<f32, CirHeader>,
}

/// The enabled outputs with their publishers.
pub struct Outputs {
    voxel_grid: Option<VoxelGridOutput>,
    points: Option<PointsOutput>,
    window: Option<WindowOutput>,
    cir: Option<CirOutput>,
    raw: Option<RawOutput>,
}

impl Outputs {
    /// Service names of the enabled outputs.
    pub fn services(&self) -> Vec<String> {
        let voxel_grid = self.voxel_grid.iter().map(|v| v.publisher.service());
        let points = self.points.iter().map(|p| p.publisher.service());
        let window = self.window.iter().map(|w| w.publisher.service());
        let scene = self.window.iter().filter_map(|w| w.scene.as_ref()).map(SceneOutput::service);
        let cir = self.cir.iter().map(|c| c.publisher.service());
        let raw = self.raw.iter().flat_map(|r| [r.frames.service(), r.calibrations.service(), r.configs.service()]);
        voxel_grid.chain(points).chain(window).chain(scene).chain(cir).chain(raw).map(str::to_string).collect()
    }

    /// Publishes the frame's Rx burst and the exact X it sent (`None`: the fill pattern, whose X
    /// is written all the same) on `<prefix>/raw`, when enabled. Every frame carries the X of
    /// all its symbols, whatever the schedule: a reader needs nothing else to divide by.
    pub fn publish_raw(
        &self,
        frame: &RadioFrameHeader,
        rx: &[u8],
        sent: Option<&[Complex32]>,
        clipped_samples: u32,
    ) -> Result<(), PublishError> {
        let Some(raw) = &self.raw else { return Ok(()) };
        let mut header = raw.template;
        header.stamp = frame.stamp;
        header.clipped_samples = clipped_samples;
        let rx = &rx[..header.rx_bytes as usize];
        if let Some(sent) = sent {
            assert_eq!(sent.len() * 8, raw.fill_x.len(), "one X per symbol and valid subcarrier");
        }
        header.sent_symbols = header.symbols;
        let len = RawFrameHeader::payload_bytes(rx.len(), header.symbols as usize, header.valid_subcarriers as usize);
        header.number_of_elements = len as u32;
        raw.calibrations.connect_new_subscribers();
        raw.configs.connect_new_subscribers();
        raw.frames.publish_len(len, header, |out, _| {
            let (burst, symbols) = out.split_at_mut(rx.len());
            copy_into(burst, rx);
            match sent {
                Some(sent) => symbols.iter_mut().zip(x_bytes(sent)).for_each(|(slot, byte)| {
                    slot.write(byte);
                }),
                // The fill pattern's bytes, encoded at start: one copy.
                None => copy_into(symbols, &raw.fill_x),
            }
        })
    }

    /// Publishes a reloaded calibration on `<prefix>/calibration` (when the raw output is
    /// enabled); raw frames from `first_frame` name it. Allocates: a reload is rare.
    pub fn publish_calibration(&mut self, table: &CalibrationTable, first_frame: u64) -> Result<(), PublishError> {
        match &mut self.raw {
            Some(raw) => raw.publish_calibration(Some(&table.to_bytes()), first_frame),
            None => Ok(()),
        }
    }

    /// Derives and publishes every enabled output of one radio frame (`cells`, its header
    /// `frame`, and the pipeline's per-pair CIRs when kept). Every output is attempted; the
    /// first error is returned.
    pub fn publish(
        &mut self,
        cells: &[f32],
        frame: &RadioFrameHeader,
        pair_cirs: Option<&[Complex32]>,
    ) -> Result<(), PublishError> {
        let mut result = Ok(());
        if let (Some(c), Some(cirs)) = (&self.cir, pair_cirs) {
            let mut header = c.template;
            header.stamp = frame.stamp;
            let sent = c.publisher.publish(header, |out, _| {
                for (pair, value) in out.chunks_exact_mut(2).zip(cirs) {
                    pair[0].write(value.re);
                    pair[1].write(value.im);
                }
            });
            result = result.and(sent);
        }
        if let Some(v) = &self.voxel_grid {
            let mut header = v.template;
            header.stamp = frame.stamp;
            result = result.and(v.publisher.publish(header, |voxels, _| v.resampler.resample(cells, voxels)));
        }
        if let Some(p) = &mut self.points {
            let mut header = p.template;
            header.stamp = frame.stamp;
            // A frame that measured no scene has no detections: its point cloud (still one per
            // frame, flags as the radio frame's) is empty.
            let points = if frame.is_measurement() {
                p.detector.detect(cells);
                header.detections = p.detector.detections() as u32;
                p.detector.points()
            } else {
                header.detections = 0;
                &[]
            };
            header.number_of_elements = points.len() as u32;
            let sent = p.publisher.publish_len(points.len(), header, |out, _| {
                for (slot, point) in out.iter_mut().zip(points) {
                    slot.write(*point);
                }
            });
            result = result.and(sent);
        }
        if let Some(w) = &mut self.window {
            // A keyframe must be a measurement of the scene: a frame with RF off (or only partly
            // on) would enter the network's input as an empty room.
            if frame.is_measurement() && w.window.is_keyframe(frame.stamp.hw_timestamp_ns) {
                match &self.voxel_grid {
                    Some(v) if w.window.layout().content == CONTENT_VOXEL_GRID => {
                        w.window.store(frame, |slot| v.resampler.resample_into(cells, slot))
                    }
                    _ => w.window.store(frame, |slot| slot.copy_from_slice(cells)),
                }
                let header = w.window.header();
                let sent = w.publisher.publish_len(w.window.len(), header, |out, _| w.window.write_payload(out));
                result = result.and(sent);
                if let Some(scene) = &w.scene {
                    scene.offer(&header, &w.window);
                }
            }
        }
        result
    }
}
