//! The simulated board: the sensing core's registers, the AXI DMA, the Sivers SPI, the UIO
//! interrupt and the frame trigger, behaving as `proto/REGISTER_MAP.md` documents.
//!
//! Threads: register accesses run in the caller's thread under one lock; the board's own thread
//! runs the frame trigger and the watchdog, and synthesises each frame outside the lock (so
//! register reads never wait for a frame's DSP); the communication thread (`hwsim-comm`) airs
//! the communication stream symbol by symbol, each symbol's DSP (the remote peer's receiver,
//! [`crate::peer`]) outside the lock too. Both stop when the last [`SimBoard`] handle drops.
//!
//! The peer also receives every radiated sensing burst (its sensing lane): at the frame start
//! the board thread copies the Tx burst out of the MM2S buffer into a bounded queue (waiting for
//! room rather than dropping a burst), which the communication thread, the peer's owner, drains
//! before airing its next symbol, outside the lock, while the board thread synthesises the
//! frame. The stream does not air while the peer takes a burst.
//!
//! Sensing has priority over the stream: a symbol is aired only while no burst is active and no
//! frame start is waiting (STATUS.COMM_ACTIVE is set while the stream is airing). A frame start
//! that finds the stream airing asks it to yield and waits for the symbol in progress; FRAME_ACTIVE
//! is set only once COMM_ACTIVE is clear, and no symbol starts while FRAME_ACTIVE is set. The
//! stream is not paced: it airs as fast as the peer processes (far slower than real time), so
//! "a symbol starts only if it ends before the next frame start" holds in this sense only.
//!
//! Time: the board clock counts sample clocks and is reported in ns. It follows the wall clock,
//! but while the trigger runs it never passes the next frame start before that frame has
//! started, and in [`Pacing::Fast`] it jumps to the next frame start when the frame starts
//! early. Frame starts are aligned to multiples of FRAME_PERIOD on the board clock, so frame
//! timestamps are exact multiples of the period in both modes. The watchdog measures wall-clock
//! time (it guards the liveness of the software, which lives in wall-clock time).
//!
//! Choices where REGISTER_MAP.md leaves room (all documented in `hwsim/README.md`):
//! - The first frame starts at the first multiple of FRAME_PERIOD after ENABLE is set.
//! - SYMBOLS_PER_FRAME, FFT_SIZE, CP_LEN and FRAME_PERIOD are checked when ENABLE is set and at
//!   every frame start; a bad value at a frame start sets ERROR.CONFIG and stops the trigger.
//! - A SEQUENCER error is an entry (among the first SYMBOLS_PER_FRAME) whose Tx (Rx) mask is
//!   non-zero and whose Tx (Rx) beam index names a vector never written since power-up.
//! - With TX_UNDERRUN but S2MM armed, the receiver still digitises the (RF-muted) burst and S2MM
//!   completes; FRAME_DONE is not set.
//! - An MM2S transfer longer than a burst completes at the frame (the core drains the rest).
//! - A channel's DMADecErr is raised when LENGTH is written if `[address, address + LENGTH)` is
//!   not inside one DMA region.
//! - Communication stream: the symbol shape is read from FFT_SIZE and CP_LEN before every symbol
//!   (the stream pauses while they are out of range). A transfer ends as soon as no whole symbol
//!   is left to air, whether or not the stream could air: with no remainder IOC_Irq, with a
//!   remainder DMAIntErr. ERROR.COMM_BEAM (no IRQ_STATUS.ERROR) is raised once per transfer and
//!   COMM_BEAM word, when a transfer is armed with COMM_ENABLE set and the Tx vector unprogrammed.
//!   A symbol cut short by a channel reset or a stop (RS cleared) is not counted.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rascene_proto::geometry::{ArrayGeometry, ELEMENTS_PER_ARRAY};
use rascene_proto::numerology::{OfdmNumerology, MAX_SYMBOLS_PER_FRAME};
use rascene_proto::regmap::core::{self as regs, SequencerEntry};
use rascene_proto::regmap::{dma, sivers};
use rascene_proto::ConfigError;
use thiserror::Error;

use crate::dma_memory::{DmaAddressSpace, DmaMemory, DmaRegion};
use crate::faults::Fault;
use crate::ground_truth::{self, FieldOfView, GroundTruth};
use crate::peer::{LinkKey, Peer, PeerConfig, PeerStats, SensingBurst};
use crate::rf::RfParams;
use crate::scene::Scene;
use crate::sivers::{AwvTable, SiversChip, WeightDecoding};
use crate::synth::{FrameJob, FrameShape, FrameSynthesizer, SymbolBeams};

/// The register maps of the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Device {
    /// The sensing core, `rascene-core` ([`regs::MAP_SIZE`] bytes).
    Core,
    /// The AXI DMA, `rascene-dma` ([`dma::MAP_SIZE`] bytes).
    Dma,
    /// The communication stream's AXI DMA, `rascene-comm-dma` ([`dma::MAP_SIZE`] bytes): MM2S
    /// only, at the MM2S offsets; the S2MM offsets read 0 and ignore writes (register map 1.1).
    CommDma,
}

/// When frames start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// A frame starts every FRAME_PERIOD of wall-clock time, like the hardware.
    RealTime,
    /// A frame starts as soon as MM2S and S2MM are both armed, or after a real FRAME_PERIOD
    /// when they are not (so underrun and overflow faults stay observable). The board clock
    /// still advances by exactly FRAME_PERIOD per frame.
    Fast,
}

#[derive(Debug, Clone)]
pub struct SimConfig {
    pub scene: Scene,
    pub rf: RfParams,
    pub geometry: ArrayGeometry,
    /// The board's fixed carrier and sample clock come from here; its symbols per frame, FFT
    /// size, cyclic prefix and frame rate are the reset values of the corresponding registers.
    pub numerology: OfdmNumerology,
    pub pacing: Pacing,
    pub chip_id: u32,
    pub core_id: u32,
    pub core_version: u32,
    /// Die temperature of the Sivers chip at power-up, degrees Celsius; it then warms as
    /// `rf.impairments` describes (the temperature register follows).
    pub temperature_c: f64,
    /// The remote receiver of the payload (the communication stream and the radiated sensing
    /// bursts); None: both are aired, nobody listens.
    pub peer: Option<PeerConfig>,
}

impl SimConfig {
    /// The default board (proto's numerology and geometry, default radio) looking at `scene`,
    /// paced in real time.
    pub fn new(scene: Scene) -> SimConfig {
        let numerology = OfdmNumerology::default();
        SimConfig {
            scene,
            rf: RfParams::default(),
            geometry: ArrayGeometry::default_for_wavelength(numerology.wavelength_m()),
            numerology,
            pacing: Pacing::RealTime,
            chip_id: sivers::CHIP_ID_EDER_B,
            core_id: regs::ID_VALUE,
            core_version: regs::VERSION_VALUE,
            temperature_c: 45.0,
            peer: None,
        }
    }
}

#[derive(Debug, Error)]
pub enum SimError {
    #[error("invalid simulator configuration: {0}")]
    Config(#[from] ConfigError),
    #[error("cannot start the board thread: {0}")]
    Thread(#[from] std::io::Error),
}

/// Reset value of DMACR in PG021 (IRQThreshold = 1, reserved bit 1 reads 1).
const DMACR_RESET_VALUE: u32 = 0x0001_0002;
/// Bits of LENGTH in this build.
const DMA_LENGTH_MASK: u32 = dma::MAX_LENGTH_BYTES as u32;
/// Longest the board thread sleeps without re-checking its state.
const IDLE_POLL: Duration = Duration::from_millis(250);
/// Communication symbols the comm DMA reads ahead of the one on air (one copy out of the
/// transfer's memory per chunk).
const COMM_CHUNK_SYMBOLS: usize = 64;
/// Radiated sensing bursts queued for the peer at most (1.33 MB each at the default
/// numerology); a frame that finds the queue full waits for room (the radio's output is never
/// dropped).
const SENSING_QUEUE_BURSTS: usize = 4;

struct ArmedTransfer {
    memory: Arc<DmaMemory>,
    offset: usize,
    len: usize,
    /// Waiting for a TLAST that never came: takes no more data until the channel is reset.
    stuck: bool,
    /// Communication stream: bytes and symbols aired so far.
    consumed: usize,
    aired: u64,
    /// Communication stream: an injected error (DMASR bit) after that many symbols.
    fault: Option<(u32, u64)>,
}

/// One AXI DMA channel (MM2S or S2MM) in direct register mode.
struct DmaChannel {
    dmacr: u32,
    halted: bool,
    idle: bool,
    /// Error and interrupt bits of DMASR.
    flags: u32,
    address: u64,
    length: u32,
    transfer: Option<ArmedTransfer>,
    /// Bumped on every reset and start, so that a frame in flight does not complete a transfer
    /// that was replaced under it.
    generation: u64,
}

impl DmaChannel {
    fn new() -> DmaChannel {
        DmaChannel {
            dmacr: DMACR_RESET_VALUE,
            halted: true,
            idle: false,
            flags: 0,
            address: 0,
            length: 0,
            transfer: None,
            generation: 0,
        }
    }

    fn reset(&mut self) {
        let generation = self.generation + 1;
        *self = DmaChannel::new();
        self.generation = generation;
    }

    fn dmasr(&self) -> u32 {
        self.flags | if self.halted { dma::DMASR_HALTED } else { 0 } | if self.idle { dma::DMASR_IDLE } else { 0 }
    }

    fn write_dmacr(&mut self, value: u32) {
        self.dmacr = value & !dma::DMACR_RESET;
        if value & dma::DMACR_RS != 0 {
            // Errors keep the channel halted until it is reset.
            if self.flags & dma::DMASR_ERRORS == 0 {
                self.halted = false;
            } else {
                self.dmacr &= !dma::DMACR_RS;
            }
        } else {
            self.halted = true;
            self.idle = false;
            self.transfer = None;
            self.generation += 1;
        }
    }

    /// The LENGTH write that starts a transfer.
    fn start(&mut self, length: u32, space: &DmaAddressSpace) {
        let length = length & DMA_LENGTH_MASK;
        if self.halted || length == 0 || self.transfer.is_some() {
            return;
        }
        self.length = length;
        self.generation += 1;
        match space.resolve(self.address, length as usize) {
            Some((memory, offset)) => {
                self.idle = false;
                self.transfer = Some(ArmedTransfer {
                    memory,
                    offset,
                    len: length as usize,
                    stuck: false,
                    consumed: 0,
                    aired: 0,
                    fault: None,
                });
            }
            None => self.fail(dma::DMASR_DMA_DEC_ERR),
        }
    }

    fn fail(&mut self, error_bit: u32) {
        self.flags |= error_bit | dma::DMASR_ERR_IRQ;
        self.halted = true;
        self.idle = false;
        self.dmacr &= !dma::DMACR_RS;
        self.transfer = None;
    }

    /// The transfer's memory if it holds at least `bytes` (a complete frame).
    fn complete_frame(&self, bytes: usize) -> Option<(Arc<DmaMemory>, usize)> {
        self.transfer.as_ref().filter(|t| t.len >= bytes && !t.stuck).map(|t| (Arc::clone(&t.memory), t.offset))
    }

    /// The frame's burst ended without TLAST: the transfer stays open, stuck.
    fn stick(&mut self, generation: u64) {
        if self.generation == generation {
            if let Some(t) = self.transfer.as_mut() {
                t.stuck = true;
            }
        }
    }

    fn finish(&mut self, generation: u64, bytes: u32) {
        if self.generation == generation && self.transfer.is_some() {
            self.transfer = None;
            self.length = bytes;
            self.idle = true;
            self.flags |= dma::DMASR_IOC_IRQ;
        }
    }
}

/// The board clock: sample clocks, following the wall clock from an anchor, capped at the next
/// frame start while the trigger runs.
struct BoardClock {
    ticks_per_s: u64,
    anchor_ticks: u64,
    anchor_wall: Instant,
    cap_ticks: Option<u64>,
}

impl BoardClock {
    fn uncapped_ticks(&self, now: Instant) -> u64 {
        let elapsed = now.saturating_duration_since(self.anchor_wall);
        self.anchor_ticks + (elapsed.as_nanos() * self.ticks_per_s as u128 / 1_000_000_000) as u64
    }

    fn ticks(&self, now: Instant) -> u64 {
        let t = self.uncapped_ticks(now);
        self.cap_ticks.map_or(t, |cap| t.min(cap))
    }

    fn ns(&self, ticks: u64) -> u64 {
        (ticks as u128 * 1_000_000_000 / self.ticks_per_s as u128) as u64
    }

    /// The wall-clock instant at which the board clock reaches `ticks` (uncapped).
    fn wall_at(&self, ticks: u64) -> Instant {
        let ahead = ticks.saturating_sub(self.anchor_ticks);
        self.anchor_wall + Duration::from_nanos((ahead as u128 * 1_000_000_000 / self.ticks_per_s as u128) as u64)
    }

    fn reanchor(&mut self, ticks: u64, now: Instant) {
        self.anchor_ticks = ticks;
        self.anchor_wall = now;
    }
}

/// generic-uio interrupt state of the core's line.
struct UioInterrupt {
    /// Unmasked: the next assertion of the line counts and masks it.
    enabled: bool,
    count: u32,
    /// The count the (single) reader last returned.
    seen: u32,
}

struct CoreRegisters {
    enable: bool,
    rf_enable: bool,
    error: u32,
    irq_status: u32,
    irq_enable: u32,
    frame_period: u32,
    symbols_per_frame: u32,
    fft_size: u32,
    cp_len: u32,
    watchdog_timeout_us: u32,
    /// Last kick (or RF_ENABLE) while the watchdog runs; None when it does not.
    watchdog_started: Option<Instant>,
    watchdog_expired: bool,
    frame_count: u64,
    frame_timestamp_ns: u64,
    frame_count_hi_latch: u32,
    frame_timestamp_hi_latch: u32,
    board_time_hi_latch: u32,
    adc_clip_count: u32,
    adc_clipped: bool,
    frames_dropped: u32,
    frame_active: bool,
    sequencer: Vec<[u32; 2]>,
    comm_control: u32,
    comm_beam: u32,
    comm_symbols: u64,
    comm_symbols_hi_latch: u32,
    /// STATUS.COMM_ACTIVE: the stream is airing (a symbol is on air or the next follows at once).
    comm_active: bool,
    /// Board time of the next frame start while the trigger runs.
    next_frame_ticks: u64,
    /// The completed frame (DONE_*): latched with FRAME_DONE from the frame start it belongs to.
    done_frame_count: u64,
    done_timestamp_ns: u64,
    done_rf_symbols: u32,
    done_frame_count_hi_latch: u32,
    done_timestamp_hi_latch: u32,
}

impl CoreRegisters {
    fn new(numerology: &OfdmNumerology) -> CoreRegisters {
        CoreRegisters {
            enable: false,
            rf_enable: false,
            error: 0,
            irq_status: 0,
            irq_enable: 0,
            frame_period: numerology.frame_period_ticks() as u32,
            symbols_per_frame: numerology.symbols_per_frame as u32,
            fft_size: numerology.fft_size as u32,
            cp_len: numerology.cyclic_prefix as u32,
            watchdog_timeout_us: 200_000,
            watchdog_started: None,
            watchdog_expired: false,
            frame_count: 0,
            frame_timestamp_ns: 0,
            frame_count_hi_latch: 0,
            frame_timestamp_hi_latch: 0,
            board_time_hi_latch: 0,
            adc_clip_count: 0,
            adc_clipped: false,
            frames_dropped: 0,
            frame_active: false,
            sequencer: vec![[0; 2]; regs::SEQUENCER_TABLE_ENTRIES],
            comm_control: 0,
            comm_beam: 0,
            comm_symbols: 0,
            comm_symbols_hi_latch: 0,
            comm_active: false,
            next_frame_ticks: 0,
            done_frame_count: 0,
            done_timestamp_ns: 0,
            done_rf_symbols: 0,
            done_frame_count_hi_latch: 0,
            done_timestamp_hi_latch: 0,
        }
    }

    fn rf_on(&self) -> bool {
        self.rf_enable && !self.watchdog_expired
    }

    fn watchdog_deadline(&self) -> Option<Instant> {
        self.watchdog_started.map(|t| t + Duration::from_micros(self.watchdog_timeout_us as u64))
    }

    /// The frame shape the registers describe, or the reason the core refuses it.
    fn frame_shape(&self) -> Option<FrameShape> {
        let shape = FrameShape {
            symbols: self.symbols_per_frame as usize,
            fft_size: self.fft_size as usize,
            cp_len: self.cp_len as usize,
        };
        let valid = (1..=MAX_SYMBOLS_PER_FRAME).contains(&shape.symbols)
            && (64..=8192).contains(&shape.fft_size)
            && shape.fft_size.is_power_of_two()
            && shape.cp_len < shape.fft_size
            && (self.frame_period as u64) >= (shape.symbols * shape.symbol_samples()) as u64;
        valid.then_some(shape)
    }

    /// (FFT_SIZE, CP_LEN) of the next communication symbol, if the registers hold a valid shape.
    fn comm_symbol_shape(&self) -> Option<(usize, usize)> {
        let (fft_size, cp_len) = (self.fft_size as usize, self.cp_len as usize);
        ((64..=8192).contains(&fft_size) && fft_size.is_power_of_two() && cp_len < fft_size)
            .then_some((fft_size, cp_len))
    }
}

struct BoardState {
    core: CoreRegisters,
    mm2s: DmaChannel,
    s2mm: DmaChannel,
    /// The MM2S channel of `rascene-comm-dma`.
    comm_dma: DmaChannel,
    regions: DmaAddressSpace,
    chip: SiversChip,
    clock: BoardClock,
    uio: UioInterrupt,
    scene: Arc<Scene>,
    scene_generation: u64,
    frames_started: u64,
    /// The last few frame starts, for [`SimBoard::ground_truth`].
    recent_frames: std::collections::VecDeque<RecentFrame>,
    /// DMA transfer generations (MM2S, S2MM) seen by the last frame start: in Fast pacing a frame
    /// starts early only for transfers armed since then, so transfers a frame start left in place
    /// (a refused frame, a short S2MM) wait for the real period instead of retriggering at once.
    generations_at_last_start: (u64, u64),
    /// Injected frame faults, oldest first ([`SimBoard::inject`]).
    pending_faults: std::collections::VecDeque<Fault>,
    /// Injected communication faults, oldest first: each hits the next transfer started.
    pending_comm_faults: std::collections::VecDeque<Fault>,
    /// A frame start is waiting for the stream to yield (the symbol on air to end).
    frame_request: bool,
    /// The (transfer generation, COMM_BEAM word) ERROR.COMM_BEAM was last raised for.
    comm_beam_error_for: Option<(u64, u32)>,
    /// Communication symbols aired since the board was created (not cleared by reset).
    comm_symbols_total: u64,
    /// The peer's statistics as of the last aired symbol or received sensing burst, when a
    /// peer listens.
    peer_stats: Option<PeerStats>,
    /// Radiated sensing bursts waiting for the peer (board thread to communication thread), at
    /// most [`SENSING_QUEUE_BURSTS`].
    sensing_queue: std::collections::VecDeque<SensingBurst>,
    /// Received bursts' buffers, for the next frames.
    sensing_pool: Vec<SensingBurst>,
    /// Sensing bursts queued for the peer, and received by it, since the board was created.
    sensing_bursts_queued: u64,
    sensing_bursts_received: u64,
    shutdown: bool,
    /// Set when a change may fire the interrupt or move a deadline of the board thread.
    irq_changed: bool,
    trigger_changed: bool,
    /// Set when a change may let the communication stream air (or stop it).
    comm_changed: bool,
}

impl BoardState {
    fn raise_error(&mut self, bit: u32) {
        self.core.error |= bit;
        self.core.irq_status |= regs::IRQ_ERROR;
        self.update_interrupt();
    }

    /// Level interrupt through generic-uio: an asserted line while unmasked counts once and
    /// masks itself.
    fn update_interrupt(&mut self) {
        if self.uio.enabled && self.core.irq_status & self.core.irq_enable != 0 {
            self.uio.enabled = false;
            self.uio.count = self.uio.count.wrapping_add(1);
            self.irq_changed = true;
        }
    }

    fn service_watchdog(&mut self, now: Instant) {
        if let Some(deadline) = self.core.watchdog_deadline() {
            if now >= deadline {
                self.core.watchdog_started = None;
                self.core.watchdog_expired = true;
                tracing::warn!("simulated watchdog expired: RF off");
                self.raise_error(regs::ERROR_WATCHDOG);
            }
        }
    }

    fn soft_reset(&mut self, now: Instant) {
        self.stop_trigger(now);
        self.core.rf_enable = false;
        self.core.watchdog_started = None;
        self.core.watchdog_expired = false;
        self.core.error = 0;
        self.core.irq_status = 0;
        self.core.frame_count = 0;
        self.core.frame_timestamp_ns = 0;
        self.core.done_frame_count = 0;
        self.core.done_timestamp_ns = 0;
        self.core.done_rf_symbols = 0;
        self.core.adc_clip_count = 0;
        self.core.adc_clipped = false;
        self.core.frames_dropped = 0;
        self.core.comm_control = 0;
        self.core.comm_symbols = 0;
    }

    fn stop_trigger(&mut self, now: Instant) {
        if self.core.enable {
            let t = self.clock.ticks(now);
            self.clock.reanchor(t, now);
            self.clock.cap_ticks = None;
        }
        self.core.enable = false;
        self.trigger_changed = true;
    }

    fn write_control(&mut self, value: u32, now: Instant) {
        if value & regs::CONTROL_SOFT_RESET != 0 {
            self.soft_reset(now);
            return;
        }
        let enable = value & regs::CONTROL_ENABLE != 0;
        let rf_enable = value & regs::CONTROL_RF_ENABLE != 0;
        if enable && !self.core.enable {
            if self.core.frame_shape().is_some() {
                let period = self.core.frame_period as u64;
                let t = self.clock.ticks(now);
                self.core.enable = true;
                self.core.next_frame_ticks = (t / period + 1) * period;
                self.clock.cap_ticks = Some(self.core.next_frame_ticks);
                self.trigger_changed = true;
            } else {
                self.raise_error(regs::ERROR_CONFIG);
            }
        } else if !enable && self.core.enable {
            self.stop_trigger(now);
        }
        if rf_enable && !self.core.rf_enable {
            // The re-enable rule after an expiry: ERROR.WATCHDOG cleared first, then 0 -> 1.
            if self.core.error & regs::ERROR_WATCHDOG == 0 {
                self.core.watchdog_expired = false;
                self.core.watchdog_started = Some(now);
            }
            self.trigger_changed = true;
        } else if !rf_enable {
            self.core.watchdog_started = None;
        }
        self.core.rf_enable = rf_enable;
    }

    fn read_core(&mut self, offset: usize, now: Instant, config: &BoardConstants) -> u32 {
        let c = &mut self.core;
        match offset {
            regs::ID => config.core_id,
            regs::VERSION => config.core_version,
            regs::CONTROL => {
                (if c.enable { regs::CONTROL_ENABLE } else { 0 })
                    | if c.rf_enable { regs::CONTROL_RF_ENABLE } else { 0 }
            }
            regs::STATUS => [
                (c.enable, regs::STATUS_RUNNING),
                (c.rf_on(), regs::STATUS_RF_ON),
                (c.frame_active, regs::STATUS_FRAME_ACTIVE),
                (c.watchdog_expired, regs::STATUS_WATCHDOG_EXPIRED),
                (c.adc_clipped, regs::STATUS_ADC_CLIPPED),
                (c.comm_active, regs::STATUS_COMM_ACTIVE),
            ]
            .iter()
            .filter(|(set, _)| *set)
            .fold(0, |acc, (_, bit)| acc | bit),
            regs::ERROR => c.error,
            regs::IRQ_STATUS => c.irq_status,
            regs::IRQ_ENABLE => c.irq_enable,
            regs::FRAME_PERIOD => c.frame_period,
            regs::SYMBOLS_PER_FRAME => c.symbols_per_frame,
            regs::FFT_SIZE => c.fft_size,
            regs::CP_LEN => c.cp_len,
            regs::WATCHDOG_TIMEOUT_US => c.watchdog_timeout_us,
            regs::FRAME_COUNT_LO => latch_low(c.frame_count, &mut c.frame_count_hi_latch),
            regs::FRAME_COUNT_HI => c.frame_count_hi_latch,
            regs::FRAME_TIMESTAMP_LO => latch_low(c.frame_timestamp_ns, &mut c.frame_timestamp_hi_latch),
            regs::FRAME_TIMESTAMP_HI => c.frame_timestamp_hi_latch,
            regs::BOARD_TIME_LO => {
                let ns = self.clock.ns(self.clock.ticks(now));
                latch_low(ns, &mut c.board_time_hi_latch)
            }
            regs::BOARD_TIME_HI => c.board_time_hi_latch,
            regs::ADC_CLIP_COUNT => c.adc_clip_count,
            regs::FRAMES_DROPPED => c.frames_dropped,
            regs::COMM_CONTROL => c.comm_control,
            regs::COMM_BEAM => c.comm_beam,
            regs::COMM_SYMBOLS_LO => latch_low(c.comm_symbols, &mut c.comm_symbols_hi_latch),
            regs::COMM_SYMBOLS_HI => c.comm_symbols_hi_latch,
            regs::DONE_FRAME_COUNT_LO => latch_low(c.done_frame_count, &mut c.done_frame_count_hi_latch),
            regs::DONE_FRAME_COUNT_HI => c.done_frame_count_hi_latch,
            regs::DONE_TIMESTAMP_LO => latch_low(c.done_timestamp_ns, &mut c.done_timestamp_hi_latch),
            regs::DONE_TIMESTAMP_HI => c.done_timestamp_hi_latch,
            regs::DONE_RF_SYMBOLS => c.done_rf_symbols,
            o if sequencer_slot(o).is_some() => {
                let (entry, word) = sequencer_slot(o).expect("checked by the guard");
                c.sequencer[entry][word]
            }
            _ => 0,
        }
    }

    fn write_core(&mut self, offset: usize, value: u32, now: Instant) {
        // Any core write may let the stream air or stop it (RF, COMM_*, the symbol shape).
        self.comm_changed = true;
        match offset {
            regs::CONTROL => self.write_control(value, now),
            regs::ERROR => self.core.error &= !value,
            regs::IRQ_STATUS => self.core.irq_status &= !value,
            regs::IRQ_ENABLE => {
                self.core.irq_enable = value & (regs::IRQ_FRAME_DONE | regs::IRQ_ERROR);
                self.update_interrupt();
            }
            regs::FRAME_PERIOD => self.core.frame_period = value,
            regs::SYMBOLS_PER_FRAME => self.core.symbols_per_frame = value,
            regs::FFT_SIZE => self.core.fft_size = value,
            regs::CP_LEN => self.core.cp_len = value,
            regs::WATCHDOG_TIMEOUT_US => {
                self.core.watchdog_timeout_us =
                    value.clamp(regs::WATCHDOG_TIMEOUT_MIN_US, regs::WATCHDOG_TIMEOUT_MAX_US);
                self.trigger_changed = true;
            }
            regs::WATCHDOG_KICK => {
                if value == regs::WATCHDOG_KICK_MAGIC && self.core.watchdog_started.is_some() {
                    self.core.watchdog_started = Some(now);
                }
            }
            regs::COMM_CONTROL => {
                self.core.comm_control = value & regs::COMM_CONTROL_ENABLE;
                self.check_comm_beam();
            }
            regs::COMM_BEAM => {
                let (beam, mask) = regs::parse_comm_beam_word(value);
                self.core.comm_beam = regs::comm_beam_word(beam, mask);
                self.check_comm_beam();
            }
            o => {
                if let Some((entry, word)) = sequencer_slot(o) {
                    self.core.sequencer[entry][word] = value;
                }
            }
        }
    }

    fn read_dma(&self, offset: usize) -> u32 {
        let low = |a: u64| a as u32;
        let high = |a: u64| (a >> 32) as u32;
        match offset {
            dma::MM2S_DMACR => self.mm2s.dmacr,
            dma::MM2S_DMASR => self.mm2s.dmasr(),
            dma::MM2S_SA => low(self.mm2s.address),
            dma::MM2S_SA_MSB => high(self.mm2s.address),
            dma::MM2S_LENGTH => self.mm2s.length,
            dma::S2MM_DMACR => self.s2mm.dmacr,
            dma::S2MM_DMASR => self.s2mm.dmasr(),
            dma::S2MM_DA => low(self.s2mm.address),
            dma::S2MM_DA_MSB => high(self.s2mm.address),
            dma::S2MM_LENGTH => self.s2mm.length,
            _ => 0,
        }
    }

    fn write_dma(&mut self, offset: usize, value: u32) {
        let set_low = |a: &mut u64| *a = (*a & !0xFFFF_FFFF) | value as u64;
        let set_high = |a: &mut u64| *a = (*a & 0xFFFF_FFFF) | ((value as u64) << 32);
        match offset {
            dma::MM2S_DMACR | dma::S2MM_DMACR if value & dma::DMACR_RESET != 0 => {
                // Either channel's reset bit resets both.
                self.mm2s.reset();
                self.s2mm.reset();
            }
            dma::MM2S_DMACR => self.mm2s.write_dmacr(value),
            dma::S2MM_DMACR => self.s2mm.write_dmacr(value),
            dma::MM2S_DMASR => self.mm2s.flags &= !(value & dma::DMASR_IRQS),
            dma::S2MM_DMASR => self.s2mm.flags &= !(value & dma::DMASR_IRQS),
            dma::MM2S_SA => set_low(&mut self.mm2s.address),
            dma::MM2S_SA_MSB => set_high(&mut self.mm2s.address),
            dma::S2MM_DA => set_low(&mut self.s2mm.address),
            dma::S2MM_DA_MSB => set_high(&mut self.s2mm.address),
            dma::MM2S_LENGTH => {
                self.mm2s.start(value, &self.regions);
                self.trigger_changed = true;
            }
            dma::S2MM_LENGTH => {
                self.s2mm.start(value, &self.regions);
                self.trigger_changed = true;
            }
            _ => {}
        }
    }

    fn read_comm_dma(&self, offset: usize) -> u32 {
        let c = &self.comm_dma;
        match offset {
            dma::MM2S_DMACR => c.dmacr,
            dma::MM2S_DMASR => c.dmasr(),
            dma::MM2S_SA => c.address as u32,
            dma::MM2S_SA_MSB => (c.address >> 32) as u32,
            dma::MM2S_LENGTH => c.length,
            _ => 0,
        }
    }

    fn write_comm_dma(&mut self, offset: usize, value: u32) {
        self.comm_changed = true;
        let c = &mut self.comm_dma;
        match offset {
            // This DMA's reset resets its own (only) channel.
            dma::MM2S_DMACR if value & dma::DMACR_RESET != 0 => c.reset(),
            dma::MM2S_DMACR => c.write_dmacr(value),
            dma::MM2S_DMASR => c.flags &= !(value & dma::DMASR_IRQS),
            dma::MM2S_SA => c.address = (c.address & !0xFFFF_FFFF) | value as u64,
            dma::MM2S_SA_MSB => c.address = (c.address & 0xFFFF_FFFF) | ((value as u64) << 32),
            dma::MM2S_LENGTH => {
                let before = c.generation;
                c.start(value, &self.regions);
                if c.generation != before {
                    if let Some(transfer) = c.transfer.as_mut() {
                        if let Some(Fault::CommDmaError { error, after_symbols }) = self.pending_comm_faults.pop_front()
                        {
                            transfer.fault = Some((error.dmasr_bit(), after_symbols as u64));
                        }
                    }
                }
                self.check_comm_beam();
            }
            _ => {}
        }
    }

    /// ERROR.COMM_BEAM, once per transfer and beam word: a transfer waits with COMM_ENABLE set
    /// on a Tx vector the Sivers table does not hold. Not an interrupt.
    fn check_comm_beam(&mut self) {
        if self.core.comm_control & regs::COMM_CONTROL_ENABLE == 0 || self.comm_dma.transfer.is_none() {
            return;
        }
        let (beam, _) = regs::parse_comm_beam_word(self.core.comm_beam);
        let key = (self.comm_dma.generation, self.core.comm_beam);
        if !self.chip.is_programmed(AwvTable::Tx, beam as usize) && self.comm_beam_error_for != Some(key) {
            self.core.error |= regs::ERROR_COMM_BEAM;
            self.comm_beam_error_for = Some(key);
        }
    }

    /// Ends the communication transfer when nothing is left to air: complete (IOC_Irq, LENGTH =
    /// bytes), DMAIntErr for a partial last symbol, or the injected error once its symbols
    /// are aired.
    fn end_comm_transfer_if_done(&mut self) {
        let Some((fft_size, cp_len)) = self.core.comm_symbol_shape() else { return };
        let symbol_bytes = (fft_size + cp_len) * dma::BYTES_PER_SAMPLE;
        let Some(t) = self.comm_dma.transfer.as_ref() else { return };
        let remaining = t.len - t.consumed;
        let fault_due = t.fault.filter(|&(_, after)| t.aired >= after).map(|(bit, _)| bit);
        let (len, generation) = (t.len as u32, self.comm_dma.generation);
        if let Some(bit) = fault_due {
            self.comm_dma.fail(bit);
        } else if remaining < symbol_bytes {
            match (remaining, t.fault) {
                (_, Some((bit, _))) => self.comm_dma.fail(bit),
                (0, None) => self.comm_dma.finish(generation, len),
                (_, None) => self.comm_dma.fail(dma::DMASR_DMA_INT_ERR),
            }
        }
    }

    /// The communication thread's next step: the next symbol to air, or nothing (paused, or no
    /// transfer). Sets STATUS.COMM_ACTIVE accordingly.
    fn comm_plan(&mut self) -> Option<CommJob> {
        self.end_comm_transfer_if_done();
        self.check_comm_beam();
        let job = self.next_comm_job();
        if self.core.comm_active && job.is_none() {
            // A frame start may be waiting for the stream to yield.
            self.trigger_changed = true;
        }
        self.core.comm_active = job.is_some();
        job
    }

    fn next_comm_job(&self) -> Option<CommJob> {
        let c = &self.core;
        if c.frame_active || self.frame_request || c.comm_control & regs::COMM_CONTROL_ENABLE == 0 || !c.rf_on() {
            return None;
        }
        let t = self.comm_dma.transfer.as_ref()?;
        let (fft_size, cp_len) = c.comm_symbol_shape()?;
        let (beam, mask) = regs::parse_comm_beam_word(c.comm_beam);
        if !self.chip.is_programmed(AwvTable::Tx, beam as usize) {
            return None;
        }
        let symbol_bytes = (fft_size + cp_len) * dma::BYTES_PER_SAMPLE;
        let mut to_air = ((t.len - t.consumed) / symbol_bytes) as u64;
        if let Some((_, after)) = t.fault {
            to_air = to_air.min(after.saturating_sub(t.aired));
        }
        if to_air == 0 {
            return None;
        }
        Some(CommJob {
            generation: self.comm_dma.generation,
            at: t.consumed,
            symbol_bytes,
            fft_size,
            cp_len,
            last: to_air == 1,
            memory: Arc::clone(&t.memory),
            memory_offset: t.offset,
            ahead: to_air.min(COMM_CHUNK_SYMBOLS as u64) as usize,
            link_key: (c.comm_beam, self.chip.table_generation(AwvTable::Tx)),
            weights: masked(self.chip.weights(AwvTable::Tx, beam as usize), mask),
        })
    }

    /// The symbol of `job` has been aired.
    fn comm_aired(&mut self, job: &CommJob, peer_stats: Option<PeerStats>) {
        if self.comm_dma.generation == job.generation {
            if let Some(t) = self.comm_dma.transfer.as_mut() {
                t.consumed += job.symbol_bytes;
                t.aired += 1;
                self.core.comm_symbols += 1;
                self.comm_symbols_total += 1;
            }
        }
        if peer_stats.is_some() {
            self.peer_stats = peer_stats;
        }
        self.end_comm_transfer_if_done();
        if self.frame_request {
            // Sensing has priority: yield after this symbol.
            self.core.comm_active = false;
            self.trigger_changed = true;
        }
    }

    fn frame_due(&self, now: Instant, pacing: Pacing) -> bool {
        if !self.core.enable {
            return false;
        }
        // A stuck S2MM (no TLAST) takes no burst: with only MM2S re-armed, an early start would
        // skip frame after frame at once; it waits for the real period, as on the device.
        let armed = self.mm2s.transfer.is_some()
            && self.s2mm.transfer.as_ref().is_some_and(|t| !t.stuck)
            && (self.mm2s.generation, self.s2mm.generation) != self.generations_at_last_start;
        (pacing == Pacing::Fast && armed) || now >= self.clock.wall_at(self.core.next_frame_ticks)
    }

    /// The next instant the board thread must look at its state.
    fn next_wakeup(&self, now: Instant) -> Instant {
        let mut wake = now + IDLE_POLL;
        if self.core.enable {
            wake = wake.min(self.clock.wall_at(self.core.next_frame_ticks));
        }
        if let Some(deadline) = self.core.watchdog_deadline() {
            wake = wake.min(deadline);
        }
        wake
    }

    /// The frame start: counter, timestamp, checks, and the job of the frame if there is one
    /// (with, when a peer listens and the frame radiates, the burst for the peer to fill).
    fn begin_frame(&mut self, now: Instant, pacing: Pacing, peer_listens: bool) -> Option<FrameStart> {
        let frame_ticks = self.core.next_frame_ticks;
        self.core.frame_count += 1;
        self.core.frame_timestamp_ns = self.clock.ns(frame_ticks);
        self.frames_started += 1;
        self.remember_frame();
        self.generations_at_last_start = (self.mm2s.generation, self.s2mm.generation);
        if pacing == Pacing::Fast {
            self.clock.reanchor(frame_ticks.max(self.clock.ticks(now)), now);
        }
        self.core.next_frame_ticks = frame_ticks + self.core.frame_period.max(1) as u64;
        self.clock.cap_ticks = Some(self.core.next_frame_ticks);

        let Some(shape) = self.core.frame_shape() else {
            self.stop_trigger(now);
            self.raise_error(regs::ERROR_CONFIG);
            return None;
        };
        let entries: Vec<SequencerEntry> =
            self.core.sequencer[..shape.symbols].iter().map(|&w| SequencerEntry::from_words(w)).collect();
        let held = |e: &SequencerEntry| {
            (e.tx_element_mask == 0 || self.chip.is_programmed(AwvTable::Tx, e.tx_beam as usize))
                && (e.rx_element_mask == 0 || self.chip.is_programmed(AwvTable::Rx, e.rx_beam as usize))
        };
        if !entries.iter().all(held) {
            self.raise_error(regs::ERROR_SEQUENCER);
            return None;
        }

        let burst = shape.burst_bytes();
        let tx = self.mm2s.complete_frame(burst);
        let rx = self.s2mm.complete_frame(burst);
        if tx.is_none() {
            self.raise_error(regs::ERROR_TX_UNDERRUN);
        }
        if rx.is_none() {
            self.core.frames_dropped = self.core.frames_dropped.wrapping_add(1);
            self.raise_error(regs::ERROR_RX_OVERFLOW);
        }
        if let Some(last) = entries.last() {
            self.chip.point_beams(last.tx_beam, last.rx_beam);
        }
        if tx.is_none() && rx.is_none() {
            return None;
        }
        let beams: Vec<SymbolBeams> = entries
            .iter()
            .map(|&entry| SymbolBeams {
                entry,
                tx_weights: masked(self.chip.weights(AwvTable::Tx, entry.tx_beam as usize), entry.tx_element_mask),
                rx_weights: masked(self.chip.weights(AwvTable::Rx, entry.rx_beam as usize), entry.rx_element_mask),
            })
            .collect();
        self.core.frame_active = true;
        let (frame_scene, frame_scene_generation) = self.scene_for_frame();
        let tx_armed = tx.is_some();
        let radiating_from = tx.filter(|_| self.core.rf_on());
        let peer_burst = (peer_listens && radiating_from.is_some()).then(|| {
            let mut burst = self.sensing_pool.pop().unwrap_or_default();
            let generation = self.chip.table_generation(AwvTable::Tx);
            burst.fft_size = shape.fft_size;
            burst.cp_len = shape.cp_len;
            burst.symbols.clear();
            burst.symbols.extend(beams.iter().map(|b: &SymbolBeams| {
                let key = (regs::comm_beam_word(b.entry.tx_beam, b.entry.tx_element_mask), generation);
                (key, b.tx_weights)
            }));
            burst
        });
        let rf_symbols = if radiating_from.is_some() { shape.symbols as u32 } else { 0 };
        Some(FrameStart {
            peer_burst,
            frame_count: self.core.frame_count,
            timestamp_ns: self.core.frame_timestamp_ns,
            rf_symbols,
            complete: tx_armed && rx.is_some(),
            mm2s_generation: tx_armed.then_some(self.mm2s.generation),
            s2mm_generation: rx.is_some().then_some(self.s2mm.generation),
            job: FrameJob {
                shape,
                beams,
                radiating_from,
                receive_into: rx,
                scene: frame_scene,
                scene_generation: frame_scene_generation,
                warmed_k: self.chip.warmed_k(self.core.frame_timestamp_ns as f64 * 1e-9),
            },
        })
    }

    fn finish_frame(&mut self, start: &FrameStart, clipped: u32) {
        self.core.frame_active = false;
        self.comm_changed = true;
        let burst = start.job.shape.burst_bytes() as u32;
        // A DMA reset (or a stop) during the burst replaced the S2MM transfer of the frame start:
        // the rest of the burst is discarded and the frame does not complete (REGISTER_MAP.md).
        let s2mm_holds_burst = start.s2mm_generation == Some(self.s2mm.generation) && self.s2mm.transfer.is_some();
        let complete = start.complete && s2mm_holds_burst;
        let fault = if complete { self.pending_faults.pop_front() } else { None };
        let mut frame_done = complete;
        if let Some(generation) = start.mm2s_generation {
            match fault {
                Some(Fault::TxDmaError { error }) => self.mm2s.fail(error.dmasr_bit()),
                _ => self.mm2s.finish(generation, burst),
            }
        }
        if let Some(generation) = start.s2mm_generation.filter(|_| s2mm_holds_burst) {
            match fault {
                Some(Fault::RxDmaError { error }) => self.s2mm.fail(error.dmasr_bit()),
                Some(Fault::MissingTlast) => {
                    self.s2mm.stick(generation);
                    frame_done = false;
                }
                Some(Fault::ShortTransfer { bytes }) => self.s2mm.finish(generation, bytes.min(burst)),
                _ => self.s2mm.finish(generation, burst),
            }
            self.core.adc_clip_count = clipped;
            self.core.adc_clipped = clipped > 0;
        }
        if frame_done {
            if let Some(Fault::MissedInterrupts { count }) = fault {
                self.uio.count = self.uio.count.wrapping_add(count);
            }
            self.core.done_frame_count = start.frame_count;
            self.core.done_timestamp_ns = start.timestamp_ns;
            self.core.done_rf_symbols = start.rf_symbols;
            self.core.irq_status |= regs::IRQ_FRAME_DONE;
            self.update_interrupt();
        }
    }
}

/// One communication symbol to air, captured under the board lock.
struct CommJob {
    /// The comm channel's transfer generation: the symbol counts only for the same transfer.
    generation: u64,
    /// Byte offset of the symbol in the transfer.
    at: usize,
    symbol_bytes: usize,
    fft_size: usize,
    cp_len: usize,
    /// The last symbol the transfer airs (the peer flushes its output before the completion).
    last: bool,
    memory: Arc<DmaMemory>,
    /// Offset of the transfer in `memory`.
    memory_offset: usize,
    /// Whole symbols from `at` the DMA may read ahead (at most [`COMM_CHUNK_SYMBOLS`]).
    ahead: usize,
    link_key: LinkKey,
    /// COMM_BEAM's Tx weights as the chip holds them, zero on disabled elements.
    weights: rascene_proto::schedule::BeamWeights,
}

/// Symbols the comm DMA has read out of the transfer's memory ahead of airing them.
#[derive(Default)]
struct CommChunk {
    generation: u64,
    /// Transfer byte offset of `bytes[0]`.
    start: usize,
    symbol_bytes: usize,
    bytes: Vec<u8>,
}

impl CommChunk {
    /// The bytes of `job`'s symbol, reading the next chunk from memory when they are not held.
    fn symbol(&mut self, job: &CommJob) -> &[u8] {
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
struct FrameStart {
    job: FrameJob,
    /// The radiated burst for the peer (its bytes still to be read), when a peer listens.
    peer_burst: Option<SensingBurst>,
    /// The frame counter and FRAME_TIMESTAMP of this frame start, latched into DONE_* when it
    /// completes (later frame starts move FRAME_COUNT on meanwhile).
    frame_count: u64,
    timestamp_ns: u64,
    /// Symbols of the burst aired with RF on: the simulated RF state is taken at the frame start
    /// and holds for the burst, so all of them or none.
    rf_symbols: u32,
    /// Both channels held a complete frame: FRAME_DONE at the end.
    complete: bool,
    mm2s_generation: Option<u64>,
    s2mm_generation: Option<u64>,
}

fn masked(
    mut weights: [rascene_proto::Complex32; ELEMENTS_PER_ARRAY],
    mask: u16,
) -> [rascene_proto::Complex32; ELEMENTS_PER_ARRAY] {
    for (element, w) in weights.iter_mut().enumerate() {
        if mask & (1 << element) == 0 {
            *w = rascene_proto::Complex32::new(0.0, 0.0);
        }
    }
    weights
}

/// Reading a LO word latches the HI word of the same 64-bit value.
fn latch_low(value: u64, hi_latch: &mut u32) -> u32 {
    *hi_latch = (value >> 32) as u32;
    value as u32
}

/// (entry, word) of a sequencer-table offset.
fn sequencer_slot(offset: usize) -> Option<(usize, usize)> {
    let relative = offset.checked_sub(regs::SEQUENCER_TABLE)?;
    let entry = relative / regs::SEQUENCER_ENTRY_BYTES;
    (entry < regs::SEQUENCER_TABLE_ENTRIES).then_some((entry, (relative % regs::SEQUENCER_ENTRY_BYTES) / 4))
}

/// Values fixed for the board's lifetime.
struct BoardConstants {
    core_id: u32,
    core_version: u32,
    pacing: Pacing,
    /// A peer listens: radiated sensing bursts are queued for it.
    peer_listens: bool,
}

struct Shared {
    state: Mutex<BoardState>,
    /// Wakes the board thread (trigger or deadline change, the stream yielded, shutdown).
    trigger: Condvar,
    /// Wakes the communication thread (a change that may let the stream air, shutdown).
    comm: Condvar,
    /// Wakes `irq_wait` callers.
    interrupt: Condvar,
    /// Wakes `peer_sync` callers (the peer received a sensing burst).
    peer: Condvar,
    constants: BoardConstants,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, BoardState> {
        // A panic in another thread holding the lock leaves register state that is still
        // consistent field by field; keep serving it rather than cascading the panic.
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Runs `f` on the state after servicing the watchdog, then delivers the notifications the
    /// change calls for.
    fn with_state<R>(&self, f: impl FnOnce(&mut BoardState, Instant) -> R) -> R {
        let mut state = self.lock();
        let now = Instant::now();
        state.service_watchdog(now);
        let result = f(&mut state, now);
        self.notify(&mut state);
        result
    }

    fn notify(&self, state: &mut BoardState) {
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
fn run_board(shared: Arc<Shared>, mut synthesizer: FrameSynthesizer) {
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
                shared.notify(&mut state);
            }
            continue;
        }
        if std::mem::take(&mut state.frame_request) {
            // The frame start that asked for the stream to yield is no longer due (ENABLE cleared).
            state.comm_changed = true;
            shared.notify(&mut state);
        }
        let wake = state.next_wakeup(now);
        state.trigger_changed = false;
        let timeout = wake.saturating_duration_since(now);
        state = shared.trigger.wait_timeout(state, timeout).unwrap_or_else(|p| p.into_inner()).0;
    }
}

/// The board thread, at a frame that radiates while a peer listens: copies the Tx burst out of
/// the MM2S buffer (which the frame owns until it completes) into `burst` and queues it for the
/// peer, waiting for room if the queue is full (a simulator never drops the radio's output).
fn queue_for_peer(shared: &Shared, job: &FrameJob, mut burst: SensingBurst) {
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
fn run_comm(shared: Arc<Shared>, mut peer: Option<Peer>) {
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

/// Owns the board's threads; dropping the last [`SimBoard`] drops this and stops them.
struct BoardHandle {
    shared: Arc<Shared>,
    threads: Vec<(&'static str, JoinHandle<()>)>,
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
    handle: Arc<BoardHandle>,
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

    fn shared(&self) -> &Shared {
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

/// How many recent frame starts [`SimBoard::ground_truth`] can answer for.
pub const GROUND_TRUTH_FRAMES: usize = 16;

/// A frame start remembered for its ground truth.
#[derive(Clone)]
struct RecentFrame {
    frame_counter: u64,
    hw_timestamp_ns: u64,
    scene: Arc<Scene>,
}

impl BoardState {
    fn remember_frame(&mut self) {
        if self.recent_frames.len() == GROUND_TRUTH_FRAMES {
            self.recent_frames.pop_front();
        }
        self.recent_frames.push_back(RecentFrame {
            frame_counter: self.core.frame_count,
            hw_timestamp_ns: self.core.frame_timestamp_ns,
            scene: Arc::clone(&self.scene),
        });
    }

    /// The scene a frame is synthesised from: with a trajectory, the scene at the frame's
    /// timestamp under a fresh generation (so its channels are recomputed at the true pose of
    /// every frame); a static scene keeps its generation and its channels.
    fn scene_for_frame(&mut self) -> (Arc<Scene>, u64) {
        if self.scene.is_moving() {
            self.scene_generation += 1;
            let at = self.scene.at_time(self.core.frame_timestamp_ns as f64 * 1e-9);
            return (Arc::new(at), self.scene_generation);
        }
        (Arc::clone(&self.scene), self.scene_generation)
    }
}

fn check_offset(device: Device, offset: usize) {
    let size = match device {
        Device::Core => regs::MAP_SIZE,
        Device::Dma | Device::CommDma => dma::MAP_SIZE,
    };
    assert!(
        offset.is_multiple_of(4) && offset < size,
        "bus error: {device:?} offset {offset:#x} (map of {size:#x} bytes, 4-byte aligned)"
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequencer_offsets_map_to_entries() {
        assert_eq!(sequencer_slot(regs::sequencer_word(0, 0)), Some((0, 0)));
        assert_eq!(sequencer_slot(regs::sequencer_word(1023, 1)), Some((1023, 1)));
        assert_eq!(sequencer_slot(regs::sequencer_word(1024, 0)), None);
        assert_eq!(sequencer_slot(regs::FRAMES_DROPPED), None);
    }

    #[test]
    fn clock_converts_exactly_and_caps() {
        let now = Instant::now();
        let mut clock = BoardClock { ticks_per_s: 1_228_800_000, anchor_ticks: 0, anchor_wall: now, cap_ticks: None };
        assert_eq!(clock.ns(122_880_000), 100_000_000);
        assert_eq!(clock.ns(3 * 122_880_000), 300_000_000);
        let later = now + Duration::from_millis(10);
        assert_eq!(clock.ticks(later), 12_288_000);
        clock.cap_ticks = Some(1000);
        assert_eq!(clock.ticks(later), 1000);
        assert_eq!(clock.wall_at(12_288_000), later);
    }
}
