//! The board's own threads: the frame trigger and synthesis (`run_board`) and the communication stream (`run_comm`).

use super::*;

/// One communication symbol to air, captured under the board lock.
pub(super) struct CommJob {
    /// The comm channel's transfer generation: the symbol counts only for the same transfer.
    pub(super) generation: u64,
    /// Byte offset of the symbol in the transfer.
    pub(super) at: usize,
    pub(super) symbol_bytes: usize,
    pub(super) fft_size: usize,
    pub(super) cp_len: usize,
    /// The last symbol the transfer airs (the peer flushes its output before the completion).
    pub(super) last: bool,
    pub(super) memory: Arc<DmaMemory>,
    /// Offset of the transfer in `memory`.
    pub(super) memory_offset: usize,
    /// Whole symbols from `at` the DMA may read ahead (at most [`COMM_CHUNK_SYMBOLS`]).
    pub(super) ahead: usize,
    pub(super) link_key: LinkKey,
    /// COMM_BEAM's Tx weights as the chip holds them, zero on disabled elements.
    pub(super) weights: rascene_proto::schedule::BeamWeights,
}

/// Symbols the comm DMA has read out of the transfer's memory ahead of airing them.
#[derive(Default)]
pub(super) struct CommChunk {
    pub(super) generation: u64,
    /// Transfer byte offset of `bytes[0]`.
    pub(super) start: usize,
    pub(super) symbol_bytes: usize,
    pub(super) bytes: Vec<u8>,
}

impl CommChunk {
    /// The bytes of `job`'s symbol, reading the next chunk from memory when they are not held.
    pub(super) fn symbol(&mut self, job: &CommJob) -> &[u8] {
        let held = self.generation == job.generation
            && self.symbol_bytes == job.symbol_bytes
            && job.at >= self.start
            && job.at + job.symbol_bytes <= self.start + self.bytes.len();
        if !held {
            self.generation = job.generation;
            self.start = job.at;
            self.symbol_bytes = job.symbol_bytes;
            self.bytes.resize(job.ahead * job.symbol_bytes, 0);
            // The DMA ownership protocol gives the transfer's bytes to the engine until it ends;
            // a transfer replaced meanwhile changes the generation and its symbol is not counted.
            job.memory.read_into(job.memory_offset + job.at, &mut self.bytes);
        }
        let from = job.at - self.start;
        &self.bytes[from..from + job.symbol_bytes]
    }
}

/// A started frame: its synthesis job and what completes when it is done.
pub(super) struct FrameStart {
    pub(super) job: FrameJob,
    /// The radiated burst for the peer (its bytes still to be read), when a peer listens.
    pub(super) peer_burst: Option<SensingBurst>,
    /// The frame counter and FRAME_TIMESTAMP of this frame start, latched into DONE_* when it
    /// completes (later frame starts move FRAME_COUNT on meanwhile).
    pub(super) frame_count: u64,
    pub(super) timestamp_ns: u64,
    /// Symbols of the burst aired with RF on: the simulated RF state is taken at the frame start
    /// and holds for the burst, so all of them or none.
    pub(super) rf_symbols: u32,
    /// Both channels held a complete frame: FRAME_DONE at the end.
    pub(super) complete: bool,
    pub(super) mm2s_generation: Option<u64>,
    pub(super) s2mm_generation: Option<u64>,
}

/// Values fixed for the board's lifetime.
pub(super) struct BoardConstants {
    pub(super) core_id: u32,
    pub(super) core_version: u32,
    pub(super) pacing: Pacing,
    /// A peer listens: radiated sensing bursts are queued for it.
    pub(super) peer_listens: bool,
}

pub(super) struct Shared {
    pub(super) state: Mutex<BoardState>,
    /// Wakes the board thread (trigger or deadline change, the stream yielded, shutdown).
    pub(super) trigger: Condvar,
    /// Wakes the communication thread (a change that may let the stream air, shutdown).
    pub(super) comm: Condvar,
    /// Wakes `irq_wait` callers.
    pub(super) interrupt: Condvar,
    /// Wakes `peer_sync` callers (the peer received a sensing burst).
    pub(super) peer: Condvar,
    pub(super) constants: BoardConstants,
}

impl Shared {
    pub(super) fn lock(&self) -> MutexGuard<'_, BoardState> {
        // A panic in another thread holding the lock leaves register state that is still
        // consistent field by field; keep serving it rather than cascading the panic.
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Runs `f` on the state after servicing the watchdog, then delivers the notifications the
    /// change calls for.
    pub(super) fn with_state<R>(&self, f: impl FnOnce(&mut BoardState, Instant) -> R) -> R {
        let mut state = self.lock();
        let now = Instant::now();
        state.service_watchdog(now);
        let result = f(&mut state, now);
        self.notify(&mut state);
        result
    }

    pub(super) fn notify(&self, state: &mut BoardState) {
        if std::mem::take(&mut state.irq_changed) {
            self.interrupt.notify_all();
        }
        if std::mem::take(&mut state.trigger_changed) {
            self.trigger.notify_all();
        }
        if std::mem::take(&mut state.comm_changed) {
            self.comm.notify_all();
        }
    }
}

/// The board thread: frame trigger, watchdog, synthesis.
pub(super) fn run_board(shared: Arc<Shared>, mut synthesizer: FrameSynthesizer) {
    let pacing = shared.constants.pacing;
    let mut state = shared.lock();
    while !state.shutdown {
        let now = Instant::now();
        state.service_watchdog(now);
        if state.frame_due(now, pacing) {
            if state.core.comm_active {
                // Sensing has priority: the stream yields after the symbol on air.
                state.frame_request = true;
                shared.notify(&mut state);
                state = shared.trigger.wait_timeout(state, IDLE_POLL).unwrap_or_else(|p| p.into_inner()).0;
                continue;
            }
            state.frame_request = false;
            let start = state.begin_frame(now, pacing, shared.constants.peer_listens);
            // Without a burst the stream resumes at once; with one it waits for finish_frame.
            state.comm_changed = true;
            shared.notify(&mut state);
            if let Some(mut start) = start {
                drop(state);
                if let Some(burst) = start.peer_burst.take() {
                    queue_for_peer(&shared, &start.job, burst);
                }
                let clipped = synthesizer.run(&start.job);
                state = shared.lock();
                state.finish_frame(&start, clipped);
                if pacing == Pacing::Fast {
                    state.burst_completed(Instant::now());
                }
                shared.notify(&mut state);
            }
            continue;
        }
        if std::mem::take(&mut state.frame_request) {
            // The frame start that asked for the stream to yield is no longer due (ENABLE cleared).
            state.comm_changed = true;
            shared.notify(&mut state);
        }
        let wake = state.next_wakeup(now, pacing);
        state.trigger_changed = false;
        let timeout = wake.saturating_duration_since(now);
        state = shared.trigger.wait_timeout(state, timeout).unwrap_or_else(|p| p.into_inner()).0;
    }
}

/// The board thread, at a frame that radiates while a peer listens: copies the Tx burst out of
/// the MM2S buffer (which the frame owns until it completes) into `burst` and queues it for the
/// peer, waiting for room if the queue is full (a simulator never drops the radio's output).
pub(super) fn queue_for_peer(shared: &Shared, job: &FrameJob, mut burst: SensingBurst) {
    let Some((memory, offset)) = &job.radiating_from else { return };
    burst.bytes.resize(job.shape.burst_bytes(), 0);
    memory.read_into(*offset, &mut burst.bytes);
    let mut state = shared.lock();
    while state.sensing_queue.len() >= SENSING_QUEUE_BURSTS && !state.shutdown {
        state = shared.trigger.wait_timeout(state, IDLE_POLL).unwrap_or_else(|p| p.into_inner()).0;
    }
    state.sensing_queue.push_back(burst);
    state.sensing_bursts_queued += 1;
    state.comm_changed = true;
    shared.notify(&mut state);
}

/// The communication thread: owns the peer; airs the communication stream symbol by symbol into
/// it, hands it the radiated sensing bursts the board thread queues (before the stream's next
/// symbol: they were aired first), and wakes for the peer's reorder deadline.
pub(super) fn run_comm(shared: Arc<Shared>, mut peer: Option<Peer>) {
    let mut chunk = CommChunk::default();
    // Symbols received since the peer's output was last flushed.
    let mut unflushed = false;
    let mut state = shared.lock();
    while !state.shutdown {
        let now = Instant::now();
        state.service_watchdog(now);
        if let Some(peer) = peer.as_mut() {
            if let Some(burst) = state.sensing_queue.pop_front() {
                // The stream does not air while the peer takes the burst.
                if std::mem::take(&mut state.core.comm_active) {
                    // A frame start may be waiting for the stream to yield.
                    state.trigger_changed = true;
                }
                // Room in the queue for a frame that waits.
                state.trigger_changed = true;
                shared.notify(&mut state);
                drop(state);
                peer.receive_sensing_burst(&burst);
                let stats = peer.stats();
                state = shared.lock();
                state.sensing_pool.push(burst);
                state.sensing_bursts_received += 1;
                state.peer_stats = Some(stats);
                shared.peer.notify_all();
                continue;
            }
            if peer.reorder_deadline().is_some_and(|deadline| deadline <= now) {
                drop(state);
                peer.expire(now);
                let stats = peer.stats();
                state = shared.lock();
                state.peer_stats = Some(stats);
                continue;
            }
        }
        let job = state.comm_plan();
        shared.notify(&mut state);
        let Some(job) = job else {
            if std::mem::take(&mut unflushed) {
                drop(state);
                if let Some(peer) = peer.as_mut() {
                    peer.flush();
                }
                state = shared.lock();
                continue;
            }
            let timeout = peer
                .as_ref()
                .and_then(Peer::reorder_deadline)
                .map_or(IDLE_POLL, |deadline| deadline.saturating_duration_since(now).min(IDLE_POLL));
            state = shared.comm.wait_timeout(state, timeout).unwrap_or_else(|p| p.into_inner()).0;
            continue;
        };
        drop(state);
        if let Some(peer) = peer.as_mut() {
            peer.receive_comm_symbol(job.link_key, &job.weights, chunk.symbol(&job), job.fft_size, job.cp_len);
            unflushed = true;
            if job.last {
                // Before the completion shows: whoever sees it may read the file at once.
                peer.flush();
                unflushed = false;
            }
        }
        state = shared.lock();
        state.comm_aired(&job, peer.as_ref().map(Peer::stats));
        shared.notify(&mut state);
    }
    state.core.comm_active = false;
    state.trigger_changed = true;
    shared.notify(&mut state);
    // The bursts already radiated still reach the peer.
    let remaining: Vec<SensingBurst> = state.sensing_queue.drain(..).collect();
    drop(state);
    if let Some(peer) = peer.as_mut() {
        for burst in &remaining {
            peer.receive_sensing_burst(burst);
        }
        peer.flush();
    }
}
