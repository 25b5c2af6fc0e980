//! `.npy` arrays and `.npz` archives, as numpy writes and reads them (data-formats.md §4).
//!
//! - `.npy` (§4.1): magic `\x93NUMPY`, version 1.0 (u16 header length) or 2.0/3.0 (u32), a
//!   Python dict literal header (`descr`, `fortran_order`, `shape`, in any order), then the raw
//!   data. Readers use the stored header length, never an assumed alignment. Supported dtypes:
//!   `u1 b1 i1 u2 i2 u4 i4 u8 i8 f4 f8` with byte order `<`, `|`, `=` (host order) or `>`
//!   (byte-swapped to little-endian on read). `fortran_order: True` arrays are transposed to C
//!   order on read. Structured, string and object dtypes are rejected with a clear error.
//! - `.npz` (§4.2): a ZIP archive with one `<key>.npy` member per array, stored
//!   (`np.savez`) or deflated (`np.savez_compressed`). The container is read with the `zip`
//!   crate, which takes sizes and offsets from the central directory, so the Zip64 local
//!   headers of current numpy (`0xFFFFFFFF` sizes, real sizes in the central directory) work.
//! - Writers emit exactly numpy's v1.0 header (sorted keys, the 21-digit growth padding of
//!   numpy >= 1.24, spaces up to a multiple of 64 bytes, `\n`), C-order little-endian data,
//!   and deterministic archives (every member dated 1980-01-01 00:00:00, fixed permissions).
//!   Files are written atomically (`crate::atomic`).
//!
//! Why not the `npyz` crate: its `npz` feature pulls `zip` 0.6 (a second, old zip next to the
//! zip 9 we need for Zip64 local headers), its header parser brings `py_literal` + `num-bigint`,
//! and its errors are `io::Error`s that cannot name the archive member. The header grammar numpy
//! actually writes is tiny, so it is parsed here by hand.
//!
//! All data are kept as C-order little-endian bytes in [`NpyArray`]; typed views and
//! constructors convert on demand. Every error is an [`OccDataError`] naming the file and member.
//!
//! Resources are bounded by what the file declares, never by what a stream yields: a header
//! length above numpy's own limit ([`MAX_HEADER_LEN`]) is refused before anything is read; the
//! data size `prod(shape) · itemsize` is computed with checked arithmetic; a member is read
//! through its npy header and at most one byte past the declared data, so a small deflated
//! member that inflates beyond its header (a zip bomb, or a wrong zip size field) stops there
//! with an error, and up-front buffers are capped at [`MAX_PREALLOC_BYTES`].

use std::fs::File;
use std::io::{BufReader, Read, Seek, Write};
use std::path::{Path, PathBuf};

use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, ZipArchive, ZipWriter};

use crate::{OccDataError, Result};

/// The magic string every `.npy` starts with.
const NPY_MAGIC: &[u8; 6] = b"\x93NUMPY";
/// numpy's header alignment (`ARRAY_ALIGN`).
const NPY_ALIGN: usize = 64;
/// numpy >= 1.24 pads the header so the growth axis can hold this many digits
/// (`GROWTH_AXIS_MAX_DIGITS`).
const GROWTH_AXIS_MAX_DIGITS: usize = 21;
/// The suffix of `.npz` member names.
const NPY_SUFFIX: &str = ".npy";
/// zlib's default level, which Python's `zipfile` uses for `ZIP_DEFLATED`.
const DEFLATE_LEVEL: i64 = 6;
/// Largest `.npy` header accepted, in bytes (numpy's `format._MAX_HEADER_SIZE`, the default
/// `max_header_size` of `np.load`; numpy writes 118 bytes for Occ3D arrays).
pub const MAX_HEADER_LEN: usize = 10_000;
/// Largest buffer reserved before an array's data have arrived (bigger arrays grow as they are
/// read, so a lying header cannot make a tiny file allocate much).
pub const MAX_PREALLOC_BYTES: usize = 1 << 24;
/// Members at least this large are written with Zip64 sizes (margin below 4 GiB for
/// incompressible data that deflate grows slightly).
const ZIP64_MEMBER_BYTES: usize = 0xF000_0000;

/// An element type of a `.npy` array.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dtype {
    /// `|u1`, uint8.
    U8,
    /// `|b1`, bool (one byte, 0 or 1).
    Bool,
    /// `|i1`, int8.
    I8,
    /// `<u2`, uint16.
    U16,
    /// `<i2`, int16.
    I16,
    /// `<u4`, uint32.
    U32,
    /// `<i4`, int32.
    I32,
    /// `<u8`, uint64.
    U64,
    /// `<i8`, int64.
    I64,
    /// `<f4`, float32.
    F32,
    /// `<f8`, float64.
    F64,
}

impl Dtype {
    /// Every supported dtype.
    pub const ALL: [Dtype; 11] = [
        Dtype::U8,
        Dtype::Bool,
        Dtype::I8,
        Dtype::U16,
        Dtype::I16,
        Dtype::U32,
        Dtype::I32,
        Dtype::U64,
        Dtype::I64,
        Dtype::F32,
        Dtype::F64,
    ];

    /// Bytes per element.
    pub fn itemsize(self) -> usize {
        match self {
            Dtype::U8 | Dtype::Bool | Dtype::I8 => 1,
            Dtype::U16 | Dtype::I16 => 2,
            Dtype::U32 | Dtype::I32 | Dtype::F32 => 4,
            Dtype::U64 | Dtype::I64 | Dtype::F64 => 8,
        }
    }

    /// The little-endian descr numpy writes (`|u1`, `<f4`, ...).
    pub fn descr(self) -> &'static str {
        match self {
            Dtype::U8 => "|u1",
            Dtype::Bool => "|b1",
            Dtype::I8 => "|i1",
            Dtype::U16 => "<u2",
            Dtype::I16 => "<i2",
            Dtype::U32 => "<u4",
            Dtype::I32 => "<i4",
            Dtype::U64 => "<u8",
            Dtype::I64 => "<i8",
            Dtype::F32 => "<f4",
            Dtype::F64 => "<f8",
        }
    }

    /// numpy's name of the dtype (`uint8`, `bool`, `float32`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Dtype::U8 => "uint8",
            Dtype::Bool => "bool",
            Dtype::I8 => "int8",
            Dtype::U16 => "uint16",
            Dtype::I16 => "int16",
            Dtype::U32 => "uint32",
            Dtype::I32 => "int32",
            Dtype::U64 => "uint64",
            Dtype::I64 => "int64",
            Dtype::F32 => "float32",
            Dtype::F64 => "float64",
        }
    }

    /// Parses a descr string. Returns the dtype and whether its data are big-endian, or a
    /// description of why the descr is not supported.
    fn parse_descr(descr: &str) -> std::result::Result<(Dtype, bool), String> {
        let mut chars = descr.chars();
        let order = chars.next().ok_or_else(|| "empty descr".to_string())?;
        let code = chars.as_str();
        let big_endian = match order {
            '<' | '|' => false,
            '>' => true,
            '=' => cfg!(target_endian = "big"),
            _ => {
                return Err(format!(
                    "unsupported descr {descr:?} (no byte-order character)"
                ));
            }
        };
        let dtype = match code {
            "u1" => Dtype::U8,
            "b1" => Dtype::Bool,
            "i1" => Dtype::I8,
            "u2" => Dtype::U16,
            "i2" => Dtype::I16,
            "u4" => Dtype::U32,
            "i4" => Dtype::I32,
            "u8" => Dtype::U64,
            "i8" => Dtype::I64,
            "f4" => Dtype::F32,
            "f8" => Dtype::F64,
            _ => return Err(format!("unsupported dtype {descr:?}")),
        };
        // Byte order is meaningless for one-byte types; numpy writes `|` but accept any.
        Ok((dtype, big_endian && dtype.itemsize() > 1))
    }
}

impl std::fmt::Display for Dtype {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({})", self.name(), self.descr())
    }
}

/// An n-dimensional array: dtype, shape and C-order little-endian element bytes.
///
/// Invariant: `data.len() == shape.iter().product() * dtype.itemsize()` (a 0-d array has one
/// element). Bool arrays hold bytes 0/1.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpyArray {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

/// Generates a typed constructor and a typed copy-out accessor for a multi-byte dtype.
macro_rules! typed_access {
    ($from:ident, $to:ident, $ty:ty, $dtype:expr) => {
        #[doc = concat!("An array of `", stringify!($ty), "` in C order.")]
        ///
        /// # Panics
        /// If `values.len()` is not the product of `shape` (a programmer error).
        pub fn $from(shape: Vec<usize>, values: &[$ty]) -> Self {
            let mut data = Vec::with_capacity(values.len() * std::mem::size_of::<$ty>());
            for v in values {
                data.extend_from_slice(&v.to_le_bytes());
            }
            Self::new($dtype, shape, data)
        }

        #[doc = concat!("The elements as `", stringify!($ty), "` in C order, or `None` if the \
                         dtype is not ", stringify!($ty), ".")]
        pub fn $to(&self) -> Option<Vec<$ty>> {
            if self.dtype != $dtype {
                return None;
            }
            const N: usize = std::mem::size_of::<$ty>();
            Some(
                self.data
                    .chunks_exact(N)
                    .map(|c| {
                        let mut b = [0u8; N];
                        b.copy_from_slice(c);
                        <$ty>::from_le_bytes(b)
                    })
                    .collect(),
            )
        }
    };
}

impl NpyArray {
    /// An array from raw C-order little-endian bytes.
    ///
    /// # Panics
    /// If `data.len()` does not match `shape` and `dtype` (a programmer error; use
    /// [`Self::try_new`] for computed inputs).
    pub fn new(dtype: Dtype, shape: Vec<usize>, data: Vec<u8>) -> Self {
        let expected = num_elements(&shape).map(|n| n * dtype.itemsize());
        assert!(
            expected == Some(data.len()),
            "NpyArray::new: {} bytes do not fit shape {shape:?} of {dtype}",
            data.len()
        );
        Self { dtype, shape, data }
    }

    /// Like [`Self::new`], but returns `None` when the byte count does not match.
    pub fn try_new(dtype: Dtype, shape: Vec<usize>, data: Vec<u8>) -> Option<Self> {
        let expected = num_elements(&shape)?.checked_mul(dtype.itemsize())?;
        (expected == data.len()).then_some(Self { dtype, shape, data })
    }

    /// A uint8 array in C order.
    ///
    /// # Panics
    /// If `values.len()` is not the product of `shape`.
    pub fn from_u8(shape: Vec<usize>, values: Vec<u8>) -> Self {
        Self::new(Dtype::U8, shape, values)
    }

    /// An int8 array in C order.
    ///
    /// # Panics
    /// If `values.len()` is not the product of `shape`.
    pub fn from_i8(shape: Vec<usize>, values: &[i8]) -> Self {
        Self::new(
            Dtype::I8,
            shape,
            values.iter().map(|v| v.to_le_bytes()[0]).collect(),
        )
    }

    /// A bool array in C order.
    ///
    /// # Panics
    /// If `values.len()` is not the product of `shape`.
    pub fn from_bool(shape: Vec<usize>, values: &[bool]) -> Self {
        Self::new(
            Dtype::Bool,
            shape,
            values.iter().map(|&v| u8::from(v)).collect(),
        )
    }

    typed_access!(from_u16, to_u16_vec, u16, Dtype::U16);
    typed_access!(from_i16, to_i16_vec, i16, Dtype::I16);
    typed_access!(from_u32, to_u32_vec, u32, Dtype::U32);
    typed_access!(from_i32, to_i32_vec, i32, Dtype::I32);
    typed_access!(from_u64, to_u64_vec, u64, Dtype::U64);
    typed_access!(from_i64, to_i64_vec, i64, Dtype::I64);
    typed_access!(from_f32, to_f32_vec, f32, Dtype::F32);
    typed_access!(from_f64, to_f64_vec, f64, Dtype::F64);

    /// The element type.
    pub fn dtype(&self) -> Dtype {
        self.dtype
    }

    /// The shape (empty for a 0-d scalar).
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Number of elements (1 for a 0-d scalar).
    pub fn len(&self) -> usize {
        self.data.len() / self.dtype.itemsize()
    }

    /// Whether the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The raw C-order little-endian bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.data
    }

    /// The raw C-order little-endian bytes, by value.
    pub fn into_bytes(self) -> Vec<u8> {
        self.data
    }

    /// The elements of a uint8 array, or `None` for any other dtype.
    pub fn as_u8(&self) -> Option<&[u8]> {
        (self.dtype == Dtype::U8).then_some(self.data.as_slice())
    }

    /// The elements of a uint8 array by value (no copy), or `None` for any other dtype.
    pub fn into_u8(self) -> Option<Vec<u8>> {
        (self.dtype == Dtype::U8).then_some(self.data)
    }

    /// The elements of an int8 array, or `None` for any other dtype.
    pub fn to_i8_vec(&self) -> Option<Vec<i8>> {
        (self.dtype == Dtype::I8)
            .then(|| self.data.iter().map(|&b| i8::from_le_bytes([b])).collect())
    }

    /// The elements of a bool array (any non-zero byte is `true`), or `None` for another dtype.
    pub fn to_bool_vec(&self) -> Option<Vec<bool>> {
        (self.dtype == Dtype::Bool).then(|| self.data.iter().map(|&b| b != 0).collect())
    }

    /// The elements of a uint8 or bool array as bytes 0..=255 / 0..=1 (bool normalised to 0/1),
    /// or `None` for any other dtype. This is how 0/1 masks saved either way are read.
    pub fn into_u8_or_bool(self) -> Option<Vec<u8>> {
        match self.dtype {
            Dtype::U8 => Some(self.data),
            Dtype::Bool => Some(self.data.into_iter().map(|b| u8::from(b != 0)).collect()),
            _ => None,
        }
    }

    /// Fails with [`OccDataError::WrongDtype`] unless the dtype is one of `accepted`.
    pub fn check_dtype(&self, accepted: &[Dtype], key: &str, path: &Path) -> Result<()> {
        if accepted.contains(&self.dtype) {
            return Ok(());
        }
        Err(OccDataError::WrongDtype {
            key: key.to_string(),
            expected: accepted
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(" or "),
            got: self.dtype.to_string(),
            path: path.to_path_buf(),
        })
    }

    /// Fails with [`OccDataError::WrongShape`] unless the shape equals `expected`.
    pub fn check_shape(&self, expected: &[usize], key: &str, path: &Path) -> Result<()> {
        if self.shape == expected {
            return Ok(());
        }
        Err(OccDataError::WrongShape {
            key: key.to_string(),
            expected: expected.to_vec(),
            got: self.shape.clone(),
            path: path.to_path_buf(),
        })
    }
}

/// Product of a shape, `None` on overflow.
fn num_elements(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

// ---------------------------------------------------------------------------------------------
// .npy header parsing
// ---------------------------------------------------------------------------------------------

/// A value of the Python literal subset found in `.npy` headers.
#[derive(Debug, Clone, PartialEq)]
enum PyValue {
    Str(String),
    Bool(bool),
    Int(u64),
    Tuple(Vec<PyValue>),
    List(Vec<PyValue>),
    Dict(Vec<(PyValue, PyValue)>),
}

/// A recursive-descent parser of the header's Python literal.
struct LiteralParser<'a> {
    chars: std::iter::Peekable<std::str::CharIndices<'a>>,
    depth: usize,
}

/// Maximum nesting of containers in a header (numpy's are depth 2; bounds recursion).
const MAX_LITERAL_DEPTH: usize = 32;

impl<'a> LiteralParser<'a> {
    fn new(text: &'a str) -> Self {
        Self {
            chars: text.char_indices().peekable(),
            depth: 0,
        }
    }

    fn skip_ws(&mut self) {
        while self.chars.next_if(|(_, c)| c.is_whitespace()).is_some() {}
    }

    fn peek(&mut self) -> Option<char> {
        self.skip_ws();
        self.chars.peek().map(|&(_, c)| c)
    }

    fn expect_char(&mut self, want: char) -> std::result::Result<(), String> {
        match self.peek() {
            Some(c) if c == want => {
                self.chars.next();
                Ok(())
            }
            Some(c) => Err(format!("expected {want:?}, found {c:?}")),
            None => Err(format!("expected {want:?}, found end of header")),
        }
    }

    fn value(&mut self) -> std::result::Result<PyValue, String> {
        match self.peek() {
            Some('{') => self.container('{', '}')?.map_dict(),
            Some('(') => self
                .container('(', ')')
                .map(|items| PyValue::Tuple(items.values())),
            Some('[') => self
                .container('[', ']')
                .map(|items| PyValue::List(items.values())),
            Some(q @ ('\'' | '"')) => self.string(q),
            Some(c) if c.is_ascii_digit() => self.int(),
            Some(c) if c.is_ascii_alphabetic() => self.word(),
            Some(c) => Err(format!("unexpected character {c:?}")),
            None => Err("unexpected end of header".to_string()),
        }
    }

    /// Parses `open item, item, ... close` with an optional trailing comma; dict items are
    /// `key: value`.
    fn container(&mut self, open: char, close: char) -> std::result::Result<Items, String> {
        self.depth += 1;
        if self.depth > MAX_LITERAL_DEPTH {
            return Err("header nested too deeply".to_string());
        }
        self.expect_char(open)?;
        let mut items = Items {
            pairs: Vec::new(),
            is_dict: open == '{',
            trailing_comma: false,
        };
        loop {
            if self.peek() == Some(close) {
                self.chars.next();
                break;
            }
            let first = self.value()?;
            let second = if items.is_dict {
                self.expect_char(':')?;
                Some(self.value()?)
            } else {
                None
            };
            items.pairs.push((first, second));
            items.trailing_comma = false;
            match self.peek() {
                Some(',') => {
                    self.chars.next();
                    items.trailing_comma = true;
                }
                Some(c) if c == close => {}
                Some(c) => return Err(format!("expected ',' or {close:?}, found {c:?}")),
                None => return Err(format!("expected {close:?}, found end of header")),
            }
        }
        self.depth -= 1;
        // `(5)` is an int in Python, not a tuple; numpy always writes `(5,)`.
        if open == '(' && items.pairs.len() == 1 && !items.trailing_comma {
            return Err("parenthesised value without a comma is not a tuple".to_string());
        }
        Ok(items)
    }

    fn string(&mut self, quote: char) -> std::result::Result<PyValue, String> {
        self.chars.next();
        let mut out = String::new();
        loop {
            match self.chars.next() {
                Some((_, c)) if c == quote => return Ok(PyValue::Str(out)),
                Some((_, '\\')) => match self.chars.next() {
                    Some((_, c)) => out.push(c),
                    None => return Err("unterminated string".to_string()),
                },
                Some((_, c)) => out.push(c),
                None => return Err("unterminated string".to_string()),
            }
        }
    }

    fn int(&mut self) -> std::result::Result<PyValue, String> {
        let mut digits = String::new();
        while let Some((_, c)) = self.chars.next_if(|(_, c)| c.is_ascii_digit() || *c == '_') {
            if c != '_' {
                digits.push(c);
            }
        }
        // Python 2 era files write longs as `3L`.
        self.chars.next_if(|(_, c)| *c == 'L' || *c == 'l');
        digits
            .parse::<u64>()
            .map(PyValue::Int)
            .map_err(|e| format!("bad integer {digits:?}: {e}"))
    }

    fn word(&mut self) -> std::result::Result<PyValue, String> {
        let mut word = String::new();
        while let Some((_, c)) = self
            .chars
            .next_if(|(_, c)| c.is_ascii_alphanumeric() || *c == '_')
        {
            word.push(c);
        }
        match word.as_str() {
            "True" => Ok(PyValue::Bool(true)),
            "False" => Ok(PyValue::Bool(false)),
            _ => Err(format!("unexpected name {word:?}")),
        }
    }

    fn finish(&mut self) -> std::result::Result<(), String> {
        match self.peek() {
            None => Ok(()),
            Some(c) => Err(format!("unexpected {c:?} after the header dict")),
        }
    }
}

/// The items of a parsed container.
struct Items {
    pairs: Vec<(PyValue, Option<PyValue>)>,
    is_dict: bool,
    trailing_comma: bool,
}

impl Items {
    fn values(self) -> Vec<PyValue> {
        self.pairs.into_iter().map(|(v, _)| v).collect()
    }

    fn map_dict(self) -> std::result::Result<PyValue, String> {
        self.pairs
            .into_iter()
            .map(|(k, v)| {
                v.map(|v| (k, v))
                    .ok_or_else(|| "dict item without value".to_string())
            })
            .collect::<std::result::Result<Vec<_>, _>>()
            .map(PyValue::Dict)
    }
}

/// The decoded `.npy` header.
#[derive(Debug, Clone, PartialEq, Eq)]
struct NpyHeader {
    /// Element type.
    pub dtype: Dtype,
    /// Whether the data are big-endian on disk.
    pub big_endian: bool,
    /// Whether the data are in Fortran (column-major) order on disk.
    pub fortran_order: bool,
    /// Array shape.
    pub shape: Vec<usize>,
    /// Byte offset of the data (magic + version + length + header text).
    pub data_offset: usize,
}

/// Parses the header dict text into its three fields.
fn parse_header_dict(text: &str) -> std::result::Result<(Dtype, bool, bool, Vec<usize>), String> {
    let mut parser = LiteralParser::new(text);
    let value = parser.value()?;
    parser.finish()?;
    let PyValue::Dict(items) = value else {
        return Err("header is not a dict".to_string());
    };
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    for (key, value) in items {
        let PyValue::Str(key) = key else {
            return Err(format!("header key {key:?} is not a string"));
        };
        match key.as_str() {
            "descr" => match value {
                PyValue::Str(s) => descr = Some(Dtype::parse_descr(&s)?),
                PyValue::List(_) => {
                    return Err("structured dtypes (descr is a list) are not supported".into());
                }
                other => return Err(format!("descr is {other:?}, expected a string")),
            },
            "fortran_order" => match value {
                PyValue::Bool(b) => fortran = Some(b),
                other => return Err(format!("fortran_order is {other:?}, expected True/False")),
            },
            "shape" => match value {
                PyValue::Tuple(dims) => {
                    let dims = dims
                        .into_iter()
                        .map(|d| match d {
                            PyValue::Int(n) => usize::try_from(n)
                                .map_err(|_| format!("shape dimension {n} too large")),
                            other => Err(format!("shape dimension {other:?} is not an integer")),
                        })
                        .collect::<std::result::Result<Vec<_>, _>>()?;
                    shape = Some(dims);
                }
                other => return Err(format!("shape is {other:?}, expected a tuple")),
            },
            other => return Err(format!("unexpected header key {other:?}")),
        }
    }
    let (dtype, big_endian) = descr.ok_or("header has no 'descr'")?;
    let fortran = fortran.ok_or("header has no 'fortran_order'")?;
    let shape = shape.ok_or("header has no 'shape'")?;
    Ok((dtype, big_endian, fortran, shape))
}

/// Size of the header-length field and whether the header is UTF-8, per `.npy` version.
fn header_len_field(major: u8, minor: u8) -> std::result::Result<(usize, bool), String> {
    match (major, minor) {
        (1, 0) => Ok((2, false)),
        (2, 0) => Ok((4, false)),
        (3, 0) => Ok((4, true)),
        (major, minor) => Err(format!("unsupported .npy version {major}.{minor}")),
    }
}

/// Refuses a declared header length above [`MAX_HEADER_LEN`] (before reading it).
fn check_header_len(header_len: usize) -> std::result::Result<(), String> {
    if header_len > MAX_HEADER_LEN {
        return Err(format!(
            "header length {header_len} exceeds the {MAX_HEADER_LEN} bytes numpy accepts"
        ));
    }
    Ok(())
}

/// Parses the magic, version, length and header dict at the start of `bytes`.
fn parse_npy_header(bytes: &[u8]) -> std::result::Result<NpyHeader, String> {
    if bytes.len() < 8 || &bytes[..6] != NPY_MAGIC {
        return Err("not a .npy array (bad magic)".to_string());
    }
    let (len_bytes, utf8) = header_len_field(bytes[6], bytes[7])?;
    let start = 8 + len_bytes;
    let Some(len_field) = bytes.get(8..start) else {
        return Err("truncated header length".to_string());
    };
    let header_len = len_field
        .iter()
        .rev()
        .fold(0usize, |acc, &b| (acc << 8) | usize::from(b));
    check_header_len(header_len)?;
    let end = start.saturating_add(header_len);
    let Some(raw) = bytes.get(start..end) else {
        return Err(format!(
            "truncated header: {header_len} bytes declared, {} present",
            bytes.len() - start.min(bytes.len())
        ));
    };
    let text: String = if utf8 {
        std::str::from_utf8(raw)
            .map_err(|e| format!("header is not UTF-8: {e}"))?
            .to_string()
    } else {
        // latin1: every byte is one code point.
        raw.iter().map(|&b| char::from(b)).collect()
    };
    let (dtype, big_endian, fortran_order, shape) =
        parse_header_dict(&text).map_err(|e| format!("bad header {:?}: {e}", text.trim_end()))?;
    Ok(NpyHeader {
        dtype,
        big_endian,
        fortran_order,
        shape,
        data_offset: end,
    })
}

/// Reverses C-order strides: turns Fortran-order element bytes into C order.
fn fortran_to_c(data: &[u8], shape: &[usize], itemsize: usize) -> Vec<u8> {
    let ndim = shape.len();
    // An empty array may have huge other axes (shape (0, 2^40, 2^40)): nothing to move, and
    // the strides below could overflow. Otherwise every stride is at most the element count.
    if ndim < 2 || data.is_empty() {
        return data.to_vec();
    }
    // C-order stride (in elements) of every axis.
    let mut c_stride = vec![1usize; ndim];
    for a in (0..ndim - 1).rev() {
        c_stride[a] = c_stride[a + 1] * shape[a + 1];
    }
    let mut out = vec![0u8; data.len()];
    let mut idx = vec![0usize; ndim];
    let mut c_off = 0usize;
    // Walk the Fortran data in storage order (first axis fastest).
    for elem in data.chunks_exact(itemsize) {
        out[c_off * itemsize..(c_off + 1) * itemsize].copy_from_slice(elem);
        for a in 0..ndim {
            idx[a] += 1;
            c_off += c_stride[a];
            if idx[a] < shape[a] {
                break;
            }
            c_off -= c_stride[a] * shape[a];
            idx[a] = 0;
        }
    }
    out
}

/// The data size `prod(shape) · itemsize` of a header, or an error if it overflows.
fn data_len(header: &NpyHeader) -> std::result::Result<usize, String> {
    num_elements(&header.shape)
        .and_then(|n| n.checked_mul(header.dtype.itemsize()))
        .ok_or_else(|| format!("shape {:?} overflows", header.shape))
}

/// The "truncated data" reason.
fn truncated_data(header: &NpyHeader, nbytes: usize, available: usize) -> String {
    format!(
        "truncated data: shape {:?} of {} needs {nbytes} bytes, {available} present",
        header.shape, header.dtype
    )
}

/// Turns exactly `data_len(header)` raw data bytes into the C-order little-endian array.
fn finish_array(header: NpyHeader, mut bytes: Vec<u8>) -> NpyArray {
    let itemsize = header.dtype.itemsize();
    if header.big_endian {
        for elem in bytes.chunks_exact_mut(itemsize) {
            elem.reverse();
        }
    }
    if header.fortran_order {
        bytes = fortran_to_c(&bytes, &header.shape, itemsize);
    }
    if header.dtype == Dtype::Bool {
        for b in &mut bytes {
            *b = u8::from(*b != 0);
        }
    }
    NpyArray {
        dtype: header.dtype,
        shape: header.shape,
        data: bytes,
    }
}

/// Decodes a complete `.npy` image (`bytes` is consumed so the data need not be copied twice).
/// `member` and `path` name the array in errors. Bytes after the data are ignored, as numpy
/// does.
pub fn decode_npy(mut bytes: Vec<u8>, member: &str, path: &Path) -> Result<NpyArray> {
    let npy_err = |reason: String| OccDataError::Npy {
        member: member.to_string(),
        reason,
        path: path.to_path_buf(),
    };
    let header = parse_npy_header(&bytes).map_err(npy_err)?;
    let nbytes = data_len(&header).map_err(npy_err)?;
    let available = bytes.len() - header.data_offset;
    if available < nbytes {
        return Err(npy_err(truncated_data(&header, nbytes, available)));
    }
    bytes.drain(..header.data_offset);
    bytes.truncate(nbytes);
    Ok(finish_array(header, bytes))
}

/// Appends up to `n` bytes of `r` to `buf` (fewer at end of stream).
fn read_up_to(r: &mut impl Read, n: usize, buf: &mut Vec<u8>) -> std::io::Result<()> {
    r.take(n as u64).read_to_end(buf).map(|_| ())
}

/// What a streamed `.npy` read may contain after the data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Trailing {
    /// Ignore it (a lone `.npy`, as numpy does); nothing past the data is read.
    Ignore,
    /// The stream must end with the data (an `.npz` member): one more byte is an error.
    Forbid,
}

/// Reads one `.npy` image from a stream, reading only as much as its header declares (plus one
/// byte with [`Trailing::Forbid`]). `io_err` maps stream errors (e.g. a zip CRC mismatch);
/// format problems are [`OccDataError::Npy`] naming `member` and `path`.
fn read_npy_stream(
    r: &mut impl Read,
    member: &str,
    path: &Path,
    trailing: Trailing,
    io_err: &dyn Fn(std::io::Error) -> OccDataError,
) -> Result<NpyArray> {
    let npy_err = |reason: String| OccDataError::Npy {
        member: member.to_string(),
        reason,
        path: path.to_path_buf(),
    };
    // Magic and version, then the length field, then the header text: each read is bounded
    // by what has been validated so far, and parse_npy_header words every truncation.
    let mut head = Vec::with_capacity(128);
    read_up_to(r, 8, &mut head).map_err(io_err)?;
    if head.len() == 8 && &head[..6] == NPY_MAGIC {
        let (len_bytes, _) = header_len_field(head[6], head[7]).map_err(npy_err)?;
        read_up_to(r, len_bytes, &mut head).map_err(io_err)?;
        if let Some(field) = head.get(8..8 + len_bytes) {
            let header_len = field
                .iter()
                .rev()
                .fold(0usize, |acc, &b| (acc << 8) | usize::from(b));
            check_header_len(header_len).map_err(npy_err)?;
            read_up_to(r, header_len, &mut head).map_err(io_err)?;
        }
    }
    let header = parse_npy_header(&head).map_err(npy_err)?;
    let nbytes = data_len(&header).map_err(npy_err)?;
    let mut data = Vec::with_capacity(nbytes.min(MAX_PREALLOC_BYTES));
    read_up_to(r, nbytes, &mut data).map_err(io_err)?;
    if data.len() < nbytes {
        return Err(npy_err(truncated_data(&header, nbytes, data.len())));
    }
    if trailing == Trailing::Forbid {
        let mut extra = [0u8; 1];
        let n = loop {
            match r.read(&mut extra) {
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                other => break other.map_err(io_err)?,
            }
        };
        if n > 0 {
            return Err(npy_err(format!(
                "the member holds more than its header declares (shape {:?} of {} = {nbytes} \
                 data bytes after a {}-byte header); reading stopped there",
                header.shape, header.dtype, header.data_offset
            )));
        }
    }
    Ok(finish_array(header, data))
}

// ---------------------------------------------------------------------------------------------
// .npy writing
// ---------------------------------------------------------------------------------------------

/// Python's `repr` of a shape tuple: `()`, `(5,)`, `(200, 200, 16)`.
fn shape_repr(shape: &[usize]) -> String {
    match shape {
        [] => "()".to_string(),
        [d] => format!("({d},)"),
        _ => {
            let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
            format!("({})", dims.join(", "))
        }
    }
}

/// The complete header (magic through `\n`) numpy >= 1.24 writes for a C-order array:
/// version 1.0, or 2.0 when the header does not fit a u16 length.
pub fn npy_header_bytes(dtype: Dtype, shape: &[usize]) -> Vec<u8> {
    let mut dict = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {}, }}",
        dtype.descr(),
        shape_repr(shape)
    );
    if let Some(first) = shape.first() {
        let digits = first.to_string().len();
        dict.push_str(&" ".repeat(GROWTH_AXIS_MAX_DIGITS.saturating_sub(digits)));
    }
    let build = |len_bytes: usize| {
        let hlen = dict.len() + 1;
        let padlen = NPY_ALIGN - (NPY_MAGIC.len() + 2 + len_bytes + hlen) % NPY_ALIGN;
        (hlen + padlen, padlen)
    };
    let (total_len, padlen, version) = match build(2) {
        (t, p) if t <= usize::from(u16::MAX) => (t, p, 1u8),
        _ => {
            let (t, p) = build(4);
            (t, p, 2u8)
        }
    };
    let mut out = Vec::with_capacity(12 + total_len);
    out.extend_from_slice(NPY_MAGIC);
    out.extend_from_slice(&[version, 0]);
    if version == 1 {
        // Fits: checked above.
        out.extend_from_slice(&(total_len as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(total_len as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', padlen));
    out.push(b'\n');
    out
}

/// Writes the `.npy` image of `array` (header then data) to `w`.
pub fn write_npy_to(w: &mut impl Write, array: &NpyArray) -> std::io::Result<()> {
    w.write_all(&npy_header_bytes(array.dtype, &array.shape))?;
    w.write_all(&array.data)
}

/// The `.npy` image of `array` in memory.
pub fn encode_npy(array: &NpyArray) -> Vec<u8> {
    let mut out = npy_header_bytes(array.dtype, &array.shape);
    out.extend_from_slice(&array.data);
    out
}

/// Reads a lone `.npy` file (only as far as its header declares; bytes after the data are
/// ignored, as numpy does).
pub fn read_npy(path: impl AsRef<Path>) -> Result<NpyArray> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|e| OccDataError::io(path, e))?;
    let member = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    read_npy_stream(
        &mut BufReader::new(file),
        &member,
        path,
        Trailing::Ignore,
        &|e| OccDataError::io(path, e),
    )
}

/// Writes a lone `.npy` file atomically.
pub fn write_npy(path: impl AsRef<Path>, array: &NpyArray) -> Result<()> {
    crate::atomic::write_atomic_with(path.as_ref(), |w| write_npy_to(w, array))
}

// ---------------------------------------------------------------------------------------------
// .npz
// ---------------------------------------------------------------------------------------------

/// How `.npz` members are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NpzCompression {
    /// ZIP_STORED, like `np.savez`.
    Stored,
    /// ZIP_DEFLATED (zlib level 6), like `np.savez_compressed`.
    #[default]
    Deflated,
}

/// An open `.npz` archive. Keys are member names without the `.npy` suffix, in archive order.
pub struct NpzReader {
    path: PathBuf,
    archive: ZipArchive<BufReader<File>>,
    keys: Vec<String>,
    members: Vec<String>,
}

impl std::fmt::Debug for NpzReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NpzReader")
            .field("path", &self.path)
            .field("keys", &self.keys)
            .finish()
    }
}

impl NpzReader {
    /// Opens an archive and lists its members.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = File::open(&path).map_err(|e| OccDataError::io(&path, e))?;
        let archive = ZipArchive::new(BufReader::new(file)).map_err(|e| OccDataError::Zip {
            reason: e.to_string(),
            path: path.clone(),
        })?;
        let mut members = Vec::with_capacity(archive.len());
        for index in 0..archive.len() {
            match archive.name_for_index(index) {
                Some(Ok(name)) => members.push(name.into_owned()),
                Some(Err(e)) => {
                    return Err(OccDataError::Zip {
                        reason: format!("member #{index} has a bad name: {e}"),
                        path,
                    });
                }
                None => {
                    return Err(OccDataError::Zip {
                        reason: format!("member #{index} is missing"),
                        path,
                    });
                }
            }
        }
        let keys = members
            .iter()
            .map(|m| m.strip_suffix(NPY_SUFFIX).unwrap_or(m).to_string())
            .collect();
        Ok(Self {
            path,
            archive,
            keys,
            members,
        })
    }

    /// The archive's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The array keys, in archive order.
    pub fn keys(&self) -> &[String] {
        &self.keys
    }

    /// Whether the archive holds `key`.
    pub fn contains(&self, key: &str) -> bool {
        self.keys.iter().any(|k| k == key)
    }

    /// Reads and decodes the array `key` (`<key>.npy`); [`OccDataError::MissingArray`] if absent.
    pub fn read(&mut self, key: &str) -> Result<NpyArray> {
        let Some(index) = self.keys.iter().position(|k| k == key) else {
            return Err(OccDataError::MissingArray {
                key: key.to_string(),
                present: self.keys.clone(),
                path: self.path.clone(),
            });
        };
        let member = &self.members[index];
        let zip_err = |reason: String| OccDataError::Zip {
            reason: format!("member `{member}`: {reason}"),
            path: self.path.clone(),
        };
        let mut file = self
            .archive
            .by_index(index)
            .map_err(|e| zip_err(e.to_string()))?;
        // Read through the npy header: never more than it declares, and an error if the
        // member (whatever its zip size fields say) holds more. Reaching the member's end
        // makes the zip reader verify the CRC.
        read_npy_stream(&mut file, key, &self.path, Trailing::Forbid, &|e| {
            zip_err(e.to_string())
        })
    }

    /// Reads every array, in archive order.
    pub fn read_all(&mut self) -> Result<Vec<(String, NpyArray)>> {
        let keys = self.keys.clone();
        keys.into_iter()
            .map(|k| {
                let a = self.read(&k)?;
                Ok((k, a))
            })
            .collect()
    }
}

/// Reads every array of an `.npz`, in archive order.
pub fn read_npz(path: impl AsRef<Path>) -> Result<Vec<(String, NpyArray)>> {
    NpzReader::open(path)?.read_all()
}

/// Writes arrays into a ZIP stream (shared by [`write_npz`] and tests).
fn write_npz_to<W: Write + Seek>(
    w: W,
    arrays: &[(&str, &NpyArray)],
    compression: NpzCompression,
) -> zip::result::ZipResult<W> {
    let mut zip = ZipWriter::new(w);
    for (key, array) in arrays {
        let (method, level) = match compression {
            NpzCompression::Stored => (CompressionMethod::Stored, None),
            NpzCompression::Deflated => (CompressionMethod::Deflated, Some(DEFLATE_LEVEL)),
        };
        let options = SimpleFileOptions::default()
            .compression_method(method)
            .compression_level(level)
            .last_modified_time(DateTime::DEFAULT)
            .system(zip::System::Unix)
            .unix_permissions(0o644)
            .large_file(array.data.len() >= ZIP64_MEMBER_BYTES);
        zip.start_file(format!("{key}{NPY_SUFFIX}"), options)?;
        write_npy_to(&mut zip, array)?;
    }
    zip.finish()
}

/// Writes an `.npz` atomically: one `<key>.npy` member per array, in the given order, with
/// numpy's v1.0 headers and fixed 1980-01-01 timestamps (identical inputs give identical bytes).
/// Keys must be unique.
pub fn write_npz(
    path: impl AsRef<Path>,
    arrays: &[(&str, &NpyArray)],
    compression: NpzCompression,
) -> Result<()> {
    let path = path.as_ref();
    for (i, (key, _)) in arrays.iter().enumerate() {
        if arrays[..i].iter().any(|(k, _)| k == key) {
            return Err(OccDataError::Zip {
                reason: format!("duplicate array key `{key}`"),
                path: path.to_path_buf(),
            });
        }
    }
    // The archive is built in memory, then written in one go: a full disk or an I/O error
    // then fails a plain write (named once, with the OS's reason), never an unfinished
    // `ZipWriter` whose drop prints to stderr.
    let bytes = write_npz_to(std::io::Cursor::new(Vec::new()), arrays, compression)
        .map_err(|e| OccDataError::Zip {
            reason: e.to_string(),
            path: path.to_path_buf(),
        })?
        .into_inner();
    crate::atomic::write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp() -> tempfile::TempDir {
        tempfile::tempdir().expect("tempdir")
    }

    #[test]
    fn header_matches_numpy_bytes_for_occ3d_labels() {
        // numpy 1.26 / 2.x: header length 118, data at offset 128 (data-formats.md §4.1).
        let h = npy_header_bytes(Dtype::U8, &[200, 200, 16]);
        assert_eq!(h.len(), 128);
        assert_eq!(&h[..8], b"\x93NUMPY\x01\x00");
        assert_eq!(u16::from_le_bytes([h[8], h[9]]), 118);
        let text = std::str::from_utf8(&h[10..]).expect("ascii");
        assert!(
            text.starts_with("{'descr': '|u1', 'fortran_order': False, 'shape': (200, 200, 16), }")
        );
        assert!(text.ends_with(" \n"));
        assert_eq!(text.find('}'), Some(66));
    }

    #[test]
    fn header_padding_rules() {
        // A scalar has no growth padding: 10 + 55 + 1 = 66 bytes, padded with 62 spaces to 128.
        let h = npy_header_bytes(Dtype::F64, &[]);
        assert_eq!(h.len() % NPY_ALIGN, 0);
        assert_eq!(h.len(), 128);
        // 1-D shape gets the trailing comma.
        let h = npy_header_bytes(Dtype::U16, &[5]);
        assert!(
            std::str::from_utf8(&h[10..])
                .expect("ascii")
                .contains("'shape': (5,), }")
        );
        assert_eq!(h.len(), 128);
    }

    #[test]
    fn parses_headers_in_any_key_order_and_spacing() {
        let (d, be, f, s) =
            parse_header_dict("{ \"shape\" : (3, 4 , ) ,'fortran_order':True,'descr':'>i2'}")
                .expect("parse");
        assert_eq!((d, be, f, s), (Dtype::I16, true, true, vec![3, 4]));
        let (d, _, _, s) =
            parse_header_dict("{'descr': '|b1', 'fortran_order': False, 'shape': (), }")
                .expect("parse");
        assert_eq!((d, s), (Dtype::Bool, vec![]));
        let (_, _, _, s) =
            parse_header_dict("{'descr': '<u1', 'fortran_order': False, 'shape': (7L, 2L)}")
                .expect("python 2 longs");
        assert_eq!(s, vec![7, 2]);
    }

    #[test]
    fn rejects_bad_headers_with_reasons() {
        let cases = [
            (
                "{'descr': '<U4', 'fortran_order': False, 'shape': (2,), }",
                "unsupported dtype",
            ),
            (
                "{'descr': '|O', 'fortran_order': False, 'shape': (2,), }",
                "unsupported dtype",
            ),
            (
                "{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (2,), }",
                "structured",
            ),
            ("{'descr': '<f4', 'shape': (2,), }", "no 'fortran_order'"),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (2), }",
                "not a tuple",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), 'x': 1}",
                "unexpected header key",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), ",
                "end of header",
            ),
            (
                "{'descr': '<f4', 'fortran_order': Maybe, 'shape': (2,)}",
                "unexpected name",
            ),
        ];
        for (text, want) in cases {
            let err = parse_header_dict(text).expect_err(text);
            assert!(err.contains(want), "{text}: {err}");
        }
    }

    #[test]
    fn npy_round_trip_every_dtype() {
        let dir = tmp();
        let arrays = [
            NpyArray::from_u8(vec![2, 3], vec![0, 1, 2, 3, 254, 255]),
            NpyArray::from_bool(vec![3], &[true, false, true]),
            NpyArray::from_i8(vec![2], &[-128, 127]),
            NpyArray::from_u16(vec![2], &[1, 65535]),
            NpyArray::from_i16(vec![2], &[-2, 300]),
            NpyArray::from_u32(vec![1], &[4_000_000_000]),
            NpyArray::from_i32(vec![2, 1], &[-7, 7]),
            NpyArray::from_u64(vec![1], &[u64::MAX]),
            NpyArray::from_i64(vec![], &[-42]),
            NpyArray::from_f32(vec![2], &[1.5, -0.25]),
            NpyArray::from_f64(vec![0, 4], &[]),
        ];
        for (i, a) in arrays.iter().enumerate() {
            let p = dir.path().join(format!("a{i}.npy"));
            write_npy(&p, a).expect("write");
            let b = read_npy(&p).expect("read");
            assert_eq!(&b, a);
        }
        assert_eq!(arrays[3].to_u16_vec(), Some(vec![1, 65535]));
        assert_eq!(arrays[9].to_f32_vec(), Some(vec![1.5, -0.25]));
        assert_eq!(arrays[9].to_u16_vec(), None);
        assert_eq!(arrays[8].len(), 1);
        assert!(arrays[10].is_empty());
    }

    #[test]
    fn big_endian_and_fortran_are_converted_on_read() {
        // Hand-made: >u2, fortran order, shape (2, 3). Column-major data 0..6 means element
        // [i][j] = i + 2 j.
        let text = "{'descr': '>u2', 'fortran_order': True, 'shape': (2, 3), }";
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(text.len() as u16 + 1).to_le_bytes());
        bytes.extend_from_slice(text.as_bytes());
        bytes.push(b'\n');
        for v in 0u16..6 {
            bytes.extend_from_slice(&v.to_be_bytes());
        }
        let a = decode_npy(bytes, "x", Path::new("x.npy")).expect("decode");
        assert_eq!(a.shape(), &[2, 3]);
        assert_eq!(a.to_u16_vec(), Some(vec![0, 2, 4, 1, 3, 5]));
    }

    #[test]
    fn fortran_transpose_3d() {
        // shape (2, 3, 4), F-order value at [i][j][k] = i + 2 j + 6 k.
        let shape = [2usize, 3, 4];
        let f: Vec<u8> = (0u8..24).collect();
        let c = fortran_to_c(&f, &shape, 1);
        for i in 0..2 {
            for j in 0..3 {
                for k in 0..4 {
                    assert_eq!(usize::from(c[(i * 3 + j) * 4 + k]), i + 2 * j + 6 * k);
                }
            }
        }
    }

    /// The reason of an [`OccDataError::Npy`] after checking that it names `member` and
    /// `path`; panics on any other error.
    fn npy_reason<'a>(err: &'a OccDataError, member: &str, path: &Path) -> &'a str {
        match err {
            OccDataError::Npy {
                member: m,
                reason,
                path: p,
            } => {
                assert_eq!(m, member);
                assert_eq!(p, path);
                reason
            }
            other => panic!("wrong variant {other:?}"),
        }
    }

    #[test]
    fn truncated_npy_names_member_and_path() {
        let mut bytes = encode_npy(&NpyArray::from_u16(vec![4], &[1, 2, 3, 4]));
        bytes.truncate(bytes.len() - 1);
        let err = decode_npy(bytes, "semantics", Path::new("/d/labels.npz")).expect_err("short");
        let reason = npy_reason(&err, "semantics", Path::new("/d/labels.npz"));
        assert!(reason.contains("truncated data"), "{reason}");
        let msg = err.to_string();
        assert!(
            msg.contains("semantics") && msg.ends_with("/d/labels.npz"),
            "{msg}"
        );
        // Truncated inside the header.
        let bytes = encode_npy(&NpyArray::from_u8(vec![1], vec![1]))[..40].to_vec();
        let err = decode_npy(bytes, "m", Path::new("f")).expect_err("short header");
        assert!(err.to_string().contains("truncated header"), "{err}");
        let err = decode_npy(b"PK\x03\x04....".to_vec(), "m", Path::new("f")).expect_err("magic");
        assert!(err.to_string().contains("bad magic"), "{err}");
    }

    #[test]
    fn version_2_and_3_headers_are_read() {
        for (major, utf8_byte) in [(2u8, false), (3u8, true)] {
            let text = if utf8_byte {
                "{'descr': '<i4', 'fortran_order': False, 'shape': (2,), } \n"
            } else {
                "{'descr': '<i4', 'fortran_order': False, 'shape': (2,), }\n"
            };
            let mut bytes = b"\x93NUMPY".to_vec();
            bytes.extend_from_slice(&[major, 0]);
            bytes.extend_from_slice(&(text.len() as u32).to_le_bytes());
            bytes.extend_from_slice(text.as_bytes());
            bytes.extend_from_slice(&(-5i32).to_le_bytes());
            bytes.extend_from_slice(&9i32.to_le_bytes());
            let a = decode_npy(bytes, "v", Path::new("v.npy")).expect("decode");
            assert_eq!(a.to_i32_vec(), Some(vec![-5, 9]));
        }
        let mut bytes = encode_npy(&NpyArray::from_u8(vec![1], vec![1]));
        bytes[6] = 4;
        let err = decode_npy(bytes, "v", Path::new("v.npy")).expect_err("v4");
        assert!(
            err.to_string().contains("unsupported .npy version 4.0"),
            "{err}"
        );
    }

    #[test]
    fn npz_round_trip_stored_and_deflated_is_deterministic() {
        let dir = tmp();
        let sem = NpyArray::from_u8(vec![2, 2, 2], (0..8).collect());
        let mask = NpyArray::from_bool(vec![2, 2, 2], &[true; 8]);
        let f = NpyArray::from_f32(vec![3], &[0.5, 1.0, f32::NAN]);
        for compression in [NpzCompression::Stored, NpzCompression::Deflated] {
            let p1 = dir.path().join("a.npz");
            let p2 = dir.path().join("b.npz");
            let arrays = [("semantics", &sem), ("mask", &mask), ("f", &f)];
            write_npz(&p1, &arrays, compression).expect("write");
            write_npz(&p2, &arrays, compression).expect("write");
            let b1 = std::fs::read(&p1).expect("read");
            assert_eq!(b1, std::fs::read(&p2).expect("read"), "not deterministic");
            let mut r = NpzReader::open(&p1).expect("open");
            assert_eq!(r.keys(), &["semantics", "mask", "f"]);
            assert_eq!(r.read("semantics").expect("sem"), sem);
            assert_eq!(r.read("mask").expect("mask"), mask);
            let got = r.read("f").expect("f").to_f32_vec().expect("f32");
            assert!(got[0] == 0.5 && got[1] == 1.0 && got[2].is_nan());
            // Local header: method 0 or 8, mtime 0 / date 1980-01-01 (0x0021).
            assert_eq!(&b1[..4], b"PK\x03\x04");
            let method = u16::from_le_bytes([b1[8], b1[9]]);
            assert_eq!(
                method,
                if compression == NpzCompression::Stored {
                    0
                } else {
                    8
                }
            );
            assert_eq!(u16::from_le_bytes([b1[10], b1[11]]), 0);
            assert_eq!(u16::from_le_bytes([b1[12], b1[13]]), 0x21);
        }
    }

    #[test]
    fn npz_missing_key_and_duplicates() {
        let dir = tmp();
        let p = dir.path().join("a.npz");
        let a = NpyArray::from_u8(vec![1], vec![3]);
        write_npz(&p, &[("x", &a)], NpzCompression::Stored).expect("write");
        let err = NpzReader::open(&p)
            .expect("open")
            .read("y")
            .expect_err("missing");
        match err {
            OccDataError::MissingArray { key, present, path } => {
                assert_eq!(key, "y");
                assert_eq!(present, vec!["x".to_string()]);
                assert_eq!(path, p);
            }
            other => panic!("wrong variant {other:?}"),
        }
        let err = write_npz(&p, &[("x", &a), ("x", &a)], NpzCompression::Stored).expect_err("dup");
        assert!(err.to_string().contains("duplicate"), "{err}");
    }

    #[test]
    fn truncated_npz_is_a_zip_error() {
        let dir = tmp();
        let p = dir.path().join("a.npz");
        let a = NpyArray::from_u8(vec![64], vec![7; 64]);
        write_npz(&p, &[("x", &a)], NpzCompression::Deflated).expect("write");
        let bytes = std::fs::read(&p).expect("read");
        std::fs::write(&p, &bytes[..bytes.len() / 2]).expect("truncate");
        let err = NpzReader::open(&p).expect_err("truncated");
        assert!(
            matches!(&err, OccDataError::Zip { path, .. } if path == &p),
            "{err:?}"
        );
    }

    #[test]
    fn corrupted_member_data_is_a_zip_error_naming_the_member() {
        let dir = tmp();
        let p = dir.path().join("a.npz");
        let a = NpyArray::from_u8(vec![256], (0..=255).collect());
        write_npz(&p, &[("semantics", &a)], NpzCompression::Stored).expect("write");
        let mut bytes = std::fs::read(&p).expect("read");
        // Flip a data byte of the stored member: the CRC no longer matches.
        let magic = bytes
            .windows(6)
            .position(|w| w == NPY_MAGIC)
            .expect("member data");
        let at = magic + 128 + 10;
        bytes[at] ^= 0xFF;
        std::fs::write(&p, &bytes).expect("write");
        let err = NpzReader::open(&p)
            .expect("open")
            .read("semantics")
            .expect_err("crc");
        match &err {
            OccDataError::Zip { reason, path } => {
                assert!(reason.contains("semantics.npy"), "{reason}");
                assert_eq!(path, &p);
            }
            other => panic!("wrong variant {other:?}"),
        }
    }

    #[test]
    fn npz_member_with_truncated_npy_is_an_npy_error() {
        let dir = tmp();
        let p = dir.path().join("a.npz");
        let mut image = encode_npy(&NpyArray::from_u8(vec![10], vec![1; 10]));
        image.truncate(image.len() - 3);
        let mut zip = ZipWriter::new(std::io::Cursor::new(Vec::new()));
        zip.start_file("mask_camera.npy", SimpleFileOptions::default())
            .expect("start");
        zip.write_all(&image).expect("write");
        let bytes = zip.finish().expect("finish").into_inner();
        std::fs::write(&p, bytes).expect("write");
        let err = NpzReader::open(&p)
            .expect("open")
            .read("mask_camera")
            .expect_err("short");
        assert!(
            matches!(&err, OccDataError::Npy { member, .. } if member == "mask_camera"),
            "{err:?}"
        );
    }

    #[test]
    fn check_helpers_report_key_and_expectation() {
        let a = NpyArray::from_u16(vec![2, 3], &[0; 6]);
        let p = Path::new("/x/labels.npz");
        let err = a
            .check_shape(&[200, 200, 16], "semantics", p)
            .expect_err("shape");
        assert!(matches!(&err, OccDataError::WrongShape { key, got, .. }
            if key == "semantics" && got == &[2, 3]));
        let err = a
            .check_dtype(&[Dtype::U8, Dtype::Bool], "mask", p)
            .expect_err("dtype");
        let msg = err.to_string();
        assert!(
            msg.contains("uint16") && msg.contains("uint8 (|u1) or bool (|b1)"),
            "{msg}"
        );
        assert!(a.check_dtype(&[Dtype::U16], "k", p).is_ok());
    }

    #[test]
    fn descr_byte_order_variants() {
        assert_eq!(Dtype::parse_descr("<u1"), Ok((Dtype::U8, false)));
        assert_eq!(Dtype::parse_descr(">u1"), Ok((Dtype::U8, false)));
        assert_eq!(Dtype::parse_descr(">f8"), Ok((Dtype::F64, true)));
        assert_eq!(
            Dtype::parse_descr("=i4"),
            Ok((Dtype::I32, cfg!(target_endian = "big")))
        );
        assert!(Dtype::parse_descr("u1").is_err());
        for d in Dtype::ALL {
            assert_eq!(Dtype::parse_descr(d.descr()), Ok((d, false)));
        }
    }

    /// A hand-made `.npy` image: v1.0 header `text` (plus `\n`), then `data`.
    fn npy_with_header(text: &str, data: &[u8]) -> Vec<u8> {
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(text.len() as u16 + 1).to_le_bytes());
        bytes.extend_from_slice(text.as_bytes());
        bytes.push(b'\n');
        bytes.extend_from_slice(data);
        bytes
    }

    /// An `.npz` with one member `name` holding `image`, deflated or stored.
    fn npz_with_member(path: &Path, name: &str, image: &[u8], deflate: bool) {
        let method = if deflate {
            CompressionMethod::Deflated
        } else {
            CompressionMethod::Stored
        };
        let mut zip = ZipWriter::new(std::io::Cursor::new(Vec::new()));
        zip.start_file(
            name,
            SimpleFileOptions::default().compression_method(method),
        )
        .expect("start");
        zip.write_all(image).expect("write");
        std::fs::write(path, zip.finish().expect("finish").into_inner()).expect("npz");
    }

    // See: a deflated member that inflates beyond its npy header was read to its end.
    #[test]
    fn member_inflating_beyond_its_header_stops_and_errors() {
        let dir = tmp();
        let p = dir.path().join("bomb.npz");
        // Declares 16 bytes of data, inflates to 64 MiB of zeros (a ~64 KiB file).
        let header = "{'descr': '|u1', 'fortran_order': False, 'shape': (16,), }";
        let image = npy_with_header(header, &vec![0u8; 64 << 20]);
        npz_with_member(&p, "semantics.npy", &image, true);
        assert!(std::fs::metadata(&p).expect("meta").len() < 1 << 20);
        let err = NpzReader::open(&p)
            .expect("open")
            .read("semantics")
            .expect_err("bomb");
        let reason = npy_reason(&err, "semantics", &p);
        assert!(
            reason.contains("holds more than its header declares"),
            "{reason}"
        );
        assert!(reason.contains("16 data bytes"), "{reason}");
        // One byte too many is already an error; exactly the declared size reads.
        let image = npy_with_header(header, &[7u8; 17]);
        npz_with_member(&p, "semantics.npy", &image, false);
        assert!(
            NpzReader::open(&p)
                .expect("open")
                .read("semantics")
                .is_err()
        );
        let image = npy_with_header(header, &[7u8; 16]);
        npz_with_member(&p, "semantics.npy", &image, true);
        let a = NpzReader::open(&p)
            .expect("open")
            .read("semantics")
            .expect("exact");
        assert_eq!(a.as_u8(), Some(&[7u8; 16][..]));
    }

    // See: a length-prefixed header or shape from the file sized allocations unchecked.
    #[test]
    fn declared_sizes_are_bounded_before_allocating() {
        // A v2 header claiming ~4 GiB of header text.
        let mut bytes = b"\x93NUMPY\x02\x00".to_vec();
        bytes.extend_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        bytes.extend_from_slice(b"{'descr'");
        let err = decode_npy(bytes.clone(), "m", Path::new("f.npy")).expect_err("huge header");
        assert!(err.to_string().contains("exceeds the 10000 bytes"), "{err}");
        let dir = tmp();
        let p = dir.path().join("a.npz");
        npz_with_member(&p, "m.npy", &bytes, true);
        let err = NpzReader::open(&p)
            .expect("open")
            .read("m")
            .expect_err("huge header");
        assert!(
            matches!(&err, OccDataError::Npy { reason, .. } if reason.contains("exceeds")),
            "{err:?}"
        );
        // A shape whose byte size overflows usize, and one that is merely huge (2^40 bytes)
        // in a tiny file: errors, no allocation of the declared size.
        let overflow = "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, \
                        4294967296, 4294967296), }";
        let err = decode_npy(npy_with_header(overflow, &[]), "m", Path::new("f.npy"))
            .expect_err("overflow");
        assert!(err.to_string().contains("overflows"), "{err}");
        let huge = "{'descr': '|u1', 'fortran_order': False, 'shape': (1099511627776,), }";
        npz_with_member(&p, "m.npy", &npy_with_header(huge, &[1, 2, 3]), true);
        let err = NpzReader::open(&p)
            .expect("open")
            .read("m")
            .expect_err("huge");
        assert!(err.to_string().contains("truncated data"), "{err}");
        let lone = dir.path().join("huge.npy");
        std::fs::write(&lone, npy_with_header(huge, &[1, 2, 3])).expect("npy");
        let err = read_npy(&lone).expect_err("huge");
        assert!(
            matches!(&err, OccDataError::Npy { reason, .. } if reason.contains("3 present")),
            "{err:?}"
        );
    }

    // See: an empty Fortran-order array with huge other axes overflowed the stride product.
    #[test]
    fn empty_fortran_array_with_huge_axes_decodes() {
        let text = "{'descr': '<u2', 'fortran_order': True, 'shape': (0, 4294967296, \
                    4294967296), }";
        let a = decode_npy(npy_with_header(text, &[]), "m", Path::new("f.npy")).expect("empty");
        assert!(a.is_empty());
        assert_eq!(a.shape(), &[0, 4_294_967_296, 4_294_967_296]);
    }

    #[test]
    fn lone_npy_ignores_trailing_bytes_like_numpy() {
        let dir = tmp();
        let p = dir.path().join("a.npy");
        let mut bytes = encode_npy(&NpyArray::from_u16(vec![2], &[5, 6]));
        bytes.extend_from_slice(b"trailing");
        std::fs::write(&p, bytes).expect("write");
        assert_eq!(read_npy(&p).expect("read").to_u16_vec(), Some(vec![5, 6]));
    }
}
