//! Compiled recipes: each variable of an output recipe becomes one small
//! [`Op`] (width, count, byte offset of its field), so that decoding a data
//! package is one tight loop of big-endian loads and stores instead of two
//! nested matches per variable. This is what makes a 58-variable decode take
//! a few hundred nanoseconds (see BENCHMARKS.md).

use core::mem::offset_of;

use crate::types::{DataType, ValueDecodeError, be_u32, be_u64, read_bool};
use crate::vars::{InputState, OutputVar, RobotState};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// `n` × 8 bytes (DOUBLE, UINT64, VECTOR3D, VECTOR6D).
    W64,
    /// `n` × 4 bytes (INT32, UINT32, VECTOR6INT32, VECTOR6UINT32).
    W32,
    /// 1 byte (UINT8).
    W8,
    /// 1 byte, 0 or 1 (BOOL field).
    Bool,
    /// 1 byte, 0 or 1, as bit `bit` of a `u128` bank.
    Bit,
    /// 4 bytes as bits `bit..bit+32` of a `u128` bank.
    Bits32,
}

/// One variable of a compiled recipe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Op {
    kind: Kind,
    n: u8,
    bit: u8,
    /// Byte offset of the field in `RobotState` (decode target and, unless
    /// `enc_inputs`, encode source).
    off: u32,
    /// Encode reads from `InputState` at `enc_off` (input registers read as
    /// outputs).
    enc_inputs: bool,
    enc_off: u32,
}

fn std_kind(t: DataType) -> (Kind, u8) {
    match t {
        DataType::Double | DataType::Uint64 => (Kind::W64, 1),
        DataType::Vector3d => (Kind::W64, 3),
        DataType::Vector6d => (Kind::W64, 6),
        DataType::Int32 | DataType::Uint32 => (Kind::W32, 1),
        DataType::Vector6Int32 | DataType::Vector6Uint32 => (Kind::W32, 6),
        DataType::Uint8 => (Kind::W8, 1),
        DataType::Bool => (Kind::Bool, 1),
    }
}

impl Op {
    pub(crate) fn output(v: OutputVar) -> Op {
        let op = |kind, n, bit, off: usize, enc: Option<usize>| Op {
            kind,
            n,
            bit,
            off: off as u32,
            enc_inputs: enc.is_some(),
            enc_off: enc.unwrap_or(off) as u32,
        };
        match v {
            OutputVar::Std(s) => {
                let (k, n) = std_kind(s.data_type());
                op(k, n, 0, RobotState::field_offset(s), None)
            }
            OutputVar::OutputIntRegister(r) => op(
                Kind::W32,
                1,
                0,
                offset_of!(RobotState, output_int_registers) + 4 * r.idx(),
                None,
            ),
            OutputVar::OutputDoubleRegister(r) => op(
                Kind::W64,
                1,
                0,
                offset_of!(RobotState, output_double_registers) + 8 * r.idx(),
                None,
            ),
            OutputVar::OutputBitRegister(r) => op(
                Kind::Bit,
                1,
                r.get(),
                offset_of!(RobotState, output_bit_registers),
                None,
            ),
            OutputVar::OutputBitRegisters0To31 => op(
                Kind::Bits32,
                1,
                0,
                offset_of!(RobotState, output_bit_registers),
                None,
            ),
            OutputVar::OutputBitRegisters32To63 => op(
                Kind::Bits32,
                1,
                32,
                offset_of!(RobotState, output_bit_registers),
                None,
            ),
            OutputVar::InputIntRegister(r) => op(
                Kind::W32,
                1,
                0,
                offset_of!(RobotState, input_int_registers) + 4 * r.idx(),
                Some(offset_of!(InputState, input_int_registers) + 4 * r.idx()),
            ),
            OutputVar::InputDoubleRegister(r) => op(
                Kind::W64,
                1,
                0,
                offset_of!(RobotState, input_double_registers) + 8 * r.idx(),
                Some(offset_of!(InputState, input_double_registers) + 8 * r.idx()),
            ),
            OutputVar::InputBitRegister(r) => op(
                Kind::Bit,
                1,
                r.get(),
                offset_of!(RobotState, input_bit_registers),
                Some(offset_of!(InputState, input_bit_registers)),
            ),
            OutputVar::InputBitRegisters0To31 => op(
                Kind::Bits32,
                1,
                0,
                offset_of!(RobotState, input_bit_registers),
                Some(offset_of!(InputState, input_bit_registers)),
            ),
            OutputVar::InputBitRegisters32To63 => op(
                Kind::Bits32,
                1,
                32,
                offset_of!(RobotState, input_bit_registers),
                Some(offset_of!(InputState, input_bit_registers)),
            ),
        }
    }

    /// Wire bytes of this op.
    pub(crate) fn wire_len(&self) -> usize {
        match self.kind {
            Kind::W64 => 8 * self.n as usize,
            Kind::W32 => 4 * self.n as usize,
            Kind::Bits32 => 4,
            Kind::W8 | Kind::Bool | Kind::Bit => 1,
        }
    }
}

/// Decodes `fields` (exactly the recipe's payload length, checked by the
/// caller) into `state`.
#[inline]
pub(crate) fn decode(
    ops: &[Op],
    fields: &[u8],
    state: &mut RobotState,
) -> Result<(), ValueDecodeError> {
    let base = (state as *mut RobotState).cast::<u8>();
    let mut p = 0usize;
    // SAFETY (all writes below): every `Op` was built by `Op::output` from an
    // `OutputVar`: `off` is `offset_of!` of a `RobotState` field (plus an
    // in-bounds register index < 48 times the element size) whose type has
    // exactly the width written — u64/f64 for W64 (with `n` elements of an
    // array of that length), i32/u32 for W32, u8 for W8, bool for Bool
    // (only 0/1 is written), u128 for Bit/Bits32. Every bit pattern is valid
    // for f64/u64/i32/u32/u8/u128. `base` comes from `&mut RobotState`, so
    // the writes are exclusive; `write_unaligned` needs no alignment.
    for op in ops {
        let off = op.off as usize;
        match op.kind {
            Kind::W64 => {
                for i in 0..op.n as usize {
                    let v = be_u64(&fields[p..p + 8]);
                    unsafe { base.add(off + 8 * i).cast::<u64>().write_unaligned(v) };
                    p += 8;
                }
            }
            Kind::W32 => {
                for i in 0..op.n as usize {
                    let v = be_u32(&fields[p..p + 4]);
                    unsafe { base.add(off + 4 * i).cast::<u32>().write_unaligned(v) };
                    p += 4;
                }
            }
            Kind::W8 => {
                unsafe { base.add(off).write(fields[p]) };
                p += 1;
            }
            Kind::Bool => {
                let b = read_bool(fields[p])?;
                unsafe { base.add(off).cast::<bool>().write(b) };
                p += 1;
            }
            Kind::Bit => {
                let on = read_bool(fields[p])?;
                let ptr = unsafe { base.add(off).cast::<u128>() };
                let mask = 1u128 << (op.bit & 127);
                let bank = unsafe { ptr.read_unaligned() };
                let bank = if on { bank | mask } else { bank & !mask };
                unsafe { ptr.write_unaligned(bank) };
                p += 1;
            }
            Kind::Bits32 => {
                let v = be_u32(&fields[p..p + 4]) as u128;
                let shift = (op.bit & 127) as u32;
                let ptr = unsafe { base.add(off).cast::<u128>() };
                let bank = unsafe { ptr.read_unaligned() };
                let bank = (bank & !((u32::MAX as u128) << shift)) | (v << shift);
                unsafe { ptr.write_unaligned(bank) };
                p += 4;
            }
        }
    }
    Ok(())
}

/// Encodes `state` (and `inputs` for input registers) into `out` (exactly the
/// recipe's payload length, checked by the caller).
#[inline]
pub(crate) fn encode(ops: &[Op], state: &RobotState, inputs: &InputState, out: &mut [u8]) {
    let rbase = (state as *const RobotState).cast::<u8>();
    let ibase = (inputs as *const InputState).cast::<u8>();
    let mut p = 0usize;
    // SAFETY (all reads below): as in `decode`, `enc_off` is the offset of a
    // field of the right width in `RobotState`, or in `InputState` when
    // `enc_inputs` (built with `offset_of!(InputState, ..)`); bool fields
    // hold 0/1 and are read as u8; reads are through shared references.
    for op in ops {
        let base = if op.enc_inputs { ibase } else { rbase };
        let off = op.enc_off as usize;
        match op.kind {
            Kind::W64 => {
                for i in 0..op.n as usize {
                    let v = unsafe { base.add(off + 8 * i).cast::<u64>().read_unaligned() };
                    out[p..p + 8].copy_from_slice(&v.to_be_bytes());
                    p += 8;
                }
            }
            Kind::W32 => {
                for i in 0..op.n as usize {
                    let v = unsafe { base.add(off + 4 * i).cast::<u32>().read_unaligned() };
                    out[p..p + 4].copy_from_slice(&v.to_be_bytes());
                    p += 4;
                }
            }
            Kind::W8 | Kind::Bool => {
                out[p] = unsafe { base.add(off).read() };
                p += 1;
            }
            Kind::Bit => {
                let bank = unsafe { base.add(off).cast::<u128>().read_unaligned() };
                out[p] = ((bank >> (op.bit & 127)) & 1) as u8;
                p += 1;
            }
            Kind::Bits32 => {
                let bank = unsafe { base.add(off).cast::<u128>().read_unaligned() };
                let v = (bank >> (op.bit & 127)) as u32;
                out[p..p + 4].copy_from_slice(&v.to_be_bytes());
                p += 4;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::field_reassign_with_default)]
mod tests {
    use super::*;
    use crate::types::Value;
    use crate::vars::STD_OUTPUTS;

    fn every_output() -> Vec<OutputVar> {
        let mut v: Vec<OutputVar> = STD_OUTPUTS.iter().map(|e| OutputVar::Std(e.2)).collect();
        for n in [0u8, 24, 47] {
            for p in [
                "output_int_register_",
                "output_double_register_",
                "input_int_register_",
                "input_double_register_",
            ] {
                v.push(OutputVar::from_name(&format!("{p}{n}")).unwrap());
            }
        }
        for n in [64u8, 100, 127] {
            v.push(OutputVar::from_name(&format!("output_bit_register_{n}")).unwrap());
            v.push(OutputVar::from_name(&format!("input_bit_register_{n}")).unwrap());
        }
        v.extend([
            OutputVar::OutputBitRegisters0To31,
            OutputVar::OutputBitRegisters32To63,
            OutputVar::InputBitRegisters0To31,
            OutputVar::InputBitRegisters32To63,
        ]);
        v
    }

    /// The compiled path agrees with the per-variable reference path for
    /// every variable of the table.
    #[test]
    fn plan_matches_the_reference_codec() {
        for v in every_output() {
            let op = Op::output(v);
            let t = v.data_type();
            assert_eq!(op.wire_len(), t.wire_size(), "{v}");
            // a distinctive value per type
            let val = match t {
                DataType::Bool => Value::Bool(true),
                DataType::Uint8 => Value::Uint8(0xa5),
                DataType::Uint32 => Value::Uint32(0xdead_beef),
                DataType::Uint64 => Value::Uint64(0x0102_0304_0506_0708),
                DataType::Int32 => Value::Int32(-7),
                DataType::Double => Value::Double(-1.25),
                DataType::Vector3d => Value::Vector3d([1.0, 2.0, 3.0]),
                DataType::Vector6d => Value::Vector6d([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
                DataType::Vector6Int32 => Value::Vector6Int32([-1, 2, -3, 4, -5, 6]),
                DataType::Vector6Uint32 => Value::Vector6Uint32([1, 2, 3, 4, 5, 6]),
            };
            let mut bytes = [0u8; 48];
            let n = val.write_be(&mut bytes).unwrap();
            // decode: plan vs reference
            let mut a = RobotState::default();
            let mut b = RobotState::default();
            decode(&[op], &bytes[..n], &mut a).unwrap();
            v.decode_into(&mut b, &bytes[..n]).unwrap();
            assert_eq!(a, b, "{v}");
            assert_eq!(v.get(&a), val, "{v}");
            // encode: plan vs reference, with inputs set the way the server does
            let mut inputs = InputState::default();
            inputs.input_int_registers = a.input_int_registers;
            inputs.input_double_registers = a.input_double_registers;
            inputs.input_bit_registers = a.input_bit_registers;
            let mut o1 = [0u8; 48];
            let mut o2 = [0u8; 48];
            encode(&[op], &a, &inputs, &mut o1[..n]);
            v.encode_from(&a, &inputs, &mut o2[..n]);
            assert_eq!(o1, o2, "{v}");
            assert_eq!(&o1[..n], &bytes[..n], "{v}");
        }
    }
}
