//! The seed's metrics (its Sec. "Experiments"): AbsRel, MAE and RMSE of the depth map over the
//! rays with a ground-truth surface, and the Chamfer distance between the occupied voxels and
//! the ground truth's surface, in cm and relative to the voxel grid's diagonal.
//!
//! The classical occupancy says nothing along a ray where no voxel is occupied: such a ray has
//! no predicted depth. Depth errors are over the rays where both the truth and the prediction
//! have a surface, and the share of truth rays with a prediction is reported beside them as
//! `coverage`, so that a method cannot look accurate by saying little.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use serde::Serialize;

/// Range bins of the breakdown (by the true range), m: [0, 2), [2, 4), [4, 6), [6, 8), 8 and on.
pub const RANGE_BINS_M: [f64; 4] = [2.0, 4.0, 6.0, 8.0];
/// Azimuth bins, deg: 20 deg wide from -60.
pub const AZIMUTH_BIN_DEG: (f64, f64, usize) = (-60.0, 20.0, 6);
/// Elevation bins, deg: 10 deg wide from -30.
pub const ELEVATION_BIN_DEG: (f64, f64, usize) = (-30.0, 10.0, 6);

/// Sums of depth errors over rays.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct DepthSums {
    /// Rays with a true surface.
    pub truth_rays: u64,
    /// Of them, rays with a predicted surface too: the errors are over these.
    pub rays: u64,
    pub relative: f64,
    pub absolute_m: f64,
    pub squared_m2: f64,
}

impl DepthSums {
    pub fn add_ray(&mut self, predicted_m: f32, true_m: f32) {
        if !true_m.is_finite() || true_m <= 0.0 {
            return;
        }
        self.truth_rays += 1;
        if !predicted_m.is_finite() {
            return;
        }
        let error = (predicted_m as f64 - true_m as f64).abs();
        self.rays += 1;
        self.relative += error / true_m as f64;
        self.absolute_m += error;
        self.squared_m2 += error * error;
    }

    pub fn merge(&mut self, other: &DepthSums) {
        self.truth_rays += other.truth_rays;
        self.rays += other.rays;
        self.relative += other.relative;
        self.absolute_m += other.absolute_m;
        self.squared_m2 += other.squared_m2;
    }

    pub fn summary(&self) -> DepthSummary {
        let n = self.rays as f64;
        let mean = |s: f64| if self.rays > 0 { s / n } else { f64::NAN };
        DepthSummary {
            abs_rel: mean(self.relative),
            mae_m: mean(self.absolute_m),
            rmse_m: mean(self.squared_m2).sqrt(),
            coverage: if self.truth_rays > 0 { n / self.truth_rays as f64 } else { f64::NAN },
            rays: self.rays,
        }
    }
}

/// Depth metrics: fractions and metres (NaN where no ray counted).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DepthSummary {
    pub abs_rel: f64,
    pub mae_m: f64,
    pub rmse_m: f64,
    /// Truth rays with a predicted surface.
    pub coverage: f64,
    pub rays: u64,
}

/// The depth errors of one depth map against its truth, in all and by range and angle.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct DepthBreakdown {
    pub all: DepthSums,
    /// [`RANGE_BINS_M`], by the true range; the last bin is open.
    pub by_range: [DepthSums; 5],
    pub by_azimuth: [DepthSums; AZIMUTH_BIN_DEG.2],
    pub by_elevation: [DepthSums; ELEVATION_BIN_DEG.2],
}

impl DepthBreakdown {
    /// Adds a depth map (`[e * n_azimuth + a]`, NaN where no surface) against its truth; `ray_deg`
    /// gives the direction of ray (a, e).
    pub fn add_map(
        &mut self,
        predicted: &[f32],
        truth: &[f32],
        n_azimuth: usize,
        ray_deg: impl Fn(usize, usize) -> (f64, f64),
    ) {
        assert_eq!(predicted.len(), truth.len(), "the prediction's and the truth's rays");
        for (r, (&p, &t)) in predicted.iter().zip(truth).enumerate() {
            if !t.is_finite() {
                continue;
            }
            let (azimuth, elevation) = ray_deg(r % n_azimuth, r / n_azimuth);
            self.all.add_ray(p, t);
            self.by_range[RANGE_BINS_M.partition_point(|&edge| edge <= t as f64)].add_ray(p, t);
            if let Some(b) = bin(azimuth, AZIMUTH_BIN_DEG) {
                self.by_azimuth[b].add_ray(p, t);
            }
            if let Some(b) = bin(elevation, ELEVATION_BIN_DEG) {
                self.by_elevation[b].add_ray(p, t);
            }
        }
    }

    pub fn merge(&mut self, other: &DepthBreakdown) {
        self.all.merge(&other.all);
        for (a, b) in self.by_range.iter_mut().zip(&other.by_range) {
            a.merge(b);
        }
        for (a, b) in self.by_azimuth.iter_mut().zip(&other.by_azimuth) {
            a.merge(b);
        }
        for (a, b) in self.by_elevation.iter_mut().zip(&other.by_elevation) {
            a.merge(b);
        }
    }
}

/// The bin of `value` among `count` bins of `width` from `first`; the last edge belongs to the
/// last bin.
fn bin(value: f64, (first, width, count): (f64, f64, usize)) -> Option<usize> {
    let b = ((value - first) / width).floor();
    if b >= 0.0 && (b as usize) < count {
        Some(b as usize)
    } else if (value - (first + width * count as f64)).abs() < 1e-9 {
        Some(count - 1)
    } else {
        None
    }
}

/// The two halves of the symmetric Chamfer distance, m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Chamfer {
    /// Mean distance from each predicted point to the nearest true one: what the prediction
    /// adds that is not there (blur, ghosts).
    pub accuracy_m: f64,
    /// Mean distance from each true point to the nearest predicted one: what the prediction
    /// misses.
    pub completeness_m: f64,
}

impl Chamfer {
    /// CD: the mean of the two.
    pub fn distance_m(&self) -> f64 {
        0.5 * (self.accuracy_m + self.completeness_m)
    }
}

/// The Chamfer distance between `predicted` and `truth`; `None` if either is empty.
pub fn chamfer_distance(predicted: &[[f64; 3]], truth: &[[f64; 3]]) -> Option<Chamfer> {
    if predicted.is_empty() || truth.is_empty() {
        return None;
    }
    Some(Chamfer { accuracy_m: mean_nearest(predicted, truth), completeness_m: mean_nearest(truth, predicted) })
}

fn mean_nearest(from: &[[f64; 3]], to: &[[f64; 3]]) -> f64 {
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(to);
    from.iter().map(|p| tree.nearest_one::<SquaredEuclidean>(p).distance.sqrt()).sum::<f64>() / from.len() as f64
}

/// Chamfer distances summed over scenes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ChamferSums {
    /// Scenes with a distance.
    pub scenes: u64,
    /// Scenes with nothing occupied (no distance: left out of the mean, counted).
    pub empty: u64,
    pub distance_m: f64,
    pub relative: f64,
    pub accuracy_m: f64,
    pub completeness_m: f64,
}

impl ChamferSums {
    pub fn add(&mut self, chamfer: Option<Chamfer>, diagonal_m: f64) {
        match chamfer {
            Some(c) => {
                self.scenes += 1;
                self.distance_m += c.distance_m();
                self.relative += c.distance_m() / diagonal_m;
                self.accuracy_m += c.accuracy_m;
                self.completeness_m += c.completeness_m;
            }
            None => self.empty += 1,
        }
    }

    pub fn merge(&mut self, other: &ChamferSums) {
        self.scenes += other.scenes;
        self.empty += other.empty;
        self.distance_m += other.distance_m;
        self.relative += other.relative;
        self.accuracy_m += other.accuracy_m;
        self.completeness_m += other.completeness_m;
    }

    /// (CD m, CD over the diagonal, accuracy m, completeness m) means; NaN without a scene.
    pub fn means(&self) -> (f64, f64, Chamfer) {
        let n = self.scenes as f64;
        let mean = |s: f64| if self.scenes == 0 { f64::NAN } else { s / n };
        (
            mean(self.distance_m),
            mean(self.relative),
            Chamfer { accuracy_m: mean(self.accuracy_m), completeness_m: mean(self.completeness_m) },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_errors_are_the_seeds_definitions_over_rays_with_both_surfaces() {
        let mut sums = DepthSums::default();
        sums.add_ray(2.2, 2.0);
        sums.add_ray(3.7, 4.0);
        sums.add_ray(f32::NAN, 5.0); // no prediction: counted in the coverage only
        sums.add_ray(1.0, f32::NAN); // no truth: not counted
        let s = sums.summary();
        assert!((s.abs_rel - (0.1 + 0.075) / 2.0).abs() < 1e-6, "{s:?}");
        assert!((s.mae_m - 0.25).abs() < 1e-6);
        assert!((s.rmse_m - ((0.04f64 + 0.09) / 2.0).sqrt()).abs() < 1e-6);
        assert!((s.coverage - 2.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn the_breakdown_bins_by_true_range_and_direction() {
        let mut b = DepthBreakdown::default();
        // Rays (a, e) of a 3 x 1 map at azimuth -60, 0, 60 deg, elevation 30.
        let predicted = [1.5, 5.0, 9.0];
        let truth = [1.0, 5.0, 10.0];
        b.add_map(&predicted, &truth, 3, |a, _| (-60.0 + 60.0 * a as f64, 30.0));
        assert_eq!(b.by_range.map(|s| s.rays), [1, 0, 1, 0, 1]);
        assert_eq!(b.by_azimuth.map(|s| s.rays), [1, 0, 0, 1, 0, 1]);
        assert_eq!(b.by_elevation[5].rays, 3, "+30 deg, the last edge, is in the last bin");
        assert!((b.by_range[0].summary().abs_rel - 0.5).abs() < 1e-6);
    }

    #[test]
    fn chamfer_distance_of_shifted_sets_is_the_shift() {
        let a: Vec<[f64; 3]> = (0..10).map(|i| [i as f64, 0.0, 0.0]).collect();
        let b: Vec<[f64; 3]> = a.iter().map(|p| [p[0], 0.3, 0.0]).collect();
        assert!((chamfer_distance(&a, &b).unwrap().distance_m() - 0.3).abs() < 1e-12);
        // One far outlier in the truth: a completeness error, not an accuracy one.
        let mut c = b.clone();
        c.push([0.0, 10.3, 0.0]);
        let d = chamfer_distance(&a, &c).unwrap();
        assert!((d.accuracy_m - 0.3).abs() < 1e-12, "{d:?}");
        assert!((d.completeness_m - (10.0 * 0.3 + 10.3) / 11.0).abs() < 1e-9, "{d:?}");
        assert_eq!(chamfer_distance(&a, &[]), None);
    }
}
