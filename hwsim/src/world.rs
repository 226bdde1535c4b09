//! The simulated world's extent: what every scene coordinate and trajectory position must lie
//! within, for the scene and the motion alike.

use rascene_proto::ConfigError;

/// Largest distance of any scene coordinate from the world origin, m.
pub const MAX_SCENE_DISTANCE_M: f64 = 100.0;

/// Refuses a position that is not finite or lies farther than [`MAX_SCENE_DISTANCE_M`] from the
/// origin, naming `key`.
pub(crate) fn check_position(key: &str, p: [f64; 3]) -> Result<(), ConfigError> {
    let distance = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    if !(p.iter().all(|c| c.is_finite()) && distance <= MAX_SCENE_DISTANCE_M) {
        return Err(ConfigError::out_of_range(
            key,
            format!("{p:?}"),
            format!("finite coordinates within {MAX_SCENE_DISTANCE_M} m of the origin"),
        ));
    }
    Ok(())
}
