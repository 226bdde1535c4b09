//! A minimal test-side "driver" for the simulated board: just enough register programming to run
//! frames, written from REGISTER_MAP.md (not from the daemon's driver).

#![allow(dead_code)] // each test binary uses its own subset

use std::time::{Duration, Instant};

use rascene_hwsim::{Device, DmaRegion, Pacing, Scene, SimBoard, SimConfig};
use rascene_proto::geometry::ELEMENTS_PER_ARRAY;
use rascene_proto::modulation::{fill_pattern_bytes, qpsk_map, TX_RATED_RMS_CODE};
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::regmap::{core, dma, sivers};
use rascene_proto::schedule::FrameSchedule;
use rascene_proto::Complex32;
use rustfft::FftPlanner;

pub struct Rig {
    pub board: SimBoard,
    pub tx: DmaRegion,
    pub rx: DmaRegion,
    pub numerology: OfdmNumerology,
}

impl Rig {
    pub fn new(config: SimConfig) -> Rig {
        let numerology = config.numerology.clone();
        let board = SimBoard::new(config).expect("valid simulator configuration");
        let burst = burst_bytes(&numerology);
        let tx = board.alloc_dma(burst);
        let rx = board.alloc_dma(burst);
        Rig { board, tx, rx, numerology }
    }

    pub fn fast(scene: Scene) -> Rig {
        Rig::new(SimConfig { pacing: Pacing::Fast, ..SimConfig::new(scene) })
    }

    pub fn core(&self, offset: usize) -> u32 {
        self.board.read32(Device::Core, offset)
    }

    pub fn set_core(&self, offset: usize, value: u32) {
        self.board.write32(Device::Core, offset, value)
    }

    pub fn dma(&self, offset: usize) -> u32 {
        self.board.read32(Device::Dma, offset)
    }

    pub fn set_dma(&self, offset: usize, value: u32) {
        self.board.write32(Device::Dma, offset, value)
    }

    /// Writes the one-hot schedule's beam tables (over SPI) and sequencer entries.
    pub fn program_one_hot(&self) {
        let schedule = FrameSchedule::OneHot;
        for (table, beams) in [(sivers::TX_AWV_TABLE, schedule.tx_beams()), (sivers::RX_AWV_TABLE, schedule.rx_beams())]
        {
            for (vector, weights) in beams.iter().enumerate() {
                let mut tx = sivers::header(sivers::awv_address(table, vector, 0), sivers::CMD_WRITE).to_vec();
                for w in weights {
                    tx.extend_from_slice(&sivers::encode_weight(*w).to_be_bytes());
                }
                let mut rx = vec![0; tx.len()];
                self.board.spi_transfer(&tx, &mut rx);
            }
        }
        for (s, entry) in schedule.sequence().iter().enumerate() {
            let [w0, w1] = entry.to_words();
            self.set_core(core::sequencer_word(s, 0), w0);
            self.set_core(core::sequencer_word(s, 1), w1);
        }
    }

    /// The PG021 start sequence of both channels over the whole Tx and Rx regions.
    pub fn arm(&self) {
        self.arm_both(self.tx.len(), self.rx.len());
    }

    /// The PG021 start sequence of both channels over the first `tx_len` and `rx_len` bytes.
    pub fn arm_both(&self, tx_len: usize, rx_len: usize) {
        self.arm_channel(
            dma::MM2S_DMACR,
            dma::MM2S_DMASR,
            dma::MM2S_SA,
            dma::MM2S_SA_MSB,
            dma::MM2S_LENGTH,
            self.tx.phys_addr(),
            tx_len,
        );
        self.arm_channel(
            dma::S2MM_DMACR,
            dma::S2MM_DMASR,
            dma::S2MM_DA,
            dma::S2MM_DA_MSB,
            dma::S2MM_LENGTH,
            self.rx.phys_addr(),
            rx_len,
        );
    }

    #[allow(clippy::too_many_arguments)]
    pub fn arm_channel(
        &self,
        dmacr: usize,
        dmasr: usize,
        addr: usize,
        addr_msb: usize,
        length: usize,
        phys: u64,
        len: usize,
    ) {
        self.set_dma(dmasr, dma::DMASR_IRQS);
        self.set_dma(dmacr, dma::DMACR_RUN);
        self.set_dma(addr, phys as u32);
        self.set_dma(addr_msb, (phys >> 32) as u32);
        self.set_dma(length, len as u32);
    }

    /// Enables FRAME_DONE and ERROR interrupts and starts the trigger (with RF if asked).
    pub fn start(&self, rf: bool) {
        self.set_core(core::IRQ_ENABLE, core::IRQ_FRAME_DONE | core::IRQ_ERROR);
        let rf_bit = if rf { core::CONTROL_RF_ENABLE } else { 0 };
        self.set_core(core::CONTROL, core::CONTROL_ENABLE | rf_bit);
    }

    /// Waits for the interrupt of a frame, then acknowledges it as a driver does.
    pub fn wait_frame(&self) -> u32 {
        let count = self.board.irq_wait(Duration::from_secs(10)).expect("a frame interrupt within 10 s");
        let status = self.core(core::IRQ_STATUS);
        self.set_core(core::IRQ_STATUS, status);
        self.board.irq_enable(true);
        count
    }

    pub fn write_tx(&self, bytes: &[u8]) {
        assert!(bytes.len() <= self.tx.len());
        // SAFETY: no MM2S transfer is in flight (the test writes the buffer before arming), so
        // the CPU owns the Tx region; the copy stays inside its `len()` bytes.
        unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), self.tx.as_ptr(), bytes.len()) }
    }

    pub fn read_rx(&self) -> Vec<u8> {
        // SAFETY: called after the S2MM transfer completed (FRAME_DONE), so the CPU owns the Rx
        // region; the slice covers exactly its `len()` bytes and is copied out at once.
        unsafe { std::slice::from_raw_parts(self.rx.as_ptr(), self.rx.len()) }.to_vec()
    }
}

pub fn burst_bytes(n: &OfdmNumerology) -> usize {
    n.frame_samples() * dma::BYTES_PER_SAMPLE
}

pub fn samples(bytes: &[u8]) -> Vec<Complex32> {
    bytes
        .chunks_exact(4)
        .map(|b| Complex32::new(i16::from_le_bytes([b[0], b[1]]) as f32, i16::from_le_bytes([b[2], b[3]]) as f32))
        .collect()
}

/// The fill-pattern Tx burst of the daemon's convention: QPSK on the valid subcarriers, scaled to
/// RMS |IQ| = TX_RATED_RMS_CODE, int16 I/Q little-endian, cyclic prefix first.
pub fn fill_pattern_burst(n: &OfdmNumerology) -> Vec<u8> {
    let inverse = FftPlanner::<f32>::new().plan_fft_inverse(n.fft_size);
    let mut bytes = Vec::with_capacity(burst_bytes(n));
    let mut payload = vec![0u8; n.qpsk_bytes_per_symbol()];
    let mut symbols = vec![Complex32::new(0.0, 0.0); n.valid_subcarriers];
    for s in 0..n.symbols_per_frame {
        fill_pattern_bytes(s, &mut payload);
        qpsk_map(&payload, &mut symbols);
        let mut time = vec![Complex32::new(0.0, 0.0); n.fft_size];
        for (i, x) in symbols.iter().enumerate() {
            time[n.fft_bin(i)] = *x;
        }
        inverse.process(&mut time);
        let rms = (time.iter().map(|x| x.norm_sqr()).sum::<f32>() / n.fft_size as f32).sqrt();
        let scale = TX_RATED_RMS_CODE / rms;
        let cp_start = n.fft_size - n.cyclic_prefix;
        for x in time[cp_start..].iter().chain(&time) {
            bytes.extend_from_slice(&((x.re * scale).round() as i16).to_le_bytes());
            bytes.extend_from_slice(&((x.im * scale).round() as i16).to_le_bytes());
        }
    }
    bytes
}

// ---------------------------------------------------------------------------------------------
// The communication stream and the peer

/// A comm DMA register read.
pub fn comm(board: &SimBoard, offset: usize) -> u32 {
    board.read32(Device::CommDma, offset)
}

pub fn set_comm(board: &SimBoard, offset: usize, value: u32) {
    board.write32(Device::CommDma, offset, value)
}

/// The PG021 start sequence on the comm DMA's MM2S channel.
pub fn arm_comm(board: &SimBoard, phys: u64, len: usize) {
    set_comm(board, dma::MM2S_DMASR, dma::DMASR_IRQS);
    set_comm(board, dma::MM2S_DMACR, dma::DMACR_RUN);
    set_comm(board, dma::MM2S_SA, phys as u32);
    set_comm(board, dma::MM2S_SA_MSB, (phys >> 32) as u32);
    set_comm(board, dma::MM2S_LENGTH, len as u32);
}

/// Polls MM2S_DMASR until the transfer completes or fails (kicking the watchdog); its value.
pub fn wait_comm(board: &SimBoard, timeout: Duration) -> u32 {
    let deadline = Instant::now() + timeout;
    loop {
        let sr = comm(board, dma::MM2S_DMASR);
        if sr & (dma::DMASR_IDLE | dma::DMASR_ERRORS) != 0 {
            return sr;
        }
        assert!(Instant::now() < deadline, "the comm transfer did not end within {timeout:?}: DMASR {sr:#x}");
        board.write32(Device::Core, core::WATCHDOG_KICK, core::WATCHDOG_KICK_MAGIC);
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// Writes Tx beam-weight vector `vector` over SPI.
pub fn program_tx_vector(board: &SimBoard, vector: usize, weights: &[Complex32; ELEMENTS_PER_ARRAY]) {
    let mut tx = sivers::header(sivers::awv_address(sivers::TX_AWV_TABLE, vector, 0), sivers::CMD_WRITE).to_vec();
    for w in weights {
        tx.extend_from_slice(&sivers::encode_weight(*w).to_be_bytes());
    }
    let mut rx = vec![0; tx.len()];
    board.spi_transfer(&tx, &mut rx);
}

pub fn write_region(region: &DmaRegion, bytes: &[u8]) {
    assert!(bytes.len() <= region.len());
    // SAFETY: no transfer over the region is in flight (written before arming), so the CPU
    // owns it; the copy stays inside its `len()` bytes.
    unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), region.as_ptr(), bytes.len()) }
}

/// A packet as the test sent it.
#[derive(Debug, Clone, PartialEq)]
pub struct Sent {
    pub stream_id: u16,
    pub sequence: u64,
    pub payload: Vec<u8>,
}

/// The records of the peer's output file.
pub fn read_records(path: &std::path::Path) -> Vec<Sent> {
    let bytes = std::fs::read(path).unwrap();
    let mut records = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let sequence = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
        let stream_id = u16::from_le_bytes(bytes[at + 8..at + 10].try_into().unwrap());
        let len = u32::from_le_bytes(bytes[at + 10..at + 14].try_into().unwrap()) as usize;
        records.push(Sent { stream_id, sequence, payload: bytes[at + 14..at + 14 + len].to_vec() });
        at += 14 + len;
    }
    records
}
