//! One keyframe window fused (`rascene_dsp::fusion`): five default voxel grids (64 x 64 x 32)
//! of Rayleigh-like noise with 40 single-voxel responses each (`fusion_window_default`), or 12
//! responses blurred as the array blurs them (`fusion_window_blurred`), from five poses of a
//! hand-cart's path,
//! into the reference frame, with the occupancy and depth heads. The target: at most 20 ms per
//! window on one core (the keyframe period is 2 s).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rascene_dsp::fusion::{FusionConfig, FusionFrame, SceneFusion};
use rascene_dsp::voxel_grid::VoxelGridConfig;

mod common;

fn fusion(c: &mut Criterion) {
    let grid = VoxelGridConfig::default();
    let dims = grid.dims.map(|n| n as usize);
    let voxels: usize = dims.iter().product();
    let poses: Vec<Isometry3<f64>> = (0..5)
        .map(|i| {
            let t = i as f64;
            Isometry3::from_parts(
                Translation3::new(0.2 * t, 0.1 * t, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), (5.0 * t - 10.0).to_radians()),
            )
        })
        .collect();
    let grids: Vec<Vec<f32>> = (0..5)
        .map(|f| {
            let mut values = common::rayleigh_noise(voxels, f as u64);
            // 40 responses 30 dB over the noise, a few voxels each.
            for k in 0..40 {
                let (ix, iy, iz) = ((k * 7) % dims[0], (k * 13) % dims[1], (k * 5) % dims[2]);
                values[(ix * dims[1] + iy) * dims[2] + iz] = 40.0;
            }
            values
        })
        .collect();
    let reference = poses[4];
    let frames: Vec<FusionFrame> = grids
        .iter()
        .zip(&poses)
        .map(|(values, g)| FusionFrame { values, reference_from_frame: reference.inverse() * g })
        .collect();
    let mut fusion = SceneFusion::new(&FusionConfig::default(), &grid).expect("the default fusion");
    c.bench_function("fusion_window_default", |b| {
        b.iter(|| {
            fusion.fuse(black_box(&frames));
            black_box(fusion.scene().occupied.len())
        })
    });

    // The array's images: the 8 x 4 effective antennas blur each point over a few voxels across
    // and more in elevation. 12 such responses, 40 dB over the noise, put about 8000 voxels of
    // each frame above the splatting threshold, as `rascened --sim` frames of a few targets do.
    let blurred: Vec<Vec<f32>> = (0..5)
        .map(|f| {
            let mut values = common::rayleigh_noise(voxels, 100 + f as u64);
            for k in 0..12 {
                let centre = [8.0 + (k * 11 % 48) as f64, 16.0 + (k * 17 % 40) as f64, 6.0 + (k * 5 % 20) as f64];
                let sigma = [2.0, 1.0, 4.0];
                for (v, value) in values.iter_mut().enumerate() {
                    let i = [v / (dims[1] * dims[2]), (v / dims[2]) % dims[1], v % dims[2]];
                    let d2: f64 = (0..3).map(|a| ((i[a] as f64 - centre[a]) / sigma[a]).powi(2)).sum();
                    if d2 < 16.0 {
                        *value = value.max((100.0 * (-d2 / 2.0).exp()) as f32);
                    }
                }
            }
            values
        })
        .collect();
    let frames: Vec<FusionFrame> = blurred
        .iter()
        .zip(&poses)
        .map(|(values, g)| FusionFrame { values, reference_from_frame: reference.inverse() * g })
        .collect();
    c.bench_function("fusion_window_blurred", |b| {
        b.iter(|| {
            fusion.fuse(black_box(&frames));
            black_box(fusion.scene().occupied.len())
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = fusion
}
criterion_main!(benches);
