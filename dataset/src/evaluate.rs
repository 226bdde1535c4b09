//! `rascene-dataset evaluate`: the fused scene of each recorded window against its reference
//! keyframe's ground truth, with N = 1, 2, 3 and 5 fused frames and with the seed's pose
//! perturbations, per environment and averaged over environments.
//!
//! Each window is fused again here (the DSP library's [`SceneFusion`], the daemon's own) from the
//! recorded voxel grids and relative poses: N frames are the window's newest N keyframes, the
//! reference among them; a perturbed pose moves each keyframe but the reference by a rotation of
//! a drawn angle about a random axis, then a translation of a drawn length in a random direction
//! (seeded by the keyframe's sequence, so every run draws the same).

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rascene_cli::recording::NativeKind;
use rascene_cli::recording::Recording;
use rascene_dsp::fusion::{FusionConfig, FusionFrame, SceneFusion};
use rascene_dsp::keyframe_window::isometry;
use rascene_proto::ground_truth::{source, GroundTruthHeader, SCHEMA_NAME};
use rascene_proto::scene::{section as scene_section, SceneHeader};
use rascene_proto::window::WindowHeader;
use serde::Serialize;

use crate::metrics::{chamfer_distance, Chamfer, ChamferSums, DepthBreakdown, DepthSummary};
use crate::truth::{self, window_grid, Truth, TruthLayout};
use crate::{f32_values, native_header, DatasetError};

/// Which truth the metrics are against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TruthKind {
    /// The recorded depth map and occupancy (the simulated scene's exact geometry, or a real
    /// LiDAR's, whichever the dataset holds).
    Recorded,
    /// The recorded LiDAR points, as the seed's ground truth: each ray's nearest point, the
    /// points themselves for the Chamfer distance (no return on glass, none off metal).
    Lidar,
}

/// A pose perturbation: each keyframe but the reference moved by a rotation and a translation
/// of lengths drawn uniformly from these ranges.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Perturbation {
    pub rotation_deg: [f64; 2],
    pub translation_m: [f64; 2],
}

/// One evaluated setting: the frames fused and the pose perturbation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Condition {
    pub name: String,
    pub frames: usize,
    pub perturbation: Option<Perturbation>,
}

impl Condition {
    /// The seed's ablations: N = 1, 2, 3, 5 on true poses, then 5 frames with rotations of 5-10
    /// and 10-15 deg and translations of 5-10 and 10-15 cm.
    pub fn seed_ablations() -> Vec<Condition> {
        let plain = |n: usize| Condition {
            name: format!("{n} frame{}", if n == 1 { "" } else { "s" }),
            frames: n,
            perturbation: None,
        };
        let perturbed = |name: &str, rotation_deg: [f64; 2], translation_m: [f64; 2]| Condition {
            name: name.to_string(),
            frames: 5,
            perturbation: Some(Perturbation { rotation_deg, translation_m }),
        };
        vec![
            plain(1),
            plain(2),
            plain(3),
            plain(5),
            perturbed("5 frames, rot 5-10 deg", [5.0, 10.0], [0.0, 0.0]),
            perturbed("5 frames, rot 10-15 deg", [10.0, 15.0], [0.0, 0.0]),
            perturbed("5 frames, trans 5-10 cm", [0.0, 0.0], [0.05, 0.10]),
            perturbed("5 frames, trans 10-15 cm", [0.0, 0.0], [0.10, 0.15]),
        ]
    }
}

/// What is scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Predictions {
    /// Each window fused again here under each condition.
    Fused,
    /// The recording's own `scene` messages, joined to the truth by the reference keyframe: the
    /// daemon's live fusion, or a network's output written in the scene's layout
    /// (`proto/MESSAGES.md`: the OCCUPIED section and the depth map are what is scored).
    Recorded,
}

#[derive(Debug, Clone)]
pub struct EvaluateOptions {
    pub fusion: FusionConfig,
    pub truth: TruthKind,
    pub predictions: Predictions,
    /// With [`Predictions::Recorded`], one condition (its `frames`: the windows taken, the full
    /// ones of that many keyframes).
    pub conditions: Vec<Condition>,
}

impl Default for EvaluateOptions {
    fn default() -> Self {
        EvaluateOptions {
            fusion: FusionConfig::default(),
            truth: TruthKind::Recorded,
            predictions: Predictions::Fused,
            conditions: Condition::seed_ablations(),
        }
    }
}

impl EvaluateOptions {
    /// Scores the recorded scenes of the full windows of `frames` keyframes.
    pub fn recorded_scenes(truth: TruthKind, frames: usize) -> EvaluateOptions {
        EvaluateOptions {
            truth,
            predictions: Predictions::Recorded,
            conditions: vec![Condition { name: "recorded scenes".into(), frames, perturbation: None }],
            ..EvaluateOptions::default()
        }
    }
}

/// The sums of one condition over an environment's windows.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ConditionSums {
    pub depth: DepthBreakdown,
    pub chamfer: ChamferSums,
    /// Occupied voxels of the fused scenes, summed.
    pub occupied_voxels: u64,
}

/// One environment's results.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvironmentResult {
    pub name: String,
    pub path: PathBuf,
    /// Windows evaluated: full, every keyframe a measurement with a valid pose, with truth.
    pub windows: u64,
    /// Windows passed over, and why.
    pub skipped: BTreeMap<String, u64>,
    /// The voxel grid's diagonal, m (CD_diag's denominator).
    pub diagonal_m: f64,
    /// Per condition, in the order of the options.
    pub conditions: Vec<ConditionSums>,
}

/// A dataset recording's windows and truths; a truth belongs to the window whose reference
/// keyframe has its sequence.
#[derive(Debug, Clone, Default)]
pub struct DatasetRecording {
    /// In recorded order.
    pub windows: Vec<(WindowHeader, Vec<f32>)>,
    /// By the keyframe's sequence.
    pub truths: BTreeMap<u64, Truth>,
    /// The recorded scenes, by their reference keyframe's sequence.
    pub scenes: BTreeMap<u64, (SceneHeader, Vec<f32>)>,
}

/// Reads the windows and the ground truth of a recording.
pub fn read(path: &Path) -> Result<DatasetRecording, DatasetError> {
    let recording = Recording::open(path)?;
    let mut joined = DatasetRecording::default();
    let mut error = None;
    recording.for_each_message(|message| {
        let Some(schema) = message.channel.schema.as_ref() else { return Ok(ControlFlow::Continue(())) };
        let data = &message.data[..];
        if schema.name == SCHEMA_NAME {
            match Truth::from_bytes(data) {
                Ok(t) => {
                    joined.truths.insert(t.header.stamp.sequence, t);
                }
                Err(e) => {
                    error = Some(e);
                    return Ok(ControlFlow::Break(()));
                }
            }
        } else if schema.name == NativeKind::Window.schema_name() {
            match split_message::<WindowHeader>(data, path, "window") {
                Ok((header, payload)) => joined.windows.push((header, payload)),
                Err(e) => {
                    error = Some(e);
                    return Ok(ControlFlow::Break(()));
                }
            }
        } else if schema.name == NativeKind::Scene.schema_name() {
            match split_message::<SceneHeader>(data, path, "scene") {
                Ok((header, payload)) if payload.len() == header.payload_len() => {
                    joined.scenes.insert(header.stamp.sequence, (header, payload));
                }
                Ok((header, payload)) => {
                    error = Some(DatasetError::Invalid(format!(
                        "{}: scene {}: {} values where its header describes {}",
                        path.display(),
                        header.stamp.sequence,
                        payload.len(),
                        header.payload_len()
                    )));
                    return Ok(ControlFlow::Break(()));
                }
                Err(e) => {
                    error = Some(e);
                    return Ok(ControlFlow::Break(()));
                }
            }
        }
        Ok(ControlFlow::Continue(()))
    })?;
    match error {
        Some(e) => Err(e),
        None => Ok(joined),
    }
}

/// A native message's header and its `f32` payload.
fn split_message<H: bytemuck::Pod>(data: &[u8], path: &Path, what: &str) -> Result<(H, Vec<f32>), DatasetError> {
    let header = native_header::<H>(data)
        .ok_or_else(|| DatasetError::Invalid(format!("{}: a {what} of {} bytes", path.display(), data.len())))?;
    Ok((header, f32_values(&data[std::mem::size_of::<H>()..])))
}

/// Evaluates one dataset recording (windows and ground truth).
pub fn evaluate_recording(path: &Path, options: &EvaluateOptions) -> Result<EnvironmentResult, DatasetError> {
    let joined = read(path)?;
    let name = path.file_stem().map_or_else(|| path.display().to_string(), |s| s.to_string_lossy().into_owned());
    let mut result = EnvironmentResult {
        name,
        path: path.to_path_buf(),
        windows: 0,
        skipped: BTreeMap::new(),
        diagonal_m: f64::NAN,
        conditions: vec![ConditionSums::default(); options.conditions.len()],
    };
    let Some((first, _)) = joined.windows.first() else {
        return Err(DatasetError::Invalid(format!("{}: no windows (record `window`)", path.display())));
    };
    if joined.truths.is_empty() {
        return Err(DatasetError::Invalid(format!(
            "{}: no ground truth (a dataset recording has a `{}` channel: `rascene-dataset build`)",
            path.display(),
            rascene_proto::ground_truth::GROUND_TRUTH_TOPIC
        )));
    }
    let grid = window_grid(first)?;
    let layout = TruthLayout::of_window(first, &options.fusion)?;
    let mut fusion = SceneFusion::new(&options.fusion, &grid)?;
    let voxels = fusion.voxels();
    let dims = grid.dims.map(|n| n as f64 * grid.voxel_m);
    result.diagonal_m = (dims[0] * dims[0] + dims[1] * dims[1] + dims[2] * dims[2]).sqrt();
    let most_frames = options.conditions.iter().map(|c| c.frames).max().unwrap_or(1);
    let [a0, da, _] = options.fusion.depth_azimuth_deg;
    let [e0, de, _] = options.fusion.depth_elevation_deg;
    let n_azimuth = layout.ray_dims()[0];
    let mut skip = |why: &str| *result.skipped.entry(why.to_string()).or_default() += 1;

    for (window, payload) in &joined.windows {
        let count = window.frames as usize;
        if count < most_frames {
            skip("fewer keyframes than the most frames fused (the first windows)");
            continue;
        }
        if window.elements_per_frame as usize != voxels || window.dims != grid.dims {
            skip("another voxel grid than the first window's");
            continue;
        }
        let slots = &window.slots[count - most_frames..count];
        if !slots.iter().all(|s| s.stamp.is_measurement()) {
            skip("a keyframe that is not a measurement");
            continue;
        }
        if !slots[..most_frames - 1].iter().all(|s| s.relative_valid == 1) {
            skip("a keyframe without a valid pose");
            continue;
        }
        let Some(recorded) = joined.truths.get(&window.stamp.sequence) else {
            skip("no ground truth for the reference keyframe");
            continue;
        };
        let truth = match options.truth {
            TruthKind::Recorded => recorded.clone(),
            TruthKind::Lidar if recorded.header.source == source::LIDAR => recorded.clone(),
            TruthKind::Lidar => {
                truth::from_points(recorded.header.points(&recorded.payload), &recorded.header.stamp, &layout)?
            }
        };
        let truth_points = truth_surface(&truth, options.truth);
        let against = Against {
            depth: truth.header.depth_map(&truth.payload),
            surface: &truth_points,
            n_azimuth,
            ray_deg: |a: usize, e: usize| (a0 + a as f64 * da, e0 + e as f64 * de),
            diagonal_m: result.diagonal_m,
        };
        if options.predictions == Predictions::Recorded {
            let Some((scene, scene_payload)) = joined.scenes.get(&window.stamp.sequence) else {
                skip("no recorded scene of the window");
                continue;
            };
            let scene_rays = [scene.depth_dims[0] as usize, scene.depth_dims[1] as usize];
            if scene.dims != layout.dims || scene_rays != layout.ray_dims() {
                skip("a recorded scene of another grid or rays than the truth's");
                continue;
            }
            result.windows += 1;
            let grid = scene.grid();
            let occupied = scene.voxel_section(scene_payload, scene_section::OCCUPIED);
            let predicted: Vec<[f64; 3]> = (0..voxels)
                .filter(|&v| occupied[v] == 1.0)
                .map(|v| {
                    let (ix, iy, iz) = grid.voxel(v);
                    grid.centre_m(ix, iy, iz).map(f64::from)
                })
                .collect();
            let depth = scene.depth_map(scene_payload);
            let sums = &mut result.conditions[0];
            against.score(sums, depth, &predicted);
            continue;
        }
        result.windows += 1;
        for (condition, sums) in options.conditions.iter().zip(&mut result.conditions) {
            let mut rng = ChaCha8Rng::seed_from_u64(window.stamp.sequence);
            let first_slot = count - condition.frames;
            let frames: Vec<FusionFrame<'_>> = (first_slot..count)
                .map(|s| {
                    let slot = &window.slots[s];
                    let mut reference_from_frame = if s + 1 == count {
                        Isometry3::identity()
                    } else {
                        isometry(slot.relative_position_m, slot.relative_orientation_xyzw)
                    };
                    if let (Some(p), true) = (condition.perturbation, s + 1 != count) {
                        reference_from_frame *= perturbation(&mut rng, &p);
                    }
                    FusionFrame { values: &payload[s * voxels..][..voxels], reference_from_frame }
                })
                .collect();
            fusion.fuse(&frames);
            let scene = fusion.scene();
            let predicted: Vec<[f64; 3]> = (0..voxels)
                .filter(|&v| scene.occupied[v] != 0)
                .map(|v| {
                    let c = fusion.voxel_centre(v);
                    [c.x, c.y, c.z]
                })
                .collect();
            against.score(sums, scene.depth_m, &predicted);
        }
    }
    Ok(result)
}

/// One window's truth, as the scores need it.
struct Against<'a, F> {
    /// The truth's depth map and true surface (points).
    depth: &'a [f32],
    surface: &'a [[f64; 3]],
    n_azimuth: usize,
    /// Direction (azimuth, elevation) of ray (a, e), deg.
    ray_deg: F,
    diagonal_m: f64,
}

impl<F: Fn(usize, usize) -> (f64, f64) + Copy> Against<'_, F> {
    /// Adds a predicted depth map and occupied voxels' centres, scored against the truth.
    fn score(&self, sums: &mut ConditionSums, depth: &[f32], occupied: &[[f64; 3]]) {
        sums.depth.add_map(depth, self.depth, self.n_azimuth, self.ray_deg);
        sums.occupied_voxels += occupied.len() as u64;
        sums.chamfer.add(chamfer_distance(occupied, self.surface), self.diagonal_m);
    }
}

/// The true surface the Chamfer distance compares with: the occupied voxels' centres, or the
/// LiDAR's points inside the grid.
fn truth_surface(truth: &Truth, kind: TruthKind) -> Vec<[f64; 3]> {
    let h: &GroundTruthHeader = &truth.header;
    let grid = h.grid();
    match kind {
        TruthKind::Lidar => h
            .points(&truth.payload)
            .iter()
            .filter(|p| grid.voxel_containing(**p).is_some())
            .map(|p| p.map(f64::from))
            .collect(),
        TruthKind::Recorded => h
            .occupancy(&truth.payload)
            .iter()
            .enumerate()
            .filter(|(_, &o)| o == 1.0)
            .map(|(v, _)| {
                let (ix, iy, iz) = grid.voxel(v);
                grid.centre_m(ix, iy, iz).map(f64::from)
            })
            .collect(),
    }
}

/// A rotation of an angle drawn from `rotation_deg` about a random axis, then a translation of a
/// length drawn from `translation_m` in a random direction.
fn perturbation(rng: &mut ChaCha8Rng, p: &Perturbation) -> Isometry3<f64> {
    let mut direction = || loop {
        let v = Vector3::new(rng.gen_range(-1.0..=1.0), rng.gen_range(-1.0..=1.0), rng.gen_range(-1.0..=1.0));
        let n: f64 = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return Unit::new_normalize(v);
        }
    };
    let axis = direction();
    let along = direction();
    let angle = draw(rng, p.rotation_deg).to_radians();
    let length = draw(rng, p.translation_m);
    Isometry3::from_parts(
        Translation3::from(along.into_inner() * length),
        UnitQuaternion::from_axis_angle(&axis, angle),
    )
}

fn draw(rng: &mut ChaCha8Rng, [low, high]: [f64; 2]) -> f64 {
    if high > low {
        rng.gen_range(low..high)
    } else {
        low
    }
}

/// Metrics of a condition (fractions and metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ConditionSummary {
    pub depth: DepthSummary,
    pub chamfer_m: f64,
    pub chamfer_diagonal: f64,
    /// CD's two halves (predicted to true: accuracy; true to predicted: completeness).
    pub chamfer_parts: Chamfer,
    pub occupied_voxels_per_scene: f64,
}

impl EnvironmentResult {
    pub fn summary(&self, condition: usize) -> ConditionSummary {
        let sums = &self.conditions[condition];
        let (chamfer_m, chamfer_diagonal, chamfer_parts) = sums.chamfer.means();
        ConditionSummary {
            depth: sums.depth.all.summary(),
            chamfer_m,
            chamfer_diagonal,
            chamfer_parts,
            occupied_voxels_per_scene: sums.occupied_voxels as f64 / self.windows.max(1) as f64,
        }
    }
}

/// Every environment's results and their average.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub truth: TruthKind,
    pub conditions: Vec<Condition>,
    pub environments: Vec<EnvironmentResult>,
    /// Per condition: the mean over environments of each environment's metrics (the seed's
    /// "Avg." column).
    pub average: Vec<ConditionSummary>,
    /// Per condition: the depth breakdown over every environment's rays.
    pub breakdown: Vec<DepthBreakdown>,
}

impl Report {
    pub fn new(options: &EvaluateOptions, environments: Vec<EnvironmentResult>) -> Report {
        let n = options.conditions.len();
        let mean = |values: Vec<f64>| {
            let finite: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
            if finite.is_empty() {
                f64::NAN
            } else {
                finite.iter().sum::<f64>() / finite.len() as f64
            }
        };
        let average = (0..n)
            .map(|c| {
                let each: Vec<ConditionSummary> =
                    environments.iter().filter(|e| e.windows > 0).map(|e| e.summary(c)).collect();
                let of = |f: fn(&ConditionSummary) -> f64| mean(each.iter().map(f).collect());
                ConditionSummary {
                    depth: DepthSummary {
                        abs_rel: of(|s| s.depth.abs_rel),
                        mae_m: of(|s| s.depth.mae_m),
                        rmse_m: of(|s| s.depth.rmse_m),
                        coverage: of(|s| s.depth.coverage),
                        rays: each.iter().map(|s| s.depth.rays).sum(),
                    },
                    chamfer_m: of(|s| s.chamfer_m),
                    chamfer_diagonal: of(|s| s.chamfer_diagonal),
                    chamfer_parts: Chamfer {
                        accuracy_m: of(|s| s.chamfer_parts.accuracy_m),
                        completeness_m: of(|s| s.chamfer_parts.completeness_m),
                    },
                    occupied_voxels_per_scene: of(|s| s.occupied_voxels_per_scene),
                }
            })
            .collect();
        let breakdown = (0..n)
            .map(|c| {
                let mut all = DepthBreakdown::default();
                for e in &environments {
                    all.merge(&e.conditions[c].depth);
                }
                all
            })
            .collect();
        Report { truth: options.truth, conditions: options.conditions.clone(), environments, average, breakdown }
    }

    /// The tables a person reads: the average per condition, each environment at 1 and 5
    /// frames, and the breakdown by range and angle.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let windows: u64 = self.environments.iter().map(|e| e.windows).sum();
        out += &format!(
            "{} environments, {windows} windows; truth: {}\n\n",
            self.environments.len(),
            match self.truth {
                TruthKind::Recorded => "recorded depth and occupancy",
                TruthKind::Lidar => "LiDAR points",
            }
        );
        out += "| condition | AbsRel | MAE (cm) | RMSE (cm) | coverage | CD (cm) | CD_diag | occupied voxels | CD accuracy / completeness (cm) |\n";
        out += "|---|---|---|---|---|---|---|---|---|\n";
        for (condition, s) in self.conditions.iter().zip(&self.average) {
            out += &format!(
                "| {} | {} | {:.1} / {:.1} |\n",
                condition.name,
                row(s),
                100.0 * s.chamfer_parts.accuracy_m,
                100.0 * s.chamfer_parts.completeness_m
            );
        }
        for (c, condition) in self.conditions.iter().enumerate() {
            if condition.perturbation.is_some() || !(condition.frames == 1 || c + 1 == self.first_perturbed()) {
                continue;
            }
            out += &format!("\n{} by environment:\n\n", condition.name);
            out += "| environment | windows | AbsRel | MAE (cm) | RMSE (cm) | coverage | CD (cm) | CD_diag | occupied voxels |\n";
            out += "|---|---|---|---|---|---|---|---|---|\n";
            for e in &self.environments {
                out += &format!("| {} | {} | {} |\n", e.name, e.windows, row(&e.summary(c)));
            }
            let b = &self.breakdown[c];
            out += &format!("\n{} by true range (AbsRel, MAE cm, coverage):\n", condition.name);
            let range_names = ["0-2 m", "2-4 m", "4-6 m", "6-8 m", "8 m and on"];
            for (name, sums) in range_names.iter().zip(&b.by_range) {
                out += &format!("  {name:>10}: {}\n", brief(&sums.summary()));
            }
            out += &format!("{} by azimuth:\n", condition.name);
            for (i, sums) in b.by_azimuth.iter().enumerate() {
                let (first, width, _) = crate::metrics::AZIMUTH_BIN_DEG;
                let low = first + width * i as f64;
                out += &format!("  {:>4.0} to {:>3.0} deg: {}\n", low, low + width, brief(&sums.summary()));
            }
            out += &format!("{} by elevation:\n", condition.name);
            for (i, sums) in b.by_elevation.iter().enumerate() {
                let (first, width, _) = crate::metrics::ELEVATION_BIN_DEG;
                let low = first + width * i as f64;
                out += &format!("  {:>4.0} to {:>3.0} deg: {}\n", low, low + width, brief(&sums.summary()));
            }
        }
        out
    }

    /// Index one past the last unperturbed condition (the largest N on true poses).
    fn first_perturbed(&self) -> usize {
        self.conditions.iter().position(|c| c.perturbation.is_some()).unwrap_or(self.conditions.len())
    }
}

fn row(s: &ConditionSummary) -> String {
    format!(
        "{:.1} % | {:.1} | {:.1} | {:.0} % | {:.1} | {:.2} % | {:.0}",
        100.0 * s.depth.abs_rel,
        100.0 * s.depth.mae_m,
        100.0 * s.depth.rmse_m,
        100.0 * s.depth.coverage,
        100.0 * s.chamfer_m,
        100.0 * s.chamfer_diagonal,
        s.occupied_voxels_per_scene
    )
}

fn brief(s: &DepthSummary) -> String {
    format!(
        "{:5.1} %  {:5.1} cm  coverage {:3.0} %  ({} rays scored)",
        100.0 * s.abs_rel,
        100.0 * s.mae_m,
        100.0 * s.coverage,
        s.rays
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_perturbation_rotates_and_moves_by_lengths_within_its_ranges() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let p = Perturbation { rotation_deg: [10.0, 15.0], translation_m: [0.05, 0.10] };
        let mut axes = Vec::new();
        for _ in 0..200 {
            let t = perturbation(&mut rng, &p);
            let angle = t.rotation.angle().to_degrees();
            let length = t.translation.vector.norm();
            assert!((10.0..15.0).contains(&angle), "{angle} deg");
            assert!((0.05..0.10).contains(&length), "{length} m");
            axes.push(t.rotation.axis().unwrap().into_inner());
        }
        // Random axes: their mean is near the origin.
        let mean = axes.iter().sum::<Vector3<f64>>() / axes.len() as f64;
        assert!(mean.norm() < 0.2, "{mean}");
        let none = perturbation(&mut rng, &Perturbation { rotation_deg: [0.0, 0.0], translation_m: [0.0, 0.0] });
        assert_eq!(none, Isometry3::identity());
    }
}
