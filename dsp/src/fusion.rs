//! The seed paper's multi-frame fusion ("Spatially Adaptive Warping and Fusion"), classical: a
//! keyframe window's voxel grids carried into the reference frame and fused there, with heads
//! for an occupancy grid and a depth map.
//!
//! **Warping W.** Each source voxel `x_i` of frame `i` goes to `T_r<-i x_i` in the reference
//! frame and is splatted onto the target voxels whose centres lie within `radius_voxels` of it
//! (the seed's R = 2, a ball of about 33 voxels) with the isotropic Gaussian `K_sigma`.
//!
//! **Fusion A.** The normalised weighted average
//! `Z_r(x) = sum w F / (sum w + epsilon)`, weights `w = K_sigma * alpha(C)^eta` with `alpha` the
//! softplus and the seed's `eta = 3`.
//! - The feature `F` is the voxel's level in dB over its own frame's median, the frame's noise
//!   level, clamped at 0.
//! - The seed learns the confidence logit `C`; here it comes from the frame's own evidence, the
//!   same level: `C = (F - confidence_offset_db) / confidence_scale_db`. A voxel well above its
//!   frame's noise is reliable, one at the noise is not.
//! - Source voxels whose weight `alpha(C)^eta` is below `min_weight` are not splatted. That is
//!   the seed's sparse projection: noise adds almost nothing to the average and costs most of
//!   the time.
//!
//! **Consensus.** A weighted average alone keeps a reflection seen by one frame only (a multipath
//! ghost moves with the pose) wherever the other frames contribute nothing.
//! - The seed's learned confidence removes such ghosts; here each target voxel counts the frames
//!   that *observe* it (it lies inside their grid) and the frames that *agree* (one of their
//!   voxels at `occupied_db` or more splats onto it).
//! - A voxel is occupied when its fused level is at least `occupied_db` and at least
//!   `min_agreement` of the frames observing it agree. With one frame, that is the frame's own
//!   threshold: the single-frame baseline.
//!
//! **Depth.** Along each ray of the depth map's azimuth x elevation grid in the reference frame,
//! the first run of occupied voxels beyond `min_range_m`, and in it the range where the fused
//! level peaks: the first surface (its response spreads about a voxel either side, and the
//! splat another R; the peak, not the run's near edge, is where the surface is). NaN where the
//! ray meets none.
//!
//! Everything is allocated by [`SceneFusion::new`]; [`SceneFusion::fuse`] allocates nothing, and
//! [`SceneFusion::scene`] borrows what it made.

use std::mem::MaybeUninit;

use nalgebra::{Isometry3, Point3};
use rascene_proto::error::check_range;
use rascene_proto::geometry::direction;
use rascene_proto::scene::{section, SceneHeader};
use rascene_proto::window::{WindowHeader, CONTENT_VOXEL_GRID, MAX_WINDOW_FRAMES};
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

use crate::keyframe_window::isometry;
use crate::voxel_grid::VoxelGridConfig;

/// Frames one window can fuse: the agreement and observation masks are 16 bits.
pub const MAX_FUSED_FRAMES: usize = MAX_WINDOW_FRAMES;
/// The largest `radius_voxels`.
pub const MAX_RADIUS: usize = 4;
/// The noise median is taken over every 7th voxel (a prime: no alignment with the grid's rows).
const MEDIAN_STRIDE: usize = 7;

/// `[outputs.scene]`: how a window's frames are fused, and the heads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Publish `<prefix>/scene`, fused from every window. Unset: whenever `[outputs.window]`
    /// and `[outputs.voxel_grid]` are both enabled; `true` with either off is refused.
    pub enabled: Option<bool>,
    /// Target voxels a source voxel reaches along each axis (the seed's R).
    pub radius_voxels: usize,
    /// The Gaussian kernel's sigma, voxels.
    pub sigma_voxels: f64,
    /// Sharpness of the confidence weighting (the seed's eta).
    pub eta: f64,
    /// Level at which the confidence logit is 0, dB over the frame's median.
    pub confidence_offset_db: f64,
    /// dB per unit of the confidence logit.
    pub confidence_scale_db: f64,
    /// Source voxels weighing less than this (`alpha(C)^eta`) are not splatted.
    pub min_weight: f64,
    /// Fused level of an occupied voxel, dB over the noise; also what counts as a frame's
    /// agreement.
    pub occupied_db: f64,
    /// Fraction of the frames observing a voxel that must agree for it to be occupied.
    pub min_agreement: f64,
    /// The depth map's rays: azimuth and elevation, first, step and count, deg.
    pub depth_azimuth_deg: [f64; 3],
    pub depth_elevation_deg: [f64; 3],
    /// Nearer voxels of a frame are not splatted and do not end a ray: there the Tx->Rx
    /// leakage, the strongest response of every frame, is no part of the scene, m.
    pub min_range_m: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        FusionConfig {
            enabled: None,
            radius_voxels: 2,
            sigma_voxels: 1.0,
            eta: 3.0,
            confidence_offset_db: 10.0,
            confidence_scale_db: 3.0,
            // alpha(C)^eta = 0.05 at 7.6 dB over the median: about two noise voxels in a hundred
            // (Rayleigh) pass, where 1e-3 would let a quarter of them through.
            min_weight: 0.05,
            occupied_db: 15.0,
            min_agreement: 0.5,
            // The sensor's field of view, +-60 x +-30 degrees, one ray per degree.
            depth_azimuth_deg: [-60.0, 1.0, 121.0],
            depth_elevation_deg: [-30.0, 1.0, 61.0],
            min_range_m: 1.0,
        }
    }
}

impl FusionConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("outputs.scene.radius_voxels", self.radius_voxels, 0, MAX_RADIUS, "voxels")?;
        check_range("outputs.scene.sigma_voxels", self.sigma_voxels, 0.1, 4.0, "voxels")?;
        check_range("outputs.scene.eta", self.eta, 0.0, 10.0, "")?;
        check_range("outputs.scene.confidence_scale_db", self.confidence_scale_db, 0.1, 40.0, "dB")?;
        check_range("outputs.scene.confidence_offset_db", self.confidence_offset_db, -40.0, 60.0, "dB")?;
        check_range("outputs.scene.min_weight", self.min_weight, 0.0, 1.0, "")?;
        check_range("outputs.scene.occupied_db", self.occupied_db, 0.0, 100.0, "dB")?;
        check_range("outputs.scene.min_agreement", self.min_agreement, 0.0, 1.0, "")?;
        check_range("outputs.scene.min_range_m", self.min_range_m, 0.0, 50.0, "m")?;
        for (name, [_, step, n]) in [
            ("outputs.scene.depth_azimuth_deg", self.depth_azimuth_deg),
            ("outputs.scene.depth_elevation_deg", self.depth_elevation_deg),
        ] {
            check_range(&format!("{name} (step)"), step, 0.01, 90.0, "deg")?;
            check_range(&format!("{name} (count)"), n, 1.0, 4096.0, "rays")?;
        }
        Ok(())
    }
}

/// One frame of a window: its voxel values (the voxel grid's order, linear amplitude) and the
/// transform from its sensor frame to the reference's, `T_r<-i`.
#[derive(Debug, Clone, Copy)]
pub struct FusionFrame<'a> {
    pub values: &'a [f32],
    pub reference_from_frame: Isometry3<f64>,
}

/// What one fusion gives, on the voxel grid in the reference frame.
#[derive(Debug)]
pub struct FusedScene<'a> {
    /// Z_r: the fused level, dB over the noise (0 where nothing contributed).
    pub level_db: &'a [f32],
    /// Frames observing each voxel, and those agreeing it holds something.
    pub observing: &'a [u8],
    pub agreeing: &'a [u8],
    /// 1 where occupied.
    pub occupied: &'a [u8],
    /// Range of the first surface along each ray, m, elevation-major (`e * n_azimuth + a`); NaN
    /// for none.
    pub depth_m: &'a [f32],
}

/// The fusion of windows on one voxel grid.
pub struct SceneFusion {
    config: FusionConfig,
    grid: VoxelGridConfig,
    dims: [usize; 3],
    /// The sums of A: weighted features and weights.
    numerator: Vec<f32>,
    denominator: Vec<f32>,
    observing_mask: Vec<u16>,
    agreeing_mask: Vec<u16>,
    level_db: Vec<f32>,
    observing: Vec<u8>,
    agreeing: Vec<u8>,
    occupied: Vec<u8>,
    depth_m: Vec<f32>,
    rays: Vec<[f64; 3]>,
    /// exp(-d^2 / 2 sigma^2) for d = -R..=R whole voxels.
    whole_voxel_kernel: [f64; 2 * MAX_RADIUS + 1],
    /// Per ray: the ranges where it enters and leaves the grid.
    ray_spans: Vec<(f64, f64)>,
    /// Per voxel: its centre lies at `min_range_m` or more from the sensor.
    beyond_min_range: Vec<bool>,
    median_scratch: Vec<f32>,
}

impl SceneFusion {
    pub fn new(config: &FusionConfig, grid: &VoxelGridConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        grid.validate()?;
        let dims = grid.dims.map(|n| n as usize);
        let voxels = dims.iter().product();
        let n_azimuth = config.depth_azimuth_deg[2] as usize;
        let n_elevation = config.depth_elevation_deg[2] as usize;
        let mut rays = Vec::with_capacity(n_azimuth * n_elevation);
        for e in 0..n_elevation {
            let elevation = config.depth_elevation_deg[0] + e as f64 * config.depth_elevation_deg[1];
            for a in 0..n_azimuth {
                let azimuth = config.depth_azimuth_deg[0] + a as f64 * config.depth_azimuth_deg[1];
                rays.push(direction(azimuth.to_radians(), elevation.to_radians()));
            }
        }
        let low = grid.origin_m;
        let high = [0, 1, 2].map(|axis| low[axis] + dims[axis] as f64 * grid.voxel_m);
        let mut fusion = SceneFusion {
            config: config.clone(),
            grid: grid.clone(),
            dims,
            numerator: vec![0.0; voxels],
            denominator: vec![0.0; voxels],
            observing_mask: vec![0; voxels],
            agreeing_mask: vec![0; voxels],
            level_db: vec![0.0; voxels],
            observing: vec![0; voxels],
            agreeing: vec![0; voxels],
            occupied: vec![0; voxels],
            depth_m: vec![f32::NAN; rays.len()],
            whole_voxel_kernel: std::array::from_fn(|k| {
                let d = k as f64 - config.radius_voxels as f64;
                (-d * d / (2.0 * config.sigma_voxels * config.sigma_voxels)).exp()
            }),
            ray_spans: rays.iter().map(|&d| ray_span(d, low, high)).collect(),
            rays,
            beyond_min_range: vec![false; voxels],
            median_scratch: Vec::with_capacity(voxels),
        };
        for v in 0..voxels {
            fusion.beyond_min_range[v] = fusion.voxel_centre(v).coords.norm() >= config.min_range_m;
        }
        Ok(fusion)
    }

    pub fn voxels(&self) -> usize {
        self.numerator.len()
    }

    /// The depth map's size: (n_azimuth, n_elevation).
    pub fn depth_dims(&self) -> (usize, usize) {
        (self.config.depth_azimuth_deg[2] as usize, self.config.depth_elevation_deg[2] as usize)
    }

    fn index(&self, i: [usize; 3]) -> usize {
        (i[0] * self.dims[1] + i[1]) * self.dims[2] + i[2]
    }

    /// Continuous voxel coordinates of a point (voxel (i, j, k) spans [i, i + 1) on each axis).
    fn voxel_coordinates(&self, p: &Point3<f64>) -> [f64; 3] {
        let o = self.grid.origin_m;
        [(p.x - o[0]) / self.grid.voxel_m, (p.y - o[1]) / self.grid.voxel_m, (p.z - o[2]) / self.grid.voxel_m]
    }

    fn centre(&self, i: [usize; 3]) -> Point3<f64> {
        let o = self.grid.origin_m;
        let v = self.grid.voxel_m;
        Point3::new(o[0] + (i[0] as f64 + 0.5) * v, o[1] + (i[1] as f64 + 0.5) * v, o[2] + (i[2] as f64 + 0.5) * v)
    }

    fn inside(&self, c: [f64; 3]) -> bool {
        (0..3).all(|axis| c[axis] >= 0.0 && c[axis] < self.dims[axis] as f64)
    }

    /// The reference-frame centre of voxel `index` (the voxel grid's order), m.
    pub fn voxel_centre(&self, index: usize) -> Point3<f64> {
        self.centre(self.voxel_of(index))
    }

    /// (ix, iy, iz) of voxel `index` (the voxel grid's order).
    fn voxel_of(&self, index: usize) -> [usize; 3] {
        let n = self.dims;
        [index / (n[1] * n[2]), (index / n[2]) % n[1], index % n[2]]
    }

    /// The voxel holding reference-frame point `p`, if the grid does.
    pub fn voxel_containing(&self, p: &Point3<f64>) -> Option<usize> {
        let c = self.voxel_coordinates(p);
        self.inside(c).then(|| self.index(c.map(|x| x as usize)))
    }

    /// What the last [`fuse`](Self::fuse) made.
    pub fn scene(&self) -> FusedScene<'_> {
        FusedScene {
            level_db: &self.level_db,
            observing: &self.observing,
            agreeing: &self.agreeing,
            occupied: &self.occupied,
            depth_m: &self.depth_m,
        }
    }

    /// Fuses `frames` (at most [`MAX_FUSED_FRAMES`], each with this grid's voxels) into the
    /// reference frame, the one whose transform is the identity, whichever it is; read the
    /// result with [`scene`](Self::scene).
    pub fn fuse(&mut self, frames: &[FusionFrame<'_>]) {
        assert!(frames.len() <= MAX_FUSED_FRAMES, "{} frames; at most {MAX_FUSED_FRAMES}", frames.len());
        let voxels = self.voxels();
        self.numerator.fill(0.0);
        self.denominator.fill(0.0);
        self.observing_mask.fill(0);
        self.agreeing_mask.fill(0);
        for (f, frame) in frames.iter().enumerate() {
            assert_eq!(frame.values.len(), voxels, "frame {f}: {} values for {voxels} voxels", frame.values.len());
            self.observe(f, &frame.reference_from_frame);
            self.splat(f, frame);
        }
        let epsilon = 1e-12f32;
        let occupied_db = self.config.occupied_db as f32;
        for v in 0..voxels {
            let level = self.numerator[v] / (self.denominator[v] + epsilon);
            let observing = self.observing_mask[v].count_ones() as u8;
            let agreeing = (self.agreeing_mask[v] & self.observing_mask[v]).count_ones() as u8;
            self.level_db[v] = level;
            self.observing[v] = observing;
            self.agreeing[v] = agreeing;
            let agreed = observing > 0 && agreeing as f64 >= self.config.min_agreement * observing as f64;
            self.occupied[v] = u8::from(level >= occupied_db && agreed);
        }
        self.depth();
    }

    /// Fuses a `<prefix>/window` (its header and payload, voxel grids of this fusion's grid)
    /// into its reference keyframe's frame. A keyframe whose relative transform is not valid
    /// (its pose or the reference's was missing) cannot be carried there and is left out; the
    /// reference always takes part. Returns the fused slots, bit s for slot s.
    pub fn fuse_window(&mut self, window: &WindowHeader, payload: &[f32]) -> u32 {
        let count = (window.frames as usize).min(MAX_WINDOW_FRAMES);
        assert_eq!(window.content, CONTENT_VOXEL_GRID, "the scene fuses voxel grids");
        assert_eq!(window.elements_per_frame as usize, self.voxels(), "the window's grid is the fusion's");
        let nothing = FusionFrame { values: &[], reference_from_frame: Isometry3::identity() };
        let mut frames = [nothing; MAX_WINDOW_FRAMES];
        let (mut used, mut fused_slots) = (0, 0u32);
        for (s, slot) in window.slots[..count].iter().enumerate() {
            let reference_from_frame = if s + 1 == count {
                Isometry3::identity()
            } else if slot.relative_valid == 1 {
                isometry(slot.relative_position_m, slot.relative_orientation_xyzw)
            } else {
                continue;
            };
            let values = &payload[s * self.voxels()..][..self.voxels()];
            frames[used] = FusionFrame { values, reference_from_frame };
            used += 1;
            fused_slots |= 1 << s;
        }
        self.fuse(&frames[..used]);
        fused_slots
    }

    /// The `<prefix>/scene` header of the last fusion, of `window` with `fused_slots`
    /// ([`SceneFusion::fuse_window`]).
    pub fn scene_header(&self, window: &WindowHeader, fused_slots: u32) -> SceneHeader {
        let c = &self.config;
        let (n_azimuth, n_elevation) = self.depth_dims();
        let mut header = SceneHeader {
            stamp: window.stamp,
            dims: self.grid.dims,
            origin_m: self.grid.origin_m.map(|o| o as f32),
            voxel_m: self.grid.voxel_m as f32,
            depth_dims: [n_azimuth as u32, n_elevation as u32],
            depth_azimuth_deg: [c.depth_azimuth_deg[0] as f32, c.depth_azimuth_deg[1] as f32],
            depth_elevation_deg: [c.depth_elevation_deg[0] as f32, c.depth_elevation_deg[1] as f32],
            frames: fused_slots.count_ones(),
            window_frames: window.frames,
            fused_slots,
            occupied_voxels: self.occupied.iter().filter(|&&o| o != 0).count() as u32,
            occupied_db: c.occupied_db as f32,
            min_agreement: c.min_agreement as f32,
            min_range_m: c.min_range_m as f32,
            ..SceneHeader::default()
        };
        header.number_of_elements = header.payload_len() as u32;
        header
    }

    /// Values of a scene's payload.
    pub fn payload_len(&self) -> usize {
        section::VOXEL_SECTIONS * self.voxels() + self.depth_m.len()
    }

    /// Writes the last fusion as the `<prefix>/scene` payload ([`SceneFusion::payload_len`]
    /// values, sections as `rascene_proto::scene::section`).
    pub fn write_payload(&self, out: &mut [MaybeUninit<f32>]) {
        assert_eq!(out.len(), self.payload_len(), "scene payload length");
        let (voxels, depth) = out.split_at_mut(section::VOXEL_SECTIONS * self.voxels());
        let mut sections = voxels.chunks_exact_mut(self.voxels());
        let mut put = |values: &mut dyn Iterator<Item = f32>| {
            let section = sections.next().expect("four voxel sections");
            for (slot, v) in section.iter_mut().zip(values) {
                slot.write(v);
            }
        };
        put(&mut self.level_db.iter().copied());
        put(&mut self.occupied.iter().map(|&o| f32::from(o)));
        put(&mut self.observing.iter().map(|&o| f32::from(o)));
        put(&mut self.agreeing.iter().map(|&o| f32::from(o)));
        depth.write_copy_of_slice(&self.depth_m);
    }

    /// Marks the target voxels frame `f` observes: their centres fall inside its grid. In voxel
    /// coordinates the transform is affine: a step along an axis of the reference grid is a
    /// fixed step in the frame's, so each voxel costs three additions.
    fn observe(&mut self, f: usize, reference_from_frame: &Isometry3<f64>) {
        let frame_from_reference = reference_from_frame.inverse();
        let rotation = frame_from_reference.rotation.to_rotation_matrix();
        let step = |axis: usize| rotation.matrix().column(axis).into_owned();
        let (step_x, step_y, step_z) = (step(0), step(1), step(2));
        let first = self.voxel_coordinates(&(frame_from_reference * self.centre([0, 0, 0])));
        let first = nalgebra::Vector3::new(first[0], first[1], first[2]);
        let bit = 1u16 << f;
        for ix in 0..self.dims[0] {
            for iy in 0..self.dims[1] {
                let mut c = first + step_x * ix as f64 + step_y * iy as f64;
                let row = self.index([ix, iy, 0]);
                for iz in 0..self.dims[2] {
                    if self.inside([c.x, c.y, c.z]) {
                        self.observing_mask[row + iz] |= bit;
                    }
                    c += step_z;
                }
            }
        }
    }

    /// W and the sums of A for frame `f`.
    fn splat(&mut self, f: usize, frame: &FusionFrame<'_>) {
        // The frame's noise: the median of the voxels it measures. Voxels beyond its field of
        // view hold 0 (about half the default grid's) and would drag the median to nothing.
        self.median_scratch.clear();
        // One voxel in MEDIAN_STRIDE is plenty for the median of tens of thousands.
        let measured = frame.values.iter().zip(&self.beyond_min_range).step_by(MEDIAN_STRIDE);
        self.median_scratch.extend(measured.filter(|&(&v, &beyond)| beyond && v > 0.0).map(|(&v, _)| v));
        let middle = self.median_scratch.len() / 2;
        let median = match self.median_scratch.is_empty() {
            true => f32::MIN_POSITIVE,
            false => self.median_scratch.select_nth_unstable_by(middle, f32::total_cmp).1.max(f32::MIN_POSITIVE),
        };
        let c = &self.config;
        let (offset, scale, eta, min_weight) = (c.confidence_offset_db, c.confidence_scale_db, c.eta, c.min_weight);
        let agree_db = c.occupied_db as f32;
        let radius = c.radius_voxels as i64;
        // The ball of R about the warped point; a half voxel more, so that R = 0 still reaches
        // the nearest centre.
        let radius2 = (c.radius_voxels as f64).max(0.5).powi(2) + 1e-9;
        let two_sigma2 = 2.0 * c.sigma_voxels * c.sigma_voxels;
        let bit = 1u16 << f;
        // The seed's eta = 3 is a whole power: three multiplications, not a powf.
        let whole_eta = (eta.fract() == 0.0).then_some(eta as i32);
        // The weight rises with the level: the level where it reaches `min_weight`, as a
        // magnitude, spares the logarithm and the powers for the many voxels below it.
        let min_reliability = min_weight.powf(1.0 / eta.max(f64::MIN_POSITIVE));
        let min_level_db = offset + scale * min_reliability.exp_m1().max(f64::MIN_POSITIVE).ln();
        let min_value = (median as f64 * 10f64.powf(min_level_db / 20.0)) as f32;
        for (s, &value) in frame.values.iter().enumerate() {
            // A hair under the exact threshold: the weight test below decides.
            if value < min_value * 0.999 || !self.beyond_min_range[s] {
                continue;
            }
            let level_db = (20.0 * (value.max(f32::MIN_POSITIVE) / median).log10()).max(0.0);
            let logit = (level_db as f64 - offset) / scale;
            // Softplus, without overflow for large logits.
            let reliability = if logit > 30.0 { logit } else { logit.exp().ln_1p() };
            let weight = match whole_eta {
                Some(n) => reliability.powi(n),
                None => reliability.powf(eta),
            };
            if weight < min_weight {
                continue;
            }
            let target = self.voxel_coordinates(&(frame.reference_from_frame * self.voxel_centre(s)));
            let agrees = level_db >= agree_db;
            // The target voxels whose centres lie within the radius of the warped point. K_sigma
            // is separable: a few exponentials per axis, not one per neighbour.
            let nearest = target.map(|c| (c - 0.5).round() as i64);
            let mut kernel = [[0.0f64; 2 * MAX_RADIUS + 1]; 3];
            let mut offset2 = [[0.0f64; 2 * MAX_RADIUS + 1]; 3];
            for axis in 0..3 {
                // With x = d + delta (d the whole voxels, delta the warped point's offset from the
                // nearest centre), exp(-x^2 / 2s^2) = exp(-d^2 / 2s^2) exp(-d delta / s^2)
                // exp(-delta^2 / 2s^2): two exponentials per axis, not one per neighbour.
                let delta = nearest[axis] as f64 + 0.5 - target[axis];
                let per_voxel = (-2.0 * delta / two_sigma2).exp();
                let common = (-delta * delta / two_sigma2).exp();
                let mut cross = per_voxel.powi(-(radius as i32));
                for (k, d) in (-radius..=radius).enumerate() {
                    offset2[axis][k] = (d as f64 + delta).powi(2);
                    kernel[axis][k] = self.whole_voxel_kernel[k] * cross * common;
                    cross *= per_voxel;
                }
            }
            for (kx, dx) in (-radius..=radius).enumerate() {
                let ix = nearest[0] + dx;
                if ix < 0 || ix >= self.dims[0] as i64 {
                    continue;
                }
                for (ky, dy) in (-radius..=radius).enumerate() {
                    let iy = nearest[1] + dy;
                    if iy < 0 || iy >= self.dims[1] as i64 {
                        continue;
                    }
                    let kxy = kernel[0][kx] * kernel[1][ky] * weight;
                    let dxy2 = offset2[0][kx] + offset2[1][ky];
                    if dxy2 > radius2 {
                        continue;
                    }
                    let row = self.index([ix as usize, iy as usize, 0]);
                    for (kz, dz) in (-radius..=radius).enumerate() {
                        let iz = nearest[2] + dz;
                        if iz < 0 || iz >= self.dims[2] as i64 || dxy2 + offset2[2][kz] > radius2 {
                            continue;
                        }
                        let w = (kxy * kernel[2][kz]) as f32;
                        let v = row + iz as usize;
                        self.numerator[v] += w * level_db;
                        self.denominator[v] += w;
                        if agrees && dxy2 + offset2[2][kz] <= 1.0 {
                            self.agreeing_mask[v] |= bit;
                        }
                    }
                }
            }
        }
    }

    /// The depth head: the peak of the first occupied run along each ray from the sensor.
    fn depth(&mut self) {
        let step = self.grid.voxel_m / 2.0;
        let o = self.grid.origin_m;
        let v = self.grid.voxel_m;
        for (r, (ray, &(enter, exit))) in self.rays.iter().zip(&self.ray_spans).enumerate() {
            // The ray is sampled at min_range_m + k * step, from the first sample in the grid.
            let first = ((enter - self.config.min_range_m) / step).ceil().max(0.0);
            let mut range = self.config.min_range_m + first * step;
            // (range, level) of the peak of the occupied run met so far.
            let mut peak: Option<(f64, f32)> = None;
            // In voxel coordinates the ray is a line: a fixed step per step of range.
            let mut c = [0, 1, 2].map(|axis| (ray[axis] * range - o[axis]) / v);
            let dc = ray.map(|d| d * step / v);
            while range <= exit {
                let occupied =
                    self.inside(c).then(|| self.index(c.map(|x| x as usize))).filter(|&v| self.occupied[v] != 0);
                match (occupied, peak) {
                    (Some(v), None) => peak = Some((range, self.level_db[v])),
                    (Some(v), Some((_, level))) if self.level_db[v] > level => peak = Some((range, self.level_db[v])),
                    (Some(_), Some(_)) => {}
                    // The run has ended: its peak is the surface.
                    (None, Some(_)) => break,
                    (None, None) => {}
                }
                range += step;
                c = [c[0] + dc[0], c[1] + dc[1], c[2] + dc[2]];
            }
            self.depth_m[r] = peak.map_or(f32::NAN, |(range, _)| range as f32);
        }
    }
}

/// The ranges at which a ray from the sensor along unit `direction` enters and leaves the box
/// from `low` to `high` (the slab method); (inf, -inf) when it misses it.
fn ray_span(direction: [f64; 3], low: [f64; 3], high: [f64; 3]) -> (f64, f64) {
    let (mut enter, mut exit) = (0.0f64, f64::INFINITY);
    for axis in 0..3 {
        if direction[axis].abs() < 1e-12 {
            if !(low[axis] <= 0.0 && 0.0 <= high[axis]) {
                return (f64::INFINITY, f64::NEG_INFINITY);
            }
            continue;
        }
        let (a, b) = (low[axis] / direction[axis], high[axis] / direction[axis]);
        enter = enter.max(a.min(b));
        exit = exit.min(a.max(b));
    }
    if enter > exit {
        return (f64::INFINITY, f64::NEG_INFINITY);
    }
    (enter, exit)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// A small grid: 32 x 40 x 16 voxels of 12 cm, x -1.92..1.92, y 0..4.8, z -0.96..0.96 m.
    fn grid() -> VoxelGridConfig {
        VoxelGridConfig { enabled: true, dims: [32, 40, 16], voxel_m: 0.12, origin_m: [-1.92, 0.0, -0.96] }
    }

    /// A frame of noise at 1.0 with a blob `level_db` over it at each of `points` (sensor frame).
    fn frame_with(points: &[Point3<f64>], level_db: f64) -> Vec<f32> {
        let g = grid();
        let dims = g.dims.map(|n| n as usize);
        let mut values = vec![1.0f32; dims.iter().product()];
        let peak = 10f64.powf(level_db / 20.0);
        for ix in 0..dims[0] {
            for iy in 0..dims[1] {
                for iz in 0..dims[2] {
                    let c = Point3::new(
                        g.origin_m[0] + (ix as f64 + 0.5) * g.voxel_m,
                        g.origin_m[1] + (iy as f64 + 0.5) * g.voxel_m,
                        g.origin_m[2] + (iz as f64 + 0.5) * g.voxel_m,
                    );
                    let v = &mut values[(ix * dims[1] + iy) * dims[2] + iz];
                    for p in points {
                        // A response about a voxel wide.
                        let d2 = (c - p).norm_squared() / (g.voxel_m * g.voxel_m);
                        *v = v.max((peak * (-d2 / 2.0).exp()) as f32);
                    }
                }
            }
        }
        values
    }

    /// Five sensor poses in the world, a hand-cart's: moving along x and turning a little.
    fn poses() -> Vec<Isometry3<f64>> {
        (0..5)
            .map(|i| {
                let t = i as f64;
                Isometry3::from_parts(
                    Translation3::new(0.15 * t, 0.1 * t, 0.0),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (4.0 * t - 8.0).to_radians()),
                )
            })
            .collect()
    }

    fn strongest(fusion: &SceneFusion) -> (usize, Point3<f64>) {
        let level = fusion.scene().level_db;
        let v = (0..level.len()).max_by(|&a, &b| level[a].total_cmp(&level[b])).unwrap();
        (v, fusion.voxel_centre(v))
    }

    #[test]
    fn a_point_seen_from_five_poses_fuses_where_it_is_in_the_reference_frame() {
        let poses = poses();
        let world = Point3::new(0.4, 3.0, 0.2);
        let reference = poses[4];
        let grids: Vec<Vec<f32>> = poses.iter().map(|g| frame_with(&[g.inverse() * world], 30.0)).collect();
        let frames: Vec<FusionFrame> = grids
            .iter()
            .zip(&poses)
            .map(|(values, g)| FusionFrame { values, reference_from_frame: reference.inverse() * g })
            .collect();
        let mut fusion = SceneFusion::new(&FusionConfig::default(), &grid()).unwrap();
        fusion.fuse(&frames);
        let (v, at) = strongest(&fusion);
        let scene = fusion.scene();
        let expected = reference.inverse() * world;
        assert!((at - expected).norm() <= 0.12, "fused at {at}, the point is at {expected}");
        assert!(scene.occupied[v] == 1 && scene.observing[v] == 5 && scene.agreeing[v] == 5);
        // The fused level is the blob's, a little lower: its flanks, a voxel off and weaker,
        // are averaged in.
        assert!((18.0..=30.5).contains(&scene.level_db[v]), "{} dB", scene.level_db[v]);
        let occupied = scene.occupied.iter().filter(|&&o| o == 1).count();
        assert!((1..=80).contains(&occupied), "{occupied} voxels occupied");
    }

    #[test]
    fn a_ghost_one_frame_sees_is_occupied_in_that_frame_alone_and_not_in_the_fusion() {
        let poses = poses();
        let reference = poses[4];
        let world = Point3::new(0.4, 3.0, 0.2);
        // A multipath ghost in the reference frame only, 1.2 m from the point, where every
        // frame looks.
        let ghost_in_reference = Point3::new(-0.6, 2.4, -0.1);
        let grids: Vec<Vec<f32>> = poses
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let mut points = vec![g.inverse() * world];
                if i == 4 {
                    points.push(ghost_in_reference);
                }
                frame_with(&points, 30.0)
            })
            .collect();
        let to_reference = |g: &Isometry3<f64>| reference.inverse() * g;
        let mut fusion = SceneFusion::new(&FusionConfig::default(), &grid()).unwrap();
        let ghost_voxel = fusion.voxel_containing(&ghost_in_reference).unwrap();
        let point_voxel = fusion.voxel_containing(&(reference.inverse() * world)).unwrap();
        fusion.fuse(&[FusionFrame { values: &grids[4], reference_from_frame: Isometry3::identity() }]);
        assert_eq!(fusion.scene().occupied[ghost_voxel], 1, "the single frame takes the ghost for a target");
        let frames: Vec<FusionFrame> = grids
            .iter()
            .zip(&poses)
            .map(|(values, g)| FusionFrame { values, reference_from_frame: to_reference(g) })
            .collect();
        fusion.fuse(&frames);
        let scene = fusion.scene();
        assert_eq!(scene.observing[ghost_voxel], 5);
        assert_eq!(scene.agreeing[ghost_voxel], 1);
        assert_eq!(scene.occupied[ghost_voxel], 0, "five frames: the ghost has no consensus");
        assert_eq!(scene.occupied[point_voxel], 1, "the point stays");
    }

    #[test]
    fn the_depth_map_finds_a_wall_at_its_range_and_nothing_where_there_is_none() {
        // A wall across the boresight at y = 3 m, x from -1 to 1 m, z from -0.5 to 0.5 m.
        let mut wall = Vec::new();
        for i in 0..=20 {
            for k in 0..=10 {
                wall.push(Point3::new(-1.0 + 0.1 * i as f64, 3.0, -0.5 + 0.1 * k as f64));
            }
        }
        let values = frame_with(&wall, 30.0);
        let mut fusion = SceneFusion::new(&FusionConfig::default(), &grid()).unwrap();
        let (n_azimuth, _) = fusion.depth_dims();
        fusion.fuse(&[FusionFrame { values: &values, reference_from_frame: Isometry3::identity() }]);
        let scene = fusion.scene();
        // The boresight ray: azimuth 0 (index 60), elevation 0 (index 30).
        let boresight = scene.depth_m[30 * n_azimuth + 60];
        // The wall, within a voxel (12 cm); the run's near edge is 0.3 m short of it.
        assert!((2.88..=3.12).contains(&boresight), "boresight depth {boresight} m");
        // 50 degrees to the side the ray passes beside the wall: no return.
        assert!(scene.depth_m[30 * n_azimuth + 110].is_nan());
    }

    #[test]
    fn fusing_again_allocates_nothing_and_an_empty_scene_is_empty() {
        let values = frame_with(&[], 0.0);
        let mut fusion = SceneFusion::new(&FusionConfig::default(), &grid()).unwrap();
        let before = (fusion.numerator.as_ptr(), fusion.median_scratch.capacity(), fusion.depth_m.as_ptr());
        for _ in 0..3 {
            fusion.fuse(&[FusionFrame { values: &values, reference_from_frame: Isometry3::identity() }]);
            let scene = fusion.scene();
            assert!(scene.occupied.iter().all(|&o| o == 0));
            assert!(scene.depth_m.iter().all(|d| d.is_nan()));
        }
        assert_eq!(before, (fusion.numerator.as_ptr(), fusion.median_scratch.capacity(), fusion.depth_m.as_ptr()));
    }

    #[test]
    fn a_window_is_fused_by_its_slots_transforms_and_a_keyframe_without_pose_is_left_out() {
        use crate::keyframe_window::{FrameLayout, KeyframeWindow, WindowConfig};
        use rascene_proto::radio_frame::{FrameStamp, RadioFrameHeader, FLAG_POSE_VALID};

        let g = grid();
        let config = WindowConfig { enabled: true, period_s: 1.0, frames: 5 };
        let mut window = KeyframeWindow::new(&config, FrameLayout::voxel_grid(&g), 1_000_000_000);
        let poses = poses();
        let world = Point3::new(0.4, 3.0, 0.2);
        for (k, pose) in poses.iter().enumerate() {
            let q = pose.rotation.quaternion();
            let t = pose.translation.vector;
            // Keyframe 1 has no pose: its grid shows the point somewhere else entirely.
            let (flags, seen) = match k {
                1 => (0, Point3::new(-1.0, 1.5, -0.5)),
                _ => (FLAG_POSE_VALID, pose.inverse() * world),
            };
            let stamp = FrameStamp {
                sequence: k as u64,
                hw_timestamp_ns: k as u64 * 1_000_000_000,
                flags,
                position_m: [t.x, t.y, t.z],
                orientation_xyzw: [q.i, q.j, q.k, q.w],
                ..FrameStamp::default()
            };
            assert!(window.is_keyframe(stamp.hw_timestamp_ns));
            window.store(&RadioFrameHeader { stamp, ..RadioFrameHeader::default() }, |slot| {
                slot.copy_from_slice(&frame_with(&[seen], 30.0))
            });
        }
        let header = window.header();
        let payload: Vec<f32> = (0..header.frames as usize).flat_map(|s| window.frame(s).to_vec()).collect();
        let mut fusion = SceneFusion::new(&FusionConfig::default(), &g).unwrap();
        let fused_slots = fusion.fuse_window(&header, &payload);
        assert_eq!(fused_slots, 0b11101, "slot 1 has no pose");
        let (v, at) = strongest(&fusion);
        let expected = poses[4].inverse() * world;
        assert!((at - expected).norm() <= 0.12, "fused at {at}, the point is at {expected}");
        let scene = fusion.scene();
        assert_eq!((scene.observing[v], scene.agreeing[v], scene.occupied[v]), (4, 4, 1));
        let stray = fusion.voxel_containing(&Point3::new(-1.0, 1.5, -0.5)).unwrap();
        assert_eq!(scene.level_db[stray], 0.0, "the pose-less keyframe contributed nothing");

        let scene_header = fusion.scene_header(&header, fused_slots);
        assert_eq!((scene_header.frames, scene_header.window_frames), (4, 5));
        assert_eq!(scene_header.stamp, header.stamp);
        assert_eq!(scene_header.payload_len(), fusion.payload_len());
        let mut out = vec![MaybeUninit::uninit(); fusion.payload_len()];
        fusion.write_payload(&mut out);
        // SAFETY: write_payload writes every value (its assertion and four full sections).
        let out: Vec<f32> = out.into_iter().map(|v| unsafe { v.assume_init() }).collect();
        assert_eq!(scene_header.voxel_section(&out, section::LEVEL_DB)[v], scene.level_db[v]);
        assert_eq!(scene_header.voxel_section(&out, section::OCCUPIED)[v], 1.0);
        assert_eq!(scene_header.voxel_section(&out, section::OBSERVING)[v], 4.0);
        let occupied = scene_header.voxel_section(&out, section::OCCUPIED).iter().filter(|&&o| o == 1.0).count();
        assert_eq!(occupied, scene_header.occupied_voxels as usize);
        let depth = scene_header.depth_map(&out);
        assert_eq!(depth.len(), 121 * 61);
        let (range, azimuth, elevation) = {
            let d = expected.coords;
            let range = d.norm();
            (range, d.x.atan2(d.y).to_degrees(), (d.z / range).asin().to_degrees())
        };
        let ray = (elevation.round() + 30.0) as usize * 121 + (azimuth.round() + 60.0) as usize;
        assert!((depth[ray] as f64 - range).abs() <= 0.12, "depth {} m, the point at {range} m", depth[ray]);
    }

    #[test]
    fn bad_settings_name_the_key_and_the_accepted_range() {
        let config = FusionConfig { min_agreement: 1.5, ..Default::default() };
        let error = SceneFusion::new(&config, &grid()).err().unwrap().to_string();
        assert!(error.contains("outputs.scene.min_agreement"), "{error}");
    }
}
