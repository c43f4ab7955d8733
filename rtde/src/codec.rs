//! Framing and the payloads of every RTDE v2 package, both directions.
//!
//! - [`PackageType`]: the package codes, mirroring the wire (`b'V'` …).
//! - [`FrameBuffer`]: the one persistent read buffer per connection. Fill it
//!   from a socket, then take whole frames out of it; [`FrameError::Incomplete`]
//!   means "read more bytes", [`FrameError::Protocol`] means "malformed, close".
//! - [`Request`] (client → server) and [`Reply`] (server → client): typed
//!   views of a frame's payload, borrowing from the buffer; each one decodes
//!   with `from_frame` and encodes with `encode` into a caller's `&mut [u8]`.
//!
//! Nothing here allocates.

use core::fmt;
use std::io::{self, Read};

use crate::types::{DataType, be_f64, be_u32};

/// Size of the header: `u16` size (counting the header) + `u8` type.
pub const HEADER_LEN: usize = 3;
/// Largest frame the 16-bit size field can describe.
pub const MAX_FRAME_LEN: usize = u16::MAX as usize;
/// The protocol version this crate speaks.
pub const PROTOCOL_VERSION: u16 = 2;
/// The RTDE TCP port.
pub const RTDE_PORT: u16 = 30004;

/// RTDE package codes, as on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum PackageType {
    /// `V`: request protocol version.
    RequestProtocolVersion = b'V',
    /// `v`: get URControl version.
    GetUrControlVersion = b'v',
    /// `M`: text message.
    TextMessage = b'M',
    /// `U`: data package (both directions).
    DataPackage = b'U',
    /// `O`: control package setup outputs.
    ControlPackageSetupOutputs = b'O',
    /// `I`: control package setup inputs.
    ControlPackageSetupInputs = b'I',
    /// `S`: control package start.
    ControlPackageStart = b'S',
    /// `P`: control package pause.
    ControlPackagePause = b'P',
}

impl PackageType {
    /// Parses a type byte.
    pub const fn from_u8(b: u8) -> Option<PackageType> {
        Some(match b {
            b'V' => PackageType::RequestProtocolVersion,
            b'v' => PackageType::GetUrControlVersion,
            b'M' => PackageType::TextMessage,
            b'U' => PackageType::DataPackage,
            b'O' => PackageType::ControlPackageSetupOutputs,
            b'I' => PackageType::ControlPackageSetupInputs,
            b'S' => PackageType::ControlPackageStart,
            b'P' => PackageType::ControlPackagePause,
            _ => return None,
        })
    }

    /// The wire byte.
    pub const fn code(self) -> u8 {
        self as u8
    }
}

impl fmt::Display for PackageType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?} ('{}')", self, self.code() as char)
    }
}

/// Bytes that are not a valid RTDE package. Small and `Copy`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ProtocolError {
    /// The size field is smaller than the header itself.
    #[error("package size {0} is smaller than the 3-byte header")]
    SizeTooSmall(u16),
    /// The type byte is no RTDE package code.
    #[error("unknown package type byte {0:#04x}")]
    UnknownPackageType(u8),
    /// A package whose payload length is wrong for its type.
    #[error("{package} with a payload of {len} bytes is malformed")]
    PayloadLength {
        /// The package type.
        package: PackageType,
        /// Its payload length.
        len: usize,
    },
    /// A package that the receiving side does not expect at all.
    #[error("unexpected {0}")]
    Unexpected(PackageType),
    /// A data package for a recipe id that was never set up.
    #[error("data package for unknown recipe id {0}")]
    UnknownRecipe(u8),
    /// A data package whose length does not match its recipe.
    #[error("data package for recipe {recipe}: {got} bytes, recipe needs {expected}")]
    RecipeLength {
        /// The recipe id.
        recipe: u8,
        /// Bytes the recipe needs.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
    /// A field's bytes are invalid for its type (e.g. a BOOL of 2).
    #[error("invalid value: {0}")]
    BadValue(#[from] crate::types::ValueDecodeError),
    /// A variable or type list that is not UTF-8 text.
    #[error("name or type list is not UTF-8")]
    NotText,
    /// A frequency that is not a number.
    #[error("frequency is not finite")]
    BadFrequency,
}

/// Why no frame could be taken from the buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Not a whole frame yet: read more bytes and try again.
    #[error("incomplete frame: need {needed} more bytes")]
    Incomplete {
        /// Lower bound of the bytes still missing.
        needed: usize,
    },
    /// Malformed bytes: the connection cannot be resynchronised.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
}

/// One whole package: its type and its payload (after the header).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    /// The package type.
    pub package: PackageType,
    /// The payload, without the 3-byte header.
    pub payload: &'a [u8],
}

/// Cheap check whether `buf` starts with a whole frame; returns its total
/// length (header included). Does not look into the payload.
pub fn check_frame(buf: &[u8]) -> Result<usize, FrameError> {
    if buf.len() < HEADER_LEN {
        return Err(FrameError::Incomplete {
            needed: HEADER_LEN - buf.len(),
        });
    }
    let size = u16::from_be_bytes([buf[0], buf[1]]);
    if (size as usize) < HEADER_LEN {
        return Err(ProtocolError::SizeTooSmall(size).into());
    }
    if PackageType::from_u8(buf[2]).is_none() {
        return Err(ProtocolError::UnknownPackageType(buf[2]).into());
    }
    if buf.len() < size as usize {
        return Err(FrameError::Incomplete {
            needed: size as usize - buf.len(),
        });
    }
    Ok(size as usize)
}

/// Parses the frame at the start of `buf`; returns it and its total length.
pub fn parse_frame(buf: &[u8]) -> Result<(Frame<'_>, usize), FrameError> {
    let n = check_frame(buf)?;
    let package = PackageType::from_u8(buf[2]).ok_or(ProtocolError::UnknownPackageType(buf[2]))?;
    Ok((
        Frame {
            package,
            payload: &buf[HEADER_LEN..n],
        },
        n,
    ))
}

/// The persistent read buffer of one connection (mini-redis style).
///
/// Allocated once (64 KiB + a little); [`FrameBuffer::fill_from`] reads into
/// its free tail, [`FrameBuffer::next_frame`] hands out whole frames that
/// borrow from it. A frame stays valid until the next `fill_from`.
pub struct FrameBuffer {
    buf: Box<[u8]>,
    start: usize,
    end: usize,
}

impl Default for FrameBuffer {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Debug for FrameBuffer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FrameBuffer")
            .field("buffered", &(self.end - self.start))
            .finish()
    }
}

impl FrameBuffer {
    /// Capacity: one largest frame plus one read's worth of the next.
    pub const CAPACITY: usize = MAX_FRAME_LEN + 4096;

    /// Allocates the buffer (once per connection).
    pub fn new() -> Self {
        FrameBuffer {
            buf: vec![0u8; Self::CAPACITY].into_boxed_slice(),
            start: 0,
            end: 0,
        }
    }

    /// Bytes buffered and not yet taken as frames.
    pub fn buffered(&self) -> &[u8] {
        &self.buf[self.start..self.end]
    }

    /// Drops everything buffered (after a reconnect).
    pub fn clear(&mut self) {
        self.start = 0;
        self.end = 0;
    }

    /// Appends bytes (tests, fuzzing, non-socket sources). Returns how many
    /// fitted.
    pub fn extend_from_slice(&mut self, bytes: &[u8]) -> usize {
        self.make_room();
        let n = bytes.len().min(self.buf.len() - self.end);
        self.buf[self.end..self.end + n].copy_from_slice(&bytes[..n]);
        self.end += n;
        n
    }

    fn make_room(&mut self) {
        if self.start == self.end {
            self.start = 0;
            self.end = 0;
        } else if self.start > 0 && self.buf.len() - self.end < MAX_FRAME_LEN {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
    }

    /// One `read` from `r` into the free tail. `Ok(0)` means the peer closed.
    pub fn fill_from<R: Read + ?Sized>(&mut self, r: &mut R) -> io::Result<usize> {
        self.make_room();
        let n = r.read(&mut self.buf[self.end..])?;
        self.end += n;
        Ok(n)
    }

    /// Takes the next whole frame, if one is buffered.
    pub fn next_frame(&mut self) -> Result<Frame<'_>, FrameError> {
        let n = check_frame(&self.buf[self.start..self.end])?;
        let s = self.start;
        self.start += n;
        let package = PackageType::from_u8(self.buf[s + 2])
            .ok_or(ProtocolError::UnknownPackageType(self.buf[s + 2]))?;
        Ok(Frame {
            package,
            payload: &self.buf[s + HEADER_LEN..s + n],
        })
    }
}

/// The output buffer was too small, or the package would exceed 65535 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The caller's buffer cannot hold the package.
    #[error("output buffer of {capacity} bytes is too small")]
    BufferTooSmall {
        /// The buffer's size.
        capacity: usize,
    },
    /// The package would not fit the 16-bit size field.
    #[error("package of {0} bytes exceeds the 65535-byte limit")]
    TooLarge(usize),
}

/// Writes one package into a caller's buffer: header first, size patched in
/// by [`PacketWriter::finish`].
pub struct PacketWriter<'a> {
    buf: &'a mut [u8],
    len: usize,
    overflow: bool,
}

impl<'a> PacketWriter<'a> {
    /// Starts a package of type `package` in `buf`.
    pub fn new(buf: &'a mut [u8], package: PackageType) -> Self {
        let overflow = buf.len() < HEADER_LEN;
        if !overflow {
            buf[2] = package.code();
        }
        PacketWriter {
            buf,
            len: HEADER_LEN,
            overflow,
        }
    }

    /// Appends raw bytes.
    pub fn put(&mut self, bytes: &[u8]) {
        if self.overflow {
            return;
        }
        match self.buf.get_mut(self.len..self.len + bytes.len()) {
            Some(dst) => {
                dst.copy_from_slice(bytes);
                self.len += bytes.len();
            }
            None => self.overflow = true,
        }
    }

    /// Reserves `n` bytes and returns them for in-place filling.
    pub fn reserve(&mut self, n: usize) -> Option<&mut [u8]> {
        if self.overflow {
            return None;
        }
        match self.buf.get_mut(self.len..self.len + n) {
            Some(dst) => {
                self.len += n;
                Some(dst)
            }
            None => {
                self.overflow = true;
                None
            }
        }
    }

    /// Appends a `u8`.
    pub fn put_u8(&mut self, v: u8) {
        self.put(&[v]);
    }
    /// Appends a big-endian `u16`.
    pub fn put_u16(&mut self, v: u16) {
        self.put(&v.to_be_bytes());
    }
    /// Appends a big-endian `u32`.
    pub fn put_u32(&mut self, v: u32) {
        self.put(&v.to_be_bytes());
    }
    /// Appends a big-endian `f64`.
    pub fn put_f64(&mut self, v: f64) {
        self.put(&v.to_be_bytes());
    }

    /// Appends `items` separated by commas.
    pub fn put_list<S: AsRef<str>>(&mut self, items: &[S]) {
        for (i, s) in items.iter().enumerate() {
            if i > 0 {
                self.put(b",");
            }
            self.put(s.as_ref().as_bytes());
        }
    }

    /// Patches the size in and returns the package length.
    pub fn finish(self) -> Result<usize, EncodeError> {
        if self.overflow {
            return Err(EncodeError::BufferTooSmall {
                capacity: self.buf.len(),
            });
        }
        if self.len > MAX_FRAME_LEN {
            return Err(EncodeError::TooLarge(self.len));
        }
        self.buf[..2].copy_from_slice(&(self.len as u16).to_be_bytes());
        Ok(self.len)
    }
}

/// The controller (URControl) version, the reply to `v`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct ControllerVersion {
    /// Major: 3 = CB3, ≥ 5 = e-Series.
    pub major: u32,
    /// Minor.
    pub minor: u32,
    /// Bugfix.
    pub bugfix: u32,
    /// Build.
    pub build: u32,
}

impl ControllerVersion {
    /// Whether this is an e-Series controller (major ≥ 5).
    pub const fn is_e_series(&self) -> bool {
        self.major >= 5
    }
    /// The highest output frequency of this controller: 500 Hz on e-Series,
    /// 125 Hz on CB3.
    pub const fn max_frequency(&self) -> f64 {
        if self.is_e_series() { 500.0 } else { 125.0 }
    }
}

impl fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}.{}.{}.{}",
            self.major, self.minor, self.bugfix, self.build
        )
    }
}

/// Severity of a text message (`M`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageLevel {
    /// 0.
    Exception = 0,
    /// 1.
    Error = 1,
    /// 2.
    Warning = 2,
    /// 3.
    Info = 3,
}

impl MessageLevel {
    /// Parses the level byte; unknown levels read as `Info`.
    pub const fn from_u8(b: u8) -> MessageLevel {
        match b {
            0 => MessageLevel::Exception,
            1 => MessageLevel::Error,
            2 => MessageLevel::Warning,
            _ => MessageLevel::Info,
        }
    }
}

/// A v2 text message: `u8 len, msg, u8 len, source, u8 level`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TextMessage<'a> {
    /// Message bytes (usually ASCII).
    pub message: &'a [u8],
    /// Source bytes.
    pub source: &'a [u8],
    /// Severity.
    pub level: MessageLevel,
}

impl<'a> TextMessage<'a> {
    fn decode(p: &'a [u8]) -> Result<Self, ProtocolError> {
        let bad = ProtocolError::PayloadLength {
            package: PackageType::TextMessage,
            len: p.len(),
        };
        let ml = *p.first().ok_or(bad)? as usize;
        let message = p.get(1..1 + ml).ok_or(bad)?;
        let sl = *p.get(1 + ml).ok_or(bad)? as usize;
        let source = p.get(2 + ml..2 + ml + sl).ok_or(bad)?;
        let level = *p.get(2 + ml + sl).ok_or(bad)?;
        if p.len() != 3 + ml + sl {
            return Err(bad);
        }
        Ok(TextMessage {
            message,
            source,
            level: MessageLevel::from_u8(level),
        })
    }

    fn encode_into(&self, w: &mut PacketWriter<'_>) {
        let m = &self.message[..self.message.len().min(255)];
        let s = &self.source[..self.source.len().min(255)];
        w.put_u8(m.len() as u8);
        w.put(m);
        w.put_u8(s.len() as u8);
        w.put(s);
        w.put_u8(self.level as u8);
    }
}

/// A comma-separated variable name list as sent in `O`/`I` requests.
///
/// Iterating trims spaces and skips empty items, so a trailing comma (a
/// common client quirk) is tolerated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NameList<'a>(pub &'a str);

impl<'a> NameList<'a> {
    /// The names, in order.
    pub fn iter(&self) -> impl Iterator<Item = &'a str> + 'a {
        self.0.split(',').map(str::trim).filter(|s| !s.is_empty())
    }
}

/// One item of an `O`/`I` reply's type list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TypeEntry<'a> {
    /// The variable exists and has this type.
    Type(DataType),
    /// `NOT_FOUND`: no such variable.
    NotFound,
    /// `IN_USE`: an input owned by another connection or a fieldbus.
    InUse,
    /// Something else (kept for error messages).
    Other(&'a str),
}

impl<'a> TypeEntry<'a> {
    /// The wire text.
    pub fn as_str(&self) -> &'a str {
        match self {
            TypeEntry::Type(t) => t.name(),
            TypeEntry::NotFound => "NOT_FOUND",
            TypeEntry::InUse => "IN_USE",
            TypeEntry::Other(s) => s,
        }
    }
}

/// The comma-separated type list of an `O`/`I` reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TypeList<'a>(pub &'a str);

impl<'a> TypeList<'a> {
    /// The entries, in recipe order.
    pub fn iter(&self) -> impl Iterator<Item = TypeEntry<'a>> + 'a {
        self.0
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| match s {
                "NOT_FOUND" => TypeEntry::NotFound,
                "IN_USE" => TypeEntry::InUse,
                s => DataType::from_name(s).map_or(TypeEntry::Other(s), TypeEntry::Type),
            })
    }
}

fn text(b: &[u8]) -> Result<&str, ProtocolError> {
    core::str::from_utf8(b).map_err(|_| ProtocolError::NotText)
}

fn want_len(frame: &Frame<'_>, ok: bool) -> Result<(), ProtocolError> {
    if ok {
        Ok(())
    } else {
        Err(ProtocolError::PayloadLength {
            package: frame.package,
            len: frame.payload.len(),
        })
    }
}

/// A package from client to server.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Request<'a> {
    /// `V`: the protocol version the client wants.
    ProtocolVersion(u16),
    /// `v`: asks for the controller version.
    ControllerVersion,
    /// `O`: output recipe at a frequency (Hz).
    SetupOutputs {
        /// Requested frequency in Hz.
        frequency: f64,
        /// Variable names.
        names: NameList<'a>,
    },
    /// `I`: input recipe.
    SetupInputs {
        /// Variable names.
        names: NameList<'a>,
    },
    /// `S`.
    Start,
    /// `P`.
    Pause,
    /// `U`: an input data package.
    Data {
        /// Input recipe id.
        recipe_id: u8,
        /// Packed fields.
        payload: &'a [u8],
    },
    /// `M`: a message from the client.
    Message(TextMessage<'a>),
}

impl<'a> Request<'a> {
    /// Decodes a frame received by a server.
    pub fn from_frame(f: Frame<'a>) -> Result<Self, ProtocolError> {
        let p = f.payload;
        Ok(match f.package {
            PackageType::RequestProtocolVersion => {
                want_len(&f, p.len() == 2)?;
                Request::ProtocolVersion(u16::from_be_bytes([p[0], p[1]]))
            }
            PackageType::GetUrControlVersion => {
                want_len(&f, p.is_empty())?;
                Request::ControllerVersion
            }
            PackageType::ControlPackageSetupOutputs => {
                want_len(&f, p.len() >= 8)?;
                Request::SetupOutputs {
                    frequency: be_f64(&p[..8]),
                    names: NameList(text(&p[8..])?),
                }
            }
            PackageType::ControlPackageSetupInputs => Request::SetupInputs {
                names: NameList(text(p)?),
            },
            PackageType::ControlPackageStart => {
                want_len(&f, p.is_empty())?;
                Request::Start
            }
            PackageType::ControlPackagePause => {
                want_len(&f, p.is_empty())?;
                Request::Pause
            }
            PackageType::DataPackage => {
                want_len(&f, !p.is_empty())?;
                Request::Data {
                    recipe_id: p[0],
                    payload: &p[1..],
                }
            }
            PackageType::TextMessage => Request::Message(TextMessage::decode(p)?),
        })
    }

    /// Encodes into `out`; returns the package length.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, EncodeError> {
        let w = match *self {
            Request::ProtocolVersion(v) => {
                let mut w = PacketWriter::new(out, PackageType::RequestProtocolVersion);
                w.put_u16(v);
                w
            }
            Request::ControllerVersion => PacketWriter::new(out, PackageType::GetUrControlVersion),
            Request::SetupOutputs { frequency, names } => {
                let mut w = PacketWriter::new(out, PackageType::ControlPackageSetupOutputs);
                w.put_f64(frequency);
                w.put(names.0.as_bytes());
                w
            }
            Request::SetupInputs { names } => {
                let mut w = PacketWriter::new(out, PackageType::ControlPackageSetupInputs);
                w.put(names.0.as_bytes());
                w
            }
            Request::Start => PacketWriter::new(out, PackageType::ControlPackageStart),
            Request::Pause => PacketWriter::new(out, PackageType::ControlPackagePause),
            Request::Data { recipe_id, payload } => {
                let mut w = PacketWriter::new(out, PackageType::DataPackage);
                w.put_u8(recipe_id);
                w.put(payload);
                w
            }
            Request::Message(m) => {
                let mut w = PacketWriter::new(out, PackageType::TextMessage);
                m.encode_into(&mut w);
                w
            }
        };
        w.finish()
    }
}

/// A package from server to client.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reply<'a> {
    /// `V` reply.
    ProtocolVersion {
        /// Whether the server accepted the version.
        accepted: bool,
    },
    /// `v` reply.
    ControllerVersion(ControllerVersion),
    /// `O` reply: recipe id (0 = refused) and types.
    SetupOutputs {
        /// Recipe id, 0 when refused.
        recipe_id: u8,
        /// Types (or `NOT_FOUND`) in request order.
        types: TypeList<'a>,
    },
    /// `I` reply: recipe id (0 = refused) and types.
    SetupInputs {
        /// Recipe id, 0 when refused.
        recipe_id: u8,
        /// Types (or `NOT_FOUND` / `IN_USE`) in request order.
        types: TypeList<'a>,
    },
    /// `S` reply.
    Start {
        /// Whether streaming started.
        accepted: bool,
    },
    /// `P` reply.
    Pause {
        /// Whether streaming paused.
        accepted: bool,
    },
    /// `U`: an output data package.
    Data {
        /// Output recipe id.
        recipe_id: u8,
        /// Packed fields.
        payload: &'a [u8],
    },
    /// `M`: a text message from the controller.
    Message(TextMessage<'a>),
}

impl<'a> Reply<'a> {
    /// Decodes a frame received by a client.
    pub fn from_frame(f: Frame<'a>) -> Result<Self, ProtocolError> {
        let p = f.payload;
        Ok(match f.package {
            PackageType::RequestProtocolVersion => {
                want_len(&f, p.len() == 1)?;
                Reply::ProtocolVersion {
                    accepted: p[0] != 0,
                }
            }
            PackageType::GetUrControlVersion => {
                want_len(&f, p.len() == 16)?;
                Reply::ControllerVersion(ControllerVersion {
                    major: be_u32(&p[0..4]),
                    minor: be_u32(&p[4..8]),
                    bugfix: be_u32(&p[8..12]),
                    build: be_u32(&p[12..16]),
                })
            }
            PackageType::ControlPackageSetupOutputs => {
                want_len(&f, !p.is_empty())?;
                Reply::SetupOutputs {
                    recipe_id: p[0],
                    types: TypeList(text(&p[1..])?),
                }
            }
            PackageType::ControlPackageSetupInputs => {
                want_len(&f, !p.is_empty())?;
                Reply::SetupInputs {
                    recipe_id: p[0],
                    types: TypeList(text(&p[1..])?),
                }
            }
            PackageType::ControlPackageStart => {
                want_len(&f, p.len() == 1)?;
                Reply::Start {
                    accepted: p[0] != 0,
                }
            }
            PackageType::ControlPackagePause => {
                want_len(&f, p.len() == 1)?;
                Reply::Pause {
                    accepted: p[0] != 0,
                }
            }
            PackageType::DataPackage => {
                want_len(&f, !p.is_empty())?;
                Reply::Data {
                    recipe_id: p[0],
                    payload: &p[1..],
                }
            }
            PackageType::TextMessage => Reply::Message(TextMessage::decode(p)?),
        })
    }

    /// Encodes into `out`; returns the package length.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, EncodeError> {
        let w = match *self {
            Reply::ProtocolVersion { accepted } => {
                let mut w = PacketWriter::new(out, PackageType::RequestProtocolVersion);
                w.put_u8(accepted as u8);
                w
            }
            Reply::ControllerVersion(v) => {
                let mut w = PacketWriter::new(out, PackageType::GetUrControlVersion);
                w.put_u32(v.major);
                w.put_u32(v.minor);
                w.put_u32(v.bugfix);
                w.put_u32(v.build);
                w
            }
            Reply::SetupOutputs { recipe_id, types } => {
                let mut w = PacketWriter::new(out, PackageType::ControlPackageSetupOutputs);
                w.put_u8(recipe_id);
                w.put(types.0.as_bytes());
                w
            }
            Reply::SetupInputs { recipe_id, types } => {
                let mut w = PacketWriter::new(out, PackageType::ControlPackageSetupInputs);
                w.put_u8(recipe_id);
                w.put(types.0.as_bytes());
                w
            }
            Reply::Start { accepted } => {
                let mut w = PacketWriter::new(out, PackageType::ControlPackageStart);
                w.put_u8(accepted as u8);
                w
            }
            Reply::Pause { accepted } => {
                let mut w = PacketWriter::new(out, PackageType::ControlPackagePause);
                w.put_u8(accepted as u8);
                w
            }
            Reply::Data { recipe_id, payload } => {
                let mut w = PacketWriter::new(out, PackageType::DataPackage);
                w.put_u8(recipe_id);
                w.put(payload);
                w
            }
            Reply::Message(m) => {
                let mut w = PacketWriter::new(out, PackageType::TextMessage);
                m.encode_into(&mut w);
                w
            }
        };
        w.finish()
    }
}
