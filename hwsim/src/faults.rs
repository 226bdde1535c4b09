//! Faults the simulated board injects on command, as broken hardware or a broken bitstream
//! would produce them, so that the driver's detection, counting and recovery are tested.

use rascene_proto::regmap::dma;
use serde::Deserialize;

/// One injected fault. Frame faults hit the next frame that completes with both channels
/// armed; communication faults hit the next communication transfer started (a LENGTH write
/// of `rascene-comm-dma`) after the injection; chip faults last until the board is dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum Fault {
    /// The Rx (S2MM) transfer of the next frame ends with this error; the channel halts.
    RxDmaError { error: DmaError },
    /// The Tx (MM2S) transfer of the next frame ends with this error; the channel halts.
    TxDmaError { error: DmaError },
    /// The next Rx burst never asserts TLAST: its S2MM transfer never completes and takes no
    /// further data until the DMA is reset. No FRAME_DONE.
    MissingTlast,
    /// The next Rx burst asserts TLAST after `bytes`: S2MM LENGTH reads short.
    ShortTransfer { bytes: u32 },
    /// `count` interrupts are lost before the next frame's reaches software: the UIO count jumps
    /// by `count + 1`.
    MissedInterrupts { count: u32 },
    /// The Sivers chip shifts out beam-weight bytes with bit 0 flipped (a stuck MISO line).
    CorruptBeamReadback,
    /// The next communication transfer airs `min(after_symbols, its symbols)` symbols, then
    /// ends with this error: the comm DMA's MM2S channel halts (error bit, Err_Irq, Halted) and
    /// the rest of the transfer is dropped.
    CommDmaError { error: DmaError, after_symbols: u32 },
}

/// The three DMASR error bits of PG021.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DmaError {
    /// DMAIntErr: e.g. a packet longer than LENGTH.
    Internal,
    /// DMASlvErr: the memory slave answered with an error.
    Slave,
    /// DMADecErr: the address decoded to nothing.
    Decode,
}

impl DmaError {
    pub fn dmasr_bit(self) -> u32 {
        match self {
            DmaError::Internal => dma::DMASR_DMA_INT_ERR,
            DmaError::Slave => dma::DMASR_DMA_SLV_ERR,
            DmaError::Decode => dma::DMASR_DMA_DEC_ERR,
        }
    }
}

impl Fault {
    /// Whether the fault hits one sensing frame (queued with the other frame faults).
    pub fn is_frame_fault(self) -> bool {
        !matches!(self, Fault::CorruptBeamReadback | Fault::CommDmaError { .. })
    }

    /// Whether the fault hits one communication transfer (queued apart from the frame faults).
    pub fn is_comm_fault(self) -> bool {
        matches!(self, Fault::CommDmaError { .. })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    struct Line {
        fault: Fault,
    }

    #[test]
    fn faults_parse_as_the_control_socket_sends_them_and_are_classified() {
        let line: Line =
            toml::from_str(r#"fault = { kind = "comm_dma_error", error = "slave", after_symbols = 3 }"#).unwrap();
        assert_eq!(line.fault, Fault::CommDmaError { error: DmaError::Slave, after_symbols: 3 });
        assert!(line.fault.is_comm_fault() && !line.fault.is_frame_fault());
        let line: Line = toml::from_str(r#"fault = { kind = "rx_dma_error", error = "decode" }"#).unwrap();
        assert!(line.fault.is_frame_fault() && !line.fault.is_comm_fault());
        assert!(!Fault::CorruptBeamReadback.is_frame_fault() && !Fault::CorruptBeamReadback.is_comm_fault());
        let missing = toml::from_str::<Line>(r#"fault = { kind = "comm_dma_error", error = "slave" }"#);
        assert!(missing.unwrap_err().to_string().contains("after_symbols"));
    }
}
