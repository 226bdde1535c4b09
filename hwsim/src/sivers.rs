//! The Sivers "Eder B" transceiver's SPI register file, as REGISTER_MAP.md describes it.
//!
//! The chip is modelled as 8 KiB of byte registers (13-bit addresses) with the chip id and the
//! die temperature read-only. A transfer is a 16-bit big-endian header `(address << 3) | command`
//! then data bytes addressing consecutive registers; on a read the chip shifts the registers out
//! during the data phase. The beam-weight tables are plain registers; the frame sequencer reads
//! them through [`SiversChip::weights`]. The temperature register follows the die's warm-up
//! ([`ThermalDrift`]) on the board clock: each transfer first samples it at the transfer's time.

use rascene_proto::geometry::ELEMENTS_PER_ARRAY;
use rascene_proto::regmap::sivers;
use rascene_proto::schedule::BeamWeights;
use rascene_proto::Complex32;

use crate::impairments::ThermalDrift;

const REGISTER_BYTES: usize = sivers::MAX_ADDRESS as usize + 1;
const CHIP_ID_BYTES: usize = 4;
const TEMPERATURE_BYTES: usize = 2;

/// Which of the two beam-weight tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum AwvTable {
    Tx,
    Rx,
}

impl AwvTable {
    fn slot(self) -> usize {
        match self {
            AwvTable::Tx => 0,
            AwvTable::Rx => 1,
        }
    }

    fn base(self) -> u16 {
        match self {
            AwvTable::Tx => sivers::TX_AWV_TABLE,
            AwvTable::Rx => sivers::RX_AWV_TABLE,
        }
    }
}

/// How the chip turns a 6-bit weight code into the weight it applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum WeightDecoding {
    /// As REGISTER_MAP.md states: x = code / 31.5 - 1 (code 32 is +0.016, 63 is +1).
    Quantised,
    /// Codes 0, 32, 63 are exactly -1, 0, +1, linear in between (`awv_quantisation = false`).
    ExactUnitLevels,
}

impl WeightDecoding {
    fn component(self, code: u16) -> f32 {
        let code = code & 0x3F;
        match self {
            WeightDecoding::Quantised => sivers::weight_value(code),
            WeightDecoding::ExactUnitLevels if code <= 32 => (code as f32 - 32.0) / 32.0,
            WeightDecoding::ExactUnitLevels => (code as f32 - 32.0) / 31.0,
        }
    }

    fn weight(self, word: u16) -> Complex32 {
        Complex32::new(self.component(word >> 6), self.component(word))
    }
}

pub(crate) struct SiversChip {
    registers: Vec<u8>,
    thermal: ThermalDrift,
    decoding: WeightDecoding,
    /// Vectors of each table (Tx, Rx) that have been written since power-up. The chip powers up
    /// with unprogrammed tables; a sequencer entry naming an unprogrammed vector is a
    /// SEQUENCER error of the core ("a beam index the Sivers tables do not hold").
    programmed: [[bool; sivers::AWV_VECTORS]; 2],
    /// Bumped by every write into each table (Tx, Rx): whoever caches decoded weights (the
    /// communication link) knows when to decode them again.
    table_generation: [u64; 2],
    /// Injected fault: beam-weight bytes shift out with bit 0 flipped.
    pub(crate) corrupt_awv_readback: bool,
}

impl SiversChip {
    pub(crate) fn new(chip_id: u32, thermal: ThermalDrift, decoding: WeightDecoding) -> SiversChip {
        let mut registers = vec![0u8; REGISTER_BYTES];
        let id_at = sivers::CHIP_ID as usize;
        registers[id_at..id_at + CHIP_ID_BYTES].copy_from_slice(&chip_id.to_be_bytes());
        let mut chip = SiversChip {
            registers,
            thermal,
            decoding,
            programmed: [[false; sivers::AWV_VECTORS]; 2],
            table_generation: [0; 2],
            corrupt_awv_readback: false,
        };
        chip.sample_temperature(0.0);
        chip
    }

    /// Kelvin the die has warmed since power-up at board time `board_time_s`.
    pub(crate) fn warmed_k(&self, board_time_s: f64) -> f64 {
        self.thermal.warmed_k(board_time_s)
    }

    /// Latches the die temperature at `board_time_s` into the temperature register.
    fn sample_temperature(&mut self, board_time_s: f64) {
        let temperature_c = self.thermal.temperature_c(board_time_s);
        let sixteenths = (temperature_c * 16.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
        let t_at = sivers::TEMPERATURE as usize;
        self.registers[t_at..t_at + TEMPERATURE_BYTES].copy_from_slice(&sixteenths.to_be_bytes());
    }

    fn is_read_only(address: usize) -> bool {
        let id = sivers::CHIP_ID as usize..sivers::CHIP_ID as usize + CHIP_ID_BYTES;
        let temperature = sivers::TEMPERATURE as usize..sivers::TEMPERATURE as usize + TEMPERATURE_BYTES;
        id.contains(&address) || temperature.contains(&address)
    }

    /// One full-duplex transfer at board time `board_time_s`; `rx` receives what the chip shifts
    /// out (zeros except read data).
    pub(crate) fn transfer(&mut self, board_time_s: f64, tx: &[u8], rx: &mut [u8]) {
        assert_eq!(tx.len(), rx.len(), "an SPI transfer is full duplex: rx.len() must equal tx.len()");
        self.sample_temperature(board_time_s);
        rx.fill(0);
        if tx.len() < 2 {
            return;
        }
        let (address, command) = sivers::parse_header([tx[0], tx[1]]);
        let start = address as usize;
        for (i, (&data, out)) in tx[2..].iter().zip(rx[2..].iter_mut()).enumerate() {
            let at = start + i;
            if at >= REGISTER_BYTES {
                break;
            }
            if command == sivers::CMD_READ {
                let in_awv_tables = (sivers::TX_AWV_TABLE as usize
                    ..sivers::RX_AWV_TABLE as usize + sivers::AWV_VECTORS * sivers::AWV_VECTOR_BYTES)
                    .contains(&at);
                *out = if self.corrupt_awv_readback && in_awv_tables {
                    self.registers[at] ^ 1
                } else {
                    self.registers[at]
                };
                continue;
            }
            let old = self.registers[at];
            let new = match command {
                sivers::CMD_WRITE => data,
                sivers::CMD_CLEAR_BITS => old & !data,
                sivers::CMD_SET_BITS => old | data,
                sivers::CMD_TOGGLE_BITS => old ^ data,
                // Commands 5 to 7 are not defined: the chip ignores them.
                _ => return,
            };
            if !Self::is_read_only(at) {
                self.registers[at] = new;
                self.note_programmed(at);
            }
        }
    }

    fn note_programmed(&mut self, address: usize) {
        for (slot, table) in [AwvTable::Tx, AwvTable::Rx].into_iter().enumerate() {
            let base = table.base() as usize;
            if (base..base + sivers::AWV_VECTORS * sivers::AWV_VECTOR_BYTES).contains(&address) {
                self.programmed[slot][(address - base) / sivers::AWV_VECTOR_BYTES] = true;
                self.table_generation[slot] += 1;
            }
        }
    }

    pub(crate) fn is_programmed(&self, table: AwvTable, vector: usize) -> bool {
        self.programmed[table.slot()].get(vector).copied().unwrap_or(false)
    }

    /// Counts the writes into `table` since power-up: unchanged means its weights are too.
    pub(crate) fn table_generation(&self, table: AwvTable) -> u64 {
        self.table_generation[table.slot()]
    }

    /// The decoded weights of vector `vector` of `table`.
    pub(crate) fn weights(&self, table: AwvTable, vector: usize) -> BeamWeights {
        let mut weights = [Complex32::new(0.0, 0.0); ELEMENTS_PER_ARRAY];
        for (element, w) in weights.iter_mut().enumerate() {
            let at = sivers::awv_address(table.base(), vector, element) as usize;
            *w = self.decoding.weight(u16::from_be_bytes([self.registers[at], self.registers[at + 1]]));
        }
        weights
    }

    /// The bitstream stepping the beam pointers (`0x80 | index`) to a sequencer entry's beams.
    pub(crate) fn point_beams(&mut self, tx_vector: u8, rx_vector: u8) {
        self.registers[sivers::TX_BEAM_POINTER as usize] = 0x80 | tx_vector;
        self.registers[sivers::RX_BEAM_POINTER as usize] = 0x80 | rx_vector;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chip_at(temperature_c: f64) -> SiversChip {
        let steady = ThermalDrift { power_up_c: temperature_c, rise_k: 0.0, time_constant_s: 1.0 };
        SiversChip::new(sivers::CHIP_ID_EDER_B, steady, WeightDecoding::Quantised)
    }

    fn read_at(chip: &mut SiversChip, board_time_s: f64, address: u16, len: usize) -> Vec<u8> {
        let mut tx = sivers::header(address, sivers::CMD_READ).to_vec();
        tx.resize(2 + len, 0xA5);
        let mut rx = vec![0xFF; tx.len()];
        chip.transfer(board_time_s, &tx, &mut rx);
        assert_eq!(&rx[..2], &[0, 0]);
        rx[2..].to_vec()
    }

    fn read(chip: &mut SiversChip, address: u16, len: usize) -> Vec<u8> {
        let mut tx = sivers::header(address, sivers::CMD_READ).to_vec();
        tx.resize(2 + len, 0xA5);
        let mut rx = vec![0xFF; tx.len()];
        chip.transfer(0.0, &tx, &mut rx);
        assert_eq!(&rx[..2], &[0, 0]);
        rx[2..].to_vec()
    }

    fn command(chip: &mut SiversChip, address: u16, command: u8, data: &[u8]) {
        let mut tx = sivers::header(address, command).to_vec();
        tx.extend_from_slice(data);
        let mut rx = vec![0; tx.len()];
        chip.transfer(0.0, &tx, &mut rx);
    }

    #[test]
    fn chip_id_and_temperature_are_read_only() {
        let mut chip = chip_at(45.0);
        assert_eq!(read(&mut chip, sivers::CHIP_ID, 4), 0x0273_1803u32.to_be_bytes());
        assert_eq!(read(&mut chip, sivers::TEMPERATURE, 2), (45 * 16i16).to_be_bytes());
        command(&mut chip, sivers::CHIP_ID, sivers::CMD_WRITE, &[0, 0, 0, 0]);
        command(&mut chip, sivers::TEMPERATURE, sivers::CMD_WRITE, &[0, 0]);
        assert_eq!(read(&mut chip, sivers::CHIP_ID, 4), 0x0273_1803u32.to_be_bytes());
        assert_eq!(read(&mut chip, sivers::TEMPERATURE, 2), (45 * 16i16).to_be_bytes());
        let cold = chip_at(-2.5);
        assert_eq!(cold.registers[0x10..0x12], (-40i16).to_be_bytes());
    }

    #[test]
    fn temperature_register_follows_the_warm_up() {
        let warming = ThermalDrift { power_up_c: 40.0, rise_k: 12.0, time_constant_s: 100.0 };
        let mut chip = SiversChip::new(sivers::CHIP_ID_EDER_B, warming, WeightDecoding::Quantised);
        for t_s in [0.0, 50.0, 100.0, 1000.0] {
            let raw = read_at(&mut chip, t_s, sivers::TEMPERATURE, 2);
            let reported = i16::from_be_bytes([raw[0], raw[1]]) as f64 / 16.0;
            let model = 40.0 + 12.0 * (1.0 - (-t_s / 100.0f64).exp());
            assert!((reported - model).abs() <= 1.0 / 32.0, "t {t_s} s: {reported} vs {model}");
        }
        assert!((chip.warmed_k(100.0) - 12.0 * (1.0 - (-1f64).exp())).abs() < 1e-12);
    }

    #[test]
    fn exact_unit_levels_decoding() {
        let mut chip = SiversChip::new(
            sivers::CHIP_ID_EDER_B,
            ThermalDrift { power_up_c: 45.0, rise_k: 0.0, time_constant_s: 1.0 },
            WeightDecoding::ExactUnitLevels,
        );
        let words: Vec<u8> = [(63u16, 32u16), (0, 63), (32, 0), (48, 16)]
            .iter()
            .flat_map(|&(i, q)| ((i << 6) | q).to_be_bytes())
            .collect();
        command(&mut chip, sivers::awv_address(sivers::TX_AWV_TABLE, 0, 0), sivers::CMD_WRITE, &words);
        let w = chip.weights(AwvTable::Tx, 0);
        assert_eq!(w[0], Complex32::new(1.0, 0.0));
        assert_eq!(w[1], Complex32::new(-1.0, 1.0));
        assert_eq!(w[2], Complex32::new(0.0, -1.0));
        assert_eq!(w[3], Complex32::new(16.0 / 31.0, -0.5));
    }

    #[test]
    fn awv_tables_write_read_and_decode() {
        let mut chip = chip_at(45.0);
        let w = Complex32::new(1.0, -1.0);
        let word = sivers::encode_weight(w).to_be_bytes();
        assert!(!chip.is_programmed(AwvTable::Rx, 5));
        let at = sivers::awv_address(sivers::RX_AWV_TABLE, 5, 3);
        command(&mut chip, at, sivers::CMD_WRITE, &word);
        assert_eq!(read(&mut chip, at, 2), word);
        assert!(chip.is_programmed(AwvTable::Rx, 5));
        assert!(!chip.is_programmed(AwvTable::Tx, 5));
        assert_eq!((chip.table_generation(AwvTable::Tx), chip.table_generation(AwvTable::Rx)), (0, 2));
        assert_eq!(chip.weights(AwvTable::Rx, 5)[3], w);
        // Untouched elements read as code 0, which is -1 - 1j.
        assert_eq!(chip.weights(AwvTable::Rx, 5)[2], Complex32::new(-1.0, -1.0));
    }

    #[test]
    fn bit_commands_and_beam_pointers() {
        let mut chip = chip_at(45.0);
        let a = sivers::TX_BEAM_POINTER;
        command(&mut chip, a, sivers::CMD_WRITE, &[0b1010_0000]);
        command(&mut chip, a, sivers::CMD_SET_BITS, &[0b0000_0011]);
        command(&mut chip, a, sivers::CMD_CLEAR_BITS, &[0b0010_0001]);
        command(&mut chip, a, sivers::CMD_TOGGLE_BITS, &[0b1000_0100]);
        assert_eq!(read(&mut chip, a, 1), [0b0000_0110]);
        chip.point_beams(7, 63);
        assert_eq!(read(&mut chip, sivers::TX_BEAM_POINTER, 1), [0x87]);
        assert_eq!(read(&mut chip, sivers::RX_BEAM_POINTER, 1), [0xBF]);
        // A read running off the top of the address space returns zeros there.
        assert_eq!(read(&mut chip, sivers::MAX_ADDRESS, 3)[1..], [0, 0]);
    }
}
