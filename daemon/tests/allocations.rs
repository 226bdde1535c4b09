//! The per-frame path allocates nothing in steady state: the DSP, the zero-copy publish and the
//! driver's arm / wait-for-frame cycle, each counted with a counting global allocator on the
//! thread that runs it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::mem::MaybeUninit;
use std::time::Duration;

use rascene_driver::{Board, BoardConfig};
use rascene_dsp::grid::GridConfig;
use rascene_dsp::pipeline::Pipeline;
use rascene_dsp::tx::SensingWaveform;
use rascene_dsp::window::RangeWindow;
use rascene_hwsim::{Pacing, PointTarget, Scene, SimBoard, SimConfig};
use rascene_proto::geometry::ArrayGeometry;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::radio_frame::{FrameStamp, RadioFrameHeader};
use rascene_proto::schedule::FrameSchedule;
use rascene_proto::Complex32;
use rascened::board::sim::backend::{board_parts, rx_buffer};
use rascened::outputs::{OutputTables, OutputsConfig};

struct CountingAllocator;

thread_local! {
    static TRACKING: Cell<bool> = const { Cell::new(false) };
    // Per thread: the tests run in parallel, and one test's allocations are not another's.
    static TRACKED_ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count_if_tracking() {
    if TRACKING.with(Cell::get) {
        TRACKED_ALLOCATIONS.with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator; the counting touches only
// const-initialised thread-locals without destructors, which do not allocate.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_if_tracking();
        // SAFETY: the caller's contract for `alloc` is passed on as is.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout (every allocation goes there).
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_if_tracking();
        // SAFETY: as for `alloc` and `dealloc`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

/// Allocations made by `f` on this thread.
fn allocations_in(f: impl FnOnce()) -> u64 {
    let before = TRACKED_ALLOCATIONS.with(Cell::get);
    TRACKING.with(|t| t.set(true));
    f();
    TRACKING.with(|t| t.set(false));
    TRACKED_ALLOCATIONS.with(Cell::get) - before
}

fn default_pipeline(numerology: &OfdmNumerology) -> (Pipeline, Vec<u8>) {
    let geometry = ArrayGeometry::default_for_wavelength(numerology.wavelength_m());
    let waveform = SensingWaveform::fill_pattern(numerology);
    let grid = GridConfig::default().resolve(numerology).unwrap();
    let pipeline =
        Pipeline::new(numerology, FrameSchedule::OneHot, &geometry, &waveform, RangeWindow::Hann, grid, None);
    let mut burst = vec![0u8; numerology.frame_samples() * 4];
    waveform.write_burst(numerology, &mut burst);
    (pipeline, burst)
}

#[test]
fn processing_and_publishing_a_frame_allocate_nothing() {
    let numerology = OfdmNumerology::default();
    let (mut pipeline, burst) = default_pipeline(&numerology);
    let mut cells = vec![MaybeUninit::<f32>::uninit(); pipeline.cells()];
    let prefix = format!("rascene-test-{}-alloc", std::process::id());
    let publishing = rascened::publisher::Publishing::new(&prefix, &Default::default(), Default::default());
    let publisher = publishing.radio_frame(pipeline.cells()).unwrap();
    let publish = |pipeline: &mut Pipeline| {
        publisher
            .publish(RadioFrameHeader::default(), |cells, h| {
                h.peak = pipeline.process(&burst, cells).peak;
            })
            .unwrap();
    };
    for _ in 0..3 {
        pipeline.process(&burst, &mut cells);
        publish(&mut pipeline);
    }
    let dsp = allocations_in(|| {
        for _ in 0..20 {
            pipeline.process(&burst, &mut cells);
        }
    });
    assert_eq!(dsp, 0, "allocations in 20 frames of CIR extraction and beamforming");
    let published = allocations_in(|| {
        for _ in 0..20 {
            publish(&mut pipeline);
        }
    });
    // iceoryx2 0.10 allocates the shared state (an Arc) of every loaned sample; that is all the
    // publish path may allocate: nothing of ours.
    let per_loan = iceoryx2_allocations_per_loan(pipeline.cells());
    assert!(per_loan <= 1, "iceoryx2 allocates {per_loan} times per loan");
    assert_eq!(published, 20 * per_loan, "allocations in 20 zero-copy publishes beyond iceoryx2's loans");
}

#[test]
fn publishing_raw_frames_allocates_nothing() {
    // Every raw frame carries the X of all its symbols: the fill pattern's (copied from the
    // bytes encoded at start) or a payload frame's (encoded into the loaned sample).
    let numerology = OfdmNumerology::default();
    let (pipeline, burst) = default_pipeline(&numerology);
    let mut config = OutputsConfig::default();
    config.raw.enabled = true;
    let grid = pipeline.grid().clone();
    let point_spread = rascened::config::DaemonConfig::default().point_spread(&grid);
    let mut tables = OutputTables::new(&config, &grid, 100_000_000, point_spread);
    tables.describe_measurement(&numerology, FrameSchedule::OneHot, pipeline.fill_pattern_x(), None, String::new());
    let prefix = format!("rascene-test-{}-alloc-raw", std::process::id());
    let publishing = rascened::publisher::Publishing::new(&prefix, &Default::default(), Default::default());
    let outputs = tables.into_outputs(&publishing).unwrap();
    let payload_x: Vec<Complex32> = pipeline.fill_pattern_x().iter().map(|x| x * Complex32::new(0.0, 1.0)).collect();
    let publish =
        |sent: Option<&[Complex32]>| outputs.publish_raw(&RadioFrameHeader::default(), &burst, sent, 0).unwrap();
    publish(None);
    publish(Some(&payload_x));
    let published = allocations_in(|| {
        for _ in 0..10 {
            publish(None);
            publish(Some(&payload_x));
        }
    });
    let per_loan = iceoryx2_allocations_per_loan(pipeline.cells());
    assert_eq!(published, 20 * per_loan, "allocations in 20 raw publishes beyond iceoryx2's loans");
}

/// Allocations of one bare iceoryx2 slice loan (and its drop), the library's own share.
fn iceoryx2_allocations_per_loan(cells: usize) -> u64 {
    use iceoryx2::prelude::*;
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name = format!("rascene-test-{}-loan", std::process::id());
    let name: ServiceName = name.as_str().try_into().unwrap();
    let service = node.service_builder(&name).publish_subscribe::<[f32]>().create().unwrap();
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(cells)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .unwrap();
    drop(publisher.loan_slice_uninit(cells).unwrap());
    allocations_in(|| drop(publisher.loan_slice_uninit(cells).unwrap()))
}

#[test]
fn the_drivers_frame_cycle_allocates_nothing() {
    let numerology = OfdmNumerology::default();
    let mut config = SimConfig::new(Scene {
        points: vec![PointTarget { position_m: [0.0, 3.0, 0.0], rcs_dbsm: 0.0 }],
        ..Scene::default()
    });
    config.pacing = Pacing::Fast;
    let sim = SimBoard::new(config).unwrap();
    let frame_bytes = numerology.frame_samples() * 4;
    let mut board = Board::open(board_parts(&sim, frame_bytes)).unwrap();
    board
        .configure(&BoardConfig {
            numerology: numerology.clone(),
            schedule: FrameSchedule::OneHot,
            watchdog_timeout: Duration::from_millis(500),
            comm_beam: None,
        })
        .unwrap();
    let mut spare = Some(rx_buffer(&sim, frame_bytes));
    board.arm(rx_buffer(&sim, frame_bytes)).unwrap();
    board.start(true).unwrap();
    let mut cycle = |board: &mut Board| {
        let frame = board.wait_frame(Duration::from_secs(5)).expect("a frame");
        board.arm(spare.take().expect("a spare buffer")).unwrap();
        board.kick_watchdog();
        spare = Some(frame.buffer);
    };
    for _ in 0..3 {
        cycle(&mut board);
    }
    // A loaded machine can make the board skip a frame start (the fault path logs, and may
    // allocate): measure a window in which no fault happened.
    let faults = |b: &Board| {
        let c = b.counters();
        c.timeouts + c.dma_errors + c.core_errors + c.short_transfers
    };
    let clean_window = (0..5).find_map(|_| {
        let before = faults(&board);
        let allocations = allocations_in(|| {
            for _ in 0..10 {
                cycle(&mut board);
            }
        });
        (faults(&board) == before).then_some(allocations)
    });
    let allocations = clean_window.expect("a window of 10 frames without faults");
    assert_eq!(allocations, 0, "allocations in 10 wait/arm/kick cycles of the acquisition thread");
}

#[test]
fn pose_interpolation_and_the_keyframe_window_allocate_nothing() {
    use rascene_dsp::keyframe_window::{FrameLayout, KeyframeWindow, WindowConfig};
    use rascene_proto::pose::StampedPose;
    use rascene_proto::radio_frame::FLAG_POSE_VALID;
    use rascened::pose::{Lookup, PoseHistory};

    const MS: u64 = 1_000_000;
    let mut history = PoseHistory::new(64, 200 * MS);
    let pose = |i: u64| StampedPose {
        timestamp_ns: i * 7 * MS,
        position_m: [i as f64 * 0.01, 0.0, 0.0],
        orientation_xyzw: [0.0, 0.0, (i as f64 * 0.01).sin(), (i as f64 * 0.01).cos()],
        ..StampedPose::default()
    };
    // Fill the ring first: from then on every push also drops the oldest pose.
    for i in 0..64 {
        history.push(&pose(i)).unwrap();
    }
    let mut found = 0;
    let poses = allocations_in(|| {
        for i in 64..264 {
            history.push(&pose(i)).unwrap();
            let _ = history.push(&pose(i - 1)); // refused, counted
            if matches!(history.lookup(i * 7 * MS - 3 * MS), Lookup::Pose(_)) {
                found += 1;
            }
        }
    });
    assert_eq!(found, 200);
    assert_eq!(poses, 0, "allocations in 200 pose receptions and frame look-ups");

    let layout = FrameLayout { content: 1, dims: [64, 64, 32], axis_start: [0.0; 3], axis_step: [0.12; 3] };
    let mut window = KeyframeWindow::new(&WindowConfig { enabled: true, period_s: 0.5, frames: 5 }, layout, 100 * MS);
    let frame_values = vec![1.5f32; layout.elements()];
    let mut out = vec![MaybeUninit::<f32>::uninit(); window.max_len()];
    let frame = |k: u64, window: &mut KeyframeWindow, out: &mut [MaybeUninit<f32>]| {
        let stamp =
            FrameStamp { sequence: k, hw_timestamp_ns: k * 100 * MS, flags: FLAG_POSE_VALID, ..Default::default() };
        let header = RadioFrameHeader { stamp, ..Default::default() };
        if window.is_keyframe(header.stamp.hw_timestamp_ns) {
            window.store(&header, |slot| slot.copy_from_slice(&frame_values));
            let h = window.header();
            window.write_payload(&mut out[..h.number_of_elements as usize]);
        }
    };
    for k in 0..30 {
        frame(k, &mut window, &mut out);
    }
    let windows = allocations_in(|| {
        for k in 30..130 {
            frame(k, &mut window, &mut out);
        }
    });
    assert_eq!(windows, 0, "allocations in 100 frames of keyframe selection, 20 keyframes and their windows");
}

#[test]
fn counting_a_published_frame_allocates_nothing() {
    // Per frame the processing thread counts the frame: its mark, the recent window and the
    // run's latency histograms.
    let stats = rascened::stats::Stats::default();
    stats.record_frame(1_000_000, 20_000, 5_000);
    let allocations = allocations_in(|| {
        for i in 2..=2_000u64 {
            // Latencies across the histograms' whole range and beyond it.
            let latency_us = (i * 37_919 % 90_000_000) as u32;
            stats.record_frame(i * 100_000_000, latency_us, latency_us / 7);
        }
    });
    assert_eq!(allocations, 0, "allocations while counting 1999 frames");
    assert_eq!(stats.snapshot().frames_published, 2_000);
}
