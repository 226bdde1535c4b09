use super::*;
use crate::modulation::fill_seed;

/// xorshift64*: deterministic test data and noise without a dependency.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in (0, 1].
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    /// Circular complex Gaussian of variance `var` (var/2 per dimension), Box-Muller.
    fn complex_gauss(&mut self, var: f64) -> Complex32 {
        let r = (-var * self.uniform().ln()).sqrt();
        let phi = std::f64::consts::TAU * self.uniform();
        Complex32::new((r * phi.cos()) as f32, (r * phi.sin()) as f32)
    }
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next_u64() as u8).collect()
    }
}

/// Y(k) = g exp(-j 2 pi k d / N) X(k) + n, SNR per subcarrier |g|^2 / E|n|^2 (data and
/// pilots have unit average power).
struct Channel {
    gain: Complex32,
    delay_samples: f64,
    snr_db: Option<f64>,
}

impl Channel {
    fn ideal() -> Self {
        Channel { gain: Complex32::new(1.0, 0.0), delay_samples: 0.0, snr_db: None }
    }

    fn apply(&self, num: &OfdmNumerology, x: &[Complex32], rng: &mut Rng) -> Vec<Complex32> {
        let var = self.snr_db.map(|s| self.gain.norm_sqr() as f64 / 10f64.powf(s / 10.0));
        x.iter()
            .enumerate()
            .map(|(i, &v)| {
                let k = num.subcarrier_offset(i) as f64;
                let phase = -std::f64::consts::TAU * k * self.delay_samples / num.fft_size as f64;
                let y = v * self.gain * Complex32::new(phase.cos() as f32, phase.sin() as f32);
                match var {
                    Some(var) => y + rng.complex_gauss(var),
                    None => y,
                }
            })
            .collect()
    }
}

type Event = Result<(u16, u64, Vec<u8>), PacketError>;

fn owned(e: Result<RxPacket<'_>, PacketError>) -> Event {
    e.map(|p| (p.stream_id, p.sequence, p.payload.to_vec()))
}

/// Queues all packets, emits symbols until the queue is empty (the last one padded).
fn transmit(tx: &mut PacketTx, packets: &[(u16, u64, Vec<u8>)]) -> Vec<Vec<Complex32>> {
    for (stream, seq, payload) in packets {
        tx.push_packet(*stream, *seq, payload).unwrap();
    }
    let valid = tx.layout().valid_subcarriers();
    let mut symbols = Vec::new();
    while tx.pending_bytes() > 0 {
        let mut x = vec![Complex32::new(0.0, 0.0); valid];
        tx.next_symbol(symbols.len() % 256, &mut x);
        symbols.push(x);
    }
    symbols
}

fn receive(
    rx: &mut PayloadReceiver,
    num: &OfdmNumerology,
    symbols: &[Vec<Complex32>],
    channel: &Channel,
    rng: &mut Rng,
) -> Vec<Event> {
    let mut events = Vec::new();
    for x in symbols {
        let y = channel.apply(num, x, rng);
        rx.push_symbol(&y, |e| events.push(owned(e)));
    }
    events
}

fn random_packets(rng: &mut Rng, lengths: &[usize]) -> Vec<(u16, u64, Vec<u8>)> {
    lengths.iter().enumerate().map(|(j, &n)| (7, 1000 + j as u64, rng.bytes(n))).collect()
}

/// Q(x) = erfc(x / sqrt 2) / 2, erfc by Numerical Recipes' Chebyshev fit (1.2e-7 relative).
fn q(x: f64) -> f64 {
    let z = x / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * z);
    let c = [
        -1.265_512_23,
        1.000_023_68,
        0.374_091_96,
        0.096_784_18,
        -0.186_288_06,
        0.278_868_07,
        -1.135_203_98,
        1.488_515_87,
        -0.822_152_23,
        0.170_872_77,
    ];
    let poly = c.iter().rev().fold(0.0, |acc, &ci| acc * t + ci);
    0.5 * t * (-z * z + poly).exp()
}

/// Bit error rate of Gray QPSK / 16-QAM at SNR `snr` (linear, Es/N0), perfect channel.
fn ber_theory(modulation: Modulation, snr: f64) -> f64 {
    match modulation {
        Modulation::Qpsk => q(snr.sqrt()),
        Modulation::Qam16 => {
            let a = (snr / 5.0).sqrt();
            (3.0 * q(a) + 2.0 * q(3.0 * a) - q(5.0 * a)) / 4.0
        }
    }
}

#[test]
fn qam16_has_unit_power_gray_labels_and_round_trips() {
    let points: Vec<Complex32> = (0..16u8).map(qam16_point).collect();
    let power: f64 = points.iter().map(|p| p.norm_sqr() as f64).sum::<f64>() / 16.0;
    assert!((power - 1.0).abs() < 1e-6, "average power {power}");
    // Gray: nearest neighbours (distance 2/sqrt 10) differ in exactly one bit.
    let dmin = 2.0 * QAM16_A;
    let mut neighbours = 0;
    for a in 0..16u8 {
        for b in 0..16u8 {
            if ((points[a as usize] - points[b as usize]).norm() - dmin).abs() < 1e-5 {
                assert_eq!((a ^ b).count_ones(), 1, "{a:04b} vs {b:04b}");
                neighbours += 1;
            }
        }
    }
    assert_eq!(neighbours, 2 * 24, "24 horizontal and vertical neighbour pairs");
    // The documented table.
    assert_eq!(qam16_point(0b0000), Complex32::new(QAM16_A, QAM16_A));
    assert_eq!(qam16_point(0b1111), Complex32::new(-3.0 * QAM16_A, -3.0 * QAM16_A));
    assert_eq!(qam16_point(0b0110), Complex32::new(3.0 * QAM16_A, -QAM16_A));
    let bytes: Vec<u8> = (0..=255).collect();
    let mut sym = vec![Complex32::new(0.0, 0.0); 512];
    qam16_map(&bytes, &mut sym);
    assert_eq!(sym[0..2], [qam16_point(0), qam16_point(0)]);
    assert_eq!(sym[2 * 0x4B..2 * 0x4B + 2], [qam16_point(4), qam16_point(0xB)], "high nibble first");
    let mut back = vec![0u8; 256];
    qam16_demap(&sym, &mut back);
    assert_eq!(back, bytes);
}

#[test]
fn scrambler_is_the_fill_prbs23_and_self_inverse() {
    for s in [0usize, 1, 37, 255] {
        let mut fill = vec![0u8; 422];
        fill_pattern_bytes(s, &mut fill);
        let mut zeros = vec![0u8; 422];
        Prbs23::new(fill_seed(s)).apply(&mut zeros);
        assert_eq!(zeros, fill, "symbol {s}");
    }
    let mut mask = [0u8; HEADER_LEN];
    Prbs23::new(HEADER_SEED).apply(&mut mask);
    assert_eq!(mask, HEADER_MASK);
    let mut rng = Rng(3);
    let data = rng.bytes(1000);
    let mut x = data.clone();
    Prbs23::new(payload_seed(1, 2)).apply(&mut x);
    assert_ne!(x, data);
    Prbs23::new(payload_seed(1, 2)).apply(&mut x);
    assert_eq!(x, data);
    // An all-zero payload comes out balanced (white), and seeds differ per packet.
    let mut z = vec![0u8; 9000];
    Prbs23::new(payload_seed(0, 0)).apply(&mut z);
    let ones: u32 = z.iter().map(|b| b.count_ones()).sum();
    assert!((35_000..37_000).contains(&ones), "{ones} ones of 72000");
    let seeds: std::collections::HashSet<u32> = (0..1000).map(|q| payload_seed(3, q)).collect();
    assert!(seeds.len() >= 999, "{} distinct seeds of 1000", seeds.len());
    assert!((0..10_000).all(|q| payload_seed(0, q) != 0 && payload_seed(0, q) <= PRBS23_MASK));
}

#[test]
fn default_layout_pilots_and_capacity() {
    let num = OfdmNumerology::default();
    let l = SymbolLayout::new(&num).unwrap();
    assert_eq!(l.pilot_indices().len(), 56);
    assert_eq!(l.data_subcarriers(), 844);
    assert_eq!(l.bytes_per_symbol(Modulation::Qpsk), 211);
    assert_eq!(l.bytes_per_symbol(Modulation::Qam16), 422);
    // Documented positions: k = +-8, +-24, ..., +-440; valid index k + 450 (k < 0), k + 449.
    let p = l.pilot_indices();
    assert_eq!((p[0], p[27], p[28], p[55]), (10, 442, 457, 889));
    for (j, &i) in p.iter().enumerate() {
        let k = num.subcarrier_offset(i);
        let expect = if j < 28 { -(440 - 16 * j as i64) } else { 8 + 16 * (j as i64 - 28) };
        assert_eq!(k, expect, "pilot {j}");
    }
    // Data = valid minus pilots.
    let mut all: Vec<usize> = p.iter().chain(l.data_indices()).copied().collect();
    all.sort_unstable();
    assert_eq!(all, (0..900).collect::<Vec<_>>());
    // The pilot values: PRBS23 bits of PILOT_SEED, 0 -> +1.
    let first = Prbs23::new(PILOT_SEED).next_byte();
    for j in 0..8 {
        assert_eq!(l.pilot_values()[j], if (first >> (7 - j)) & 1 == 0 { 1.0 } else { -1.0 });
    }
    let plus = l.pilot_values().iter().filter(|&&v| v > 0.0).count();
    assert!((18..=38).contains(&plus), "{plus} of 56 pilots +1");
    // A mapped symbol: pilots where documented, about unit power, data in order.
    let mut rng = Rng(5);
    for m in [Modulation::Qpsk, Modulation::Qam16] {
        let bytes = rng.bytes(l.bytes_per_symbol(m));
        let mut x = vec![Complex32::new(0.0, 0.0); 900];
        l.map_symbol(&bytes, m, &mut x);
        for (&i, &v) in p.iter().zip(l.pilot_values()) {
            assert_eq!(x[i], Complex32::new(v, 0.0));
        }
        let data: Vec<Complex32> = l.data_indices().iter().map(|&i| x[i]).collect();
        let mut back = vec![0u8; bytes.len()];
        match m {
            Modulation::Qpsk => qpsk_demap(&data, &mut back),
            Modulation::Qam16 => qam16_demap(&data, &mut back),
        }
        assert_eq!(back, bytes);
        let power = x.iter().map(|v| v.norm_sqr()).sum::<f32>() / 900.0;
        assert!((power - 1.0).abs() < 0.1, "{m:?} power {power}");
    }
    // Too few subcarriers for two pilots: named and ranged.
    let e = SymbolLayout::new(&OfdmNumerology { valid_subcarriers: 28, ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("numerology.valid_subcarriers") && e.to_string().contains("32"), "{e}");
}

#[test]
fn header_fields_and_every_rejection_named() {
    let payload = b"hello, peer".to_vec();
    let h = PacketHeader::for_payload(0xBEEF, 0x0102_0304_0506_0708, &payload).unwrap();
    let bytes = h.encode();
    assert_eq!(&bytes[0..4], b"RPKT");
    assert_eq!(bytes[4], VERSION);
    assert_eq!(&bytes[6..8], &0xBEEFu16.to_le_bytes());
    assert_eq!(&bytes[8..16], &0x0102_0304_0506_0708u64.to_le_bytes());
    assert_eq!(&bytes[16..20], &11u32.to_le_bytes());
    assert_eq!(&bytes[20..24], &crc32(&payload).to_le_bytes());
    assert_eq!(&bytes[24..28], &crc32(&bytes[..24]).to_le_bytes());
    assert_eq!(PacketHeader::decode(&bytes), Ok(h));
    // crc32 is the zlib/802.3 CRC: its standard check value.
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    // The values PAYLOAD.md states.
    assert_eq!(MAGIC, 0x544B_5052);
    assert_eq!(SYNC, [0x9D, 0x3E, 0x73, 0x11]);
    assert_eq!(HEADER_MASK[..8], [0xCF, 0x6E, 0x38, 0x45, 0x52, 0x61, 0xDE, 0x3C]);

    let mut bad = bytes;
    bad[0] ^= 1;
    let e = PacketHeader::decode(&bad).unwrap_err();
    assert!(matches!(e, PacketError::BadMagic { .. }) && e.to_string().contains("magic"), "{e}");
    let mut bad = bytes;
    bad[9] ^= 0x10;
    let e = PacketHeader::decode(&bad).unwrap_err();
    assert!(matches!(e, PacketError::HeaderCrc { .. }) && e.to_string().contains("header CRC"), "{e}");
    let with_crc = |mut h: [u8; HEADER_LEN]| {
        let crc = crc32(&h[..24]);
        h[24..].copy_from_slice(&crc.to_le_bytes());
        h
    };
    let mut v2 = bytes;
    v2[4] = 2;
    let e = PacketHeader::decode(&with_crc(v2)).unwrap_err();
    assert_eq!(e, PacketError::UnsupportedVersion { found: 2 });
    assert!(e.to_string().contains("version = 2") && e.to_string().contains("accepted: 1"), "{e}");
    let mut long = bytes;
    long[16..20].copy_from_slice(&9001u32.to_le_bytes());
    let e = PacketHeader::decode(&with_crc(long)).unwrap_err();
    assert!(matches!(e, PacketError::LengthOutOfRange { len: 9001, .. }), "{e}");
    assert!(e.to_string().contains("payload_len = 9001") && e.to_string().contains("0 to 9000 bytes"), "{e}");
    assert!(matches!(
        PacketHeader::for_payload(0, 0, &[0u8; MAX_PAYLOAD_BYTES + 1]),
        Err(PacketError::LengthOutOfRange { len: 9001, .. })
    ));

    // The scrambled packet decodes, and one flipped payload bit fails the payload CRC.
    let mut wire = Vec::new();
    encode_packet(0xBEEF, 42, &payload, &mut wire).unwrap();
    assert_eq!(wire.len(), HEADER_LEN + payload.len());
    assert_eq!(wire[..4], SYNC);
    assert_ne!(wire[HEADER_LEN..], payload[..], "payload scrambled");
    let mut copy = wire.clone();
    let (hdr, got) = decode_packet(&mut copy).unwrap();
    assert_eq!((hdr.stream_id, hdr.sequence, got), (0xBEEF, 42, &payload[..]));
    for bit in [0, 7, 8 * payload.len() - 1] {
        let mut flipped = wire.clone();
        flipped[HEADER_LEN + bit / 8] ^= 1 << (bit % 8);
        let before = flipped.clone();
        let e = decode_packet(&mut flipped).unwrap_err();
        assert!(matches!(e, PacketError::PayloadCrc { stream_id: 0xBEEF, sequence: 42, len: 11, .. }), "{e}");
        assert!(e.to_string().contains("payload CRC-32 of stream 48879 sequence 42"), "{e}");
        assert_eq!(flipped, before, "a failed check leaves the bytes as received");
    }
    for bit in 0..HEADER_LEN * 8 {
        let mut flipped = wire.clone();
        flipped[bit / 8] ^= 1 << (bit % 8);
        assert!(decode_packet(&mut flipped).is_err(), "header bit {bit}");
    }
    let e = decode_packet(&mut wire.clone()[..HEADER_LEN + 5]).unwrap_err();
    assert_eq!(e, PacketError::Truncated { needed: HEADER_LEN + 11, available: HEADER_LEN + 5 });
    assert!(e.to_string().contains("39 bytes needed"), "{e}");
    let e = decode_packet(&mut wire.clone()[..10]).unwrap_err();
    assert_eq!(e, PacketError::Truncated { needed: HEADER_LEN, available: 10 });
}

#[test]
fn noiseless_round_trip_of_every_length_both_modulations() {
    let mut rng = Rng(11);
    let mut lengths = vec![0, 1, 3, 4, 27, 28, 183, 211, 394, 422, 1500, 8999, MAX_PAYLOAD_BYTES, 0, 0];
    lengths.extend((0..40).map(|_| rng.below(MAX_PAYLOAD_BYTES + 1)));
    let packets = random_packets(&mut rng, &lengths);
    // The default numerology, and one whose QPSK data count (862) leaves 2 subcarriers over.
    for valid in [900, 920] {
        let num = OfdmNumerology { valid_subcarriers: valid, ..Default::default() };
        for m in [Modulation::Qpsk, Modulation::Qam16] {
            let layout = SymbolLayout::new(&num).unwrap();
            if valid == 920 {
                assert_eq!(layout.data_subcarriers(), 862);
            }
            let mut tx = PacketTx::new(layout.clone(), m);
            let symbols = transmit(&mut tx, &packets);
            let total: usize = packets.iter().map(|p| p.2.len() + HEADER_LEN).sum();
            assert_eq!(symbols.len(), total.div_ceil(layout.bytes_per_symbol(m)));
            let mut rx = PayloadReceiver::new(layout, m);
            let events = receive(&mut rx, &num, &symbols, &Channel::ideal(), &mut rng);
            let got: Vec<_> = events.into_iter().map(|e| e.unwrap()).collect();
            assert_eq!(got, packets, "{valid} subcarriers, {m:?}");
            assert_eq!(rx.stats().header_errors + rx.stats().payload_crc_errors, 0);
        }
    }
}

#[test]
fn delay_gain_and_noise_at_working_snr() {
    let num = OfdmNumerology::default();
    let layout = SymbolLayout::new(&num).unwrap();
    let mut rng = Rng(13);
    let lengths: Vec<usize> = (0..60).map(|_| rng.below(3000)).collect();
    let packets = random_packets(&mut rng, &lengths);
    // QPSK at 15 dB and 16-QAM at 24 dB: BER 1e-8 and 7e-13 with a perfect channel.
    for (m, snr_db, delay) in [(Modulation::Qpsk, 15.0, -11.6), (Modulation::Qam16, 24.0, 7.3)] {
        let channel = Channel { gain: Complex32::from_polar(0.02, 2.1), delay_samples: delay, snr_db: Some(snr_db) };
        let symbols = transmit(&mut PacketTx::new(layout.clone(), m), &packets);
        let mut rx = PayloadReceiver::new(layout.clone(), m);
        let mut events = Vec::new();
        let mut snr_sum = 0.0;
        for x in &symbols {
            let y = channel.apply(&num, x, &mut rng);
            let est = rx.push_symbol(&y, |e| events.push(owned(e)));
            snr_sum += est.snr_db as f64;
            assert!((est.delay_samples as f64 - delay).abs() < 0.2, "{m:?}: delay {}", est.delay_samples);
            assert!((est.gain - channel.gain).norm() < 0.1 * 0.02, "{m:?}: gain {}", est.gain);
            // One symbol's estimate rests on 56 pilots: +-0.6 dB (1 sigma).
            assert!((est.snr_db as f64 - snr_db).abs() < 3.0, "{m:?}: SNR estimate {} dB", est.snr_db);
            assert!(est.pilot_coherence > 0.9, "{}", est.pilot_coherence);
        }
        let snr_mean = snr_sum / symbols.len() as f64;
        println!("{m:?} at {snr_db} dB: mean SNR estimate {snr_mean:.2} dB over {} symbols", symbols.len());
        assert!((snr_mean - snr_db).abs() < 0.5, "{m:?}: mean SNR estimate {snr_mean} dB");
        let got: Vec<_> = events.into_iter().map(|e| e.unwrap()).collect();
        assert_eq!(got, packets, "{m:?} at {snr_db} dB");
    }
    // The documented delay range is +-32 samples (pilots 16 apart); +-31 still decodes.
    for delay in [31.0, -31.0] {
        let channel = Channel { gain: Complex32::new(1.0, 0.0), delay_samples: delay, snr_db: Some(40.0) };
        let symbols = transmit(&mut PacketTx::new(layout.clone(), Modulation::Qam16), &packets[..5]);
        let mut rx = PayloadReceiver::new(layout.clone(), Modulation::Qam16);
        let events = receive(&mut rx, &num, &symbols, &channel, &mut rng);
        assert_eq!(events.into_iter().map(|e| e.unwrap()).collect::<Vec<_>>(), packets[..5], "delay {delay}");
    }
}

/// Raw BER against theory: the channel estimate costs under 1 dB.
#[test]
fn bit_error_rate_against_theory() {
    let num = OfdmNumerology::default();
    let layout = SymbolLayout::new(&num).unwrap();
    let mut rng = Rng(17);
    for (m, snr_db, symbols) in
        [(Modulation::Qpsk, 8.0, 400), (Modulation::Qam16, 14.0, 400), (Modulation::Qam16, 18.0, 3000)]
    {
        let channel = Channel { gain: Complex32::from_polar(3.0, -0.7), delay_samples: 4.4, snr_db: Some(snr_db) };
        let per_symbol = layout.bytes_per_symbol(m);
        let mut demod = Demodulator::new(layout.clone());
        let mut x = vec![Complex32::new(0.0, 0.0); 900];
        let mut out = vec![0u8; per_symbol];
        let (mut errors, mut bits) = (0u64, 0u64);
        for _ in 0..symbols {
            let bytes = rng.bytes(per_symbol);
            layout.map_symbol(&bytes, m, &mut x);
            let y = channel.apply(&num, &x, &mut rng);
            demod.demodulate(&y, m, &mut out);
            errors += bytes.iter().zip(&out).map(|(a, b)| (a ^ b).count_ones() as u64).sum::<u64>();
            bits += 8 * per_symbol as u64;
        }
        let ber = errors as f64 / bits as f64;
        let snr = 10f64.powf(snr_db / 10.0);
        let (ideal, one_db_worse) = (ber_theory(m, snr), ber_theory(m, snr / 10f64.powf(0.1)));
        println!(
            "{m:?} at {snr_db} dB: BER {ber:.3e} ({errors} of {bits} bits); theory {ideal:.3e}, \
             1 dB worse {one_db_worse:.3e}"
        );
        assert!(ber < one_db_worse, "{m:?} at {snr_db} dB: BER {ber:.3e}, 1 dB loss {one_db_worse:.3e}");
        assert!(ber > 0.8 * ideal, "{m:?} at {snr_db} dB: BER {ber:.3e} below theory {ideal:.3e}");
    }
}

#[test]
fn qam16_at_20_db_mostly_intact_below_never_wrong() {
    let num = OfdmNumerology::default();
    let layout = SymbolLayout::new(&num).unwrap();
    let mut rng = Rng(19);
    // 20 dB: BER 2.9e-6 with a perfect channel, 3.5 % loss of 1500-byte packets (12 224 bits).
    // 16 dB: BER 1.9e-3: most headers (224 bits) survive, no payload does.
    // 6 dB: BER 0.14: even the 32-bit sync is lost (0.7 % survive), packets go unseen.
    for (snr_db, count, len) in [(20.0, 400, 1500), (16.0, 200, 1500), (6.0, 200, 1500)] {
        let packets = random_packets(&mut rng, &vec![len; count]);
        let channel = Channel { gain: Complex32::from_polar(0.5, 0.3), delay_samples: -2.5, snr_db: Some(snr_db) };
        let symbols = transmit(&mut PacketTx::new(layout.clone(), Modulation::Qam16), &packets);
        let mut rx = PayloadReceiver::new(layout.clone(), Modulation::Qam16);
        let events = receive(&mut rx, &num, &symbols, &channel, &mut rng);
        let (mut ok, mut errors) = (0, 0);
        for e in &events {
            match e {
                Ok((stream, seq, payload)) => {
                    let sent = &packets[(seq - 1000) as usize];
                    assert_eq!((stream, payload), (&sent.0, &sent.2), "a wrong payload was accepted");
                    ok += 1;
                }
                Err(_) => errors += 1,
            }
        }
        let s = rx.stats();
        println!(
            "16-QAM at {snr_db} dB, {count} packets of {len} bytes: {ok} intact, {} header errors, \
             {} payload CRC errors, {} lost without a header",
            s.header_errors,
            s.payload_crc_errors,
            count - ok - s.payload_crc_errors as usize
        );
        assert_eq!(errors as u64, s.header_errors + s.payload_crc_errors);
        if snr_db > 18.0 {
            assert!(ok >= count * 9 / 10, "{ok} of {count}");
        } else if snr_db > 10.0 {
            assert_eq!(ok, 0);
            assert!(s.payload_crc_errors as usize > count / 2, "payload CRC failures are reported");
        } else {
            assert_eq!(ok, 0);
            assert!(s.bytes_skipped as usize > count * len, "the stream is skipped, not accepted");
        }
    }
}

#[test]
fn garbage_truncation_and_chance_magic_then_resync() {
    let mut rng = Rng(23);
    let mut stream = rng.bytes(100);
    let payloads: Vec<Vec<u8>> = [500, 2000, 300, 0, 77].iter().map(|&n| rng.bytes(n)).collect();
    encode_packet(1, 1, &payloads[0], &mut stream).unwrap();
    let mut cut = Vec::new();
    encode_packet(1, 2, &payloads[1], &mut cut).unwrap();
    stream.extend_from_slice(&cut[..900]); // packet 2 loses its tail
    encode_packet(1, 3, &payloads[2], &mut stream).unwrap();
    stream.extend_from_slice(&SYNC); // a chance magic followed by garbage
    stream.extend(rng.bytes(60));
    encode_packet(2, 4, &payloads[3], &mut stream).unwrap();
    // Packet 2 claims 2000 bytes, so its CRC is checked only once 2000 bytes followed its
    // header: the fill gives them. Then the hunt resumes inside it and finds 3, the chance
    // magic, 4 and 5, in stream order.
    stream.extend(rng.bytes(3000));
    encode_packet(2, 5, &payloads[4], &mut stream).unwrap();
    stream.extend(rng.bytes(5));

    for chunking in [1usize, 211, 422, 0] {
        let mut rx = PacketRx::new();
        let mut events: Vec<Event> = Vec::new();
        let mut at = 0;
        while at < stream.len() {
            let n = if chunking == 0 { 1 + rng.below(5000) } else { chunking }.min(stream.len() - at);
            rx.push_bytes(&stream[at..at + n], |e| events.push(owned(e)));
            at += n;
        }
        let kinds: Vec<String> = events
            .iter()
            .map(|e| match e {
                Ok((_, seq, _)) => format!("ok {seq}"),
                Err(PacketError::PayloadCrc { sequence, .. }) => format!("payload crc {sequence}"),
                Err(PacketError::HeaderCrc { .. }) => "header crc".into(),
                Err(e) => format!("{e}"),
            })
            .collect();
        assert_eq!(kinds, ["ok 1", "payload crc 2", "ok 3", "header crc", "ok 4", "ok 5"], "chunks of {chunking}");
        for e in events.iter().flatten() {
            assert_eq!(e.2, payloads[(e.1 - 1) as usize]);
        }
        assert!(rx.buffered_bytes() <= 3);
        let s = rx.stats();
        assert_eq!((s.packets, s.header_errors, s.payload_crc_errors), (4, 1, 1));
    }
}

#[test]
fn fill_symbols_carry_no_packets_and_show_no_pilots() {
    let num = OfdmNumerology::default();
    let layout = SymbolLayout::new(&num).unwrap();
    let mut rx = PayloadReceiver::new(layout.clone(), Modulation::Qpsk);
    let mut fill = vec![0u8; num.qpsk_bytes_per_symbol()];
    let mut x = vec![Complex32::new(0.0, 0.0); 900];
    let mut events = 0;
    let mut worst: f32 = 0.0;
    for s in 0..256 {
        fill_pattern_bytes(s, &mut fill);
        qpsk_map(&fill, &mut x);
        let est = rx.push_symbol(&x, |_| events += 1);
        worst = worst.max(est.pilot_coherence);
    }
    assert!(worst < 0.6, "coherence of fill symbols up to {worst}");
    assert_eq!(events, 0);
    // A padded payload symbol after them still decodes.
    let mut tx = PacketTx::new(layout, Modulation::Qpsk);
    tx.push_packet(9, 9, b"after the fill").unwrap();
    assert_eq!(tx.next_symbol(3, &mut x), HEADER_LEN + 14);
    let mut got = Vec::new();
    let est = rx.push_symbol(&x, |e| got.push(e.unwrap().payload.to_vec()));
    assert!(est.pilot_coherence > 0.99);
    assert_eq!(got, [b"after the fill".to_vec()]);
}

#[test]
fn tx_stream_is_packets_then_fill_of_the_symbol() {
    let num = OfdmNumerology::default();
    let layout = SymbolLayout::new(&num).unwrap();
    let mut tx = PacketTx::new(layout.clone(), Modulation::Qam16);
    let mut expect = Vec::new();
    encode_packet(4, 77, &[0xAA; 100], &mut expect).unwrap();
    tx.push_packet(4, 77, &[0xAA; 100]).unwrap();
    let mut fill = vec![0u8; 422 - expect.len()];
    fill_pattern_bytes(12, &mut fill);
    expect.extend(fill);
    let mut x = vec![Complex32::new(0.0, 0.0); 900];
    assert_eq!(tx.next_symbol(12, &mut x), 128);
    let mut reference = vec![Complex32::new(0.0, 0.0); 900];
    layout.map_symbol(&expect, Modulation::Qam16, &mut reference);
    assert_eq!(x, reference);
    assert_eq!(tx.pending_bytes(), 0);
}
