//! Measuring a calibration (`rascened calibrate`): one-hot frames captured on the board, the
//! background or the reflector measured from them (`rascene_dsp::calibration`, where the
//! mathematics is), the file written. The file and how the daemon applies it:
//! `rascene_proto::calibration` and `proto/CALIBRATION.md`.

use std::path::Path;
use std::time::Duration;

use rascene_driver::BoardConfig;
use rascene_dsp::calibration::{measure_background, measure_reflector, PairSpectra};
use rascene_dsp::tx::SensingWaveform;
use rascene_proto::calibration::{CalibrationTable, HAS_BACKGROUND, HAS_PAIR_GAINS};
use rascene_proto::geometry::PAIRS;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::schedule::FrameSchedule;
use tracing::{info, warn};

use crate::board::BoardSetup;
use crate::config::DaemonConfig;
use crate::error::DaemonError;

/// Frames a capture may lose (faults and gaps in the frame counter), as a fraction of the frames
/// it averages; at least one is always allowed.
pub const MAX_LOST_FRACTION: f64 = 0.1;

/// The most frames a capture of `frames` may lose.
pub fn max_lost_frames(frames: u32) -> u32 {
    ((frames as f64 * MAX_LOST_FRACTION).floor() as u32).max(1)
}

/// What `rascened calibrate` measures.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationStep {
    /// The background of an empty scene (absorber in front of the array, or an anechoic room).
    Background,
    /// Pair gains and timing offset from a corner reflector whose phase centre (for a trihedral,
    /// its apex) is at `position_m`, with the background of an earlier step removed.
    Reflector { position_m: [f64; 3] },
}

/// Measures one step on the board of `setup` over `frames` frames and writes the result to
/// `output`, on top of `base` (an earlier step's file) when given. RF is on only while frames
/// are taken.
pub fn run(
    config: &DaemonConfig,
    setup: BoardSetup,
    step: &CalibrationStep,
    frames: u32,
    base: Option<&Path>,
    output: &Path,
) -> Result<CalibrationTable, DaemonError> {
    let numerology = &config.numerology;
    let mut table = match base {
        Some(path) => CalibrationTable::load(path, numerology)?,
        None => CalibrationTable::empty(numerology, PAIRS),
    };
    if matches!(step, CalibrationStep::Reflector { .. }) && !table.has_background() {
        warn!(
            "no background in the base calibration: the Tx->Rx leakage stays in the reflector measurement \
             (measure `calibrate background` first and pass it with --background)"
        );
    }
    let spectra = capture(config, setup, frames)?;
    match step {
        CalibrationStep::Background => {
            let background = measure_background(&spectra)?;
            info!("background: leakage {:.1} dB over its noise in the median pair", background.leakage_over_noise_db);
            info!(frames = background.frames, "background measured: mean |B|^2 {:.1} dB", background.mean_power_db);
            table.background = background.spectrum;
            table.flags |= HAS_BACKGROUND;
            table.background_frames = background.frames;
        }
        CalibrationStep::Reflector { position_m } => {
            let background = table.has_background().then_some(table.background.as_slice());
            let measured = measure_reflector(&spectra, background, numerology, &config.geometry(), *position_m)?;
            let fit = measured.fit;
            info!(
                frames = measured.frames,
                "reflector fit: Tx->Rx delay {:.3} ns, pair gains spread {:.1} dB, residual {:.1} dB",
                fit.tx_rx_delay_s * 1e9,
                fit.gain_spread_db,
                fit.residual_db
            );
            info!("reflector: {:.1} dB over the noise of its fitted pair gains", measured.over_noise_db);
            table.flags |= HAS_PAIR_GAINS;
            table.tx_rx_delay_s = fit.tx_rx_delay_s;
            table.pair_gain = fit.pair_gain;
            table.mean_pair_gain = fit.rms_pair_gain;
            table.fit_residual_db = fit.residual_db;
            table.reflector_position_m = *position_m;
            table.reflector_frames = measured.frames;
        }
    }
    table.created_unix_ns = crate::stats::unix_time_ns();
    table.validate()?;
    std::fs::write(output, table.to_bytes())
        .map_err(|e| DaemonError::Calibration(format!("cannot write {}: {e}", output.display())))?;
    info!("calibration written to {}", output.display());
    Ok(table)
}

/// Averages `frames` one-hot frames of the board (RF on for the capture only; frames that
/// clipped or failed are skipped and counted).
pub fn capture(config: &DaemonConfig, setup: BoardSetup, frames: u32) -> Result<PairSpectra, DaemonError> {
    let BoardSetup { mut board, mut rx_buffers, .. } = setup;
    configure_one_hot(config, &mut board)?;
    capture_on(&mut board, &mut rx_buffers, &config.numerology, frames, true)
}

/// Configures `board` for one-hot frames of the fill pattern, as the captures need.
pub fn configure_one_hot(config: &DaemonConfig, board: &mut rascene_driver::Board) -> Result<(), DaemonError> {
    board.configure(&BoardConfig {
        numerology: config.numerology.clone(),
        schedule: FrameSchedule::OneHot,
        watchdog_timeout: config.watchdog_timeout(),
        comm_beam: None,
    })?;
    SensingWaveform::fill_pattern(&config.numerology).write_burst(&config.numerology, board.tx_samples_mut());
    Ok(())
}

/// [`capture`] on a board [`configure_one_hot`] set up, with RF on or off; the board is
/// stopped (RF off) afterwards, its Rx buffers back in `rx_buffers`.
pub fn capture_on(
    board: &mut rascene_driver::Board,
    rx_buffers: &mut Vec<Box<dyn rascene_driver::DmaBuffer>>,
    numerology: &OfdmNumerology,
    frames: u32,
    rf: bool,
) -> Result<PairSpectra, DaemonError> {
    let numerology = numerology.clone();
    let waveform = SensingWaveform::fill_pattern(&numerology);
    let mut spectra = PairSpectra::new(&numerology, &waveform);
    let first = rx_buffers.pop().ok_or(DaemonError::Hardware("no Rx buffer".into()))?;
    board.arm(first).map_err(|f| f.error)?;
    board.start(rf)?;
    let timeout = Duration::from_secs_f64(3.0 / numerology.frame_rate_hz).max(Duration::from_millis(300));
    let (mut clipped, mut failed, mut lost) = (0u32, 0u32, 0u64);
    let mut last_counter: Option<u64> = None;
    let max_lost = max_lost_frames(frames) as u64;
    let result = loop {
        if spectra.frames() >= frames {
            break Ok(());
        }
        if lost + failed as u64 > max_lost {
            break Err(DaemonError::Calibration(format!(
                "{} of the frames were lost ({failed} faults, {lost} missing from the frame counter), more than the {max_lost} \
                 a capture of {frames} may lose",
                lost + failed as u64
            )));
        }
        match board.wait_frame(timeout) {
            Ok(frame) => {
                let info = frame.info;
                if let Some(last) = last_counter {
                    lost += info.frame_counter.saturating_sub(last + 1);
                }
                last_counter = Some(info.frame_counter);
                let rf_as_asked = if rf { info.rf_on_throughout() } else { info.rf_off_throughout() };
                if !rf_as_asked {
                    board.arm(frame.buffer).map_err(|f| f.error)?;
                    break Err(DaemonError::Calibration(format!(
                        "RF was {} for {} of the {} symbols of frame {} (the FPGA watchdog fired, or RF was switched): \
                         the capture does not measure what it should",
                        if rf { "on" } else { "off" },
                        if rf { info.rf_symbols } else { info.symbols - info.rf_symbols },
                        info.symbols,
                        info.frame_counter
                    )));
                }
                let spare = rx_buffers.pop();
                if frame.info.clipped_samples > 0 {
                    clipped += 1;
                } else {
                    spectra.add_frame(&frame.buffer.as_slice()[..numerology.frame_samples() * 4]);
                }
                match spare {
                    Some(next) => {
                        board.arm(next).map_err(|f| f.error)?;
                        rx_buffers.push(frame.buffer);
                    }
                    None => board.arm(frame.buffer).map_err(|f| f.error)?,
                }
                board.kick_watchdog();
            }
            Err(fault) => {
                failed += 1;
                warn!("calibration frame lost: {}", fault.error);
                if let Some(buffer) = fault.buffer {
                    board.arm(buffer).map_err(|f| f.error)?;
                }
            }
        }
        if clipped > frames.max(10) {
            break Err(DaemonError::Hardware(format!(
                "{clipped} frames clipped at the ADC: lower the Tx power or move the reflector farther"
            )));
        }
    };
    let rf_stayed_on = !rf || board.rf_on();
    board.rf_off();
    board.stop();
    // The armed buffer comes back with the stopped DMA (`stop` resets it).
    if let Some(buffer) = board.take_armed() {
        rx_buffers.push(buffer);
    }
    result?;
    if !rf_stayed_on {
        return Err(DaemonError::Calibration(
            "RF went off during the capture (the FPGA watchdog fired): the capture is not trusted".into(),
        ));
    }
    if clipped + failed > 0 {
        warn!(clipped, failed, "frames left out of the capture");
    }
    Ok(spectra)
}
