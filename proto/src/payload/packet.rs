//! Packets: the header, its scrambling and both CRCs.

use super::*;

/// Why a packet was rejected. Every variant names the field that failed and what is accepted.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PacketError {
    #[error("packet magic: found bytes {found:02x?}, accepted: the scrambled magic {SYNC:02x?} (magic {MAGIC:#010x})")]
    BadMagic { found: [u8; 4] },
    #[error("packet header CRC-32: computed {computed:#010x}, header_crc says {received:#010x}")]
    HeaderCrc { computed: u32, received: u32 },
    #[error("packet header: version = {found} is not supported; accepted: {VERSION}")]
    UnsupportedVersion { found: u8 },
    #[error(
        "packet header of stream {stream_id} sequence {sequence}: payload_len = {len} is out of range; \
         accepted: 0 to {MAX_PAYLOAD_BYTES} bytes"
    )]
    LengthOutOfRange { stream_id: u16, sequence: u64, len: u64 },
    #[error(
        "payload CRC-32 of stream {stream_id} sequence {sequence} ({len} bytes): computed {computed:#010x}, \
         payload_crc says {received:#010x}"
    )]
    PayloadCrc { stream_id: u16, sequence: u64, len: usize, computed: u32, received: u32 },
    #[error("packet truncated: {needed} bytes needed (header + payload_len), {available} available")]
    Truncated { needed: usize, available: usize },
}

/// The fields of a packet header (magic, version and header CRC are implied).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacketHeader {
    pub stream_id: u16,
    pub sequence: u64,
    pub payload_len: u32,
    /// CRC-32 of the unscrambled payload.
    pub payload_crc: u32,
}

impl PacketHeader {
    /// The header of `payload`; errors if the payload is longer than [`MAX_PAYLOAD_BYTES`].
    pub fn for_payload(stream_id: u16, sequence: u64, payload: &[u8]) -> Result<Self, PacketError> {
        if payload.len() > MAX_PAYLOAD_BYTES {
            return Err(PacketError::LengthOutOfRange { stream_id, sequence, len: payload.len() as u64 });
        }
        Ok(PacketHeader { stream_id, sequence, payload_len: payload.len() as u32, payload_crc: crc32(payload) })
    }

    /// The unscrambled header bytes (little-endian fields, `PAYLOAD.md`).
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let mut h = [0u8; HEADER_LEN];
        h[0..4].copy_from_slice(&MAGIC.to_le_bytes());
        h[4] = VERSION;
        h[5] = 0; // reserved
        h[6..8].copy_from_slice(&self.stream_id.to_le_bytes());
        h[8..16].copy_from_slice(&self.sequence.to_le_bytes());
        h[16..20].copy_from_slice(&self.payload_len.to_le_bytes());
        h[20..24].copy_from_slice(&self.payload_crc.to_le_bytes());
        let crc = crc32(&h[..24]);
        h[24..28].copy_from_slice(&crc.to_le_bytes());
        h
    }

    /// Parses unscrambled header bytes. Checks, in this order: magic, header CRC (so that
    /// garbage after a chance magic is reported as a CRC error, not as a strange field),
    /// version, payload length.
    pub fn decode(h: &[u8; HEADER_LEN]) -> Result<Self, PacketError> {
        let le32 = |o: usize| u32::from_le_bytes([h[o], h[o + 1], h[o + 2], h[o + 3]]);
        if le32(0) != MAGIC {
            return Err(PacketError::BadMagic { found: [h[0], h[1], h[2], h[3]] });
        }
        let (computed, received) = (crc32(&h[..24]), le32(24));
        if computed != received {
            return Err(PacketError::HeaderCrc { computed, received });
        }
        if h[4] != VERSION {
            return Err(PacketError::UnsupportedVersion { found: h[4] });
        }
        let stream_id = u16::from_le_bytes([h[6], h[7]]);
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&h[8..16]);
        let sequence = u64::from_le_bytes(seq);
        let payload_len = le32(16);
        if payload_len as usize > MAX_PAYLOAD_BYTES {
            return Err(PacketError::LengthOutOfRange { stream_id, sequence, len: payload_len as u64 });
        }
        Ok(PacketHeader { stream_id, sequence, payload_len, payload_crc: le32(20) })
    }
}

/// CRC-32 as in IEEE 802.3 / zlib (reflected polynomial 0x04C11DB7, init and final XOR
/// 0xFFFFFFFF; `crc32fast`).
pub fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// Appends the scrambled packet of `payload` to `out`: what goes onto the byte stream.
pub fn encode_packet(stream_id: u16, sequence: u64, payload: &[u8], out: &mut Vec<u8>) -> Result<(), PacketError> {
    let header = PacketHeader::for_payload(stream_id, sequence, payload)?;
    let mut h = header.encode();
    for (b, m) in h.iter_mut().zip(HEADER_MASK) {
        *b ^= m;
    }
    let start = out.len();
    out.extend_from_slice(&h);
    out.extend_from_slice(payload);
    Prbs23::new(payload_seed(stream_id, sequence)).apply(&mut out[start + HEADER_LEN..]);
    Ok(())
}

/// Decodes the scrambled packet at the start of `bytes`, descrambling its payload in place.
/// Returns the header and the payload; the packet occupies `HEADER_LEN + payload.len()` bytes.
pub fn decode_packet(bytes: &mut [u8]) -> Result<(PacketHeader, &[u8]), PacketError> {
    if bytes.len() < HEADER_LEN {
        return Err(PacketError::Truncated { needed: HEADER_LEN, available: bytes.len() });
    }
    let header = descramble_header(&bytes[..HEADER_LEN])?;
    let needed = HEADER_LEN + header.payload_len as usize;
    if bytes.len() < needed {
        return Err(PacketError::Truncated { needed, available: bytes.len() });
    }
    let payload = &mut bytes[HEADER_LEN..needed];
    check_payload(&header, payload)?;
    Ok((header, &bytes[HEADER_LEN..needed]))
}

pub(super) fn descramble_header(scrambled: &[u8]) -> Result<PacketHeader, PacketError> {
    let mut h = [0u8; HEADER_LEN];
    for ((d, s), m) in h.iter_mut().zip(scrambled).zip(HEADER_MASK) {
        *d = s ^ m;
    }
    PacketHeader::decode(&h)
}

/// Descrambles `payload` in place and checks its CRC; on a mismatch scrambles it back (so that
/// a receiver hunting for the next packet sees the bytes as sent) and names the packet.
pub(super) fn check_payload(header: &PacketHeader, payload: &mut [u8]) -> Result<(), PacketError> {
    let seed = payload_seed(header.stream_id, header.sequence);
    Prbs23::new(seed).apply(payload);
    let computed = crc32(payload);
    if computed != header.payload_crc {
        Prbs23::new(seed).apply(payload);
        return Err(PacketError::PayloadCrc {
            stream_id: header.stream_id,
            sequence: header.sequence,
            len: payload.len(),
            computed,
            received: header.payload_crc,
        });
    }
    Ok(())
}
