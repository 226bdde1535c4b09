//! The board: sensing core, AXI DMA and Sivers chip, driven through [`BoardParts`].
//!
//! Safety: RF is on only between [`Board::start`] with RF requested and the first of
//! [`Board::rf_off`], [`Board::stop`], or the drop of the board (which also runs when the
//! owning thread unwinds from a panic). Independently, the FPGA turns RF off when the watchdog
//! is not kicked within its timeout, which covers a hung or killed process.

use std::time::{Duration, Instant};

use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::regmap::{core, dma};
use rascene_proto::schedule::{BeamWeights, FrameSchedule};
use tracing::{debug, info, warn};

use crate::backend::{BoardParts, DmaBuffer, Interrupt, RegisterBlock};
use crate::clock::{unix_time_ns, BoardClockMap, ClockMapSummary, ClockReading};
use crate::error::DriverError;
use crate::sivers::{BeamTable, Sivers};

/// How the board is set up for sensing.
#[derive(Debug, Clone)]
pub struct BoardConfig {
    pub numerology: OfdmNumerology,
    pub schedule: FrameSchedule,
    /// The FPGA turns RF off when not kicked within this time.
    pub watchdog_timeout: Duration,
    /// The Tx weights of the communication beam: programmed after the sensing beams and
    /// enabled for the communication stream (register map 1.1). `None`: the stream is off.
    pub comm_beam: Option<BeamWeights>,
}

/// What the board reports about itself at open.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardIdentity {
    pub core_version: u32,
    pub chip_id: u32,
    pub temperature_c: f64,
}

/// Metadata of one completed frame, all of it latched by the core for the frame whose burst the
/// buffer holds (DONE_*), never read from the registers that follow the latest frame start.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameInfo {
    /// The sensing core's frame counter: strictly increasing from frame to frame.
    pub frame_counter: u64,
    /// Frame start, board clock, ns.
    pub hw_timestamp_ns: u64,
    /// Frame start, CLOCK_REALTIME, ns, through the filtered board-to-system clock mapping
    /// ([`BoardClockMap`]).
    pub sys_timestamp_ns: u64,
    /// The mapping was settled when this frame was mapped ([`BoardClockMap::settled`]).
    pub clock_settled: bool,
    /// I or Q samples at the ADC limits.
    pub clipped_samples: u32,
    /// Interrupts that fired while this one was awaited but were not seen.
    pub missed_interrupts: u32,
    /// Symbols of the burst, and those of them aired with RF on (DONE_RF_SYMBOLS).
    pub symbols: u32,
    pub rf_symbols: u32,
}

impl FrameInfo {
    /// RF was on for every symbol of the burst: the frame measured the scene.
    pub fn rf_on_throughout(&self) -> bool {
        self.rf_symbols == self.symbols
    }

    /// RF was off for every symbol of the burst: the receiver digitised noise only.
    pub fn rf_off_throughout(&self) -> bool {
        self.rf_symbols == 0
    }
}

/// A completed frame: the Rx burst in its buffer, back in the CPU's hands.
pub struct Frame {
    pub buffer: Box<dyn DmaBuffer>,
    pub info: FrameInfo,
}

/// A frame that did not complete. `buffer` is the Rx buffer, back in the CPU's hands, when the
/// DMA had to be reset; `None` when it is still armed for the next frame start.
pub struct FrameFault {
    pub error: DriverError,
    pub buffer: Option<Box<dyn DmaBuffer>>,
}

impl std::fmt::Debug for FrameFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameFault")
            .field("error", &self.error)
            .field("buffer_returned", &self.buffer.is_some())
            .finish()
    }
}

/// Fault and health counters since open.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverCounters {
    pub frames: u64,
    pub timeouts: u64,
    pub dma_errors: u64,
    pub dma_resets: u64,
    pub core_errors: u64,
    pub short_transfers: u64,
    pub missed_interrupts: u64,
    pub clipped_frames: u64,
    pub watchdog_kicks: u64,
}

pub struct Board {
    core: Box<dyn RegisterBlock>,
    dma: Box<dyn RegisterBlock>,
    irq: Box<dyn Interrupt>,
    sivers: Sivers,
    tx_buffer: Box<dyn DmaBuffer>,
    armed_rx: Option<Box<dyn DmaBuffer>>,
    /// Physical address of the Tx burst of the armed frame.
    armed_tx_phys: u64,
    /// When the armed Rx transfer was started: a frame must complete within the wait timeout of
    /// it, however many error interrupts arrive meanwhile.
    armed_at: Instant,
    identity: BoardIdentity,
    frame_bytes: usize,
    last_irq_count: Option<u32>,
    /// The counter of the last frame delivered: a completion must be newer.
    last_frame_counter: u64,
    symbols_per_frame: u32,
    counters: DriverCounters,
    clock: BoardClockMap,
}

/// How long the self-clearing DMA reset bit may take before the reset counts as stuck (the IP
/// needs a few clocks; an emulation in another process needs to be scheduled).
const RESET_TIMEOUT: Duration = Duration::from_millis(20);

impl Board {
    /// Opens the board: checks the bitstream and the Sivers chip, resets the core and the DMA.
    /// RF stays off.
    pub fn open(parts: BoardParts) -> Result<Board, DriverError> {
        let BoardParts { core, dma, irq, spi, tx_buffer } = parts;
        let id = core.read32(core::ID);
        if id != core::ID_VALUE {
            return Err(DriverError::WrongBitstream { expected: core::ID_VALUE, found: id });
        }
        let version = core.read32(core::VERSION);
        let (major, minor) = ((version >> 16) as u16, version as u16);
        if major != core::VERSION_MAJOR || minor < core::VERSION_MINOR_FRAME_LATCH {
            return Err(DriverError::WrongVersion {
                expected_major: core::VERSION_MAJOR,
                found_major: major,
                found_minor: minor,
            });
        }
        let mut sivers = Sivers::new(spi);
        let chip_id = sivers.verify_chip()?;
        let temperature_c = sivers.temperature_c()?;
        let mut board = Board {
            core,
            dma,
            irq,
            sivers,
            tx_buffer,
            armed_rx: None,
            armed_tx_phys: 0,
            armed_at: Instant::now(),
            identity: BoardIdentity { core_version: version, chip_id, temperature_c },
            frame_bytes: 0,
            last_irq_count: None,
            last_frame_counter: 0,
            symbols_per_frame: 0,
            counters: DriverCounters::default(),
            clock: BoardClockMap::default(),
        };
        board.core.write32(core::CONTROL, core::CONTROL_SOFT_RESET);
        board.reset_dma()?;
        info!(
            core_version = format!("{major}.{minor}"),
            chip_id = format!("{chip_id:#010x}"),
            temperature_c,
            "board opened"
        );
        Ok(board)
    }

    pub fn identity(&self) -> BoardIdentity {
        self.identity
    }

    /// The free-running board clock, ns (BOARD_TIME).
    pub fn board_time_ns(&self) -> u64 {
        read64(&*self.core, core::BOARD_TIME_LO, core::BOARD_TIME_HI)
    }

    /// Bring-up check of the Sivers beam-weight tables: writes a pattern that sets every code
    /// of every element word (both 6-bit components run through all 64 codes across the
    /// vectors) into all 64 vectors of both tables, and reads each back ([`Sivers::program_beams`]
    /// compares every word). [`Board::configure`] reprograms the tables afterwards. Returns the
    /// element words verified.
    pub fn check_beam_tables(&mut self) -> Result<usize, DriverError> {
        use rascene_proto::regmap::sivers as reg;
        let vectors: Vec<BeamWeights> = (0..reg::AWV_VECTORS)
            .map(|v| {
                std::array::from_fn(|e| {
                    let (i, q) = ((v + e) % 64, (v * 3 + e * 5) % 64);
                    rascene_proto::Complex32::new(reg::weight_value(i as u16), reg::weight_value(q as u16))
                })
            })
            .collect();
        for table in [BeamTable::Tx, BeamTable::Rx] {
            self.sivers.program_beams(table, &vectors)?;
        }
        Ok(2 * reg::AWV_VECTORS * reg::AWV_ELEMENTS)
    }

    pub fn counters(&self) -> DriverCounters {
        self.counters
    }

    /// How the board clock maps onto the system clock.
    pub fn clock_map(&self) -> ClockMapSummary {
        self.clock.summary()
    }

    /// Bytes of one frame burst in either direction.
    pub fn frame_bytes(&self) -> usize {
        self.frame_bytes
    }

    /// Reads the Sivers die temperature.
    pub fn temperature_c(&mut self) -> Result<f64, DriverError> {
        self.sivers.temperature_c()
    }

    /// Programs numerology, beam tables and sequencer; every table is read back and compared.
    pub fn configure(&mut self, config: &BoardConfig) -> Result<(), DriverError> {
        let n = &config.numerology;
        n.validate()?;
        config.schedule.validate(n.symbols_per_frame)?;
        let frame_bytes = n.frame_samples() * dma::BYTES_PER_SAMPLE;
        if frame_bytes > dma::MAX_LENGTH_BYTES {
            return Err(rascene_proto::ConfigError::invalid(
                "numerology",
                format!("a frame burst of {frame_bytes} bytes exceeds the DMA's {} bytes", dma::MAX_LENGTH_BYTES),
            )
            .into());
        }
        if self.tx_buffer.len() < frame_bytes {
            return Err(DriverError::BufferTooSmall { have: self.tx_buffer.len(), need: frame_bytes });
        }
        self.frame_bytes = frame_bytes;
        self.symbols_per_frame = n.symbols_per_frame as u32;

        let mut tx_beams = config.schedule.tx_beams();
        let comm_beam_index = tx_beams.len();
        let minor = self.identity.core_version as u16;
        if let Some(weights) = config.comm_beam {
            if minor < core::VERSION_MINOR_COMM {
                return Err(DriverError::NoCommStream { found_major: core::VERSION_MAJOR, found_minor: minor });
            }
            tx_beams.push(weights);
        }
        self.sivers.program_beams(BeamTable::Tx, &tx_beams)?;
        self.sivers.program_beams(BeamTable::Rx, &config.schedule.rx_beams())?;

        let c = &self.core;
        c.write32(core::FRAME_PERIOD, n.frame_period_ticks() as u32);
        c.write32(core::SYMBOLS_PER_FRAME, n.symbols_per_frame as u32);
        c.write32(core::FFT_SIZE, n.fft_size as u32);
        c.write32(core::CP_LEN, n.cyclic_prefix as u32);
        let timeout_us = (config.watchdog_timeout.as_micros() as u64)
            .clamp(core::WATCHDOG_TIMEOUT_MIN_US as u64, core::WATCHDOG_TIMEOUT_MAX_US as u64);
        c.write32(core::WATCHDOG_TIMEOUT_US, timeout_us as u32);
        for (symbol, entry) in config.schedule.sequence().iter().enumerate() {
            for (word, value) in entry.to_words().into_iter().enumerate() {
                let offset = core::sequencer_word(symbol, word);
                c.write32(offset, value);
                let read = c.read32(offset);
                if read != value {
                    return Err(DriverError::SequencerVerify { symbol, word, wrote: value, read });
                }
            }
        }
        if config.comm_beam.is_some() {
            c.write32(core::COMM_BEAM, core::comm_beam_word(comm_beam_index as u8, u16::MAX));
            c.write32(core::COMM_CONTROL, core::COMM_CONTROL_ENABLE);
        } else if minor >= core::VERSION_MINOR_COMM {
            c.write32(core::COMM_CONTROL, 0);
        }
        c.write32(core::IRQ_ENABLE, core::IRQ_FRAME_DONE | core::IRQ_ERROR);
        debug!(frame_bytes, comm = config.comm_beam.is_some(), "board configured");
        Ok(())
    }

    /// The Tx burst the board sends every frame. Write it before [`Board::start`]; the driver
    /// re-sends it each frame.
    pub fn tx_samples_mut(&mut self) -> &mut [u8] {
        let n = self.frame_bytes;
        &mut self.tx_buffer.as_mut_slice()[..n]
    }

    /// Starts the frame trigger, with RF on if `rf` (else the receiver digitises noise only).
    pub fn start(&mut self, rf: bool) -> Result<(), DriverError> {
        self.tx_buffer.sync_for_device(0, self.frame_bytes).map_err(DriverError::Sync)?;
        let c = &self.core;
        c.write32(core::ERROR, u32::MAX);
        c.write32(core::IRQ_STATUS, u32::MAX);
        self.irq.set_enabled(true).map_err(DriverError::Interrupt)?;
        let control = core::CONTROL_ENABLE | if rf { core::CONTROL_RF_ENABLE } else { 0 };
        c.write32(core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
        c.write32(core::CONTROL, control);
        let error = c.read32(core::ERROR);
        if error & core::ERROR_CONFIG != 0 {
            c.write32(core::CONTROL, 0);
            return Err(DriverError::ConfigRefused { error });
        }
        info!(rf, "frame trigger started");
        Ok(())
    }

    /// Restarts the FPGA's RF watchdog. Call only from a healthy acquisition path.
    pub fn kick_watchdog(&mut self) {
        self.core.write32(core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
        self.counters.watchdog_kicks += 1;
    }

    pub fn rf_on(&self) -> bool {
        self.core.read32(core::STATUS) & core::STATUS_RF_ON != 0
    }

    /// Turns RF back on after the watchdog turned it off: clears the latched expiry and writes
    /// RF_ENABLE 0 then 1, as the register map requires.
    pub fn reenable_rf(&mut self) {
        let control = self.core.read32(core::CONTROL);
        self.core.write32(core::ERROR, core::ERROR_WATCHDOG);
        self.core.write32(core::CONTROL, control & !core::CONTROL_RF_ENABLE);
        self.core.write32(core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
        self.core.write32(core::CONTROL, control | core::CONTROL_RF_ENABLE);
    }

    /// Turns RF off and keeps the frame trigger running.
    pub fn rf_off(&mut self) {
        let control = self.core.read32(core::CONTROL);
        self.core.write32(core::CONTROL, control & !core::CONTROL_RF_ENABLE);
    }

    /// Stops the frame trigger between frames and leaves RF and the armed transfers as they are:
    /// no sensing burst goes out, the communication stream (which needs RF) goes on. The
    /// watchdog still runs: keep kicking it.
    pub fn pause_trigger(&mut self) {
        let control = self.core.read32(core::CONTROL);
        self.core.write32(core::CONTROL, control & !core::CONTROL_ENABLE);
    }

    /// Starts the trigger again after [`Board::pause_trigger`]; the armed frame is the next one,
    /// and its timeout counts from now.
    pub fn resume_trigger(&mut self) {
        let control = self.core.read32(core::CONTROL);
        self.armed_at = Instant::now();
        self.core.write32(core::CONTROL, control | core::CONTROL_ENABLE);
    }

    /// Turns RF off, stops the trigger and the DMA.
    pub fn stop(&mut self) {
        self.core.write32(core::CONTROL, 0);
        self.write_dmacr_reset();
        let _ = self.irq.set_enabled(false);
    }

    /// The armed Rx buffer, back in the CPU's hands once [`Board::stop`] has stopped the DMA.
    pub fn take_armed(&mut self) -> Option<Box<dyn DmaBuffer>> {
        self.armed_rx.take()
    }

    pub fn is_armed(&self) -> bool {
        self.armed_rx.is_some()
    }

    /// Hands `rx` to the S2MM channel for the next frame and re-arms MM2S with the board's own
    /// Tx burst ([`Board::tx_samples_mut`]).
    pub fn arm(&mut self, rx: Box<dyn DmaBuffer>) -> Result<(), FrameFault> {
        self.arm_with_burst(rx, None)
    }

    /// [`Board::arm`] with the next frame's Tx burst in `burst` (a frame burst the caller wrote
    /// and synced for the device), or the board's own with `None`. The caller must not touch
    /// `burst` until this frame has completed or faulted: the core reads it at the frame start.
    pub fn arm_with_burst(
        &mut self,
        mut rx: Box<dyn DmaBuffer>,
        burst: Option<&dyn DmaBuffer>,
    ) -> Result<(), FrameFault> {
        if let Some(b) = burst {
            if b.len() < self.frame_bytes {
                let have = b.len();
                return Err(FrameFault {
                    error: DriverError::BufferTooSmall { have, need: self.frame_bytes },
                    buffer: Some(rx),
                });
            }
        }
        if self.armed_rx.is_some() {
            // Only one direct-mode transfer can be outstanding; keep the armed one.
            return Err(FrameFault { error: DriverError::NotArmed, buffer: Some(rx) });
        }
        if rx.len() < self.frame_bytes {
            let have = rx.len();
            return Err(FrameFault {
                error: DriverError::BufferTooSmall { have, need: self.frame_bytes },
                buffer: Some(rx),
            });
        }
        // Write back nothing stale over what the device is about to write.
        if let Err(e) = rx.sync_for_device(0, self.frame_bytes) {
            return Err(FrameFault { error: DriverError::Sync(e), buffer: Some(rx) });
        }
        self.armed_tx_phys = burst.map_or(self.tx_buffer.phys_addr(), |b| b.phys_addr());
        self.start_tx();
        start_channel(&*self.dma, &S2MM, rx.phys_addr(), self.frame_bytes as u32);
        self.armed_rx = Some(rx);
        self.armed_at = Instant::now();
        Ok(())
    }

    /// Waits for the armed frame. Faults are counted; after a DMA error, a timeout or a short
    /// transfer the DMA is reset and the buffer comes back in the fault.
    pub fn wait_frame(&mut self, timeout: Duration) -> Result<Frame, FrameFault> {
        if self.armed_rx.is_none() {
            return Err(FrameFault { error: DriverError::NotArmed, buffer: None });
        }
        let result = self.wait_frame_inner(timeout);
        if let Err(e) = self.irq.set_enabled(true) {
            warn!("cannot re-enable the interrupt: {e}");
        }
        result
    }

    fn wait_frame_inner(&mut self, timeout: Duration) -> Result<Frame, FrameFault> {
        let remaining = timeout.saturating_sub(self.armed_at.elapsed());
        let count = match self.irq.wait(remaining) {
            Ok(Some(count)) => count,
            Ok(None) => {
                self.counters.timeouts += 1;
                return Err(self.reset_and_return(DriverError::Timeout(timeout)));
            }
            Err(e) => return Err(self.reset_and_return(DriverError::Interrupt(e))),
        };
        let missed = match self.last_irq_count {
            Some(last) => count.wrapping_sub(last).saturating_sub(1),
            None => 0,
        };
        self.last_irq_count = Some(count);
        self.counters.missed_interrupts += missed as u64;

        let c = &self.core;
        let irq_status = c.read32(core::IRQ_STATUS);
        c.write32(core::IRQ_STATUS, irq_status);
        if irq_status & core::IRQ_ERROR != 0 {
            let error = c.read32(core::ERROR);
            c.write32(core::ERROR, error);
            if irq_status & core::IRQ_FRAME_DONE == 0 {
                // The core skipped a frame start. Our Rx transfer should still be waiting for the
                // next one; if it ended or died instead, or has waited too long, it holds no frame.
                self.counters.core_errors += 1;
                let s2mm = self.dma.read32(S2MM.status);
                if s2mm & (dma::DMASR_IDLE | dma::DMASR_HALTED) != 0 {
                    return Err(self.reset_and_return(DriverError::CoreError { error }));
                }
                if self.armed_at.elapsed() >= timeout {
                    self.counters.timeouts += 1;
                    return Err(self.reset_and_return(DriverError::Timeout(timeout)));
                }
                self.rearm_tx_if_idle();
                return Err(FrameFault { error: DriverError::CoreError { error }, buffer: None });
            }
            warn!(error = format!("{error:#x}"), "core error alongside a completed frame");
        }
        if irq_status & core::IRQ_FRAME_DONE == 0 {
            // A spurious wake-up: nothing completed, the transfer is still armed.
            return Err(FrameFault { error: DriverError::CoreError { error: 0 }, buffer: None });
        }

        for (channel, regs) in [("S2MM", &S2MM), ("MM2S", &MM2S)] {
            let status = self.dma.read32(regs.status);
            if status & dma::DMASR_ERRORS != 0 {
                self.counters.dma_errors += 1;
                return Err(self.reset_and_return(DriverError::Dma { channel, status }));
            }
        }
        let s2mm_status = self.dma.read32(S2MM.status);
        let frame_counter = read64(&**c, core::DONE_FRAME_COUNT_LO, core::DONE_FRAME_COUNT_HI);
        if s2mm_status & dma::DMASR_IDLE == 0 || frame_counter <= self.last_frame_counter {
            // FRAME_DONE that our transfer did not see through (it is still running), or the
            // latch of a frame already delivered: the buffer does not hold a new frame. One that
            // is still running stays armed for the next frame start; an idle one is reset.
            self.counters.core_errors += 1;
            let error = DriverError::StaleCompletion {
                counter: frame_counter,
                last: self.last_frame_counter,
                status: s2mm_status,
            };
            if s2mm_status & dma::DMASR_IDLE == 0 {
                warn!("{error}");
                return Err(FrameFault { error, buffer: None });
            }
            return Err(self.reset_and_return(error));
        }
        let received = self.dma.read32(S2MM.length) as usize;
        self.dma.write32(S2MM.status, dma::DMASR_IRQS);
        self.dma.write32(MM2S.status, dma::DMASR_IRQS);
        if received != self.frame_bytes {
            self.counters.short_transfers += 1;
            return Err(self.reset_and_return(DriverError::ShortTransfer { expected: self.frame_bytes, received }));
        }

        let hw_timestamp_ns = read64(&**c, core::DONE_TIMESTAMP_LO, core::DONE_TIMESTAMP_HI);
        let rf_symbols = c.read32(core::DONE_RF_SYMBOLS).min(self.symbols_per_frame);
        // The system clock on both sides of the read that latches the board clock (LO latches HI).
        let sys_before_ns = unix_time_ns();
        let board_low = c.read32(core::BOARD_TIME_LO) as u64;
        let sys_after_ns = unix_time_ns();
        let board_ns = board_low | ((c.read32(core::BOARD_TIME_HI) as u64) << 32);
        self.clock.observe(ClockReading { sys_before_ns, board_ns, sys_after_ns });
        let sys_timestamp_ns = self.clock.system_ns(hw_timestamp_ns);
        let clipped_samples = c.read32(core::ADC_CLIP_COUNT);

        let mut buffer = self.armed_rx.take().expect("checked armed above");
        if let Err(e) = buffer.sync_for_cpu(0, self.frame_bytes) {
            return Err(FrameFault { error: DriverError::Sync(e), buffer: Some(buffer) });
        }
        self.last_frame_counter = frame_counter;
        self.counters.frames += 1;
        if clipped_samples > 0 {
            self.counters.clipped_frames += 1;
        }
        Ok(Frame {
            buffer,
            info: FrameInfo {
                frame_counter,
                hw_timestamp_ns,
                sys_timestamp_ns,
                clock_settled: self.clock.settled(),
                clipped_samples,
                missed_interrupts: missed,
                symbols: self.symbols_per_frame,
                rf_symbols,
            },
        })
    }

    fn rearm_tx_if_idle(&mut self) {
        let status = self.dma.read32(dma::MM2S_DMASR);
        if status & (dma::DMASR_IDLE | dma::DMASR_HALTED) != 0 {
            self.start_tx();
        }
    }

    /// Starts MM2S on the armed Tx burst.
    fn start_tx(&self) {
        start_channel(&*self.dma, &MM2S, self.armed_tx_phys, self.frame_bytes as u32);
    }

    fn reset_and_return(&mut self, error: DriverError) -> FrameFault {
        warn!("{error}; resetting the DMA");
        if let Err(e) = self.reset_dma() {
            warn!("{e}");
        }
        FrameFault { error, buffer: self.armed_rx.take() }
    }

    fn write_dmacr_reset(&self) {
        // The reset bit of either channel resets the whole AXI DMA.
        self.dma.write32(dma::MM2S_DMACR, dma::DMACR_RESET);
    }

    fn reset_dma(&mut self) -> Result<(), DriverError> {
        self.counters.dma_resets += 1;
        self.write_dmacr_reset();
        let started = Instant::now();
        loop {
            let busy = (self.dma.read32(dma::MM2S_DMACR) | self.dma.read32(dma::S2MM_DMACR)) & dma::DMACR_RESET;
            if busy == 0 {
                return Ok(());
            }
            if started.elapsed() > RESET_TIMEOUT {
                return Err(DriverError::ResetStuck);
            }
            std::thread::yield_now();
        }
    }
}

impl Drop for Board {
    fn drop(&mut self) {
        // RF first: whatever else fails below, the radio must be silent.
        self.rf_off();
        self.stop();
        info!("board closed, RF off");
    }
}

/// The registers of one AXI DMA channel.
struct DmaChannel {
    control: usize,
    status: usize,
    address: usize,
    address_msb: usize,
    length: usize,
}

const MM2S: DmaChannel = DmaChannel {
    control: dma::MM2S_DMACR,
    status: dma::MM2S_DMASR,
    address: dma::MM2S_SA,
    address_msb: dma::MM2S_SA_MSB,
    length: dma::MM2S_LENGTH,
};

const S2MM: DmaChannel = DmaChannel {
    control: dma::S2MM_DMACR,
    status: dma::S2MM_DMASR,
    address: dma::S2MM_DA,
    address_msb: dma::S2MM_DA_MSB,
    length: dma::S2MM_LENGTH,
};

/// PG021 direct-mode start: clear interrupts, run with interrupts on, address, LENGTH last.
fn start_channel(regs: &dyn RegisterBlock, channel: &DmaChannel, phys: u64, length: u32) {
    regs.write32(channel.status, dma::DMASR_IRQS);
    regs.write32(channel.control, dma::DMACR_RUN);
    regs.write32(channel.address, phys as u32);
    regs.write32(channel.address_msb, (phys >> 32) as u32);
    regs.write32(channel.length, length);
}

/// Reads a LO/HI register pair; reading LO latches HI.
fn read64(regs: &dyn RegisterBlock, lo: usize, hi: usize) -> u64 {
    let low = regs.read32(lo) as u64;
    low | ((regs.read32(hi) as u64) << 32)
}
