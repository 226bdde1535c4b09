//! Machine-readable layouts of the `#[repr(C)]` message types, for self-describing recordings:
//! `rascene record` writes each type's [`StructLayout`] as the schema of its MCAP channel
//! (`RECORDING.md`), so a reader needs no Rascene code to decode a recording.
//!
//! The tables are built by [`described_struct!`] from the struct definitions themselves (every
//! offset is `offset_of!`); a test checks that the fields tile each struct, i.e. that there is
//! no padding a reader would have to know about.

use serde::Serialize;

/// A field's element type, as little-endian bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Scalar {
    U8,
    U16,
    U32,
    U64,
    I16,
    I32,
    I64,
    F32,
    F64,
}

impl Scalar {
    pub const fn size(self) -> usize {
        match self {
            Scalar::U8 => 1,
            Scalar::U16 | Scalar::I16 => 2,
            Scalar::U32 | Scalar::I32 | Scalar::F32 => 4,
            Scalar::U64 | Scalar::I64 | Scalar::F64 => 8,
        }
    }
}

/// One field: `count` consecutive values of `scalar` from `offset`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Field {
    pub name: &'static str,
    pub offset: usize,
    #[serde(rename = "type")]
    pub scalar: Scalar,
    pub count: usize,
}

/// The layout of a `#[repr(C)]` struct.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct StructLayout {
    /// The cross-language type name (the iceoryx2 type name).
    pub type_name: &'static str,
    pub size: usize,
    pub align: usize,
    pub fields: Vec<Field>,
}

impl StructLayout {
    /// Checks that the fields lie in order, do not overlap, and leave no byte of the struct
    /// undescribed: what catches a field added to a struct but not to its table.
    pub fn check_tiles(&self) -> Result<(), String> {
        let mut end = 0;
        for f in &self.fields {
            if f.offset != end {
                return Err(format!(
                    "{}: {} at {} but the previous field ends at {end}",
                    self.type_name, f.name, f.offset
                ));
            }
            end = f.offset + f.scalar.size() * f.count;
        }
        if end != self.size {
            return Err(format!("{}: fields end at {end}, the struct has {} bytes", self.type_name, self.size));
        }
        Ok(())
    }
}

/// A type whose layout is described ([`described_struct!`]).
pub trait Described {
    fn layout() -> StructLayout;
}

/// A field type of a described struct: a scalar or an array of one.
pub trait FieldType {
    const SCALAR: Scalar;
    const COUNT: usize;
}

macro_rules! scalar_field {
    ($($t:ty => $s:ident),*) => {
        $(impl FieldType for $t {
            const SCALAR: Scalar = Scalar::$s;
            const COUNT: usize = 1;
        })*
    };
}
scalar_field!(u8 => U8, u16 => U16, u32 => U32, u64 => U64, i16 => I16, i32 => I32, i64 => I64, f32 => F32, f64 => F64);

impl<T: FieldType, const N: usize> FieldType for [T; N] {
    const SCALAR: Scalar = T::SCALAR;
    const COUNT: usize = T::COUNT * N;
}

/// A field of a described struct as the fields it is made of: a scalar or an array is one
/// field of its own name; a described struct embedded in another ([`crate::radio_frame::FrameStamp`])
/// is its own fields, under their own names, moved to where it lies.
pub trait FieldSet {
    fn fields_at(name: &'static str, offset: usize) -> Vec<Field>;
}

impl<T: FieldType> FieldSet for T {
    fn fields_at(name: &'static str, offset: usize) -> Vec<Field> {
        vec![Field { name, offset, scalar: T::SCALAR, count: T::COUNT }]
    }
}

/// Defines a `#[repr(C)]` message struct with its cross-language type name (with the `ipc`
/// feature it derives iceoryx2's `ZeroCopySend` under that name) and implements [`Described`] for
/// it from the same field list, so the table cannot leave a field out or misstate a type:
///
/// ```ignore
/// described_struct! {
///     #[type_name("rascene::Header")]
///     #[repr(C)]
///     #[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
///     pub struct Header { pub magic: u32, pub dims: [u32; 3] }
/// }
/// ```
#[macro_export]
macro_rules! described_struct {
    (
        #[type_name($type_name:literal)]
        $(#[$meta:meta])*
        pub struct $name:ident {
            $($(#[$field_meta:meta])* pub $field:ident : $fty:ty),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[cfg_attr(feature = "ipc", derive(iceoryx2::prelude::ZeroCopySend), type_name($type_name))]
        pub struct $name {
            $($(#[$field_meta])* pub $field: $fty),*
        }

        impl $crate::layout::Described for $name {
            fn layout() -> $crate::layout::StructLayout {
                $crate::layout::StructLayout {
                    type_name: $type_name,
                    size: ::std::mem::size_of::<$name>(),
                    align: ::std::mem::align_of::<$name>(),
                    fields: [$(<$fty as $crate::layout::FieldSet>::fields_at(
                        stringify!($field),
                        ::std::mem::offset_of!($name, $field),
                    )),*]
                    .into_iter()
                    .flatten()
                    .collect(),
                }
            }
        }

        impl $crate::layout::FieldSet for $name {
            fn fields_at(_: &'static str, offset: usize) -> Vec<$crate::layout::Field> {
                let mut fields = <$name as $crate::layout::Described>::layout().fields;
                for field in &mut fields {
                    field.offset += offset;
                }
                fields
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cir::CirHeader;
    use crate::points::{Point, PointsHeader};
    use crate::radio_frame::{FrameStamp, RadioFrameHeader};
    use crate::raw::{CalibrationHeader, ConfigHeader, RawFrameHeader};
    use crate::status::DaemonStatus;
    use crate::voxel_grid::VoxelGridHeader;

    #[test]
    fn every_described_type_is_tiled_by_its_fields() {
        for layout in [
            FrameStamp::layout(),
            RadioFrameHeader::layout(),
            VoxelGridHeader::layout(),
            PointsHeader::layout(),
            Point::layout(),
            CirHeader::layout(),
            DaemonStatus::layout(),
            RawFrameHeader::layout(),
            CalibrationHeader::layout(),
            ConfigHeader::layout(),
        ] {
            layout.check_tiles().unwrap();
            assert!(layout.type_name.starts_with("rascene::"), "{}", layout.type_name);
        }
    }

    #[test]
    fn a_forgotten_field_is_caught() {
        let mut layout = RadioFrameHeader::layout();
        layout.fields.remove(3);
        let error = layout.check_tiles().unwrap_err();
        assert!(error.contains("sys_timestamp_ns at 24 but the previous field ends at 16"), "{error}");
        let mut layout = RadioFrameHeader::layout();
        layout.fields.pop();
        assert!(layout.check_tiles().unwrap_err().contains("fields end at 140, the struct has 144 bytes"));
    }

    #[test]
    fn the_radio_frame_layout_is_the_documented_one() {
        let layout = RadioFrameHeader::layout();
        assert_eq!((layout.type_name, layout.size, layout.align), ("rascene::RadioFrameHeader", 144, 8));
        let field = |name| layout.fields.iter().find(|f| f.name == name).unwrap().clone();
        assert_eq!(field("position_m"), Field { name: "position_m", offset: 40, scalar: Scalar::F64, count: 3 });
        assert_eq!(field("peak"), Field { name: "peak", offset: 140, scalar: Scalar::F32, count: 1 });
        // The embedded stamp's fields under their own names, where they lie in the header.
        let names: Vec<_> = layout.fields.iter().map(|f| f.name).take(8).collect();
        assert_eq!(
            names,
            [
                "magic",
                "version",
                "sequence",
                "hw_timestamp_ns",
                "sys_timestamp_ns",
                "flags",
                "position_m",
                "orientation_xyzw"
            ]
        );
        assert_eq!((FrameStamp::layout().size, FrameStamp::layout().align), (88, 8));
    }
}
