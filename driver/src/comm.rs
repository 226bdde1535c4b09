//! The communication stream (register map 1.1): payload symbols aired between sensing bursts
//! from the `rascene-comm-dma` MM2S channel, through the beam [`crate::Board::configure`] set.
//!
//! [`CommTx`] is used by one thread (the daemon's Tx thread) while [`crate::Board`] is used by
//! the acquisition thread: the two share no register block. It owns two buffers: software fills
//! one while the other is on air, and one transfer is outstanding at a time (direct mode).
//! Completion is polled (the DMA's interrupt lines are not routed to software); a completed
//! transfer has been aired whole. On a DMA error the core's COMM_SYMBOLS counter says exactly
//! how many of the transfer's symbols were aired, so the caller can send the rest again.

use std::time::Instant;

use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::regmap::{core, dma};
use tracing::{info, warn};

use crate::backend::{DmaBuffer, RegisterBlock};
use crate::error::DriverError;

/// What the communication stream needs from a platform.
pub struct CommParts {
    /// A second mapping of the sensing core (its COMM_SYMBOLS counter).
    pub core: Box<dyn RegisterBlock>,
    /// The MM2S-only AXI DMA `rascene-comm-dma`.
    pub dma: Box<dyn RegisterBlock>,
    /// `rascene-comm0` and `rascene-comm1`.
    pub buffers: [Box<dyn DmaBuffer>; 2],
}

/// The state of the outstanding transfer, as [`CommTx::poll`] found it.
#[derive(Debug)]
pub enum CommPoll {
    /// No transfer outstanding.
    Idle,
    /// On air, or paused (RF off, a sensing burst).
    Busy,
    /// Every symbol of `buffer`'s transfer has been aired.
    Done { buffer: usize, symbols: u32 },
    /// The transfer of `buffer` failed after `aired` of its `symbols` symbols; the channel has
    /// been reset and is ready for the next submit.
    Failed { buffer: usize, symbols: u32, aired: u32, error: DriverError },
}

/// Counters of the communication stream since open.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CommCounters {
    pub transfers: u64,
    pub symbols_aired: u64,
    pub dma_errors: u64,
    pub dma_resets: u64,
}

struct InFlight {
    buffer: usize,
    symbols: u32,
    aired_before: u64,
    started: Instant,
}

pub struct CommTx {
    core: Box<dyn RegisterBlock>,
    dma: Box<dyn RegisterBlock>,
    buffers: [Box<dyn DmaBuffer>; 2],
    symbol_bytes: usize,
    in_flight: Option<InFlight>,
    counters: CommCounters,
}

impl CommTx {
    /// Checks that the bitstream has the communication stream (map 1.1 or later) and resets
    /// the channel.
    pub fn open(parts: CommParts, numerology: &OfdmNumerology) -> Result<CommTx, DriverError> {
        let CommParts { core: core_regs, dma: dma_regs, buffers } = parts;
        let id = core_regs.read32(core::ID);
        if id != core::ID_VALUE {
            return Err(DriverError::WrongBitstream { expected: core::ID_VALUE, found: id });
        }
        let version = core_regs.read32(core::VERSION);
        let (major, minor) = ((version >> 16) as u16, version as u16);
        if major != core::VERSION_MAJOR || minor < core::VERSION_MINOR_COMM {
            return Err(DriverError::NoCommStream { found_major: major, found_minor: minor });
        }
        let symbol_bytes = numerology.symbol_len() * dma::BYTES_PER_SAMPLE;
        for b in &buffers {
            if b.len() < symbol_bytes {
                return Err(DriverError::BufferTooSmall { have: b.len(), need: symbol_bytes });
            }
        }
        let mut tx = CommTx {
            core: core_regs,
            dma: dma_regs,
            buffers,
            symbol_bytes,
            in_flight: None,
            counters: CommCounters::default(),
        };
        tx.reset()?;
        info!(symbols_per_buffer = tx.symbols_per_buffer(), "communication stream ready");
        Ok(tx)
    }

    /// Bytes of one symbol, cyclic prefix included.
    pub fn symbol_bytes(&self) -> usize {
        self.symbol_bytes
    }

    /// Whole symbols the smaller buffer holds.
    pub fn symbols_per_buffer(&self) -> usize {
        self.buffers.iter().map(|b| b.len() / self.symbol_bytes).min().unwrap_or(0)
    }

    pub fn counters(&self) -> CommCounters {
        self.counters
    }

    pub fn is_busy(&self) -> bool {
        self.in_flight.is_some()
    }

    /// The first `symbols` symbols of buffer `index`, to fill. Panics if that buffer is on air.
    pub fn buffer_mut(&mut self, index: usize, symbols: usize) -> &mut [u8] {
        assert!(self.in_flight.as_ref().is_none_or(|f| f.buffer != index), "buffer {index} is on air");
        let bytes = symbols * self.symbol_bytes;
        &mut self.buffers[index].as_mut_slice()[..bytes]
    }

    /// Starts airing the first `symbols` symbols of buffer `index`.
    pub fn submit(&mut self, index: usize, symbols: usize) -> Result<(), DriverError> {
        assert!(self.in_flight.is_none(), "one transfer at a time");
        assert!(
            symbols > 0 && symbols <= self.symbols_per_buffer(),
            "{symbols} symbols in a buffer of {}",
            self.symbols_per_buffer()
        );
        let bytes = symbols * self.symbol_bytes;
        self.buffers[index].sync_for_device(0, bytes).map_err(DriverError::Sync)?;
        let aired_before = self.symbols_aired_register();
        let phys = self.buffers[index].phys_addr();
        let d = &self.dma;
        d.write32(dma::MM2S_DMASR, dma::DMASR_IRQS);
        d.write32(dma::MM2S_DMACR, dma::DMACR_RUN);
        d.write32(dma::MM2S_SA, phys as u32);
        d.write32(dma::MM2S_SA_MSB, (phys >> 32) as u32);
        d.write32(dma::MM2S_LENGTH, bytes as u32);
        self.in_flight =
            Some(InFlight { buffer: index, symbols: symbols as u32, aired_before, started: Instant::now() });
        self.counters.transfers += 1;
        Ok(())
    }

    /// Looks at the outstanding transfer.
    pub fn poll(&mut self) -> CommPoll {
        if self.in_flight.is_none() {
            return CommPoll::Idle;
        }
        let status = self.dma.read32(dma::MM2S_DMASR);
        if status & dma::DMASR_ERRORS != 0 {
            let flight = self.in_flight.take().expect("checked above");
            let aired = (self.symbols_aired_register() - flight.aired_before).min(flight.symbols as u64) as u32;
            self.counters.dma_errors += 1;
            self.counters.symbols_aired += aired as u64;
            let error = DriverError::Dma { channel: "communication MM2S", status };
            warn!("{error} after {aired} of {} symbols; resetting the channel", flight.symbols);
            if let Err(e) = self.reset() {
                warn!("{e}");
            }
            return CommPoll::Failed { buffer: flight.buffer, symbols: flight.symbols, aired, error };
        }
        if status & dma::DMASR_IDLE != 0 && status & dma::DMASR_IOC_IRQ != 0 {
            let flight = self.in_flight.take().expect("checked above");
            self.dma.write32(dma::MM2S_DMASR, dma::DMASR_IRQS);
            self.counters.symbols_aired += flight.symbols as u64;
            return CommPoll::Done { buffer: flight.buffer, symbols: flight.symbols };
        }
        CommPoll::Busy
    }

    /// How long the outstanding transfer has been waiting, if any.
    pub fn in_flight_for(&self) -> Option<std::time::Duration> {
        self.in_flight.as_ref().map(|f| f.started.elapsed())
    }

    /// Stops the channel; a transfer on air is abandoned (its aired symbols are counted).
    pub fn stop(&mut self) {
        self.dma.write32(dma::MM2S_DMACR, dma::DMACR_RESET);
        self.in_flight = None;
    }

    fn symbols_aired_register(&self) -> u64 {
        let low = self.core.read32(core::COMM_SYMBOLS_LO) as u64;
        low | ((self.core.read32(core::COMM_SYMBOLS_HI) as u64) << 32)
    }

    fn reset(&mut self) -> Result<(), DriverError> {
        self.counters.dma_resets += 1;
        self.dma.write32(dma::MM2S_DMACR, dma::DMACR_RESET);
        let started = Instant::now();
        while self.dma.read32(dma::MM2S_DMACR) & dma::DMACR_RESET != 0 {
            if started.elapsed() > std::time::Duration::from_millis(20) {
                return Err(DriverError::ResetStuck);
            }
            std::thread::yield_now();
        }
        Ok(())
    }
}

impl Drop for CommTx {
    fn drop(&mut self) {
        self.stop();
    }
}
