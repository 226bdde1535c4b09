//! [`SimBoard`]: the handle every back-end adapter and test holds.

use super::*;

/// Owns the board's threads; dropping the last [`SimBoard`] drops this and stops them.
pub(super) struct BoardHandle {
    pub(super) shared: Arc<Shared>,
    pub(super) threads: Vec<(&'static str, JoinHandle<()>)>,
}

impl Drop for BoardHandle {
    fn drop(&mut self) {
        self.shared.lock().shutdown = true;
        self.shared.trigger.notify_all();
        self.shared.comm.notify_all();
        for (name, thread) in self.threads.drain(..) {
            if thread.join().is_err() {
                tracing::error!("the simulated {name} thread panicked");
            }
        }
    }
}

/// The simulated RFSoC board with its Sivers transceiver. Clones share the board.
#[derive(Clone)]
pub struct SimBoard {
    pub(super) handle: Arc<BoardHandle>,
}

impl SimBoard {
    pub fn new(config: SimConfig) -> Result<SimBoard, SimError> {
        config.rf.validate()?;
        config.geometry.validate()?;
        config.numerology.validate()?;
        config.scene.validate()?;
        let sample_rate = config.numerology.sample_rate_hz;
        if sample_rate.fract() != 0.0 {
            return Err(ConfigError::invalid(
                "numerology.sample_rate_hz",
                "the board clock counts sample clocks: the sample rate must be a whole number of Hz",
            )
            .into());
        }
        let peer = match &config.peer {
            Some(peer) => Some(Peer::new(peer.clone(), &config.numerology, &config.rf, &config.geometry)?),
            None => None,
        };
        let now = Instant::now();
        let state = BoardState {
            core: CoreRegisters::new(&config.numerology),
            mm2s: DmaChannel::new(),
            s2mm: DmaChannel::new(),
            comm_dma: DmaChannel::new(),
            regions: DmaAddressSpace::new(),
            chip: SiversChip::new(
                config.chip_id,
                config.rf.impairments.thermal_drift(config.temperature_c),
                if config.rf.impairments.awv_quantisation {
                    WeightDecoding::Quantised
                } else {
                    WeightDecoding::ExactUnitLevels
                },
            ),
            clock: BoardClock { ticks_per_s: sample_rate as u64, anchor_ticks: 0, anchor_wall: now, cap_ticks: None },
            uio: UioInterrupt { enabled: true, count: 0, seen: 0 },
            scene: Arc::new(config.scene),
            scene_generation: 0,
            frames_started: 0,
            recent_frames: std::collections::VecDeque::with_capacity(GROUND_TRUTH_FRAMES),
            generations_at_last_start: (0, 0),
            software_deadline: None,
            pending_faults: std::collections::VecDeque::new(),
            pending_comm_faults: std::collections::VecDeque::new(),
            frame_request: false,
            comm_beam_error_for: None,
            comm_symbols_total: 0,
            peer_stats: peer.as_ref().map(Peer::stats),
            sensing_queue: std::collections::VecDeque::with_capacity(SENSING_QUEUE_BURSTS),
            sensing_pool: Vec::new(),
            sensing_bursts_queued: 0,
            sensing_bursts_received: 0,
            shutdown: false,
            irq_changed: false,
            trigger_changed: false,
            comm_changed: false,
        };
        let shared = Arc::new(Shared {
            state: Mutex::new(state),
            trigger: Condvar::new(),
            comm: Condvar::new(),
            interrupt: Condvar::new(),
            peer: Condvar::new(),
            constants: BoardConstants {
                core_id: config.core_id,
                core_version: config.core_version,
                pacing: config.pacing,
                peer_listens: peer.is_some(),
            },
        });
        let mut synthesizer = FrameSynthesizer::new(
            config.rf,
            config.geometry,
            config.numerology.carrier_hz,
            config.numerology.sample_rate_hz,
        );
        synthesizer.precompute_phase_noise(config.numerology.frame_samples());
        let mut handle = BoardHandle { shared: Arc::clone(&shared), threads: Vec::new() };
        let thread_shared = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("hwsim-board".into())
            .spawn(move || run_board(thread_shared, synthesizer))?;
        handle.threads.push(("board", thread));
        // On an error here, dropping `handle` stops the board thread.
        let thread = std::thread::Builder::new().name("hwsim-comm".into()).spawn(move || run_comm(shared, peer))?;
        handle.threads.push(("communication", thread));
        Ok(SimBoard { handle: Arc::new(handle) })
    }

    pub(super) fn shared(&self) -> &Shared {
        &self.handle.shared
    }

    /// A 32-bit register read. Panics on an unaligned offset or one outside the map, the
    /// simulator's bus error.
    pub fn read32(&self, device: Device, offset: usize) -> u32 {
        check_offset(device, offset);
        let constants = &self.shared().constants;
        self.shared().with_state(|state, now| match device {
            Device::Core => state.read_core(offset, now, constants),
            Device::Dma => state.read_dma(offset),
            Device::CommDma => state.read_comm_dma(offset),
        })
    }

    /// A 32-bit register write. Panics on an unaligned offset or one outside the map.
    pub fn write32(&self, device: Device, offset: usize, value: u32) {
        check_offset(device, offset);
        self.shared().with_state(|state, now| match device {
            Device::Core => state.write_core(offset, value, now),
            Device::Dma => state.write_dma(offset, value),
            Device::CommDma => state.write_comm_dma(offset, value),
        })
    }

    /// The UIO write of 1 (`true`) or 0 (`false`): unmask or mask the core's interrupt line. An
    /// unmasked line that is still asserted fires at once (it is a level interrupt).
    pub fn irq_enable(&self, enabled: bool) {
        self.shared().with_state(|state, _| {
            state.uio.enabled = enabled;
            state.update_interrupt();
        })
    }

    /// The UIO 4-byte read: waits until an interrupt fired since the last call returned and gives
    /// the running interrupt count, or None on timeout.
    pub fn irq_wait(&self, timeout: Duration) -> Option<u32> {
        let shared = self.shared();
        let deadline = Instant::now() + timeout;
        let mut state = shared.lock();
        loop {
            if state.uio.count != state.uio.seen {
                state.uio.seen = state.uio.count;
                return Some(state.uio.count);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            state = shared.interrupt.wait_timeout(state, deadline - now).unwrap_or_else(|p| p.into_inner()).0;
        }
    }

    /// Physically contiguous DMA memory of `len` bytes (a u-dma-buf), zero-initialised.
    pub fn alloc_dma(&self, len: usize) -> DmaRegion {
        self.shared().lock().regions.alloc(len)
    }

    /// [`SimBoard::alloc_dma`] in a new file at `path`, mapped shared, so that another process
    /// mapping the file (the driver of `hwsim serve`'s emulated u-dma-buf) shares the memory.
    pub fn alloc_dma_file(&self, path: &std::path::Path, len: usize) -> std::io::Result<DmaRegion> {
        self.shared().lock().regions.alloc_file(path, len)
    }

    /// One full-duplex SPI transfer to the Sivers chip; `rx.len()` must equal `tx.len()`.
    pub fn spi_transfer(&self, tx: &[u8], rx: &mut [u8]) {
        let mut state = self.shared().lock();
        let board_time_s = state.clock.ns(state.clock.ticks(Instant::now())) as f64 * 1e-9;
        state.chip.transfer(board_time_s, tx, rx);
        // A vector the stream waits for may have been programmed.
        state.comm_changed = true;
        self.shared().notify(&mut state);
    }

    /// Injects `fault`: a frame fault hits the next frame that completes, a communication fault
    /// the next communication transfer started, a chip fault lasts.
    pub fn inject(&self, fault: Fault) {
        self.shared().with_state(|state, _| {
            if fault.is_frame_fault() {
                state.pending_faults.push_back(fault);
            } else if fault.is_comm_fault() {
                state.pending_comm_faults.push_back(fault);
            } else {
                state.chip.corrupt_awv_readback = true;
            }
        });
    }

    /// Communication symbols aired since the board was created (COMM_SYMBOLS, but not cleared
    /// by SOFT_RESET).
    pub fn comm_symbols_aired(&self) -> u64 {
        self.shared().lock().comm_symbols_total
    }

    /// What the remote peer received so far, if one listens ([`SimConfig::peer`]); up to date
    /// with every aired communication symbol (so with every transfer completion) and every
    /// sensing burst the peer has received (it receives them asynchronously: see
    /// [`SimBoard::peer_sync`]).
    pub fn peer_stats(&self) -> Option<PeerStats> {
        self.shared().lock().peer_stats
    }

    /// Waits until the peer has received every sensing burst radiated so far (FRAME_DONE does
    /// not wait for it), its statistics and output file up to date with them; false if that
    /// takes longer than `timeout`. True at once when no peer listens.
    pub fn peer_sync(&self, timeout: Duration) -> bool {
        let shared = self.shared();
        let deadline = Instant::now() + timeout;
        let mut state = shared.lock();
        let target = state.sensing_bursts_queued;
        while state.sensing_bursts_received < target {
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            state = shared.peer.wait_timeout(state, deadline - now).unwrap_or_else(|p| p.into_inner()).0;
        }
        true
    }

    /// STATUS.RF_ON.
    pub fn rf_on(&self) -> bool {
        self.shared().with_state(|state, _| state.core.rf_on())
    }

    /// Frame starts since the board was created (including faulted ones; not cleared by reset).
    pub fn frames_started(&self) -> u64 {
        self.shared().lock().frames_started
    }

    /// Replaces the scene; its channels are recomputed for the next frame start. A scene that
    /// fails [`Scene::validate`] is refused (logged) and the old one stays.
    pub fn set_scene(&self, scene: Scene) {
        if let Err(e) = scene.validate() {
            tracing::error!("simulated board: scene refused: {e}");
            return;
        }
        let mut state = self.shared().lock();
        state.scene = Arc::new(scene);
        state.scene_generation += 1;
    }

    /// The ground truth (sensor pose, depth map over the default field of view) of frame
    /// `frame_counter` (the FRAME_COUNT it latched), while it is among the last
    /// [`GROUND_TRUTH_FRAMES`] frame starts.
    /// The true sensor pose (world frame) at the start of frame `frame_counter`, while the board
    /// remembers the frame; cheaper than [`SimBoard::ground_truth`] (no depth map).
    pub fn true_pose(&self, frame_counter: u64) -> Option<crate::motion::Pose> {
        let state = self.shared().lock();
        let frame = state.recent_frames.iter().find(|f| f.frame_counter == frame_counter)?;
        Some(frame.scene.sensor_pose_at(frame.hw_timestamp_ns as f64 * 1e-9))
    }

    pub fn ground_truth(&self, frame_counter: u64) -> Option<GroundTruth> {
        self.ground_truth_with(frame_counter, &FieldOfView::default())
    }

    /// [`SimBoard::ground_truth`] over `fov`.
    pub fn ground_truth_with(&self, frame_counter: u64, fov: &FieldOfView) -> Option<GroundTruth> {
        let frame = self.shared().lock().recent_frames.iter().find(|f| f.frame_counter == frame_counter).cloned()?;
        Some(ground_truth::ground_truth(&frame.scene, frame.frame_counter, frame.hw_timestamp_ns, fov))
    }
}
