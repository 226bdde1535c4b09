//! The sensing core's registers, the UIO interrupt and the register-access helpers.

use super::*;

/// generic-uio interrupt state of the core's line.
pub(super) struct UioInterrupt {
    /// Unmasked: the next assertion of the line counts and masks it.
    pub(super) enabled: bool,
    pub(super) count: u32,
    /// The count the (single) reader last returned.
    pub(super) seen: u32,
}

pub(super) struct CoreRegisters {
    pub(super) enable: bool,
    pub(super) rf_enable: bool,
    pub(super) error: u32,
    pub(super) irq_status: u32,
    pub(super) irq_enable: u32,
    pub(super) frame_period: u32,
    pub(super) symbols_per_frame: u32,
    pub(super) fft_size: u32,
    pub(super) cp_len: u32,
    pub(super) watchdog_timeout_us: u32,
    /// Last kick (or RF_ENABLE) while the watchdog runs; None when it does not.
    pub(super) watchdog_started: Option<Instant>,
    pub(super) watchdog_expired: bool,
    pub(super) frame_count: u64,
    pub(super) frame_timestamp_ns: u64,
    pub(super) frame_count_hi_latch: u32,
    pub(super) frame_timestamp_hi_latch: u32,
    pub(super) board_time_hi_latch: u32,
    pub(super) adc_clip_count: u32,
    pub(super) adc_clipped: bool,
    pub(super) frames_dropped: u32,
    pub(super) frame_active: bool,
    pub(super) sequencer: Vec<[u32; 2]>,
    pub(super) comm_control: u32,
    pub(super) comm_beam: u32,
    pub(super) comm_symbols: u64,
    pub(super) comm_symbols_hi_latch: u32,
    /// STATUS.COMM_ACTIVE: the stream is airing (a symbol is on air or the next follows at once).
    pub(super) comm_active: bool,
    /// Board time of the next frame start while the trigger runs.
    pub(super) next_frame_ticks: u64,
    /// The completed frame (DONE_*): latched with FRAME_DONE from the frame start it belongs to.
    pub(super) done_frame_count: u64,
    pub(super) done_timestamp_ns: u64,
    pub(super) done_rf_symbols: u32,
    pub(super) done_frame_count_hi_latch: u32,
    pub(super) done_timestamp_hi_latch: u32,
}

impl CoreRegisters {
    pub(super) fn new(numerology: &OfdmNumerology) -> CoreRegisters {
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

    pub(super) fn rf_on(&self) -> bool {
        self.rf_enable && !self.watchdog_expired
    }

    pub(super) fn watchdog_deadline(&self) -> Option<Instant> {
        self.watchdog_started.map(|t| t + Duration::from_micros(self.watchdog_timeout_us as u64))
    }

    /// The frame shape the registers describe, or the reason the core refuses it.
    pub(super) fn frame_shape(&self) -> Option<FrameShape> {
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
    pub(super) fn comm_symbol_shape(&self) -> Option<(usize, usize)> {
        let (fft_size, cp_len) = (self.fft_size as usize, self.cp_len as usize);
        ((64..=8192).contains(&fft_size) && fft_size.is_power_of_two() && cp_len < fft_size)
            .then_some((fft_size, cp_len))
    }
}

pub(super) fn masked(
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
pub(super) fn latch_low(value: u64, hi_latch: &mut u32) -> u32 {
    *hi_latch = (value >> 32) as u32;
    value as u32
}

/// (entry, word) of a sequencer-table offset.
pub(super) fn sequencer_slot(offset: usize) -> Option<(usize, usize)> {
    let relative = offset.checked_sub(regs::SEQUENCER_TABLE)?;
    let entry = relative / regs::SEQUENCER_ENTRY_BYTES;
    (entry < regs::SEQUENCER_TABLE_ENTRIES).then_some((entry, (relative % regs::SEQUENCER_ENTRY_BYTES) / 4))
}

pub(super) fn check_offset(device: Device, offset: usize) {
    let size = match device {
        Device::Core => regs::MAP_SIZE,
        Device::Dma | Device::CommDma => dma::MAP_SIZE,
    };
    assert!(
        offset.is_multiple_of(4) && offset < size,
        "bus error: {device:?} offset {offset:#x} (map of {size:#x} bytes, 4-byte aligned)"
    );
}
