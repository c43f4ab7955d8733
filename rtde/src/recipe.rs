//! Recipes: the ordered variable lists that give data packages (`U`) their
//! layout. Built once at setup (allocates), used per packet (does not).

use crate::codec::{EncodeError, HEADER_LEN, PackageType, PacketWriter, ProtocolError};
use crate::plan::{self, Op};
use crate::types::{DataType, Value};
use crate::vars::{InputState, InputVar, OutputVar, RobotState, TypeMismatchError};

/// An output recipe: id, frequency and the variables of each data package.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputRecipe {
    id: u8,
    frequency: f64,
    vars: Box<[OutputVar]>,
    plan: Box<[Op]>,
    payload_len: usize,
}

impl OutputRecipe {
    /// A recipe with the given id (1..255), frequency and variables.
    pub fn new(id: u8, frequency: f64, vars: Vec<OutputVar>) -> Self {
        let payload_len = vars.iter().map(|v| v.data_type().wire_size()).sum();
        let plan: Box<[Op]> = vars.iter().map(|v| Op::output(*v)).collect();
        debug_assert_eq!(plan.iter().map(Op::wire_len).sum::<usize>(), payload_len);
        OutputRecipe {
            id,
            frequency,
            vars: vars.into_boxed_slice(),
            plan,
            payload_len,
        }
    }

    /// The recipe id.
    pub fn id(&self) -> u8 {
        self.id
    }
    /// The frequency it was set up with (Hz).
    pub fn frequency(&self) -> f64 {
        self.frequency
    }
    /// The variables, in wire order.
    pub fn vars(&self) -> &[OutputVar] {
        &self.vars
    }
    /// Bytes of fields in one data package (without header and recipe id).
    pub fn payload_len(&self) -> usize {
        self.payload_len
    }
    /// Bytes of one whole data package.
    pub fn package_len(&self) -> usize {
        HEADER_LEN + 1 + self.payload_len
    }

    /// The type list of the `O` reply (`"DOUBLE,VECTOR6D"`).
    pub fn types_string(&self) -> String {
        let mut s = String::new();
        for (i, v) in self.vars.iter().enumerate() {
            if i > 0 {
                s.push(',');
            }
            s.push_str(v.data_type().name());
        }
        s
    }

    /// Decodes the fields of a data package (the bytes after the recipe id)
    /// into a caller-owned state. Does not allocate. On a `BOOL` byte other
    /// than 0/1 the fields before it have already been written.
    pub fn decode_into(&self, fields: &[u8], state: &mut RobotState) -> Result<(), ProtocolError> {
        if fields.len() != self.payload_len {
            return Err(ProtocolError::RecipeLength {
                recipe: self.id,
                expected: self.payload_len,
                got: fields.len(),
            });
        }
        // In bounds: the total length was checked above and the plan's
        // lengths sum to it.
        plan::decode(&self.plan, fields, state)?;
        Ok(())
    }

    /// Encodes a whole data package (`U`, header included) from a state; the
    /// input registers read as outputs come from `inputs`. Does not allocate.
    pub fn encode(
        &self,
        state: &RobotState,
        inputs: &InputState,
        out: &mut [u8],
    ) -> Result<usize, EncodeError> {
        let mut w = PacketWriter::new(out, PackageType::DataPackage);
        w.put_u8(self.id);
        if let Some(body) = w.reserve(self.payload_len) {
            plan::encode(&self.plan, state, inputs, body);
        }
        w.finish()
    }
}

/// A value given for an input recipe field did not fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum InputEncodeError {
    /// Wrong number of values for the recipe.
    #[error("recipe has {expected} fields, {got} values given")]
    Count {
        /// Fields in the recipe.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A value of the wrong type.
    #[error("field {index}: {source}")]
    Type {
        /// Field position.
        index: usize,
        /// The mismatch.
        source: TypeMismatchError,
    },
    /// The output buffer is too small.
    #[error(transparent)]
    Encode(#[from] EncodeError),
}

/// An input recipe: id and the variables a client writes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputRecipe {
    id: u8,
    vars: Box<[InputVar]>,
    payload_len: usize,
}

impl InputRecipe {
    /// A recipe with the given id (1..255) and variables.
    pub fn new(id: u8, vars: Vec<InputVar>) -> Self {
        let payload_len = vars.iter().map(|v| v.data_type().wire_size()).sum();
        InputRecipe {
            id,
            vars: vars.into_boxed_slice(),
            payload_len,
        }
    }
    /// The recipe id.
    pub fn id(&self) -> u8 {
        self.id
    }
    /// The variables, in wire order.
    pub fn vars(&self) -> &[InputVar] {
        &self.vars
    }
    /// Bytes of fields in one data package.
    pub fn payload_len(&self) -> usize {
        self.payload_len
    }
    /// Bytes of one whole data package.
    pub fn package_len(&self) -> usize {
        HEADER_LEN + 1 + self.payload_len
    }
    /// The types, in wire order.
    pub fn types(&self) -> impl Iterator<Item = DataType> + '_ {
        self.vars.iter().map(|v| v.data_type())
    }

    /// Encodes a whole input data package from an input state (only this
    /// recipe's fields are read). Does not allocate.
    pub fn encode(&self, inputs: &InputState, out: &mut [u8]) -> Result<usize, EncodeError> {
        let mut w = PacketWriter::new(out, PackageType::DataPackage);
        w.put_u8(self.id);
        if let Some(body) = w.reserve(self.payload_len) {
            let mut off = 0;
            for v in self.vars.iter() {
                let n = v.data_type().wire_size();
                v.encode_from(inputs, &mut body[off..off + n]);
                off += n;
            }
        }
        w.finish()
    }

    /// Encodes a whole input data package from values in recipe order,
    /// checking each value's type. Does not allocate.
    pub fn encode_values(
        &self,
        values: &[Value],
        out: &mut [u8],
    ) -> Result<usize, InputEncodeError> {
        if values.len() != self.vars.len() {
            return Err(InputEncodeError::Count {
                expected: self.vars.len(),
                got: values.len(),
            });
        }
        for (index, (v, val)) in self.vars.iter().zip(values).enumerate() {
            if v.data_type() != val.data_type() {
                return Err(InputEncodeError::Type {
                    index,
                    source: TypeMismatchError {
                        expected: v.data_type(),
                        got: val.data_type(),
                    },
                });
            }
        }
        let mut w = PacketWriter::new(out, PackageType::DataPackage);
        w.put_u8(self.id);
        if let Some(body) = w.reserve(self.payload_len) {
            let mut off = 0;
            for val in values {
                off += val.write_be(&mut body[off..]).unwrap_or(0);
            }
        }
        Ok(w.finish()?)
    }

    /// Applies the fields of an input data package (bytes after the recipe
    /// id) to an input state. Validates everything before writing anything.
    pub fn apply(&self, fields: &[u8], inputs: &mut InputState) -> Result<(), ProtocolError> {
        if fields.len() != self.payload_len {
            return Err(ProtocolError::RecipeLength {
                recipe: self.id,
                expected: self.payload_len,
                got: fields.len(),
            });
        }
        // Validate BOOL bytes first so that a bad package changes nothing.
        let mut off = 0;
        for v in self.vars.iter() {
            let t = v.data_type();
            if t == DataType::Bool {
                crate::types::read_bool(fields[off])?;
            }
            off += t.wire_size();
        }
        let mut off = 0;
        for v in self.vars.iter() {
            let n = v.data_type().wire_size();
            v.decode_into(inputs, &fields[off..off + n])?;
            off += n;
        }
        Ok(())
    }
}
