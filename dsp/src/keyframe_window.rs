//! `<prefix>/window`: the seed paper's multi-frame input, the last `frames` keyframes with their
//! poses and their transforms to the newest one.
//!
//! A keyframe is taken every `period_s` of board time: the first frame is one, then the first
//! frame at or after each multiple of the period from it (half a frame period early counts, so a
//! frame clock with jitter does not skip a keyframe; a lost frame delays only its own keyframe).
//! Each keyframe is copied once into a ring allocated at start (`frames` copies of a voxel grid,
//! or of a radio frame when `[outputs.voxel_grid]` is off: 512 KiB per keyframe by default), and
//! a window is published with every keyframe: the ring's frames oldest first, each with its
//! slot in the header. Per keyframe that is one frame copy into the ring and `frames` copies
//! into the loaned sample (2.5 MiB by default, every 2 s); other frames cost one comparison.

use std::mem::MaybeUninit;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use rascene_proto::error::check_range;
use rascene_proto::radio_frame::{RadioFrameHeader, FLAG_POSE_VALID};
use rascene_proto::window::{WindowHeader, WindowSlot, CONTENT_RADIO_FRAME, CONTENT_VOXEL_GRID, MAX_WINDOW_FRAMES};
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

use crate::grid::Grid;
use crate::voxel_grid::VoxelGridConfig;

/// `[outputs.window]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindowConfig {
    /// Publish `<prefix>/window`.
    pub enabled: bool,
    /// Keyframe spacing, board clock, s.
    pub period_s: f64,
    /// Keyframes per window (N).
    pub frames: usize,
}

impl Default for WindowConfig {
    fn default() -> Self {
        // The seed paper: 5 frames, 2 s apart.
        WindowConfig { enabled: true, period_s: 2.0, frames: 5 }
    }
}

impl WindowConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("outputs.window.period_s", self.period_s, 0.01, 3600.0, "s")?;
        check_range("outputs.window.frames", self.frames, 1, MAX_WINDOW_FRAMES, "keyframes")
    }

    fn period_ns(&self) -> u64 {
        (self.period_s * 1e9).round() as u64
    }
}

/// Decides which frames are keyframes, by hardware timestamp.
#[derive(Debug, Clone)]
pub struct KeyframeClock {
    period_ns: u64,
    early_ns: u64,
    next_due_ns: Option<u64>,
}

impl KeyframeClock {
    /// Keyframes `period_ns` apart among frames `frame_period_ns` apart.
    pub fn new(period_ns: u64, frame_period_ns: u64) -> Self {
        KeyframeClock {
            period_ns: period_ns.max(1),
            early_ns: (frame_period_ns / 2).min(period_ns / 2),
            next_due_ns: None,
        }
    }

    /// Whether the frame at `t_ns` is a keyframe (and if so, counts it as taken).
    pub fn take(&mut self, t_ns: u64) -> bool {
        let due = match self.next_due_ns {
            None => t_ns,
            Some(due) if t_ns + self.early_ns >= due => due,
            Some(_) => return false,
        };
        // The next due time stays on the grid of the first keyframe, past this frame.
        let periods_passed = (t_ns + self.early_ns).saturating_sub(due) / self.period_ns + 1;
        self.next_due_ns = Some(due + periods_passed * self.period_ns);
        true
    }
}

/// What each frame of a window holds, and its axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameLayout {
    pub content: u32,
    pub dims: [u32; 3],
    pub axis_start: [f32; 3],
    pub axis_step: [f32; 3],
}

impl FrameLayout {
    pub fn voxel_grid(config: &VoxelGridConfig) -> Self {
        let v = config.voxel_m as f32;
        FrameLayout {
            content: CONTENT_VOXEL_GRID,
            dims: config.dims,
            axis_start: config.origin_m.map(|o| o as f32 + 0.5 * v),
            axis_step: [v; 3],
        }
    }

    pub fn radio_frame(grid: &Grid) -> Self {
        FrameLayout {
            content: CONTENT_RADIO_FRAME,
            dims: [grid.n_range as u32, grid.n_elevation as u32, grid.n_azimuth as u32],
            axis_start: [grid.range_start_m() as f32, grid.elevation_start_deg as f32, grid.azimuth_start_deg as f32],
            axis_step: [grid.range_step_m as f32, grid.elevation_step_deg as f32, grid.azimuth_step_deg as f32],
        }
    }

    pub fn elements(&self) -> usize {
        self.dims.iter().map(|&n| n as usize).product()
    }
}

/// The last keyframes, their data in a ring allocated at start.
pub struct KeyframeWindow {
    clock: KeyframeClock,
    layout: FrameLayout,
    elements: usize,
    capacity: usize,
    period_ns: u64,
    /// `capacity` frames of `elements` values; slot k at `k * elements`.
    data: Vec<f32>,
    /// The keyframes' own fields (absolute pose); the relative ones are filled per window.
    slots: [WindowSlot; MAX_WINDOW_FRAMES],
    newest: usize,
    count: usize,
}

impl KeyframeWindow {
    pub fn new(config: &WindowConfig, layout: FrameLayout, frame_period_ns: u64) -> Self {
        let elements = layout.elements();
        let capacity = config.frames.clamp(1, MAX_WINDOW_FRAMES);
        KeyframeWindow {
            clock: KeyframeClock::new(config.period_ns(), frame_period_ns),
            layout,
            elements,
            capacity,
            period_ns: config.period_ns(),
            data: vec![0.0; capacity * elements],
            slots: [WindowSlot::default(); MAX_WINDOW_FRAMES],
            newest: capacity - 1,
            count: 0,
        }
    }

    pub fn layout(&self) -> &FrameLayout {
        &self.layout
    }

    /// Values of a full window's payload.
    pub fn max_len(&self) -> usize {
        self.capacity * self.elements
    }

    /// Values of the next window's payload.
    pub fn len(&self) -> usize {
        self.count * self.elements
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Whether the frame at `t_ns` is a keyframe; if it is, it must be [`KeyframeWindow::store`]d.
    pub fn is_keyframe(&mut self, t_ns: u64) -> bool {
        self.clock.take(t_ns)
    }

    /// Makes `frame` the newest keyframe; `fill` writes every one of its values.
    pub fn store(&mut self, frame: &RadioFrameHeader, fill: impl FnOnce(&mut [f32])) {
        self.newest = (self.newest + 1) % self.capacity;
        self.count = (self.count + 1).min(self.capacity);
        let e = self.elements;
        fill(&mut self.data[self.newest * e..][..e]);
        self.slots[self.newest] = WindowSlot { stamp: frame.stamp, ..WindowSlot::default() };
    }

    /// Ring index of window slot `s` (0 the oldest).
    fn ring_index(&self, s: usize) -> usize {
        (self.newest + self.capacity + 1 - self.count + s) % self.capacity
    }

    /// The header of the window of the stored keyframes (the newest is the reference).
    pub fn header(&self) -> WindowHeader {
        let mut h = WindowHeader {
            dims: self.layout.dims,
            number_of_elements: self.len() as u32,
            elements_per_frame: self.elements as u32,
            content: self.layout.content,
            frames: self.count as u32,
            capacity: self.capacity as u32,
            period_ns: self.period_ns,
            axis_start: self.layout.axis_start,
            axis_step: self.layout.axis_step,
            ..WindowHeader::default()
        };
        if self.count == 0 {
            return h;
        }
        let reference = self.slots[self.newest];
        h.stamp = reference.stamp;
        let g_r_inverse = pose_of(&reference).map(|g| g.inverse());
        for s in 0..self.count {
            let mut slot = self.slots[self.ring_index(s)];
            if let (Some(g_r_inverse), Some(g_i)) = (g_r_inverse, pose_of(&slot)) {
                let relative = g_r_inverse * g_i;
                let t = relative.translation.vector;
                let q = relative.rotation.quaternion();
                slot.relative_position_m = [t.x, t.y, t.z];
                slot.relative_orientation_xyzw = [q.i, q.j, q.k, q.w];
                let m = relative.to_homogeneous();
                for (i, v) in slot.relative_matrix.iter_mut().enumerate() {
                    *v = m[(i / 4, i % 4)];
                }
                slot.relative_valid = 1;
            }
            h.slots[s] = slot;
        }
        h
    }

    /// Writes the window's payload (its [`KeyframeWindow::len`] values), oldest keyframe first.
    pub fn write_payload(&self, out: &mut [MaybeUninit<f32>]) {
        for (s, frame) in out.chunks_exact_mut(self.elements).take(self.count).enumerate() {
            frame.write_copy_of_slice(self.frame(s));
        }
    }

    /// The values of window slot `s` (0 the oldest, [`KeyframeWindow::header`]'s `frames - 1`
    /// the reference).
    pub fn frame(&self, s: usize) -> &[f32] {
        assert!(s < self.count, "slot {s} of a window of {}", self.count);
        let e = self.elements;
        &self.data[self.ring_index(s) * e..][..e]
    }
}

/// G: the slot's pose as a rigid transform sensor -> world, when valid.
fn pose_of(slot: &WindowSlot) -> Option<Isometry3<f64>> {
    (slot.stamp.flags & FLAG_POSE_VALID != 0).then(|| isometry(slot.stamp.position_m, slot.stamp.orientation_xyzw))
}

/// The rigid transform of a translation and a unit quaternion x, y, z, w, as the headers carry
/// poses (G) and relative transforms (T_r<-i).
pub fn isometry(position_m: [f64; 3], orientation_xyzw: [f64; 4]) -> Isometry3<f64> {
    let [x, y, z, w] = orientation_xyzw;
    let rotation = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    Isometry3::from_parts(Translation3::from(position_m), rotation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};
    use rascene_proto::radio_frame::FrameStamp;

    const MS: u64 = 1_000_000;
    const FRAME_NS: u64 = 100 * MS;

    fn frame(sequence: u64, t_ns: u64, position_m: [f64; 3], q: UnitQuaternion<f64>) -> RadioFrameHeader {
        let c = q.quaternion();
        let stamp = FrameStamp {
            sequence,
            hw_timestamp_ns: t_ns,
            sys_timestamp_ns: 1_700_000_000_000_000_000 + t_ns,
            flags: FLAG_POSE_VALID,
            position_m,
            orientation_xyzw: [c.i, c.j, c.k, c.w],
        };
        RadioFrameHeader { stamp, ..RadioFrameHeader::default() }
    }

    fn small_layout() -> FrameLayout {
        FrameLayout { content: CONTENT_VOXEL_GRID, dims: [2, 3, 1], axis_start: [0.0; 3], axis_step: [1.0; 3] }
    }

    fn payload(w: &KeyframeWindow) -> Vec<f32> {
        let mut out = vec![MaybeUninit::<f32>::uninit(); w.len()];
        w.write_payload(&mut out);
        // SAFETY: write_payload writes all `len()` values.
        out.into_iter().map(|v| unsafe { v.assume_init() }).collect()
    }

    #[test]
    fn keyframes_are_one_period_apart_on_the_first_ones_grid() {
        let mut clock = KeyframeClock::new(2000 * MS, FRAME_NS);
        let taken: Vec<u64> = (0..=100u64).map(|k| 300 * MS + k * FRAME_NS).filter(|&t| clock.take(t)).collect();
        let expected: Vec<u64> = (0..=5u64).map(|k| 300 * MS + k * 2000 * MS).collect();
        assert_eq!(taken, expected);
        // A lost keyframe (frame at 2.3 s missing) delays that keyframe only; one frame early
        // by a jitter below half a frame period still counts.
        let mut clock = KeyframeClock::new(2000 * MS, FRAME_NS);
        let times = [0, 100, 1900, 2100, 2200, 3960, 4000, 6000].map(|ms| ms * MS);
        let taken: Vec<u64> = times.into_iter().filter(|&t| clock.take(t)).map(|t| t / MS).collect();
        assert_eq!(taken, [0, 2100, 3960, 6000]);
        // A long outage: the next frame is a keyframe, the grid continues past it.
        let mut clock = KeyframeClock::new(2000 * MS, FRAME_NS);
        let taken: Vec<u64> = [0, 7100, 7200, 8000, 9900]
            .map(|ms| ms * MS)
            .into_iter()
            .filter(|&t| clock.take(t))
            .map(|t| t / MS)
            .collect();
        assert_eq!(taken, [0, 7100, 8000]);
    }

    #[test]
    fn the_window_holds_the_last_n_keyframes_oldest_first() {
        let config = WindowConfig { enabled: true, period_s: 0.5, frames: 3 };
        let mut w = KeyframeWindow::new(&config, small_layout(), FRAME_NS);
        let mut windows = Vec::new();
        for k in 0..30u64 {
            let f = frame(k, k * FRAME_NS, [0.0; 3], UnitQuaternion::identity());
            if w.is_keyframe(f.stamp.hw_timestamp_ns) {
                w.store(&f, |slot| {
                    for (i, v) in slot.iter_mut().enumerate() {
                        *v = (k * 100 + i as u64) as f32;
                    }
                });
                windows.push((w.header(), payload(&w)));
            }
        }
        // Keyframes 0, 5, 10, ...: one window each.
        assert_eq!(windows.len(), 6);
        let sequences: Vec<Vec<u64>> =
            windows.iter().map(|(h, _)| h.used_slots().iter().map(|s| s.stamp.sequence).collect()).collect();
        assert_eq!(
            sequences,
            [vec![0], vec![0, 5], vec![0, 5, 10], vec![5, 10, 15], vec![10, 15, 20], vec![15, 20, 25]]
        );
        let (h, data) = windows.last().unwrap();
        assert_eq!((h.frames, h.capacity, h.elements_per_frame, h.number_of_elements), (3, 3, 6, 18));
        assert_eq!((h.stamp.sequence, h.stamp.hw_timestamp_ns, h.period_ns), (25, 2500 * MS, 500 * MS));
        assert_eq!(h.slots[3], WindowSlot::default());
        let expected: Vec<f32> =
            [15u64, 20, 25].iter().flat_map(|k| (0..6).map(move |i| (k * 100 + i) as f32)).collect();
        assert_eq!(*data, expected);
        for s in h.used_slots() {
            assert_eq!(s.stamp.hw_timestamp_ns, s.stamp.sequence * FRAME_NS);
        }
    }

    #[test]
    fn relative_transforms_are_the_displacement_in_the_reference_frame() {
        // A sensor yawed 90 deg left (its boresight +y points to world -x) moving at 0.5 m/s
        // along world +x, i.e. straight backwards: from keyframe i to the reference r it moves
        // 0.5 * (t_r - t_i) m along world +x, so keyframe i sits 0.5 * (t_r - t_i) m ahead of
        // the reference along the reference's boresight, at the same orientation.
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let config = WindowConfig { enabled: true, period_s: 2.0, frames: 5 };
        let mut w = KeyframeWindow::new(&config, small_layout(), FRAME_NS);
        for k in 0..=80u64 {
            let t = k as f64 * 0.1;
            let f = frame(k, k * FRAME_NS, [1.0 + 0.5 * t, 2.0, 0.3], yaw);
            if w.is_keyframe(f.stamp.hw_timestamp_ns) {
                w.store(&f, |slot| slot.fill(0.0));
            }
        }
        let h = w.header();
        assert_eq!(h.frames, 5);
        let slots = h.used_slots();
        assert_eq!(slots.iter().map(|s| s.stamp.sequence).collect::<Vec<_>>(), [0, 20, 40, 60, 80]);
        for s in slots {
            assert_eq!(s.relative_valid, 1);
            let dt = (h.stamp.hw_timestamp_ns - s.stamp.hw_timestamp_ns) as f64 * 1e-9;
            let [x, y, z] = s.relative_position_m;
            assert!(
                x.abs() < 1e-12 && (y - 0.5 * dt).abs() < 1e-12 && z.abs() < 1e-12,
                "slot {}: {:?}",
                s.stamp.sequence,
                [x, y, z]
            );
            let q = s.relative_orientation_xyzw;
            assert!(q[0].abs() < 1e-12 && q[1].abs() < 1e-12 && q[2].abs() < 1e-12 && (q[3].abs() - 1.0).abs() < 1e-12);
            // The matrix is the same transform, row-major: translation in the last column.
            let m = s.relative_matrix;
            assert!((m[3] - x).abs() < 1e-15 && (m[7] - y).abs() < 1e-15 && (m[11] - z).abs() < 1e-15);
            assert!((m[0] - 1.0).abs() < 1e-12 && (m[5] - 1.0).abs() < 1e-12 && m[15] == 1.0);
        }
        assert_eq!(slots[0].relative_position_m[1], 4.0);
    }

    #[test]
    fn a_rotating_sensor_maps_points_between_keyframes() {
        // T_r<-i applied to a point seen by keyframe i gives the same world point as seen by r.
        let config = WindowConfig { enabled: true, period_s: 1.0, frames: 2 };
        let mut w = KeyframeWindow::new(&config, small_layout(), FRAME_NS);
        let g = |t: f64| {
            (
                [0.2 * t, 1.0 - 0.3 * t, 0.1 * t],
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4 * t)
                    * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.1 * t),
            )
        };
        for k in [0u64, 10] {
            let (p, q) = g(k as f64 * 0.1);
            let f = frame(k, k * FRAME_NS, p, q);
            assert!(w.is_keyframe(f.stamp.hw_timestamp_ns));
            w.store(&f, |slot| slot.fill(0.0));
        }
        let h = w.header();
        let s = &h.slots[0];
        let [x, y, z, qw] = [
            s.relative_orientation_xyzw[0],
            s.relative_orientation_xyzw[1],
            s.relative_orientation_xyzw[2],
            s.relative_orientation_xyzw[3],
        ];
        let relative = Isometry3::from_parts(
            Translation3::from(s.relative_position_m),
            UnitQuaternion::from_quaternion(Quaternion::new(qw, x, y, z)),
        );
        let point_in_i = Point3::new(0.5, 3.0, -0.2);
        let (p_i, q_i) = g(0.0);
        let (p_r, q_r) = g(1.0);
        let world = Isometry3::from_parts(Translation3::from(p_i), q_i) * point_in_i;
        let expected_in_r = Isometry3::from_parts(Translation3::from(p_r), q_r).inverse() * world;
        assert!((relative * point_in_i - expected_in_r).norm() < 1e-12);
        let m = nalgebra::Matrix4::from_row_slice(&s.relative_matrix);
        let via_matrix = m * point_in_i.to_homogeneous();
        assert!((via_matrix.xyz() - expected_in_r.coords).norm() < 1e-12);
        // The reference's own transform is the identity.
        assert_eq!(h.slots[1].relative_position_m, [0.0; 3]);
        assert_eq!(h.slots[1].relative_orientation_xyzw[3].abs(), 1.0);
    }

    #[test]
    fn without_both_poses_the_relative_transform_is_not_valid() {
        let config = WindowConfig { enabled: true, period_s: 1.0, frames: 2 };
        let mut w = KeyframeWindow::new(&config, small_layout(), FRAME_NS);
        let mut without = frame(0, 0, [5.0, 0.0, 0.0], UnitQuaternion::identity());
        without.stamp.flags = 0;
        assert!(w.is_keyframe(0));
        w.store(&without, |slot| slot.fill(0.0));
        assert!(w.is_keyframe(1000 * MS));
        w.store(&frame(10, 1000 * MS, [0.0; 3], UnitQuaternion::identity()), |slot| slot.fill(0.0));
        let h = w.header();
        assert_eq!((h.slots[0].relative_valid, h.slots[1].relative_valid), (0, 1));
        assert_eq!(h.slots[0].relative_position_m, [0.0; 3]);
    }

    #[test]
    fn config_errors_name_the_key_and_range() {
        assert!(WindowConfig::default().validate().is_ok());
        let e = WindowConfig { frames: 0, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.window.frames") && e.contains("1 to 16"), "{e}");
        let e = WindowConfig { period_s: f64::NAN, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("outputs.window.period_s") && e.contains("0.01 to 3600 s"), "{e}");
    }
}
