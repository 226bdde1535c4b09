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

/// The fields of one value of a described struct, serialised as a map from each field's name to
/// its value (an array for an array field), read from the value's bytes through its layout: a
/// JSON view of any message with the documented names and nothing copied field by field. A
/// floating-point NaN (a figure not measured yet) serialises as none (JSON null).
pub struct FieldValues<'a> {
    layout: StructLayout,
    bytes: &'a [u8],
}

impl<'a> FieldValues<'a> {
    pub fn of<T: Described + bytemuck::Pod>(value: &'a T) -> FieldValues<'a> {
        FieldValues { layout: T::layout(), bytes: bytemuck::bytes_of(value) }
    }
}

/// One element of a field, little-endian.
struct Element<'a>(Scalar, &'a [u8]);

impl Serialize for Element<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let b = self.1;
        match self.0 {
            Scalar::U8 => serializer.serialize_u8(b[0]),
            Scalar::U16 => serializer.serialize_u16(u16::from_le_bytes([b[0], b[1]])),
            Scalar::U32 => serializer.serialize_u32(u32::from_le_bytes(b.try_into().expect("4 bytes"))),
            Scalar::U64 => serializer.serialize_u64(u64::from_le_bytes(b.try_into().expect("8 bytes"))),
            Scalar::I16 => serializer.serialize_i16(i16::from_le_bytes([b[0], b[1]])),
            Scalar::I32 => serializer.serialize_i32(i32::from_le_bytes(b.try_into().expect("4 bytes"))),
            Scalar::I64 => serializer.serialize_i64(i64::from_le_bytes(b.try_into().expect("8 bytes"))),
            Scalar::F32 => match f32::from_le_bytes(b.try_into().expect("4 bytes")) {
                v if v.is_nan() => serializer.serialize_none(),
                v => serializer.serialize_f32(v),
            },
            Scalar::F64 => match f64::from_le_bytes(b.try_into().expect("8 bytes")) {
                v if v.is_nan() => serializer.serialize_none(),
                v => serializer.serialize_f64(v),
            },
        }
    }
}

impl Serialize for FieldValues<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::{SerializeMap, SerializeSeq};
        struct Elements<'a>(&'a Field, &'a [u8]);
        impl Serialize for Elements<'_> {
            fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                let size = self.0.scalar.size();
                let mut seq = serializer.serialize_seq(Some(self.0.count))?;
                for element in self.1.chunks_exact(size) {
                    seq.serialize_element(&Element(self.0.scalar, element))?;
                }
                seq.end()
            }
        }
        let mut map = serializer.serialize_map(Some(self.layout.fields.len()))?;
        for field in &self.layout.fields {
            let size = field.scalar.size();
            let bytes = &self.bytes[field.offset..field.offset + size * field.count];
            match field.count {
                1 => map.serialize_entry(field.name, &Element(field.scalar, bytes))?,
                _ => map.serialize_entry(field.name, &Elements(field, bytes))?,
            }
        }
        map.end()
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
            crate::window::WindowSlot::layout(),
            crate::window::WindowHeader::layout(),
            crate::scene::SceneHeader::layout(),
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
    fn field_values_are_read_through_the_layout_under_the_documented_names() {
        let header = RadioFrameHeader {
            stamp: FrameStamp { sequence: 7, position_m: [1.0, -2.5, 0.25], ..FrameStamp::default() },
            dims: [82, 61, 121],
            noise_floor: f32::NAN,
            peak: 3.5,
            ..RadioFrameHeader::default()
        };
        let json = serde_json::to_value(FieldValues::of(&header)).unwrap();
        assert_eq!(json["magic"], crate::radio_frame::MAGIC);
        assert_eq!(json["sequence"], 7);
        assert_eq!(json["position_m"], serde_json::json!([1.0, -2.5, 0.25]));
        assert_eq!(json["orientation_xyzw"], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
        assert_eq!(json["dims"], serde_json::json!([82, 61, 121]));
        assert_eq!(json["peak"], 3.5);
        assert!(json["noise_floor"].is_null(), "NaN, not measured: {}", json["noise_floor"]);
        assert_eq!(json.as_object().unwrap().len(), RadioFrameHeader::layout().fields.len());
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
