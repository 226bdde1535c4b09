//! The bounded queue between the ingest tasks (tokio) and the real-time Tx thread.
//!
//! A crossbeam channel carries the packets; a counting gate in front of it makes the ingest
//! tasks *await* a free slot before they take a packet off a socket, which is what stops the
//! reading and pushes the backpressure out to the senders. The Tx side never blocks and never
//! awaits: releasing a slot is one atomic decrement, plus a wake-up of the waiting ingest
//! tasks only when one is waiting (queue full), which takes tokio's `Notify` lock for the
//! length of a list operation, never across an await.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::SeqCst};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bytes::Bytes;
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TryRecvError, TrySendError};
use tokio::sync::Notify;

use super::counters::IngestCounters;

/// One accepted payload packet.
#[derive(Debug, Clone)]
pub struct AcceptedPacket {
    /// Acceptance order over all sources: 0, 1, 2, ... without gaps.
    pub seq: u64,
    /// [`super::SOURCE_UDP`], or the Unix connection's id (1, 2, ...).
    pub source: u64,
    /// When it entered the queue.
    pub accepted_at: Instant,
    pub payload: Bytes,
}

/// Slots of the queue: how many packets are reserved or queued, at most `capacity`.
pub(crate) struct Gate {
    capacity: usize,
    in_flight: AtomicUsize,
    /// Ingest tasks between registering for a wake-up and being woken.
    waiting: AtomicUsize,
    notify: Notify,
    /// The receiver is gone: nothing will free a slot again.
    closed: AtomicBool,
}

/// A reserved slot; released on drop unless a packet was queued in it.
pub(crate) struct Slot {
    gate: Arc<Gate>,
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.gate.release();
    }
}

impl Gate {
    fn new(capacity: usize) -> Gate {
        Gate {
            capacity,
            in_flight: AtomicUsize::new(0),
            waiting: AtomicUsize::new(0),
            notify: Notify::new(),
            closed: AtomicBool::new(false),
        }
    }

    fn try_reserve(&self) -> bool {
        self.in_flight.fetch_update(SeqCst, SeqCst, |n| (n < self.capacity).then_some(n + 1)).is_ok()
    }

    /// Waits for a free slot; `None` once the receiver is gone.
    pub(crate) async fn reserve(self: &Arc<Gate>) -> Option<Slot> {
        loop {
            if self.closed.load(SeqCst) {
                return None;
            }
            if self.try_reserve() {
                return Some(Slot { gate: self.clone() });
            }
            let notified = self.notify.notified();
            tokio::pin!(notified);
            // Registered before announcing the wait and re-checking: a release that the
            // re-check misses sees `waiting > 0` and wakes this registration (both SeqCst).
            notified.as_mut().enable();
            self.waiting.fetch_add(1, SeqCst);
            if self.try_reserve() {
                self.waiting.fetch_sub(1, SeqCst);
                return Some(Slot { gate: self.clone() });
            }
            if self.closed.load(SeqCst) {
                self.waiting.fetch_sub(1, SeqCst);
                return None;
            }
            notified.await;
            self.waiting.fetch_sub(1, SeqCst);
        }
    }

    fn release(&self) {
        self.in_flight.fetch_sub(1, SeqCst);
        if self.waiting.load(SeqCst) > 0 {
            self.notify.notify_waiters();
        }
    }

    fn close(&self) {
        self.closed.store(true, SeqCst);
        self.notify.notify_waiters();
    }
}

/// The producer side, shared by the ingest tasks.
pub(crate) struct PacketQueue {
    pub(crate) gate: Arc<Gate>,
    /// Held while a sequence number is taken and its packet queued, so that the queue's order
    /// is the sequence order across sources (only ingest tasks take it, never the Tx thread).
    sender: Mutex<(u64, Sender<AcceptedPacket>)>,
    counters: Arc<IngestCounters>,
}

/// The receiver is gone.
#[derive(Debug)]
pub(crate) struct Closed;

impl PacketQueue {
    pub(crate) fn new(capacity: usize, counters: Arc<IngestCounters>) -> (PacketQueue, PayloadReceiver) {
        let (tx, rx) = crossbeam_channel::bounded(capacity);
        let gate = Arc::new(Gate::new(capacity));
        let queue = PacketQueue { gate: gate.clone(), sender: Mutex::new((0, tx)), counters };
        (queue, PayloadReceiver { rx, gate })
    }

    /// Accepts `payload` into the slot: from here on it is the Tx side's.
    pub(crate) fn push(&self, slot: Slot, source: u64, payload: Bytes) -> Result<u64, Closed> {
        let len = payload.len() as u64;
        let mut sender = self.sender.lock().unwrap_or_else(|p| p.into_inner());
        let seq = sender.0;
        let packet = AcceptedPacket { seq, source, accepted_at: Instant::now(), payload };
        match sender.1.try_send(packet) {
            Ok(()) => {
                // The slot now stands for the queued packet; the receiver releases it.
                std::mem::forget(slot);
                sender.0 += 1;
                drop(sender);
                self.counters.record_accepted(len);
                Ok(seq)
            }
            Err(TrySendError::Disconnected(_)) => Err(Closed),
            // Cannot happen: every queued packet holds a slot and there are `capacity` slots.
            Err(TrySendError::Full(_)) => unreachable!("payload queue full with a slot reserved"),
        }
    }
}

/// The Tx side of the queue. Every packet taken frees its slot, so ingest resumes reading.
/// Dropping it makes the ingest tasks stop (nothing more can be accepted).
pub struct PayloadReceiver {
    rx: Receiver<AcceptedPacket>,
    gate: Arc<Gate>,
}

impl PayloadReceiver {
    /// The next packet if one is queued; never blocks (the real-time Tx thread's call).
    pub fn try_recv(&self) -> Option<AcceptedPacket> {
        match self.rx.try_recv() {
            Ok(packet) => {
                self.gate.release();
                Some(packet)
            }
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => None,
        }
    }

    /// The next packet, waiting up to `timeout`; `None` on timeout or when ingest has stopped
    /// and the queue is empty.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<AcceptedPacket> {
        match self.rx.recv_timeout(timeout) {
            Ok(packet) => {
                self.gate.release();
                Some(packet)
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => None,
        }
    }

    /// Packets queued now.
    pub fn len(&self) -> usize {
        self.rx.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rx.is_empty()
    }

    /// The queue's depth (`[payload] queue_packets`).
    pub fn capacity(&self) -> usize {
        self.gate.capacity
    }
}

impl Drop for PayloadReceiver {
    fn drop(&mut self) {
        self.gate.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap()
    }

    #[test]
    fn producers_wait_for_a_slot_and_resume_when_one_is_taken() {
        let counters = Arc::new(IngestCounters::default());
        let (queue, rx) = PacketQueue::new(2, counters.clone());
        let queue = Arc::new(queue);
        let rt = runtime();
        rt.block_on(async {
            for i in 0..2u8 {
                let slot = queue.gate.reserve().await.unwrap();
                queue.push(slot, 1, Bytes::from(vec![i])).unwrap();
            }
            let producer = {
                let queue = queue.clone();
                tokio::spawn(async move {
                    let slot = queue.gate.reserve().await.unwrap();
                    queue.push(slot, 1, Bytes::from_static(b"third")).unwrap()
                })
            };
            tokio::time::sleep(Duration::from_millis(50)).await;
            assert!(!producer.is_finished(), "a third packet got in past a full queue of 2");
            // The consumer is another thread, as the Tx thread will be.
            let first = std::thread::scope(|s| s.spawn(|| rx.try_recv().unwrap()).join().unwrap());
            assert_eq!((first.seq, &first.payload[..]), (0, &[0u8][..]));
            assert_eq!(tokio::time::timeout(Duration::from_secs(5), producer).await.unwrap().unwrap(), 2);
        });
        let rest: Vec<_> = std::iter::from_fn(|| rx.try_recv()).map(|p| p.seq).collect();
        assert_eq!(rest, [1, 2]);
        assert_eq!(counters.snapshot().accepted_packets, 3);
    }

    #[test]
    fn a_released_reservation_frees_its_slot_and_a_dropped_receiver_ends_the_wait() {
        let (queue, rx) = PacketQueue::new(1, Arc::new(IngestCounters::default()));
        let queue = Arc::new(queue);
        let rt = runtime();
        rt.block_on(async {
            drop(queue.gate.reserve().await.unwrap());
            let slot = queue.gate.reserve().await.unwrap();
            queue.push(slot, 0, Bytes::from_static(b"a")).unwrap();
            let waiter = {
                let queue = queue.clone();
                tokio::spawn(async move { queue.gate.reserve().await.is_none() })
            };
            tokio::time::sleep(Duration::from_millis(20)).await;
            drop(rx);
            assert!(tokio::time::timeout(Duration::from_secs(5), waiter).await.unwrap().unwrap());
        });
    }
}
