//! The board's state under its lock: register accesses, the frame trigger, the watchdog, faults and the ground truth of recent frames.

use super::*;

pub(super) struct BoardState {
    pub(super) core: CoreRegisters,
    pub(super) mm2s: DmaChannel,
    pub(super) s2mm: DmaChannel,
    /// The MM2S channel of `rascene-comm-dma`.
    pub(super) comm_dma: DmaChannel,
    pub(super) regions: DmaAddressSpace,
    pub(super) chip: SiversChip,
    pub(super) clock: BoardClock,
    pub(super) uio: UioInterrupt,
    pub(super) scene: Arc<Scene>,
    pub(super) scene_generation: u64,
    pub(super) frames_started: u64,
    /// The last few frame starts, for [`SimBoard::ground_truth`].
    pub(super) recent_frames: std::collections::VecDeque<RecentFrame>,
    /// DMA transfer generations (MM2S, S2MM) seen by the last frame start: in Fast pacing a frame
    /// starts early only for transfers armed since then, so transfers a frame start left in place
    /// (a refused frame, a short S2MM) wait for the real period instead of retriggering at once.
    pub(super) generations_at_last_start: (u64, u64),
    /// In Fast pacing, the software is waited for until one frame period after the last frame's
    /// burst completed (the synthesis can take longer than a period): a frame start that finds
    /// the DMA not re-armed before then is not "the period passed" but "the board computed".
    pub(super) software_deadline: Option<Instant>,
    /// Injected frame faults, oldest first ([`SimBoard::inject`]).
    pub(super) pending_faults: std::collections::VecDeque<Fault>,
    /// Injected communication faults, oldest first: each hits the next transfer started.
    pub(super) pending_comm_faults: std::collections::VecDeque<Fault>,
    /// A frame start is waiting for the stream to yield (the symbol on air to end).
    pub(super) frame_request: bool,
    /// The (transfer generation, COMM_BEAM word) ERROR.COMM_BEAM was last raised for.
    pub(super) comm_beam_error_for: Option<(u64, u32)>,
    /// Communication symbols aired since the board was created (not cleared by reset).
    pub(super) comm_symbols_total: u64,
    /// The peer's statistics as of the last aired symbol or received sensing burst, when a
    /// peer listens.
    pub(super) peer_stats: Option<PeerStats>,
    /// Radiated sensing bursts waiting for the peer (board thread to communication thread), at
    /// most [`SENSING_QUEUE_BURSTS`].
    pub(super) sensing_queue: std::collections::VecDeque<SensingBurst>,
    /// Received bursts' buffers, for the next frames.
    pub(super) sensing_pool: Vec<SensingBurst>,
    /// Sensing bursts queued for the peer, and received by it, since the board was created.
    pub(super) sensing_bursts_queued: u64,
    pub(super) sensing_bursts_received: u64,
    pub(super) shutdown: bool,
    /// Set when a change may fire the interrupt or move a deadline of the board thread.
    pub(super) irq_changed: bool,
    pub(super) trigger_changed: bool,
    /// Set when a change may let the communication stream air (or stop it).
    pub(super) comm_changed: bool,
}

impl BoardState {
    pub(super) fn raise_error(&mut self, bit: u32) {
        self.core.error |= bit;
        self.core.irq_status |= regs::IRQ_ERROR;
        self.update_interrupt();
    }

    /// Level interrupt through generic-uio: an asserted line while unmasked counts once and
    /// masks itself.
    pub(super) fn update_interrupt(&mut self) {
        if self.uio.enabled && self.core.irq_status & self.core.irq_enable != 0 {
            self.uio.enabled = false;
            self.uio.count = self.uio.count.wrapping_add(1);
            self.irq_changed = true;
        }
    }

    pub(super) fn service_watchdog(&mut self, now: Instant) {
        if let Some(deadline) = self.core.watchdog_deadline() {
            if now >= deadline {
                self.core.watchdog_started = None;
                self.core.watchdog_expired = true;
                tracing::warn!("simulated watchdog expired: RF off");
                self.raise_error(regs::ERROR_WATCHDOG);
            }
        }
    }

    pub(super) fn soft_reset(&mut self, now: Instant) {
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
        self.software_deadline = None;
        self.core.comm_control = 0;
        self.core.comm_symbols = 0;
    }

    pub(super) fn stop_trigger(&mut self, now: Instant) {
        if self.core.enable {
            let t = self.clock.ticks(now);
            self.clock.reanchor(t, now);
            self.clock.cap_ticks = None;
        }
        self.core.enable = false;
        self.trigger_changed = true;
    }

    pub(super) fn write_control(&mut self, value: u32, now: Instant) {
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

    pub(super) fn read_core(&mut self, offset: usize, now: Instant, config: &BoardConstants) -> u32 {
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

    pub(super) fn write_core(&mut self, offset: usize, value: u32, now: Instant) {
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

    pub(super) fn read_dma(&self, offset: usize) -> u32 {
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

    pub(super) fn write_dma(&mut self, offset: usize, value: u32) {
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

    pub(super) fn read_comm_dma(&self, offset: usize) -> u32 {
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

    pub(super) fn write_comm_dma(&mut self, offset: usize, value: u32) {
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
    pub(super) fn check_comm_beam(&mut self) {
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
    pub(super) fn end_comm_transfer_if_done(&mut self) {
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
    pub(super) fn comm_plan(&mut self) -> Option<CommJob> {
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

    pub(super) fn next_comm_job(&self) -> Option<CommJob> {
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
    pub(super) fn comm_aired(&mut self, job: &CommJob, peer_stats: Option<PeerStats>) {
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

    pub(super) fn frame_due(&self, now: Instant, pacing: Pacing) -> bool {
        if !self.core.enable {
            return false;
        }
        // A stuck S2MM (no TLAST) takes no burst: with only MM2S re-armed, an early start would
        // skip frame after frame at once; it waits for the real period, as on the device.
        let armed = self.mm2s.transfer.is_some()
            && self.s2mm.transfer.as_ref().is_some_and(|t| !t.stuck)
            && (self.mm2s.generation, self.s2mm.generation) != self.generations_at_last_start;
        (pacing == Pacing::Fast && armed) || now >= self.period_start(pacing)
    }

    /// When the next frame starts without waiting for the DMA to be re-armed: at its period, in
    /// Fast pacing not before the software had a period after the last burst.
    fn period_start(&self, pacing: Pacing) -> Instant {
        let period = self.clock.wall_at(self.core.next_frame_ticks);
        match (pacing, self.software_deadline) {
            (Pacing::Fast, Some(deadline)) => period.max(deadline),
            _ => period,
        }
    }

    /// In Fast pacing: the frame's burst has just completed at `now`.
    pub(super) fn burst_completed(&mut self, now: Instant) {
        let period_ns = self.clock.ns(self.core.frame_period.max(1) as u64);
        self.software_deadline = Some(now + std::time::Duration::from_nanos(period_ns));
    }

    /// The next instant the board thread must look at its state.
    pub(super) fn next_wakeup(&self, now: Instant, pacing: Pacing) -> Instant {
        let mut wake = now + IDLE_POLL;
        if self.core.enable {
            wake = wake.min(self.period_start(pacing));
        }
        if let Some(deadline) = self.core.watchdog_deadline() {
            wake = wake.min(deadline);
        }
        wake
    }

    /// The frame start: counter, timestamp, checks, and the job of the frame if there is one
    /// (with, when a peer listens and the frame radiates, the burst for the peer to fill).
    pub(super) fn begin_frame(&mut self, now: Instant, pacing: Pacing, peer_listens: bool) -> Option<FrameStart> {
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

    pub(super) fn finish_frame(&mut self, start: &FrameStart, clipped: u32) {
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

/// How many recent frame starts [`SimBoard::ground_truth`] can answer for.
pub const GROUND_TRUTH_FRAMES: usize = 16;

/// A frame start remembered for its ground truth.
#[derive(Clone)]
pub(super) struct RecentFrame {
    pub(super) frame_counter: u64,
    pub(super) hw_timestamp_ns: u64,
    pub(super) scene: Arc<Scene>,
}

impl BoardState {
    pub(super) fn remember_frame(&mut self) {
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
    pub(super) fn scene_for_frame(&mut self) -> (Arc<Scene>, u64) {
        if self.scene.is_moving() {
            self.scene_generation += 1;
            let at = self.scene.at_time(self.core.frame_timestamp_ns as f64 * 1e-9);
            return (Arc::new(at), self.scene_generation);
        }
        (Arc::clone(&self.scene), self.scene_generation)
    }
}
