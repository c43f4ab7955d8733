//! RTDE data types ([`DataType`]) and a small `Copy` value ([`Value`]).
//!
//! All numbers travel big-endian; vectors are packed element after element,
//! with no padding.

use core::fmt;

/// One RTDE wire type, as named in recipe replies (`"DOUBLE"`, `"VECTOR6D"` …).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum DataType {
    /// `BOOL`: one byte, 0 or 1.
    Bool,
    /// `UINT8`.
    Uint8,
    /// `UINT32`.
    Uint32,
    /// `UINT64`.
    Uint64,
    /// `INT32`.
    Int32,
    /// `DOUBLE`: IEEE 754 binary64.
    Double,
    /// `VECTOR3D`: 3 × f64.
    Vector3d,
    /// `VECTOR6D`: 6 × f64.
    Vector6d,
    /// `VECTOR6INT32`: 6 × i32.
    Vector6Int32,
    /// `VECTOR6UINT32`: 6 × u32.
    Vector6Uint32,
}

impl DataType {
    /// Every type, in declaration order.
    pub const ALL: [DataType; 10] = [
        DataType::Bool,
        DataType::Uint8,
        DataType::Uint32,
        DataType::Uint64,
        DataType::Int32,
        DataType::Double,
        DataType::Vector3d,
        DataType::Vector6d,
        DataType::Vector6Int32,
        DataType::Vector6Uint32,
    ];

    /// Size on the wire, in bytes.
    pub const fn wire_size(self) -> usize {
        match self {
            DataType::Bool | DataType::Uint8 => 1,
            DataType::Uint32 | DataType::Int32 => 4,
            DataType::Uint64 | DataType::Double => 8,
            DataType::Vector3d => 24,
            DataType::Vector6d => 48,
            DataType::Vector6Int32 | DataType::Vector6Uint32 => 24,
        }
    }

    /// The name used in `O`/`I` replies.
    pub const fn name(self) -> &'static str {
        match self {
            DataType::Bool => "BOOL",
            DataType::Uint8 => "UINT8",
            DataType::Uint32 => "UINT32",
            DataType::Uint64 => "UINT64",
            DataType::Int32 => "INT32",
            DataType::Double => "DOUBLE",
            DataType::Vector3d => "VECTOR3D",
            DataType::Vector6d => "VECTOR6D",
            DataType::Vector6Int32 => "VECTOR6INT32",
            DataType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// Parses a type name as sent in `O`/`I` replies.
    pub fn from_name(name: &str) -> Option<DataType> {
        DataType::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The default (all-zero) value of this type.
    pub const fn zero(self) -> Value {
        match self {
            DataType::Bool => Value::Bool(false),
            DataType::Uint8 => Value::Uint8(0),
            DataType::Uint32 => Value::Uint32(0),
            DataType::Uint64 => Value::Uint64(0),
            DataType::Int32 => Value::Int32(0),
            DataType::Double => Value::Double(0.0),
            DataType::Vector3d => Value::Vector3d([0.0; 3]),
            DataType::Vector6d => Value::Vector6d([0.0; 6]),
            DataType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            DataType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }
}

impl fmt::Display for DataType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One value of any RTDE type. `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// `BOOL`.
    Bool(bool),
    /// `UINT8`.
    Uint8(u8),
    /// `UINT32`.
    Uint32(u32),
    /// `UINT64`.
    Uint64(u64),
    /// `INT32`.
    Int32(i32),
    /// `DOUBLE`.
    Double(f64),
    /// `VECTOR3D`.
    Vector3d([f64; 3]),
    /// `VECTOR6D`.
    Vector6d([f64; 6]),
    /// `VECTOR6INT32`.
    Vector6Int32([i32; 6]),
    /// `VECTOR6UINT32`.
    Vector6Uint32([u32; 6]),
}

/// A value's bytes did not form a valid value of its type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ValueDecodeError {
    /// Fewer bytes than the type needs.
    #[error("{ty} needs {} bytes, got {got}", ty.wire_size())]
    Truncated {
        /// The type being decoded.
        ty: DataType,
        /// Bytes available.
        got: usize,
    },
    /// A `BOOL` byte other than 0 or 1.
    #[error("BOOL byte {0:#04x} is neither 0 nor 1")]
    BadBool(u8),
}

impl Value {
    /// The type of this value.
    pub const fn data_type(&self) -> DataType {
        match self {
            Value::Bool(_) => DataType::Bool,
            Value::Uint8(_) => DataType::Uint8,
            Value::Uint32(_) => DataType::Uint32,
            Value::Uint64(_) => DataType::Uint64,
            Value::Int32(_) => DataType::Int32,
            Value::Double(_) => DataType::Double,
            Value::Vector3d(_) => DataType::Vector3d,
            Value::Vector6d(_) => DataType::Vector6d,
            Value::Vector6Int32(_) => DataType::Vector6Int32,
            Value::Vector6Uint32(_) => DataType::Vector6Uint32,
        }
    }

    /// Writes the big-endian wire form into the start of `out` and returns
    /// the number of bytes written, or `None` if `out` is too short.
    pub fn write_be(&self, out: &mut [u8]) -> Option<usize> {
        let n = self.data_type().wire_size();
        let out = out.get_mut(..n)?;
        match *self {
            Value::Bool(b) => out[0] = b as u8,
            Value::Uint8(v) => out[0] = v,
            Value::Uint32(v) => out.copy_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.copy_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.copy_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.copy_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => put_f64s(out, &v),
            Value::Vector6d(v) => put_f64s(out, &v),
            Value::Vector6Int32(v) => {
                for (c, x) in out.chunks_exact_mut(4).zip(v) {
                    c.copy_from_slice(&x.to_be_bytes());
                }
            }
            Value::Vector6Uint32(v) => {
                for (c, x) in out.chunks_exact_mut(4).zip(v) {
                    c.copy_from_slice(&x.to_be_bytes());
                }
            }
        }
        Some(n)
    }

    /// Reads a value of type `ty` from the start of `bytes`.
    pub fn read_be(ty: DataType, bytes: &[u8]) -> Result<Value, ValueDecodeError> {
        let n = ty.wire_size();
        let b = bytes.get(..n).ok_or(ValueDecodeError::Truncated {
            ty,
            got: bytes.len(),
        })?;
        Ok(match ty {
            DataType::Bool => Value::Bool(read_bool(b[0])?),
            DataType::Uint8 => Value::Uint8(b[0]),
            DataType::Uint32 => Value::Uint32(be_u32(b)),
            DataType::Uint64 => Value::Uint64(be_u64(b)),
            DataType::Int32 => Value::Int32(be_u32(b) as i32),
            DataType::Double => Value::Double(be_f64(b)),
            DataType::Vector3d => Value::Vector3d(be_f64s(b)),
            DataType::Vector6d => Value::Vector6d(be_f64s(b)),
            DataType::Vector6Int32 => Value::Vector6Int32(be_u32s(b).map(|x| x as i32)),
            DataType::Vector6Uint32 => Value::Vector6Uint32(be_u32s(b)),
        })
    }

    /// A finite-or-not view as `f64` for printing/recording: scalars only;
    /// vectors give `None`.
    pub fn as_f64(&self) -> Option<f64> {
        Some(match *self {
            Value::Bool(b) => b as u8 as f64,
            Value::Uint8(v) => v as f64,
            Value::Uint32(v) => v as f64,
            Value::Uint64(v) => v as f64,
            Value::Int32(v) => v as f64,
            Value::Double(v) => v,
            _ => return None,
        })
    }
}

/// Formats scalars as one number and vectors as space-separated numbers
/// (no commas, so that the output can go into a CSV cell unquoted).
impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fn list<T: fmt::Display>(f: &mut fmt::Formatter<'_>, v: &[T]) -> fmt::Result {
            for (i, x) in v.iter().enumerate() {
                if i > 0 {
                    f.write_str(" ")?;
                }
                write!(f, "{x}")?;
            }
            Ok(())
        }
        match self {
            Value::Bool(b) => write!(f, "{}", *b as u8),
            Value::Uint8(v) => write!(f, "{v}"),
            Value::Uint32(v) => write!(f, "{v}"),
            Value::Uint64(v) => write!(f, "{v}"),
            Value::Int32(v) => write!(f, "{v}"),
            Value::Double(v) => write!(f, "{v}"),
            Value::Vector3d(v) => list(f, v),
            Value::Vector6d(v) => list(f, v),
            Value::Vector6Int32(v) => list(f, v),
            Value::Vector6Uint32(v) => list(f, v),
        }
    }
}

#[inline]
pub(crate) fn read_bool(b: u8) -> Result<bool, ValueDecodeError> {
    match b {
        0 => Ok(false),
        1 => Ok(true),
        other => Err(ValueDecodeError::BadBool(other)),
    }
}

#[inline]
pub(crate) fn be_u32(b: &[u8]) -> u32 {
    u32::from_be_bytes([b[0], b[1], b[2], b[3]])
}

#[inline]
pub(crate) fn be_u64(b: &[u8]) -> u64 {
    u64::from_be_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
}

#[inline]
pub(crate) fn be_f64(b: &[u8]) -> f64 {
    f64::from_bits(be_u64(b))
}

#[inline]
pub(crate) fn be_f64s<const N: usize>(b: &[u8]) -> [f64; N] {
    let mut out = [0.0; N];
    for (o, c) in out.iter_mut().zip(b.chunks_exact(8)) {
        *o = be_f64(c);
    }
    out
}

#[inline]
pub(crate) fn be_u32s<const N: usize>(b: &[u8]) -> [u32; N] {
    let mut out = [0; N];
    for (o, c) in out.iter_mut().zip(b.chunks_exact(4)) {
        *o = be_u32(c);
    }
    out
}

#[inline]
pub(crate) fn put_f64s(out: &mut [u8], v: &[f64]) {
    for (c, x) in out.chunks_exact_mut(8).zip(v) {
        c.copy_from_slice(&x.to_be_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for t in DataType::ALL {
            assert_eq!(DataType::from_name(t.name()), Some(t));
        }
        assert_eq!(DataType::from_name("NOT_FOUND"), None);
    }

    #[test]
    fn value_bytes_are_big_endian() {
        let mut b = [0u8; 48];
        assert_eq!(Value::Double(1.5).write_be(&mut b), Some(8));
        assert_eq!(&b[..8], &[0x3f, 0xf8, 0, 0, 0, 0, 0, 0]);
        assert_eq!(Value::Int32(-2).write_be(&mut b), Some(4));
        assert_eq!(&b[..4], &[0xff, 0xff, 0xff, 0xfe]);
        assert_eq!(
            Value::Vector6Uint32([1, 2, 3, 4, 5, 6]).write_be(&mut b),
            Some(24)
        );
        assert_eq!(&b[..8], &[0, 0, 0, 1, 0, 0, 0, 2]);
        assert_eq!(Value::Uint64(7).write_be(&mut b[..7]), None);
    }

    #[test]
    fn value_round_trip_all_types() {
        let vals = [
            Value::Bool(true),
            Value::Uint8(200),
            Value::Uint32(0xdead_beef),
            Value::Uint64(u64::MAX - 3),
            Value::Int32(-12345),
            Value::Double(-0.25),
            Value::Vector3d([1.0, -2.0, 3.5]),
            Value::Vector6d([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            Value::Vector6Int32([-1, 2, -3, 4, -5, 6]),
            Value::Vector6Uint32([1, 2, 3, 4, 5, u32::MAX]),
        ];
        let mut b = [0u8; 48];
        for v in vals {
            let n = v.write_be(&mut b).unwrap();
            assert_eq!(n, v.data_type().wire_size());
            assert_eq!(Value::read_be(v.data_type(), &b[..n]), Ok(v));
            assert!(Value::read_be(v.data_type(), &b[..n - 1]).is_err());
        }
        assert_eq!(
            Value::read_be(DataType::Bool, &[2]),
            Err(ValueDecodeError::BadBool(2))
        );
    }
}
