//! `<prefix>/scene`: every window fused into its reference keyframe's frame
//! ([`rascene_dsp::fusion`]) on a thread of its own, `rascene-scene`.
//!
//! The fusion takes about 14 ms per window on one x86 core and several times that on an A53:
//! on the processing thread it would delay the keyframe's frame past the next. The processing
//! thread copies the window into one of two buffers allocated at start and hands it over
//! without waiting; while the fusion still holds both, a window is not fused and is counted
//! (`windows_skipped` in the next scene's header, and a warning). Per window nothing allocates.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::Instant;

use crossbeam_channel::{bounded, Receiver, Sender};
use rascene_dsp::fusion::SceneFusion;
use rascene_dsp::keyframe_window::KeyframeWindow;
use rascene_proto::ipc::PublishError;
use rascene_proto::scene::{SceneHeader, QOS, SCENE_SERVICE};
use rascene_proto::window::WindowHeader;
use tracing::warn;

use crate::publisher::Publishing;

/// Windows in flight: one being fused, one waiting.
const BUFFERS: usize = 2;

/// A window as the fusion thread receives it.
struct WindowCopy {
    header: WindowHeader,
    /// A full window's values; the first `header.number_of_elements` are this window's.
    values: Vec<f32>,
}

/// The fusion thread and its two buffers.
pub struct SceneOutput {
    jobs: Option<Sender<WindowCopy>>,
    free: Receiver<WindowCopy>,
    skipped: Arc<AtomicU64>,
    service: String,
    worker: Option<thread::JoinHandle<()>>,
}

impl SceneOutput {
    /// Starts the fusion thread for windows of at most `max_window_len` values; returns once
    /// `<prefix>/scene` exists, or with what kept it from being created.
    pub fn start(fusion: SceneFusion, max_window_len: usize, publishing: &Publishing) -> Result<Self, PublishError> {
        let (jobs_tx, jobs_rx) = bounded::<WindowCopy>(BUFFERS);
        let (free_tx, free_rx) = bounded::<WindowCopy>(BUFFERS);
        for _ in 0..BUFFERS {
            let copy = WindowCopy { header: WindowHeader::default(), values: vec![0.0; max_window_len] };
            free_tx.send(copy).expect("the channel holds every buffer");
        }
        let skipped = Arc::new(AtomicU64::new(0));
        let (ready_tx, ready_rx) = bounded::<Result<String, PublishError>>(1);
        let for_worker = publishing.clone();
        let skipped_by_worker = skipped.clone();
        let worker = thread::Builder::new()
            .name("rascene-scene".into())
            .spawn(move || {
                let mut fusion = fusion;
                let publisher = match for_worker.create::<f32, SceneHeader>(SCENE_SERVICE, fusion.payload_len(), &QOS) {
                    Ok(p) => p,
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let _ = ready_tx.send(Ok(publisher.service().to_string()));
                for copy in jobs_rx.iter() {
                    let started = Instant::now();
                    let window = &copy.values[..copy.header.number_of_elements as usize];
                    let fused_slots = fusion.fuse_window(&copy.header, window);
                    let mut header = fusion.scene_header(&copy.header, fused_slots);
                    header.fusion_us = started.elapsed().as_micros().min(u32::MAX as u128) as u32;
                    header.windows_skipped = skipped_by_worker.load(Ordering::Relaxed);
                    let sent = publisher.publish_len(fusion.payload_len(), header, |out, _| fusion.write_payload(out));
                    if let Err(e) = sent {
                        warn!("scene of keyframe {}: {e}", header.stamp.sequence);
                    }
                    if free_tx.send(copy).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| thread_error(&publishing_service(publishing), &e))?;
        match ready_rx.recv() {
            Ok(Ok(service)) => {
                Ok(SceneOutput { jobs: Some(jobs_tx), free: free_rx, skipped, service, worker: Some(worker) })
            }
            Ok(Err(e)) => {
                let _ = worker.join();
                Err(e)
            }
            Err(_) => Err(thread_error(&publishing_service(publishing), &"it ended before creating the service")),
        }
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// Hands the window just published (`header`, its frames in `window`) to the fusion; never
    /// waits. Returns false when the fusion still held both buffers and the window was skipped.
    pub fn offer(&self, header: &WindowHeader, window: &KeyframeWindow) -> bool {
        let (Some(jobs), Ok(mut copy)) = (&self.jobs, self.free.try_recv()) else {
            let skipped = self.skipped.fetch_add(1, Ordering::Relaxed) + 1;
            warn!(skipped, "the fusion is behind: the window of keyframe {} is not fused", header.stamp.sequence);
            return false;
        };
        copy.header = *header;
        let e = header.elements_per_frame as usize;
        for (s, frame) in copy.values.chunks_exact_mut(e).take(header.frames as usize).enumerate() {
            frame.copy_from_slice(window.frame(s));
        }
        // Never full: the channel holds every buffer there is.
        jobs.try_send(copy).is_ok()
    }
}

fn publishing_service(publishing: &Publishing) -> String {
    rascene_proto::radio_frame::service_name(publishing.prefix(), SCENE_SERVICE)
}

fn thread_error(service: &str, detail: &dyn std::fmt::Display) -> PublishError {
    PublishError::Setup { service: service.to_string(), what: "the fusion thread", detail: detail.to_string() }
}

impl Drop for SceneOutput {
    fn drop(&mut self) {
        // The fusion thread ends when the channel closes, after the scene it is fusing.
        drop(self.jobs.take());
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}
