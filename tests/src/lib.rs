//! Shared pieces of the end-to-end tests: run the daemon on the simulated board, subscribe to
//! its radio frames like any other process would, and find targets in them.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use rascene_hwsim::{PointTarget, Scene, SimBoard};
use rascene_proto::geometry::direction;
use rascene_proto::ipc::{consumer_node, subscribe, subscribe_when_created, SampleSubscriber};
use rascene_proto::radio_frame::{RadioFrameHeader, RADIO_FRAME_SERVICE};
use rascened::board::sim::open_sim_board;
use rascened::board::sim::SimPacing;
use rascened::config::DaemonConfig;
use rascened::daemon::{Daemon, RunLimits};

pub mod processes;

/// A service prefix no other test (or process) uses.
/// The simulated radio `rf` toward a target `off_boresight_deg` off the array normal (in the
/// azimuth plane), as the link budget takes it.
pub fn radio_link(rf: &rascene_hwsim::RfParams, off_boresight_deg: f64) -> rascene_dsp::link_budget::RadioLink {
    rascene_dsp::link_budget::RadioLink {
        element_tx_power_w: rf.element_tx_power_w(),
        element_gain: rf.element_gain_toward(rascene_proto::geometry::direction(off_boresight_deg.to_radians(), 0.0)),
        noise_temperature_k: rf.noise_temperature_k,
        noise_figure_db: rf.noise_figure_db,
    }
}

pub fn unique_prefix(test: &str) -> String {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    format!("rascene-test-{}-{test}-{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed))
}

/// A sensor-frame position at `range_m`, azimuth and elevation in degrees.
pub fn at(range_m: f64, azimuth_deg: f64, elevation_deg: f64) -> [f64; 3] {
    let u = direction(azimuth_deg.to_radians(), elevation_deg.to_radians());
    [range_m * u[0], range_m * u[1], range_m * u[2]]
}

pub fn point_scene(points: &[([f64; 3], f64)]) -> Scene {
    let mut scene = Scene::empty();
    scene.points = points.iter().map(|&(position_m, rcs_dbsm)| PointTarget { position_m, rcs_dbsm }).collect();
    scene
}

/// The default configuration with fast simulated pacing and a unique prefix.
pub fn test_config(test: &str) -> DaemonConfig {
    let mut config = DaemonConfig::default();
    config.sim.pacing = SimPacing::Fast;
    config.publish.service_prefix = unique_prefix(test);
    config
}

/// A running daemon on a simulated board, and the board's handle for observing it.
pub struct SimDaemon {
    pub daemon: Daemon,
    pub board: SimBoard,
    pub config: DaemonConfig,
}

pub fn start_sim_daemon(config: DaemonConfig, scene: Scene, limits: RunLimits) -> SimDaemon {
    let (setup, board) = open_sim_board(&config, scene).expect("simulated board opens");
    let daemon = Daemon::start(&config, setup, limits).expect("daemon starts");
    SimDaemon { daemon, board, config }
}

/// One received radio frame, copied out of shared memory.
pub struct ReceivedFrame {
    pub header: RadioFrameHeader,
    pub cells: Vec<f32>,
}

/// A subscriber of `<prefix>/radio_frame`, opened as an external process would.
pub struct FrameSubscriber {
    subscriber: SampleSubscriber<f32, RadioFrameHeader>,
    _node: Node<ipc::Service>,
}

impl FrameSubscriber {
    /// Subscribes `<prefix>/radio_frame`, which the daemon has created.
    pub fn open(prefix: &str) -> Self {
        let node = consumer_node(SignalHandlingMode::Disabled).expect("node");
        let subscriber =
            subscribe(&node, prefix, RADIO_FRAME_SERVICE).expect("subscribe").expect("the daemon created the service");
        FrameSubscriber { subscriber, _node: node }
    }

    /// Every frame waiting now, without waiting for more.
    pub fn receive_available(&self) -> Vec<ReceivedFrame> {
        let mut frames = Vec::new();
        while let Some(sample) = self.subscriber.receive().expect("receive") {
            frames.push(ReceivedFrame { header: *sample.user_header(), cells: sample.payload().to_vec() });
        }
        frames
    }

    /// Receives `count` frames, polling up to `timeout` in all.
    pub fn receive(&self, count: usize, timeout: Duration) -> Vec<ReceivedFrame> {
        let deadline = Instant::now() + timeout;
        let mut frames = Vec::new();
        while frames.len() < count && Instant::now() < deadline {
            match self.subscriber.receive().expect("receive") {
                Some(sample) => {
                    frames.push(ReceivedFrame { header: *sample.user_header(), cells: sample.payload().to_vec() })
                }
                None => std::thread::sleep(Duration::from_millis(2)),
            }
        }
        assert_eq!(frames.len(), count, "frames received within {timeout:?}");
        frames
    }
}

/// The newest `<prefix>/status` message (history 1: the latest at once), within `timeout`.
pub fn receive_status(prefix: &str, timeout: Duration) -> rascene_proto::status::DaemonStatus {
    let node = consumer_node(SignalHandlingMode::Disabled).unwrap();
    let deadline = Instant::now() + timeout;
    let subscriber: SampleSubscriber<u8, rascene_proto::status::DaemonStatus> =
        subscribe_when_created(&node, prefix, rascene_proto::status::STATUS_SERVICE, timeout).unwrap();
    loop {
        if let Some(sample) = subscriber.receive().unwrap() {
            return *sample.user_header();
        }
        assert!(Instant::now() < deadline, "no status message within {timeout:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A cell of a frame with its coordinates.
#[derive(Debug, Clone, Copy)]
pub struct Cell {
    pub r: usize,
    pub e: usize,
    pub a: usize,
    pub range_m: f64,
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    pub value: f32,
}

impl ReceivedFrame {
    pub fn cell(&self, r: usize, e: usize, a: usize) -> Cell {
        let h = &self.header;
        Cell {
            r,
            e,
            a,
            range_m: h.range_m(r) as f64,
            azimuth_deg: h.azimuth_deg(a) as f64,
            elevation_deg: h.elevation_deg(e) as f64,
            value: self.cells[h.index(r, e, a)],
        }
    }

    fn dims(&self) -> (usize, usize, usize) {
        let d = self.header.dims;
        (d[0] as usize, d[1] as usize, d[2] as usize)
    }

    /// The strongest cell whose range is at least `min_range_m`.
    pub fn strongest_beyond(&self, min_range_m: f64) -> Cell {
        let (_, n_el, n_az) = self.dims();
        let first = (0..).find(|&r| self.header.range_m(r) as f64 >= min_range_m).unwrap();
        let start = self.header.index(first, 0, 0);
        let (offset, _) = self.cells[start..].iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap();
        let i = start + offset;
        self.cell(i / (n_el * n_az), (i / n_az) % n_el, i % n_az)
    }

    /// The strongest cell within the given half-widths of (range, azimuth, elevation).
    pub fn strongest_near(&self, range_m: f64, azimuth_deg: f64, elevation_deg: f64, half: (f64, f64, f64)) -> Cell {
        let (n_r, n_el, n_az) = self.dims();
        let mut best: Option<Cell> = None;
        for r in 0..n_r {
            for e in 0..n_el {
                for a in 0..n_az {
                    let c = self.cell(r, e, a);
                    let inside = (c.range_m - range_m).abs() <= half.0
                        && (c.azimuth_deg - azimuth_deg).abs() <= half.1
                        && (c.elevation_deg - elevation_deg).abs() <= half.2;
                    if inside && best.is_none_or(|b| c.value > b.value) {
                        best = Some(c);
                    }
                }
            }
        }
        best.expect("the window holds cells")
    }

    /// Mean cell power beyond `min_range_m`, leaving out the cells within `exclude` (range m,
    /// azimuth deg, elevation deg) of `around`: the noise power of a frame, free of the
    /// leakage's near-range sidelobes and of the target's own response.
    pub fn noise_power(&self, min_range_m: f64, around: &Cell, exclude: (f64, f64, f64)) -> f64 {
        let (n_r, n_el, n_az) = self.dims();
        let (mut sum, mut count) = (0.0f64, 0usize);
        for r in 0..n_r {
            for e in 0..n_el {
                for a in 0..n_az {
                    let c = self.cell(r, e, a);
                    let near_target = (c.range_m - around.range_m).abs() <= exclude.0
                        && (c.azimuth_deg - around.azimuth_deg).abs() <= exclude.1
                        && (c.elevation_deg - around.elevation_deg).abs() <= exclude.2;
                    if c.range_m >= min_range_m && !near_target {
                        sum += (c.value as f64).powi(2);
                        count += 1;
                    }
                }
            }
        }
        sum / count as f64
    }

    /// True when no neighbouring cell (26-neighbourhood) is larger.
    pub fn is_local_maximum(&self, c: &Cell) -> bool {
        let (n_r, n_el, n_az) = self.dims();
        let around = |i: usize, n: usize| i.saturating_sub(1)..=(i + 1).min(n - 1);
        around(c.r, n_r).all(|r| {
            around(c.e, n_el).all(|e| around(c.a, n_az).all(|a| self.cells[self.header.index(r, e, a)] <= c.value))
        })
    }
}

/// A tokio runtime driven by a thread of its own, for the daemon's I/O (the payload ingest)
/// while the test thread does other things. Stops on drop.
pub struct IoRuntime {
    handle: tokio::runtime::Handle,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl IoRuntime {
    pub fn start() -> IoRuntime {
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("tokio runtime");
        let handle = runtime.handle().clone();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("test-io".into())
            .spawn(move || {
                let _ = runtime.block_on(stopped);
            })
            .expect("io thread");
        IoRuntime { handle, stop: Some(stop), thread: Some(thread) }
    }

    pub fn handle(&self) -> &tokio::runtime::Handle {
        &self.handle
    }
}

impl Drop for IoRuntime {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}
