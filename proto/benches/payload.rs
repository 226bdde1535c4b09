//! Payload PHY throughput on one core: `cargo bench -p rascene-proto --bench payload`.
//!
//! Throughput is reported in elements/s with one element per payload bit, so criterion's
//! "Melem/s" reads as Mbit/s of payload (headers, pilots and fill not counted).
//! - `modulate/<mod>/<len>`: framing (header, both CRCs) + scrambling + mapping to X(k) of
//!   full OFDM symbols (default numerology, 900 valid subcarriers), packets of `len` bytes back
//!   to back; the allocation-free steady state of `PacketTx`.
//! - `demodulate/<mod>/<len>`: the reference receiver on noisy symbols of a delayed channel
//!   (pilot channel estimate, equalisation, hard decisions, hunting, CRCs, descrambling).

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::payload::{Modulation, PacketTx, PayloadReceiver, SymbolLayout};
use rascene_proto::Complex32;

/// xorshift64*: payload bytes and noise without a dependency.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next_u64() as u8).collect()
    }
}

const MODULATIONS: [(Modulation, &str, f64); 2] =
    [(Modulation::Qpsk, "qpsk", 15.0), (Modulation::Qam16, "qam16", 24.0)];
const LENGTHS: [usize; 2] = [1500, 9000];

fn modulate(c: &mut Criterion) {
    let num = OfdmNumerology::default();
    let layout = SymbolLayout::new(&num).unwrap();
    let mut group = c.benchmark_group("modulate");
    for (modulation, name, _) in MODULATIONS {
        for len in LENGTHS {
            let payload = Rng(1).bytes(len);
            let mut tx = PacketTx::new(layout.clone(), modulation);
            let per_symbol = layout.bytes_per_symbol(modulation);
            let mut x = vec![Complex32::new(0.0, 0.0); num.valid_subcarriers];
            let mut sequence = 0u64;
            let mut symbol = 0usize;
            group.throughput(Throughput::Elements(8 * len as u64));
            group.bench_function(BenchmarkId::new(name, len), |b| {
                b.iter(|| {
                    tx.push_packet(1, sequence, black_box(&payload)).unwrap();
                    sequence += 1;
                    // Only full symbols: what is left waits for the next packet, as in a
                    // saturated stream.
                    while tx.pending_bytes() >= per_symbol {
                        tx.next_symbol(symbol % 256, &mut x);
                        symbol += 1;
                        black_box(&x);
                    }
                })
            });
        }
    }
    group.finish();
}

fn demodulate(c: &mut Criterion) {
    let num = OfdmNumerology::default();
    let layout = SymbolLayout::new(&num).unwrap();
    let mut group = c.benchmark_group("demodulate");
    for (modulation, name, snr_db) in MODULATIONS {
        for len in LENGTHS {
            // 64 packets through a channel with a delay, a gain and noise at a working SNR.
            let mut rng = Rng(2);
            let mut tx = PacketTx::new(layout.clone(), modulation);
            for sequence in 0..64 {
                tx.push_packet(1, sequence, &rng.bytes(len)).unwrap();
            }
            let (gain, delay) = (Complex32::from_polar(0.1, 0.4), 3.7f64);
            let sigma = (0.01 / 10f64.powf(snr_db / 10.0)).sqrt();
            let mut symbols = Vec::new();
            let mut x = vec![Complex32::new(0.0, 0.0); num.valid_subcarriers];
            while tx.pending_bytes() > 0 {
                tx.next_symbol(symbols.len() % 256, &mut x);
                let y: Vec<Complex32> = x
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| {
                        let phase =
                            -std::f64::consts::TAU * num.subcarrier_offset(i) as f64 * delay / num.fft_size as f64;
                        let r = sigma * (-rng.uniform().ln()).sqrt();
                        let phi = std::f64::consts::TAU * rng.uniform();
                        v * gain * Complex32::new(phase.cos() as f32, phase.sin() as f32)
                            + Complex32::new((r * phi.cos()) as f32, (r * phi.sin()) as f32)
                    })
                    .collect();
                symbols.push(y);
            }
            let mut rx = PayloadReceiver::new(layout.clone(), modulation);
            let mut received = 0usize;
            for y in &symbols {
                rx.push_symbol(y, |p| received += p.map(|p| p.payload.len()).unwrap_or(0));
            }
            assert_eq!(received, 64 * len, "{name} {len}: every packet intact at {snr_db} dB");
            group.throughput(Throughput::Elements(8 * received as u64));
            group.bench_function(BenchmarkId::new(name, len), |b| {
                b.iter(|| {
                    let mut bytes = 0usize;
                    for y in &symbols {
                        rx.push_symbol(black_box(y), |p| bytes += p.map(|p| p.payload.len()).unwrap_or(0));
                    }
                    black_box(bytes)
                })
            });
        }
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));
    targets = modulate, demodulate
}
criterion_main!(benches);
