//! What the benchmarks share.

/// Rayleigh-like noise magnitudes (a fixed pseudo-random sequence per `seed`): what the outputs
/// see in most cells.
pub fn rayleigh_noise(cells: usize, seed: u64) -> Vec<f32> {
    let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ seed;
    (0..cells)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let u = ((state >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
            (-2.0 * u.ln()).sqrt() as f32
        })
        .collect()
}
