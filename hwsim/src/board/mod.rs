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
//! early; there a frame starts without the software only a period after the last burst
//! completed (the synthesis may take longer than a period). Frame starts are aligned to multiples of FRAME_PERIOD on the board clock, so frame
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

mod clock;
mod dma_channel;
mod handle;
mod registers;
mod state;
mod threads;

use clock::*;
use dma_channel::*;
pub use handle::*;
use registers::*;
pub use state::GROUND_TRUTH_FRAMES;
use state::*;
use threads::*;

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

#[cfg(test)]
mod tests;
