//! The AXI DMA channels (PG021 direct mode): S2MM, MM2S and the communication stream's MM2S.

use super::*;

pub(super) struct ArmedTransfer {
    pub(super) memory: Arc<DmaMemory>,
    pub(super) offset: usize,
    pub(super) len: usize,
    /// Waiting for a TLAST that never came: takes no more data until the channel is reset.
    pub(super) stuck: bool,
    /// Communication stream: bytes and symbols aired so far.
    pub(super) consumed: usize,
    pub(super) aired: u64,
    /// Communication stream: an injected error (DMASR bit) after that many symbols.
    pub(super) fault: Option<(u32, u64)>,
}

/// One AXI DMA channel (MM2S or S2MM) in direct register mode.
pub(super) struct DmaChannel {
    pub(super) dmacr: u32,
    pub(super) halted: bool,
    pub(super) idle: bool,
    /// Error and interrupt bits of DMASR.
    pub(super) flags: u32,
    pub(super) address: u64,
    pub(super) length: u32,
    pub(super) transfer: Option<ArmedTransfer>,
    /// Bumped on every reset and start, so that a frame in flight does not complete a transfer
    /// that was replaced under it.
    pub(super) generation: u64,
}

impl DmaChannel {
    pub(super) fn new() -> DmaChannel {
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

    pub(super) fn reset(&mut self) {
        let generation = self.generation + 1;
        *self = DmaChannel::new();
        self.generation = generation;
    }

    pub(super) fn dmasr(&self) -> u32 {
        self.flags | if self.halted { dma::DMASR_HALTED } else { 0 } | if self.idle { dma::DMASR_IDLE } else { 0 }
    }

    pub(super) fn write_dmacr(&mut self, value: u32) {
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
    pub(super) fn start(&mut self, length: u32, space: &DmaAddressSpace) {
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

    pub(super) fn fail(&mut self, error_bit: u32) {
        self.flags |= error_bit | dma::DMASR_ERR_IRQ;
        self.halted = true;
        self.idle = false;
        self.dmacr &= !dma::DMACR_RS;
        self.transfer = None;
    }

    /// The transfer's memory if it holds at least `bytes` (a complete frame).
    pub(super) fn complete_frame(&self, bytes: usize) -> Option<(Arc<DmaMemory>, usize)> {
        self.transfer.as_ref().filter(|t| t.len >= bytes && !t.stuck).map(|t| (Arc::clone(&t.memory), t.offset))
    }

    /// The frame's burst ended without TLAST: the transfer stays open, stuck.
    pub(super) fn stick(&mut self, generation: u64) {
        if self.generation == generation {
            if let Some(t) = self.transfer.as_mut() {
                t.stuck = true;
            }
        }
    }

    pub(super) fn finish(&mut self, generation: u64, bytes: u32) {
        if self.generation == generation && self.transfer.is_some() {
            self.transfer = None;
            self.length = bytes;
            self.idle = true;
            self.flags |= dma::DMASR_IOC_IRQ;
        }
    }
}
