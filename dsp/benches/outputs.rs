//! Per-frame time the derived outputs add to the default pipeline's radio frame
//! (82 x 61 x 121 cells): the default voxel grid (64 x 64 x 32) and the default CFAR point
//! detection, on a frame of noise (the most local maxima to test, about one cell in 27).

use std::hint::black_box;
use std::mem::MaybeUninit;

use criterion::{criterion_group, criterion_main, Criterion};
use rascene_dsp::grid::GridConfig;
use rascene_dsp::points::{PointDetector, PointsConfig};
use rascene_dsp::voxel_grid::{VoxelGridConfig, VoxelResampler};
use rascene_proto::numerology::OfdmNumerology;

mod common;

fn outputs(c: &mut Criterion) {
    let grid = GridConfig::default().resolve(&OfdmNumerology::default()).unwrap();
    let frame = common::rayleigh_noise(grid.cells(), 0);
    let resampler = VoxelResampler::new(&VoxelGridConfig::default(), &grid);
    let mut voxels = vec![MaybeUninit::<f32>::uninit(); resampler.voxels()];
    c.bench_function("voxel_grid_default", |b| b.iter(|| resampler.resample(black_box(&frame), &mut voxels)));
    let mut detector = PointDetector::for_default_board(&PointsConfig::default(), &grid);
    c.bench_function("points_default", |b| b.iter(|| black_box(detector.detect(black_box(&frame)).len())));
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = outputs
}
criterion_main!(benches);
