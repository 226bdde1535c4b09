//! The per-frame budget of the default processing chain on a real simulated frame, printed as
//! figures: `cargo bench -p rascened --bench frame_budget`.
//!
//! One frame of hwsim's default room (256 one-hot pairs, leakage, noise, walls and objects) is
//! processed again and again by the full chain the daemon runs per frame: CIR extraction,
//! beamforming onto 82 x 61 x 121 cells, the 64 x 64 x 32 voxel grid and CFAR points.
//! Printed: per-stage and total medians and p99 on one thread; sustained frames/s with one
//! chain per core; whether every thread's output is bit-identical to the single-thread one;
//! and the arithmetic per frame, for the distance to this machine's floor.

use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rascene_driver::{Board, BoardConfig};
use rascene_dsp::grid::{Grid, GridConfig};
use rascene_dsp::pipeline::Pipeline;
use rascene_dsp::points::{PointDetector, PointsConfig};
use rascene_dsp::tx::SensingWaveform;
use rascene_dsp::voxel_grid::{VoxelGridConfig, VoxelResampler};
use rascene_dsp::window::RangeWindow;
use rascene_hwsim::{Pacing, Scene, SimBoard, SimConfig};
use rascene_proto::geometry::ArrayGeometry;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::schedule::FrameSchedule;
use rascened::board::sim::backend::{board_parts, rx_buffer};

const TIMED_FRAMES: usize = 2000;
const THROUGHPUT_RUN: Duration = Duration::from_secs(4);

/// The daemon's per-frame chain with its output buffers.
struct Chain {
    pipeline: Pipeline,
    cells: Vec<MaybeUninit<f32>>,
    resampler: VoxelResampler,
    voxels: Vec<MaybeUninit<f32>>,
    detector: PointDetector,
}

/// Stage times of one frame.
struct StageTimes {
    pipeline: Duration,
    voxel_grid: Duration,
    points: Duration,
}

impl Chain {
    fn new(numerology: &OfdmNumerology, grid: &Grid) -> Chain {
        let geometry = ArrayGeometry::default_for_wavelength(numerology.wavelength_m());
        let waveform = SensingWaveform::fill_pattern(numerology);
        let pipeline = Pipeline::new(
            numerology,
            FrameSchedule::OneHot,
            &geometry,
            &waveform,
            RangeWindow::Hann,
            grid.clone(),
            None,
        );
        let resampler = VoxelResampler::new(&VoxelGridConfig::default(), grid);
        Chain {
            cells: vec![MaybeUninit::uninit(); pipeline.cells()],
            voxels: vec![MaybeUninit::uninit(); resampler.voxels()],
            detector: PointDetector::for_default_board(&PointsConfig::default(), grid),
            resampler,
            pipeline,
        }
    }

    fn process(&mut self, burst: &[u8]) -> (StageTimes, usize) {
        let started = Instant::now();
        self.pipeline.process(burst, &mut self.cells);
        let beamformed = Instant::now();
        let cells = initialised(&self.cells);
        self.resampler.resample(cells, &mut self.voxels);
        let resampled = Instant::now();
        let points = self.detector.detect(cells).len();
        let detected = Instant::now();
        let times = StageTimes {
            pipeline: beamformed - started,
            voxel_grid: resampled - beamformed,
            points: detected - resampled,
        };
        (times, points)
    }

    fn cells(&self) -> &[f32] {
        initialised(&self.cells)
    }
}

/// The cells of a processed frame.
fn initialised(cells: &[MaybeUninit<f32>]) -> &[f32] {
    // SAFETY: `Pipeline::process` writes every cell before any caller gets here, and
    // MaybeUninit<f32> has f32's layout.
    unsafe { std::slice::from_raw_parts(cells.as_ptr().cast::<f32>(), cells.len()) }
}

/// One Rx burst of the default room from the simulated board, through the driver.
fn default_room_burst(numerology: &OfdmNumerology) -> Vec<u8> {
    let mut config = SimConfig::new(Scene::default_room());
    config.pacing = Pacing::Fast;
    let sim = SimBoard::new(config).expect("simulated board");
    let frame_bytes = numerology.frame_samples() * 4;
    let mut board = Board::open(board_parts(&sim, frame_bytes)).expect("board opens");
    board
        .configure(&BoardConfig {
            numerology: numerology.clone(),
            schedule: FrameSchedule::OneHot,
            watchdog_timeout: Duration::from_millis(500),
            comm_beam: None,
        })
        .expect("board configures");
    SensingWaveform::fill_pattern(numerology).write_burst(numerology, board.tx_samples_mut());
    board.arm(rx_buffer(&sim, frame_bytes)).expect("arm");
    board.start(true).expect("start");
    let frame = board.wait_frame(Duration::from_secs(10)).expect("a frame");
    frame.buffer.as_slice()[..frame_bytes].to_vec()
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn print_stage(name: &str, times: &mut [Duration]) {
    times.sort();
    println!(
        "  {name:<12} median {:6.3} ms   p99 {:6.3} ms   max {:6.3} ms",
        ms(percentile(times, 0.5)),
        ms(percentile(times, 0.99)),
        ms(times[times.len() - 1])
    );
}

/// Frames/s of `threads` chains, each on its own OS thread, over [`THROUGHPUT_RUN`]; also
/// whether each thread's last output equals `reference` bit for bit.
fn throughput(
    threads: usize,
    numerology: &OfdmNumerology,
    grid: &Grid,
    burst: &Arc<Vec<u8>>,
    reference: &[u32],
) -> (f64, bool) {
    let frames = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let started = Instant::now();
    let handles: Vec<_> = (0..threads)
        .map(|_| {
            let (frames, stop, burst) = (frames.clone(), stop.clone(), burst.clone());
            let (numerology, grid) = (numerology.clone(), grid.clone());
            std::thread::spawn(move || {
                let mut chain = Chain::new(&numerology, &grid);
                chain.process(&burst);
                while !stop.load(Ordering::Relaxed) {
                    chain.process(&burst);
                    frames.fetch_add(1, Ordering::Relaxed);
                }
                chain.cells().iter().map(|c| c.to_bits()).collect::<Vec<u32>>()
            })
        })
        .collect();
    std::thread::sleep(THROUGHPUT_RUN);
    stop.store(true, Ordering::Relaxed);
    let elapsed = started.elapsed();
    let identical = handles.into_iter().all(|h| h.join().expect("chain thread") == reference);
    (frames.load(Ordering::Relaxed) as f64 / elapsed.as_secs_f64(), identical)
}

fn main() {
    // `cargo bench` passes `--bench`; a filter argument has no meaning here.
    let numerology = OfdmNumerology::default();
    let grid = GridConfig::default().resolve(&numerology).expect("default grid");
    let burst = Arc::new(default_room_burst(&numerology));
    let mut chain = Chain::new(&numerology, &grid);
    for _ in 0..20 {
        chain.process(&burst);
    }
    let (mut pipeline, mut voxel_grid, mut points, mut total) = (vec![], vec![], vec![], vec![]);
    let mut detections = 0;
    for _ in 0..TIMED_FRAMES {
        let (t, n) = chain.process(&burst);
        detections = n;
        total.push(t.pipeline + t.voxel_grid + t.points);
        pipeline.push(t.pipeline);
        voxel_grid.push(t.voxel_grid);
        points.push(t.points);
    }
    println!(
        "default chain, default room frame ({} x {} x {} cells, {} points detected), one thread, {TIMED_FRAMES} frames:",
        grid.n_range, grid.n_elevation, grid.n_azimuth, detections
    );
    print_stage("cir+beams", &mut pipeline);
    print_stage("voxel grid", &mut voxel_grid);
    print_stage("points", &mut points);
    print_stage("total", &mut total);
    let reference: Vec<u32> = chain.cells().iter().map(|c| c.to_bits()).collect();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    for threads in 1..=cores {
        let (fps, identical) = throughput(threads, &numerology, &grid, &burst, &reference);
        println!(
            "sustained, {threads} chain(s) on {threads} thread(s): {fps:7.1} frames/s; outputs bit-identical to the \
             single-thread run: {identical}"
        );
        assert!(identical, "a thread's radio frame differs from the single-thread one");
    }
    let work = chain.pipeline.arithmetic_per_frame();
    println!(
        "arithmetic per frame: FFTs {:.1} Mflop ({} forward of {} + {} inverse of {}), equalisation {:.1} Mflop, \
         beamforming {:.1} Mflop ({:.2} M real multiply-adds), magnitudes {:.1} M",
        work.fft_flops / 1e6,
        work.forward_ffts,
        numerology.fft_size,
        work.inverse_ffts,
        work.inverse_fft_size,
        work.equalisation_flops / 1e6,
        work.beamforming_flops / 1e6,
        work.beamforming_flops / 2e6,
        work.magnitudes as f64 / 1e6,
    );
}
