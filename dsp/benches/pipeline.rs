//! Per-frame processing time of the default pipeline (256 pairs, 0-10 m, 121 x 61 angles).

use std::hint::black_box;
use std::mem::MaybeUninit;

use criterion::{criterion_group, criterion_main, Criterion};
use rascene_dsp::beamformer::{Beamformer, VirtualArray};
use rascene_dsp::cir::CirExtractor;
use rascene_dsp::grid::GridConfig;
use rascene_dsp::pipeline::Pipeline;
use rascene_dsp::tx::SensingWaveform;
use rascene_dsp::window::RangeWindow;
use rascene_proto::geometry::ArrayGeometry;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::schedule::FrameSchedule;

fn per_frame(c: &mut Criterion) {
    let numerology = OfdmNumerology::default();
    let geometry = ArrayGeometry::default_for_wavelength(numerology.wavelength_m());
    let waveform = SensingWaveform::fill_pattern(&numerology);
    let grid = GridConfig::default().resolve(&numerology).unwrap();
    let mut pipeline =
        Pipeline::new(&numerology, FrameSchedule::OneHot, &geometry, &waveform, RangeWindow::Hann, grid, None);
    // Processing time does not depend on what the samples hold: the Tx burst stands in for Rx.
    let mut burst = vec![0u8; numerology.frame_samples() * 4];
    waveform.write_burst(&numerology, &mut burst);
    let mut out = vec![MaybeUninit::<f32>::uninit(); pipeline.cells()];
    c.bench_function("pipeline_default_frame", |b| b.iter(|| black_box(pipeline.process(black_box(&burst), &mut out))));

    // The two stages apart: CIR extraction (FFTs, equalisation, IFFTs) and beamforming.
    let virtual_array = VirtualArray::new(&geometry);
    let grid = GridConfig::default().resolve(&numerology).unwrap();
    let mut cir = CirExtractor::new(
        &numerology,
        FrameSchedule::OneHot,
        &waveform,
        RangeWindow::Hann,
        &virtual_array,
        &grid,
        None,
    );
    let mut beamformer = Beamformer::new(&grid, &virtual_array, numerology.wavelength_m());
    let mut virtual_cir = beamformer.input_matrix();
    c.bench_function("cir_extraction_default_frame", |b| b.iter(|| cir.process(black_box(&burst), &mut virtual_cir)));
    c.bench_function("beamforming_default_frame", |b| {
        b.iter(|| black_box(beamformer.form(black_box(&virtual_cir), &mut out)))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = per_frame
}
criterion_main!(benches);
