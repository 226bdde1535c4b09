//! The multi-frame window published at every keyframe (documented in `proto/MESSAGES.md`).
//!
//! iceoryx2 publish-subscribe service `<prefix>/window`: payload `[f32]` (the last `frames`
//! keyframes' voxel grids, or radio frames, oldest first), user header [`WindowHeader`] (the
//! keyframes' timestamps, poses and relative transforms to the newest); an event service of
//! the same name is notified once per window, with its own, smaller QoS ([`QOS`]). One window
//! holds the whole input of the seed paper's multi-frame network.

use crate::radio_frame::{FrameStamp, OutputQos};
// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// The window's QoS. A window is several MiB (5 voxel grids: 2.5 MiB) and comes once per
/// keyframe (2 s): a few consumers (the network, a recorder) with two buffered windows each,
/// not the radio frame's 16 x 4, keep its shared memory small (measured in MESSAGES.md).
pub const QOS: OutputQos = OutputQos {
    history_size: 1,
    subscriber_max_buffer_size: 2,
    max_subscribers: 4,
    max_publishers: crate::radio_frame::qos::MAX_PUBLISHERS,
    max_listeners: 4,
};

/// "RASW".
pub const MAGIC: u32 = 0x5241_5357;
pub const VERSION: u32 = 1;

/// Service name suffix; the full name is `<prefix>/window`.
pub const WINDOW_SERVICE: &str = "window";

/// Slots of the header: the largest `[outputs.window] frames`.
pub const MAX_WINDOW_FRAMES: usize = 16;

/// `content`: each frame of the payload is a voxel grid (`<prefix>/voxel_grid`'s payload).
pub const CONTENT_VOXEL_GRID: u32 = 1;
/// `content`: each frame of the payload is a radio frame (`<prefix>/radio_frame`'s payload).
pub const CONTENT_RADIO_FRAME: u32 = 2;

crate::described_struct! {
#[type_name("rascene::WindowSlot")]
/// One keyframe of a window. 280 bytes, alignment 8, field order fixed. Offsets 0 to 88 carry
/// the fields of the radio frame header at its offsets 8 to 96.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct WindowSlot {
    /// The keyframe's radio frame stamp; its pose is G_i, the keyframe's sensor pose in the world frame.
    pub stamp: FrameStamp,
    /// T_r<-i = G_r^-1 G_i (r: the window's reference, its newest keyframe): translation, m.
    /// Maps a point of this keyframe's sensor frame into the reference's sensor frame:
    /// `x_r = relative_orientation * x_i + relative_position_m`.
    pub relative_position_m: [f64; 3],
    /// T_r<-i's rotation, unit quaternion x, y, z, w.
    pub relative_orientation_xyzw: [f64; 4],
    /// T_r<-i as a 4 x 4 homogeneous matrix, row-major (`m[row * 4 + col]`), the same transform.
    pub relative_matrix: [f64; 16],
    /// 1 when both this keyframe's and the reference's poses are valid; else 0, and the
    /// relative fields hold the identity.
    pub relative_valid: u32,
    pub reserved: u32,
}
}

impl Default for WindowSlot {
    fn default() -> Self {
        let mut identity = [0.0; 16];
        for i in 0..4 {
            identity[i * 5] = 1.0;
        }
        WindowSlot {
            stamp: FrameStamp::default(),
            relative_position_m: [0.0; 3],
            relative_orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            relative_matrix: identity,
            relative_valid: 0,
            reserved: 0,
        }
    }
}

crate::described_struct! {
#[type_name("rascene::WindowHeader")]
/// The header of every window. 4640 bytes, alignment 8, field order fixed. Bytes 8..96 are the
/// reference (newest) keyframe's radio frame fields, at the radio frame header's offsets. In
/// the layout tables (recordings' schemas) slot s's fields are named `slots[s].<field>`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct WindowHeader {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`VERSION`].
    pub version: u32,
    /// The reference (newest) keyframe's radio frame stamp; its pose is G_r.
    pub stamp: FrameStamp,
    /// Shape of each frame of the payload: [n_x, n_y, n_z] (voxel grid) or
    /// [n_range, n_elevation, n_azimuth] (radio frame); C order, last axis fastest.
    pub dims: [u32; 3],
    /// Values in the payload: `frames * elements_per_frame`.
    pub number_of_elements: u32,
    /// Values of one frame: dims[0] * dims[1] * dims[2].
    pub elements_per_frame: u32,
    /// [`CONTENT_VOXEL_GRID`] or [`CONTENT_RADIO_FRAME`].
    pub content: u32,
    /// Keyframes in this window, 1 to `capacity` (fewer than `capacity` only while the first
    /// keyframes are being taken); slots `0..frames`, oldest first, slot `frames - 1` the reference.
    pub frames: u32,
    /// `[outputs.window] frames`: keyframes of a full window.
    pub capacity: u32,
    /// `[outputs.window] period_s`: keyframe spacing on the board clock, ns.
    pub period_ns: u64,
    /// Centre of cell 0 on each axis of `dims`: voxel grid x, y, z in m (sensor frame);
    /// radio frame range in m, elevation and azimuth in deg.
    pub axis_start: [f32; 3],
    /// Cell spacing on each axis of `dims` (same units): cell i of axis k is centred at
    /// `axis_start[k] + i * axis_step[k]`.
    pub axis_step: [f32; 3],
    /// Slot s describes payload frame s (values `s * elements_per_frame ..`); slots from
    /// `frames` on are [`WindowSlot::default`].
    pub slots: [WindowSlot; MAX_WINDOW_FRAMES],
}
}

impl crate::layout::FieldSet for [WindowSlot; MAX_WINDOW_FRAMES] {
    /// Every slot's fields, named `<name>[s].<field>`: a table names each field once. (The one
    /// such array is `WindowHeader::slots`, so the names are made for that one name.)
    fn fields_at(name: &'static str, offset: usize) -> Vec<crate::layout::Field> {
        use crate::layout::Described;
        // The names are made once per process and kept (a field's name is `&'static str`).
        static SLOTS: std::sync::OnceLock<Vec<crate::layout::Field>> = std::sync::OnceLock::new();
        let slots = SLOTS.get_or_init(|| {
            let slot = WindowSlot::layout();
            (0..MAX_WINDOW_FRAMES)
                .flat_map(|s| {
                    slot.fields.iter().map(move |f| crate::layout::Field {
                        name: Box::leak(format!("{name}[{s}].{}", f.name).into_boxed_str()),
                        offset: s * std::mem::size_of::<WindowSlot>() + f.offset,
                        ..f.clone()
                    })
                })
                .collect()
        });
        slots.iter().map(|f| crate::layout::Field { offset: offset + f.offset, ..f.clone() }).collect()
    }
}

impl Default for WindowHeader {
    fn default() -> Self {
        WindowHeader {
            magic: MAGIC,
            version: VERSION,
            stamp: FrameStamp::default(),
            dims: [0; 3],
            number_of_elements: 0,
            elements_per_frame: 0,
            content: 0,
            frames: 0,
            capacity: 0,
            period_ns: 0,
            axis_start: [0.0; 3],
            axis_step: [0.0; 3],
            slots: [WindowSlot::default(); MAX_WINDOW_FRAMES],
        }
    }
}

impl WindowHeader {
    /// The slots in use, oldest first (the last is the reference).
    pub fn used_slots(&self) -> &[WindowSlot] {
        &self.slots[..(self.frames as usize).min(MAX_WINDOW_FRAMES)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::Described;
    use crate::radio_frame::RadioFrameHeader;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn slot_layout_is_pinned() {
        assert_eq!(size_of::<WindowSlot>(), 280);
        assert_eq!(align_of::<WindowSlot>(), 8);
        let offsets = [
            (offset_of!(WindowSlot, stamp), 0),
            (offset_of!(WindowSlot, relative_position_m), 88),
            (offset_of!(WindowSlot, relative_orientation_xyzw), 112),
            (offset_of!(WindowSlot, relative_matrix), 144),
            (offset_of!(WindowSlot, relative_valid), 272),
            (offset_of!(WindowSlot, reserved), 276),
        ];
        for (i, (got, want)) in offsets.iter().enumerate() {
            assert_eq!(got, want, "field {i}");
        }
    }

    #[test]
    fn header_layout_is_pinned() {
        assert_eq!(size_of::<WindowHeader>(), 160 + 16 * 280);
        assert_eq!(size_of::<WindowHeader>(), 4640);
        assert_eq!(align_of::<WindowHeader>(), 8);
        let offsets = [
            (offset_of!(WindowHeader, magic), 0),
            (offset_of!(WindowHeader, version), 4),
            (offset_of!(WindowHeader, stamp), 8),
            (offset_of!(WindowHeader, dims), 96),
            (offset_of!(WindowHeader, number_of_elements), 108),
            (offset_of!(WindowHeader, elements_per_frame), 112),
            (offset_of!(WindowHeader, content), 116),
            (offset_of!(WindowHeader, frames), 120),
            (offset_of!(WindowHeader, capacity), 124),
            (offset_of!(WindowHeader, period_ns), 128),
            (offset_of!(WindowHeader, axis_start), 136),
            (offset_of!(WindowHeader, axis_step), 148),
            (offset_of!(WindowHeader, slots), 160),
        ];
        for (i, (got, want)) in offsets.iter().enumerate() {
            assert_eq!(got, want, "field {i}");
        }
        // A slot's radio-frame fields sit as in the radio frame header, 8 bytes earlier.
        assert_eq!(offset_of!(WindowSlot, stamp.position_m) + 8, offset_of!(RadioFrameHeader, stamp.position_m));
    }

    #[test]
    fn the_layout_table_names_every_slot_field_once() {
        let layout = WindowHeader::layout();
        layout.check_tiles().unwrap();
        let field = |name: &str| layout.fields.iter().find(|f| f.name == name).map(|f| (f.offset, f.count));
        assert_eq!(field("sequence"), Some((8, 1)), "the reference's stamp, at the radio frame header's offset");
        assert_eq!(field("slots[0].sequence"), Some((160, 1)));
        assert_eq!(field("slots[15].relative_matrix"), Some((160 + 15 * 280 + 144, 16)));
        assert_eq!(field("slots[15].reserved"), Some((4636, 1)));
        let mut names: Vec<_> = layout.fields.iter().map(|f| f.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), layout.fields.len(), "no name twice");
    }

    #[cfg(feature = "ipc")]
    #[test]
    fn type_names_are_the_cross_language_ones() {
        // SAFETY: type_name only returns the static string given to the derive.
        let (header, slot) = unsafe {
            (
                <WindowHeader as iceoryx2::prelude::ZeroCopySend>::type_name(),
                <WindowSlot as iceoryx2::prelude::ZeroCopySend>::type_name(),
            )
        };
        assert_eq!((header, slot), ("rascene::WindowHeader", "rascene::WindowSlot"));
    }

    #[test]
    fn default_slots_hold_the_identity() {
        let h = WindowHeader::default();
        let m = h.slots[3].relative_matrix;
        assert_eq!(m, [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        assert!(h.used_slots().is_empty());
    }
}
