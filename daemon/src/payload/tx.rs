//! The Tx thread of the payload stream: accepted packets to payload symbols on the
//! communication stream (register map 1.1), in order, exactly once on the air.
//!
//! Two buffers alternate: while one transfer is on air the next is modulated. Every transfer
//! holds whole packets (its last symbol is padded with the fill pattern), so a transfer's
//! completion means that each of its packets has been aired whole. The packets of a transfer
//! stay here until then. When the DMA fails mid-transfer, the core's count of aired symbols says
//! which packets were aired whole; the others, and those of the transfer modulated behind it,
//! go out again first, in their order. A receiver loses at most the one packet the fault cut
//! (which it drops on its CRC); it sees no packet twice and none out of order.
//!
//! Never blocks on the ingest: it takes packets with `try_recv`, and waits for one only with
//! nothing on the air.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crossbeam_channel::{bounded, Receiver, Sender};
use rascene_driver::{CommPoll, CommTx, DmaBuffer};
use rascene_proto::modulation::OfdmModulator;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::payload::{Modulation, PacketTx, SymbolLayout, HEADER_LEN};
use rascene_proto::Complex32;
use tracing::{info, warn};

use super::queue::{AcceptedPacket, PayloadReceiver};

/// How long the thread sleeps between polls of a transfer on air.
const POLL_INTERVAL: Duration = Duration::from_micros(100);
/// How long it waits for a packet with nothing on the air before looking at `stop` again.
const IDLE_WAIT: Duration = Duration::from_millis(20);

/// Counters of the Tx thread, shared with the status line.
#[derive(Debug, Default)]
pub struct TxCounters {
    packets_sent: AtomicU64,
    bytes_sent: AtomicU64,
    symbols_sent: AtomicU64,
    transfers: AtomicU64,
    dma_faults: AtomicU64,
    packets_resent: AtomicU64,
    sensing_packets: AtomicU64,
    sensing_frames: AtomicU64,
    sensing_frames_not_aired: AtomicU64,
}

/// A copy of [`TxCounters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TxSnapshot {
    /// Packets aired whole.
    pub packets_sent: u64,
    pub bytes_sent: u64,
    /// Symbols aired, padding of the last symbol of a transfer included.
    pub symbols_sent: u64,
    pub transfers: u64,
    /// Communication DMA errors; each one's unaired packets were sent again.
    pub dma_faults: u64,
    pub packets_resent: u64,
    /// Of the packets sent, those that rode sensing symbols.
    pub sensing_packets: u64,
    /// Sensing frames that carried payload, and those of them not aired (RF off, a frame
    /// fault): their packets went out again.
    pub sensing_frames: u64,
    pub sensing_frames_not_aired: u64,
}

impl TxCounters {
    pub fn snapshot(&self) -> TxSnapshot {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        TxSnapshot {
            packets_sent: get(&self.packets_sent),
            bytes_sent: get(&self.bytes_sent),
            symbols_sent: get(&self.symbols_sent),
            transfers: get(&self.transfers),
            dma_faults: get(&self.dma_faults),
            packets_resent: get(&self.packets_resent),
            sensing_packets: get(&self.sensing_packets),
            sensing_frames: get(&self.sensing_frames),
            sensing_frames_not_aired: get(&self.sensing_frames_not_aired),
        }
    }
}

/// The packets of one buffer and where each one's last byte lies.
#[derive(Default)]
struct Staged {
    packets: Vec<AcceptedPacket>,
    /// Stream bytes from the transfer's start to the end of each packet.
    ends: Vec<usize>,
    symbols: usize,
}

impl Staged {
    fn clear(&mut self) {
        self.packets.clear();
        self.ends.clear();
        self.symbols = 0;
    }
}

pub struct TxScheduler {
    comm: CommTx,
    source: PacketSource,
    stream: PacketTx,
    modulator: OfdmModulator,
    x: Vec<Complex32>,
    stream_id: u16,
    bytes_per_symbol: usize,
    symbols_per_transfer: usize,
    staged: [Staged; 2],
    /// The buffer being filled; the other may be on air.
    filling: usize,
    sensing: Option<SensingLane>,
    counters: Arc<TxCounters>,
}

/// A sensing frame's Tx burst carrying payload. It travels with its frame: Tx thread ->
/// acquisition (armed, aired) -> processing (which divides by `sent`) -> back here.
pub struct SensingBurst {
    /// The frame burst, int16 IQ, in DMA memory.
    pub buffer: Box<dyn DmaBuffer>,
    /// The X(k) its samples carry, symbol after symbol.
    pub sent: Vec<Complex32>,
    packets: Vec<AcceptedPacket>,
    /// Set by the acquisition: the frame completed with RF on, so every packet went out.
    pub aired: bool,
}

/// Payload in the sensing symbols: its own byte stream (proto/PAYLOAD.md, lanes), bursts
/// circulating through the acquisition and processing threads.
pub struct SensingLane {
    to_acquisition: Sender<SensingBurst>,
    returned: Receiver<SensingBurst>,
    free: Vec<SensingBurst>,
    stream: PacketTx,
    symbols_per_frame: usize,
}

impl SensingLane {
    /// A lane over `buffers` (each one frame burst). The acquisition takes bursts from the
    /// receiver returned; whoever ends a burst's trip sends it back on the sender returned.
    pub fn new(
        buffers: Vec<Box<dyn DmaBuffer>>,
        numerology: &OfdmNumerology,
        modulation: Modulation,
    ) -> Result<(SensingLane, Receiver<SensingBurst>, Sender<SensingBurst>), rascene_proto::ConfigError> {
        let layout = SymbolLayout::new(numerology)?;
        let (to_acquisition, from_tx) = bounded(1);
        let (back, returned) = bounded(buffers.len());
        let sent_len = numerology.symbols_per_frame * numerology.valid_subcarriers;
        let free = buffers
            .into_iter()
            .map(|buffer| SensingBurst {
                buffer,
                sent: vec![Complex32::new(0.0, 0.0); sent_len],
                packets: Vec::new(),
                aired: false,
            })
            .collect();
        let lane = SensingLane {
            to_acquisition,
            returned,
            free,
            stream: PacketTx::new(layout, modulation),
            symbols_per_frame: numerology.symbols_per_frame,
        };
        Ok((lane, from_tx, back))
    }
}

/// Where the next packet comes from: one held back, then those sent again, then the queue.
struct PacketSource {
    packets: PayloadReceiver,
    /// Packets to send before any new one: those a fault kept from the air.
    again: VecDeque<AcceptedPacket>,
    /// A packet taken from the queue that did not fit the buffer being filled.
    held: Option<AcceptedPacket>,
}

impl PacketSource {
    fn next(&mut self) -> Option<AcceptedPacket> {
        self.held.take().or_else(|| self.again.pop_front()).or_else(|| self.packets.try_recv())
    }

    /// Sends the packets in `resend` again before any other, in their order.
    fn resend_first(&mut self, resend: impl DoubleEndedIterator<Item = AcceptedPacket>) {
        for packet in resend.rev() {
            self.again.push_front(packet);
        }
    }

    /// Queues the packets at hand on `stream` while whole ones fit `capacity` stream bytes
    /// (the first that does not is held for later), appending them to `packets` and, if asked,
    /// each one's end offset to `ends`. Returns the stream bytes queued.
    fn take_whole_packets(
        &mut self,
        stream: &mut PacketTx,
        stream_id: u16,
        capacity: usize,
        packets: &mut Vec<AcceptedPacket>,
        mut ends: Option<&mut Vec<usize>>,
    ) -> usize {
        let mut bytes = 0;
        while let Some(packet) = self.next() {
            let length = HEADER_LEN + packet.payload.len();
            if bytes + length > capacity {
                self.held = Some(packet);
                break;
            }
            if let Err(e) = stream.push_packet(stream_id, packet.seq, &packet.payload) {
                // Ingest limits packets to max_packet_bytes <= MAX_PAYLOAD_BYTES: unreachable.
                unreachable!("accepted packet {} does not frame: {e}", packet.seq);
            }
            bytes += length;
            if let Some(ends) = ends.as_mut() {
                ends.push(bytes);
            }
            packets.push(packet);
        }
        bytes
    }
}

impl TxScheduler {
    /// The Tx side of `[payload]` (`config`'s modulation, stream id and symbols per transfer).
    pub fn new(
        comm: CommTx,
        packets: PayloadReceiver,
        numerology: &OfdmNumerology,
        config: &super::PayloadConfig,
        sensing: Option<SensingLane>,
        counters: Arc<TxCounters>,
    ) -> Result<TxScheduler, rascene_proto::ConfigError> {
        let (modulation, stream_id) = (config.modulation, config.stream_id);
        let layout = SymbolLayout::new(numerology)?;
        let bytes_per_symbol = layout.bytes_per_symbol(modulation);
        let symbols_per_transfer = config.symbols_per_transfer.min(comm.symbols_per_buffer());
        // A transfer holds whole packets: the largest must fit one.
        let largest = (HEADER_LEN + rascene_proto::payload::MAX_PAYLOAD_BYTES).div_ceil(bytes_per_symbol);
        if symbols_per_transfer < largest {
            return Err(rascene_proto::ConfigError::out_of_range(
                "payload.symbols_per_transfer",
                symbols_per_transfer,
                format!(
                    "at least {largest} (one {}-byte packet at {bytes_per_symbol} bytes per symbol), and at most the {} \
                     symbols a communication buffer holds",
                    HEADER_LEN + rascene_proto::payload::MAX_PAYLOAD_BYTES,
                    comm.symbols_per_buffer()
                ),
            ));
        }
        Ok(TxScheduler {
            modulator: OfdmModulator::new(numerology),
            x: vec![Complex32::new(0.0, 0.0); numerology.valid_subcarriers],
            stream: PacketTx::new(layout, modulation),
            comm,
            source: PacketSource { packets, again: VecDeque::new(), held: None },
            stream_id,
            bytes_per_symbol,
            symbols_per_transfer,
            staged: [Staged::default(), Staged::default()],
            filling: 0,
            sensing,
            counters,
        })
    }

    /// Runs until `stop`; then abandons what is on air (RF is going off anyway).
    pub fn run(mut self, stop: &AtomicBool) {
        info!(
            bytes_per_symbol = self.bytes_per_symbol,
            symbols_per_transfer = self.symbols_per_transfer,
            "payload Tx running"
        );
        while !stop.load(Ordering::SeqCst) {
            let mut progressed = self.poll_air();
            progressed |= self.serve_sensing_lane();
            if self.staged[self.filling].symbols == 0 {
                progressed |= self.fill();
            }
            if !self.comm.is_busy() && self.staged[self.filling].symbols > 0 {
                let symbols = self.staged[self.filling].symbols;
                match self.comm.submit(self.filling, symbols) {
                    Ok(()) => {
                        self.filling ^= 1;
                        progressed = true;
                    }
                    Err(e) => {
                        warn!("communication transfer not started: {e}");
                        std::thread::sleep(IDLE_WAIT);
                    }
                }
            }
            if progressed {
                continue;
            }
            if self.comm.is_busy() {
                std::thread::sleep(POLL_INTERVAL);
            } else if let Some(packet) = self.source.packets.recv_timeout(IDLE_WAIT) {
                self.source.held = Some(packet);
            }
        }
        let abandoned: Vec<u64> = self
            .staged
            .iter()
            .flat_map(|s| &s.packets)
            .chain(&self.source.again)
            .chain(&self.source.held)
            .map(|p| p.seq)
            .collect();
        if let Some(first) = abandoned.iter().min() {
            warn!("stopping with {} accepted packets not aired (sequence {first} the lowest)", abandoned.len());
        }
    }

    /// Handles the end of the transfer on air; true if one ended.
    fn poll_air(&mut self) -> bool {
        match self.comm.poll() {
            CommPoll::Idle | CommPoll::Busy => false,
            CommPoll::Done { buffer, symbols } => {
                let staged = &mut self.staged[buffer];
                let c = &self.counters;
                let bytes: usize = staged.packets.iter().map(|p| p.payload.len()).sum();
                c.packets_sent.fetch_add(staged.packets.len() as u64, Ordering::Relaxed);
                c.bytes_sent.fetch_add(bytes as u64, Ordering::Relaxed);
                c.symbols_sent.fetch_add(symbols as u64, Ordering::Relaxed);
                c.transfers.fetch_add(1, Ordering::Relaxed);
                staged.clear();
                true
            }
            CommPoll::Failed { buffer, aired, symbols, error } => {
                self.counters.dma_faults.fetch_add(1, Ordering::Relaxed);
                let aired_bytes = aired as usize * self.bytes_per_symbol;
                let failed = std::mem::take(&mut self.staged[buffer]);
                let whole = failed.ends.iter().take_while(|&&end| end <= aired_bytes).count();
                let c = &self.counters;
                c.packets_sent.fetch_add(whole as u64, Ordering::Relaxed);
                c.bytes_sent
                    .fetch_add(failed.packets[..whole].iter().map(|p| p.payload.len() as u64).sum(), Ordering::Relaxed);
                c.symbols_sent.fetch_add(aired as u64, Ordering::Relaxed);
                // Unaired packets first, then those modulated behind them, then the rest.
                let other = std::mem::take(&mut self.staged[buffer ^ 1]);
                let resend: Vec<AcceptedPacket> = failed.packets.into_iter().skip(whole).chain(other.packets).collect();
                c.packets_resent.fetch_add(resend.len() as u64, Ordering::Relaxed);
                warn!(
                    "communication DMA fault after {aired} of {symbols} symbols ({error}): {} packets sent again from \
                     sequence {}",
                    resend.len(),
                    resend.first().map_or(0, |p| p.seq)
                );
                if let Some(held) = self.source.held.take() {
                    self.source.again.push_front(held);
                }
                self.source.resend_first(resend.into_iter());
                self.filling = 0;
                true
            }
        }
    }

    /// Accounts the bursts that came back and hands the acquisition the next frame's burst when
    /// it has none and packets wait. True if anything happened.
    fn serve_sensing_lane(&mut self) -> bool {
        let Some(mut lane) = self.sensing.take() else { return false };
        let mut progressed = false;
        while let Ok(mut burst) = lane.returned.try_recv() {
            let c = &self.counters;
            if burst.aired {
                c.packets_sent.fetch_add(burst.packets.len() as u64, Ordering::Relaxed);
                c.sensing_packets.fetch_add(burst.packets.len() as u64, Ordering::Relaxed);
                let bytes: usize = burst.packets.iter().map(|p| p.payload.len()).sum();
                c.bytes_sent.fetch_add(bytes as u64, Ordering::Relaxed);
                c.symbols_sent.fetch_add(lane.symbols_per_frame as u64, Ordering::Relaxed);
                burst.packets.clear();
            } else {
                c.sensing_frames_not_aired.fetch_add(1, Ordering::Relaxed);
                c.packets_resent.fetch_add(burst.packets.len() as u64, Ordering::Relaxed);
                self.source.resend_first(burst.packets.drain(..));
            }
            lane.free.push(burst);
            progressed = true;
        }
        if lane.to_acquisition.is_empty() {
            if let Some(burst) = lane.free.pop() {
                if let Some(burst) = self.fill_sensing_burst(&mut lane, burst) {
                    self.counters.sensing_frames.fetch_add(1, Ordering::Relaxed);
                    // Full cannot happen (checked empty, one sender); disconnected: the
                    // acquisition has stopped, and so will this thread.
                    if let Err(e) = lane.to_acquisition.try_send(burst) {
                        self.source.resend_first(e.into_inner().packets.into_iter());
                    } else {
                        progressed = true;
                    }
                }
            }
        }
        self.sensing = Some(lane);
        progressed
    }

    /// Modulates the packets at hand (whole packets, the rest fill) into `burst`; gives it
    /// back in `lane.free` and returns `None` when no packet waits.
    fn fill_sensing_burst(&mut self, lane: &mut SensingLane, mut burst: SensingBurst) -> Option<SensingBurst> {
        let capacity = lane.symbols_per_frame * self.bytes_per_symbol;
        let bytes =
            self.source.take_whole_packets(&mut lane.stream, self.stream_id, capacity, &mut burst.packets, None);
        if bytes == 0 {
            lane.free.push(burst);
            return None;
        }
        let symbol_bytes = self.modulator.symbol_bytes();
        let valid = self.x.len();
        let samples = burst.buffer.as_mut_slice();
        for s in 0..lane.symbols_per_frame {
            lane.stream.next_symbol(s, &mut self.x);
            self.modulator.modulate_exact(
                &self.x,
                &mut samples[s * symbol_bytes..(s + 1) * symbol_bytes],
                &mut burst.sent[s * valid..(s + 1) * valid],
            );
        }
        debug_assert_eq!(lane.stream.pending_bytes(), 0, "a burst ends on a packet boundary");
        if let Err(e) = burst.buffer.sync_for_device(0, lane.symbols_per_frame * symbol_bytes) {
            warn!("sensing burst not synced for the device ({e}); its packets go out again");
            self.source.resend_first(burst.packets.drain(..));
            lane.free.push(burst);
            return None;
        }
        burst.aired = false;
        Some(burst)
    }

    /// Modulates the packets at hand into the buffer being filled; true if any.
    fn fill(&mut self) -> bool {
        let capacity = self.symbols_per_transfer * self.bytes_per_symbol;
        let index = self.filling;
        let staged = &mut self.staged[index];
        let bytes = self.source.take_whole_packets(
            &mut self.stream,
            self.stream_id,
            capacity,
            &mut staged.packets,
            Some(&mut staged.ends),
        );
        if bytes == 0 {
            return false;
        }
        let symbols = bytes.div_ceil(self.bytes_per_symbol);
        let buffer = self.comm.buffer_mut(index, symbols);
        let symbol_bytes = self.modulator.symbol_bytes();
        for (s, out) in buffer.chunks_exact_mut(symbol_bytes).enumerate() {
            self.stream.next_symbol(s, &mut self.x);
            self.modulator.modulate(&self.x, out);
        }
        debug_assert_eq!(self.stream.pending_bytes(), 0, "a transfer ends on a packet boundary");
        self.staged[index].symbols = symbols;
        true
    }
}

/// The status-line fragment, e.g. `sent 1200 (9.7 MB), comm DMA faults 1 (resent 12)`: what went
/// wrong only once it did.
impl std::fmt::Display for TxSnapshot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "sent {} ({:.1} MB)", self.packets_sent, self.bytes_sent as f64 / 1e6)?;
        if self.dma_faults > 0 {
            write!(f, ", comm DMA faults {} (resent {})", self.dma_faults, self.packets_resent)?;
        }
        if self.sensing_frames_not_aired > 0 {
            write!(f, ", sensing frames not aired {}", self.sensing_frames_not_aired)?;
        }
        Ok(())
    }
}
