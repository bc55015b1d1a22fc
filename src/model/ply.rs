//! 3DGS PLY reading and writing (see FORMATS.md).
//!
//! Reads `binary_little_endian`, `binary_big_endian` and `ascii` files; writes binary little endian.
//! Vertex properties the model does not interpret are kept verbatim ([`PassthroughProperty`]) and
//! written back after the known ones, so a load/save round trip does not drop user data.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use super::gaussians::{sh_coeffs, GaussianCloud};
use super::{invalid, FileError};

/// Headers longer than this are treated as missing their `end_header`.
const MAX_HEADER_BYTES: usize = 1 << 20;
/// A sanity cap on `obj_dc_*` channels (a typo'd index must not allocate gigabytes).
const MAX_EXTRA_CHANNELS: usize = 4096;

/// PLY scalar types (both the classic and the sized spellings are accepted on read).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyScalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyScalar {
    pub fn parse(name: &str) -> Option<PlyScalar> {
        Some(match name {
            "char" | "int8" => PlyScalar::I8,
            "uchar" | "uint8" => PlyScalar::U8,
            "short" | "int16" => PlyScalar::I16,
            "ushort" | "uint16" => PlyScalar::U16,
            "int" | "int32" => PlyScalar::I32,
            "uint" | "uint32" => PlyScalar::U32,
            "float" | "float32" => PlyScalar::F32,
            "double" | "float64" => PlyScalar::F64,
            _ => return None,
        })
    }

    /// The classic spelling, which every reader understands.
    pub fn name(self) -> &'static str {
        match self {
            PlyScalar::I8 => "char",
            PlyScalar::U8 => "uchar",
            PlyScalar::I16 => "short",
            PlyScalar::U16 => "ushort",
            PlyScalar::I32 => "int",
            PlyScalar::U32 => "uint",
            PlyScalar::F32 => "float",
            PlyScalar::F64 => "double",
        }
    }

    pub fn size(self) -> usize {
        match self {
            PlyScalar::I8 | PlyScalar::U8 => 1,
            PlyScalar::I16 | PlyScalar::U16 => 2,
            PlyScalar::I32 | PlyScalar::U32 | PlyScalar::F32 => 4,
            PlyScalar::F64 => 8,
        }
    }

    /// Decodes one little-endian value; `b` must hold at least `size()` bytes.
    fn decode_le(self, b: &[u8]) -> f64 {
        match self {
            PlyScalar::I8 => b[0] as i8 as f64,
            PlyScalar::U8 => b[0] as f64,
            PlyScalar::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            PlyScalar::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            PlyScalar::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyScalar::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyScalar::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyScalar::F64 => {
                let mut a = [0u8; 8];
                a.copy_from_slice(&b[..8]);
                f64::from_le_bytes(a)
            }
        }
    }

    /// Parses an ASCII token into little-endian bytes of this type.
    fn ascii_to_le(self, token: &str) -> Option<Vec<u8>> {
        Some(match self {
            PlyScalar::I8 => token.parse::<i8>().ok()?.to_le_bytes().to_vec(),
            PlyScalar::U8 => token.parse::<u8>().ok()?.to_le_bytes().to_vec(),
            PlyScalar::I16 => token.parse::<i16>().ok()?.to_le_bytes().to_vec(),
            PlyScalar::U16 => token.parse::<u16>().ok()?.to_le_bytes().to_vec(),
            PlyScalar::I32 => token.parse::<i32>().ok()?.to_le_bytes().to_vec(),
            PlyScalar::U32 => token.parse::<u32>().ok()?.to_le_bytes().to_vec(),
            PlyScalar::F32 => token.parse::<f32>().ok()?.to_le_bytes().to_vec(),
            PlyScalar::F64 => token.parse::<f64>().ok()?.to_le_bytes().to_vec(),
        })
    }
}

/// A vertex property the model does not interpret, kept verbatim through load and save.
#[derive(Clone, Debug, PartialEq)]
pub struct PassthroughProperty {
    pub name: String,
    pub scalar: PlyScalar,
    /// `scalar.size()` little-endian bytes per vertex, vertex after vertex.
    pub data: Vec<u8>,
}

impl PassthroughProperty {
    /// Number of vertices the property holds.
    pub fn len(&self) -> usize {
        self.data.len() / self.scalar.size()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The value of vertex `i` as f64 (exact for every PLY type).
    pub fn value(&self, i: usize) -> Option<f64> {
        let s = self.scalar.size();
        self.data.get(i * s..(i + 1) * s).map(|b| self.scalar.decode_le(b))
    }

    /// The property restricted to the given vertices, in that order.
    pub fn gather(&self, indices: &[usize]) -> PassthroughProperty {
        let s = self.scalar.size();
        let mut data = Vec::with_capacity(indices.len() * s);
        for &i in indices {
            data.extend_from_slice(&self.data[i * s..(i + 1) * s]);
        }
        PassthroughProperty { name: self.name.clone(), scalar: self.scalar, data }
    }
}

/// `std::fs::create_dir_all`, whose error names the file in the way when the path runs through
/// one (the OS says only "File exists").
pub fn create_dir_all(dir: &Path) -> io::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| match dir.ancestors().find(|a| a.exists()).filter(|a| !a.is_dir()) {
        Some(file) => io::Error::new(e.kind(), format!("{} is a file, not a folder", file.display())),
        None => e,
    })
}

/// Writes `bytes` to `<path>.tmp` and renames it over `path`, so readers never see half a file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Like [`write_atomic`], streaming through a buffered writer (for outputs too big to build in memory).
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>) -> io::Result<()> {
    // A symbolic link is written through (the file it names is replaced, not the link), and a
    // device, pipe or folder is never replaced by a file.
    let target;
    let path = match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => {
            target = std::fs::canonicalize(path).or_else(|_| std::fs::read_link(path).map(|t| path.parent().unwrap_or(Path::new("")).join(t)))?;
            target.as_path()
        }
        _ => path,
    };
    if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
        return Err(io::Error::new(io::ErrorKind::InvalidInput, "not a regular file; it is not replaced by one"));
    }
    // Beside the target, so the rename stays on one file system; a name near the 255-byte limit
    // gets a short one.
    let long = path.file_name().is_some_and(|n| n.len() > 250);
    let tmp = if long {
        path.with_file_name(format!(".unilift-{}.tmp", std::process::id()))
    } else {
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        PathBuf::from(tmp)
    };
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        write(&mut w)?;
        w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

pub fn read_ply(path: &Path) -> Result<GaussianCloud, FileError> {
    let bytes = std::fs::read(path).map_err(|source| FileError::Io { path: path.to_path_buf(), error: source })?;
    parse(&bytes, path)
}

/// Parses PLY bytes held in memory (errors name the file as `<memory>`).
pub fn read_ply_bytes(bytes: &[u8]) -> Result<GaussianCloud, FileError> {
    parse(bytes, Path::new("<memory>"))
}

pub fn write_ply(path: &Path, cloud: &GaussianCloud) -> Result<(), FileError> {
    check_writable(cloud).map_err(|m| invalid(path, m))?;
    write_atomic_with(path, |w| write_to(w, cloud)).map_err(|source| FileError::Io { path: path.to_path_buf(), error: source })
}

pub fn write_ply_bytes(cloud: &GaussianCloud) -> Result<Vec<u8>, FileError> {
    check_writable(cloud).map_err(|m| invalid(Path::new("<memory>"), m))?;
    let mut out = Vec::new();
    write_to(&mut out, cloud).map_err(|source| FileError::Io { path: PathBuf::from("<memory>"), error: source })?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Writing

fn known_names(cloud: &GaussianCloud) -> Vec<String> {
    let rest = (sh_coeffs(cloud.sh_degree) - 1) * 3;
    let mut names: Vec<String> = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].map(String::from).to_vec();
    names.extend((0..rest).map(|i| format!("f_rest_{i}")));
    names.push("opacity".into());
    names.extend((0..3).map(|i| format!("scale_{i}")));
    names.extend((0..4).map(|i| format!("rot_{i}")));
    names.extend((0..cloud.extra_channels).map(|i| format!("obj_dc_{i}")));
    names
}

fn check_writable(cloud: &GaussianCloud) -> Result<(), String> {
    cloud.validate()?;
    cloud.check_finite()?;
    let known = known_names(cloud);
    let mut seen: std::collections::HashSet<&str> = known.iter().map(String::as_str).collect();
    for p in &cloud.passthrough {
        if p.data.len() != cloud.len() * p.scalar.size() {
            return Err(format!("passthrough property {} has {} bytes, expected {}", p.name, p.data.len(), cloud.len() * p.scalar.size()));
        }
        if p.name.is_empty() || p.name.contains(char::is_whitespace) {
            return Err(format!("passthrough property name {:?} is not a valid PLY name", p.name));
        }
        if !seen.insert(&p.name) {
            return Err(format!("property {} appears twice", p.name));
        }
    }
    Ok(())
}

fn write_to(w: &mut impl Write, cloud: &GaussianCloud) -> io::Result<()> {
    let n = cloud.len();
    let kt = sh_coeffs(cloud.sh_degree);
    let k = kt - 1;
    let c = cloud.extra_channels;

    let mut header = format!("ply\nformat binary_little_endian 1.0\nelement vertex {n}\n");
    for name in known_names(cloud) {
        header.push_str(&format!("property float {name}\n"));
    }
    for p in &cloud.passthrough {
        header.push_str(&format!("property {} {}\n", p.scalar.name(), p.name));
    }
    header.push_str("end_header\n");
    w.write_all(header.as_bytes())?;

    let floats_per_vertex = 6 + 3 * kt + 1 + 3 + 4 + c;
    let pass_bytes: usize = cloud.passthrough.iter().map(|p| p.scalar.size()).sum();
    let mut row = Vec::with_capacity(floats_per_vertex * 4 + pass_bytes);
    for g in 0..n {
        row.clear();
        let mut put = |v: f32| row.extend_from_slice(&v.to_le_bytes());
        cloud.means[g].iter().for_each(|&v| put(v));
        (0..3).for_each(|_| put(0.0));
        let sh = &cloud.sh[g * kt * 3..(g + 1) * kt * 3];
        (0..3).for_each(|ch| put(sh[ch]));
        // f_rest is channel-major in the file, coefficient-major in memory.
        for ch in 0..3 {
            for j in 0..k {
                put(sh[(j + 1) * 3 + ch]);
            }
        }
        put(cloud.opacity_logits[g]);
        cloud.log_scales[g].iter().for_each(|&v| put(v));
        cloud.rotations[g].iter().for_each(|&v| put(v));
        cloud.extra[g * c..(g + 1) * c].iter().for_each(|&v| put(v));
        for p in &cloud.passthrough {
            let s = p.scalar.size();
            row.extend_from_slice(&p.data[g * s..(g + 1) * s]);
        }
        w.write_all(&row)?;
    }
    w.flush()
}

// ---------------------------------------------------------------------------------------------
// Reading

#[derive(Clone, Copy, PartialEq, Eq)]
enum Format {
    Ascii,
    BinaryLe,
    BinaryBe,
}

enum PropKind {
    Scalar(PlyScalar),
    /// Lists are only skipped (ASCII) or rejected, so their types need no keeping.
    List,
}

struct Property {
    name: String,
    kind: PropKind,
}

struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
}

/// What a vertex property becomes in the model.
#[derive(Clone, Copy)]
enum Role {
    Mean(usize),
    Ignored,
    Dc(usize),
    Rest(usize),
    Opacity,
    Scale(usize),
    Rot(usize),
    Obj(usize),
    Pass(usize),
}

/// The property's name in a 3DGS PLY.
fn role_name(role: Role) -> String {
    match role {
        Role::Mean(a) => ["x", "y", "z"][a].to_string(),
        Role::Dc(ch) => format!("f_dc_{ch}"),
        Role::Rest(j) => format!("f_rest_{j}"),
        Role::Opacity => "opacity".into(),
        Role::Scale(a) => format!("scale_{a}"),
        Role::Rot(a) => format!("rot_{a}"),
        Role::Obj(j) => format!("obj_dc_{j}"),
        Role::Ignored | Role::Pass(_) => "an unused property".into(),
    }
}

fn indexed(name: &str, prefix: &str) -> Option<usize> {
    let digits = name.strip_prefix(prefix)?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) || digits.len() > 6 {
        return None;
    }
    digits.parse().ok()
}

fn role_of(name: &str) -> Option<Role> {
    Some(match name {
        "x" => Role::Mean(0),
        "y" => Role::Mean(1),
        "z" => Role::Mean(2),
        "nx" | "ny" | "nz" => Role::Ignored,
        "opacity" => Role::Opacity,
        _ => {
            if let Some(i) = indexed(name, "f_dc_").filter(|&i| i < 3) {
                Role::Dc(i)
            } else if let Some(i) = indexed(name, "f_rest_") {
                Role::Rest(i)
            } else if let Some(i) = indexed(name, "scale_").filter(|&i| i < 3) {
                Role::Scale(i)
            } else if let Some(i) = indexed(name, "rot_").filter(|&i| i < 4) {
                Role::Rot(i)
            } else if let Some(i) = indexed(name, "obj_dc_") {
                Role::Obj(i)
            } else {
                return None;
            }
        }
    })
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<(Format, Vec<Element>, usize), FileError> {
    if bytes.is_empty() {
        return Err(invalid(path, "the file is empty (a PLY header has no end_header line)"));
    }
    // Other bytes are another kind of file, whatever their line ends look like.
    if !(bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r")) {
        return Err(invalid(path, "not a PLY file (it does not begin with the line `ply`)"));
    }
    let mut pos = 0;
    let mut lines = Vec::new();
    loop {
        if pos >= bytes.len() || pos > MAX_HEADER_BYTES {
            return Err(invalid(path, "PLY header has no end_header line"));
        }
        let end = bytes[pos..].iter().position(|&b| b == b'\n').map(|i| pos + i);
        let Some(end) = end else {
            if bytes[pos..].windows(11).any(|w| w == b"end_header\r") {
                return Err(invalid(path, "PLY header lines end in a carriage return alone (classic Mac line ends); the format wants LF or CRLF"));
            }
            return Err(invalid(path, "PLY header has no end_header line"));
        };
        let raw = &bytes[pos..end];
        if raw.iter().position(|&b| b == b'\r').is_some_and(|i| i + 1 < raw.len()) {
            return Err(invalid(path, "PLY header lines end in a carriage return alone (classic Mac line ends); the format wants LF or CRLF"));
        }
        let line = std::str::from_utf8(raw)
            .map_err(|_| invalid(path, "PLY header is not text"))?
            .trim_end_matches('\r')
            .trim();
        pos = end + 1;
        if line == "end_header" {
            break;
        }
        lines.push(line);
    }
    // The first line is `ply` (checked before the loop).
    let it = lines.into_iter().skip(1);
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in it {
        let tokens: Vec<&str> = line.split_whitespace().collect();
        match tokens.as_slice() {
            [] => {}
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, version] => {
                if *version != "1.0" {
                    return Err(invalid(path, format!("unsupported PLY version {version}")));
                }
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLe,
                    "binary_big_endian" => Format::BinaryBe,
                    other => return Err(invalid(path, format!("unknown PLY format {other}"))),
                });
            }
            ["element", name, count] => {
                let count = count.parse::<u64>().map_err(|_| invalid(path, format!("bad element count in `{line}`")))?;
                elements.push(Element { name: name.to_string(), count, props: Vec::new() });
            }
            ["property", "list", count, item, name] => {
                if PlyScalar::parse(count).is_none() || PlyScalar::parse(item).is_none() {
                    return Err(invalid(path, format!("unknown type in `{line}`")));
                }
                let el = elements.last_mut().ok_or_else(|| invalid(path, "property before any element"))?;
                el.props.push(Property { name: name.to_string(), kind: PropKind::List });
            }
            ["property", ty, name] => {
                let ty = PlyScalar::parse(ty).ok_or_else(|| invalid(path, format!("unknown type in `{line}`")))?;
                let el = elements.last_mut().ok_or_else(|| invalid(path, "property before any element"))?;
                el.props.push(Property { name: name.to_string(), kind: PropKind::Scalar(ty) });
            }
            _ => return Err(invalid(path, format!("unrecognised PLY header line `{line}`"))),
        }
    }
    let format = format.ok_or_else(|| invalid(path, "PLY header has no format line"))?;
    Ok((format, elements, pos))
}

/// Bytes one item of a fixed-size element takes, or None if it has list properties.
fn fixed_size(el: &Element) -> Option<usize> {
    el.props
        .iter()
        .map(|p| match p.kind {
            PropKind::Scalar(s) => Some(s.size()),
            PropKind::List => None,
        })
        .sum()
}

fn parse(bytes: &[u8], path: &Path) -> Result<GaussianCloud, FileError> {
    let (format, elements, body_start) = parse_header(bytes, path)?;
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| invalid(path, "PLY file has no vertex element"))?;
    let vertex = &elements[vi];

    // Map properties to roles, rejecting lists and duplicates.
    let mut roles = Vec::with_capacity(vertex.props.len());
    let mut scalars = Vec::with_capacity(vertex.props.len());
    let mut seen = std::collections::HashSet::new();
    let mut passthrough: Vec<PassthroughProperty> = Vec::new();
    for p in &vertex.props {
        let PropKind::Scalar(s) = p.kind else {
            return Err(invalid(path, format!("vertex property {} is a list; 3DGS vertices hold scalars only", p.name)));
        };
        if !seen.insert(p.name.as_str()) {
            return Err(invalid(path, format!("vertex property {} appears twice", p.name)));
        }
        let role = role_of(&p.name).unwrap_or_else(|| {
            passthrough.push(PassthroughProperty { name: p.name.clone(), scalar: s, data: Vec::new() });
            Role::Pass(passthrough.len() - 1)
        });
        roles.push(role);
        scalars.push(s);
    }

    let mut missing = Vec::new();
    for name in ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"] {
        if !seen.contains(name) {
            missing.push(name);
        }
    }
    if !missing.is_empty() {
        return Err(invalid(path, format!("missing required vertex properties: {}", missing.join(" "))));
    }

    let rest: Vec<usize> = roles.iter().filter_map(|r| if let Role::Rest(i) = r { Some(*i) } else { None }).collect();
    let sh_degree = match rest.len() {
        0 => 0,
        9 => 1,
        24 => 2,
        45 => 3,
        n => return Err(invalid(path, format!("{n} f_rest properties; expected 0, 9, 24 or 45 (SH degree 0..3)"))),
    };
    if let Some(i) = rest.iter().find(|&&i| i >= rest.len()) {
        return Err(invalid(path, format!("f_rest_{i} is out of range for {} f_rest properties", rest.len())));
    }
    let obj: Vec<usize> = roles.iter().filter_map(|r| if let Role::Obj(i) = r { Some(*i) } else { None }).collect();
    if let Some(i) = obj.iter().find(|&&i| i >= obj.len()) {
        return Err(invalid(path, format!("obj_dc_{i} given but only {} obj_dc properties (indices must be 0..{})", obj.len(), obj.len())));
    }
    if obj.len() > MAX_EXTRA_CHANNELS {
        return Err(invalid(path, format!("{} obj_dc channels is more than the supported {MAX_EXTRA_CHANNELS}", obj.len())));
    }

    let body = &bytes[body_start..];
    let mut sink = Sink::new(path, vertex.count, body, format, &vertex.props, sh_degree, obj.len())?;
    sink.passthrough = passthrough;
    match format {
        Format::Ascii => {
            let text = std::str::from_utf8(body).map_err(|_| invalid(path, "ASCII PLY body is not text"))?;
            let mut tokens = text.split_ascii_whitespace();
            for el in &elements[..vi] {
                skip_ascii(el, &mut tokens, path)?;
            }
            for v in 0..sink.n {
                for (j, (&role, &s)) in roles.iter().zip(&scalars).enumerate() {
                    let tok = tokens.next().ok_or_else(|| truncated(path, v, sink.n))?;
                    if let Role::Pass(pi) = role {
                        let b = s.ascii_to_le(tok).ok_or_else(|| bad_value(path, v, &vertex.props[j].name, tok))?;
                        sink.passthrough[pi].data.extend_from_slice(&b);
                    } else {
                        let x: f64 = tok.parse().map_err(|_| bad_value(path, v, &vertex.props[j].name, tok))?;
                        sink.put(v, role, x);
                    }
                }
            }
            // As for binary files below: values past the declared vertices that no element owns.
            let extra = if vi + 1 == elements.len() { tokens.count() } else { 0 };
            if extra > 0 {
                return Err(invalid(path, format!("header declares {} vertices, but {extra} more values follow them; the vertex count in the header looks wrong", sink.n)));
            }
        }
        Format::BinaryLe | Format::BinaryBe => {
            let mut offset = 0usize;
            for el in &elements[..vi] {
                let size = fixed_size(el).ok_or_else(|| {
                    invalid(path, format!("element {} comes before vertex and has list properties; cannot skip it", el.name))
                })?;
                let skip = usize::try_from(el.count).ok().and_then(|c| c.checked_mul(size));
                offset = skip.and_then(|s| s.checked_add(offset)).filter(|&o| o <= body.len()).ok_or_else(|| {
                    invalid(path, format!("file too short for the {} {} items before the vertices", el.count, el.name))
                })?;
            }
            let stride: usize = scalars.iter().map(|s| s.size()).sum();
            let data = &body[offset..];
            let need = sink.n.checked_mul(stride).filter(|&need| need <= data.len());
            if need.is_none() {
                let have = data.len() / stride.max(1);
                return Err(invalid(path, format!("file too short: header declares {} vertices, data holds {have}", sink.n)));
            }
            // Whole vertices past the declared count, with no element after the vertices to own
            // them: the header's count is wrong, and reading it would silently drop Gaussians.
            // (A few stray bytes, such as a final newline, are tolerated.)
            let extra = (data.len() - sink.n * stride) / stride.max(1);
            if vi + 1 == elements.len() && extra > 0 {
                return Err(invalid(path, format!("header declares {} vertices, but the data holds {} more whole vertices after them; the vertex count in the header looks wrong", sink.n, extra)));
            }
            let mut tmp = [0u8; 8];
            for v in 0..sink.n {
                let mut at = v * stride;
                for (&role, &s) in roles.iter().zip(&scalars) {
                    let size = s.size();
                    let raw = &data[at..at + size];
                    at += size;
                    // Normalise to little endian once; passthrough stores LE bytes.
                    let le: &[u8] = if format == Format::BinaryBe {
                        tmp[..size].copy_from_slice(raw);
                        tmp[..size].reverse();
                        &tmp[..size]
                    } else {
                        raw
                    };
                    match role {
                        Role::Pass(pi) => sink.passthrough[pi].data.extend_from_slice(le),
                        _ => sink.put(v, role, s.decode_le(le)),
                    }
                }
            }
        }
    }
    sink.finish(path)
}

fn truncated(path: &Path, v: usize, n: usize) -> FileError {
    invalid(path, format!("vertex data ends after {v} of {n} vertices"))
}

fn bad_value(path: &Path, v: usize, prop: &str, tok: &str) -> FileError {
    invalid(path, format!("vertex {v}: bad value {tok:?} for property {prop}"))
}

fn skip_ascii<'a>(el: &Element, tokens: &mut impl Iterator<Item = &'a str>, path: &Path) -> Result<(), FileError> {
    let short = || invalid(path, format!("file ends inside element {}", el.name));
    for _ in 0..el.count {
        for p in &el.props {
            match p.kind {
                PropKind::Scalar(_) => {
                    tokens.next().ok_or_else(short)?;
                }
                PropKind::List => {
                    let n: usize = tokens.next().ok_or_else(short)?.parse().map_err(|_| invalid(path, format!("bad list count in element {}", el.name)))?;
                    for _ in 0..n {
                        tokens.next().ok_or_else(short)?;
                    }
                }
            }
        }
    }
    Ok(())
}

/// Destination arrays, allocated only after the vertex count was checked against the file size.
struct Sink {
    n: usize,
    kt: usize,
    c: usize,
    cloud: GaussianCloud,
    passthrough: Vec<PassthroughProperty>,
    /// Non-finite values met (NaN or ±inf in a property the model uses), and the first one.
    non_finite: usize,
    first_non_finite: Option<(usize, Role, f64)>,
}

impl Sink {
    fn new(path: &Path, count: u64, body: &[u8], format: Format, props: &[Property], sh_degree: u32, c: usize) -> Result<Sink, FileError> {
        // Every vertex needs at least one byte per property (binary) or a token and a separator
        // (ASCII): a larger count is a lie, whatever else the file holds.
        let min_bytes = match format {
            Format::Ascii => 2 * props.len() as u64,
            _ => props.len() as u64,
        };
        let fits = count.checked_mul(min_bytes).is_some_and(|b| b <= body.len() as u64 + 1);
        let n = usize::try_from(count).ok().filter(|_| fits).ok_or_else(|| {
            invalid(path, format!("file too short: header declares {count} vertices in {} bytes of data", body.len()))
        })?;
        let kt = sh_coeffs(sh_degree);
        let cloud = GaussianCloud {
            means: vec![[0.0; 3]; n],
            log_scales: vec![[0.0; 3]; n],
            rotations: vec![[0.0; 4]; n],
            opacity_logits: vec![0.0; n],
            sh_degree,
            sh: vec![0.0; n * kt * 3],
            extra_channels: c,
            extra: vec![0.0; n * c],
            passthrough: Vec::new(),
        };
        Ok(Sink { n, kt, c, cloud, passthrough: Vec::new(), non_finite: 0, first_non_finite: None })
    }

    fn put(&mut self, v: usize, role: Role, value: f64) {
        let x = value as f32;
        if !x.is_finite() && !matches!(role, Role::Ignored | Role::Pass(_)) {
            self.non_finite += 1;
            self.first_non_finite.get_or_insert((v, role, value));
        }
        let cl = &mut self.cloud;
        match role {
            Role::Mean(a) => cl.means[v][a] = x,
            Role::Dc(ch) => cl.sh[v * self.kt * 3 + ch] = x,
            Role::Rest(j) => {
                let k = self.kt - 1;
                let (ch, coef) = (j / k, j % k);
                cl.sh[(v * self.kt + coef + 1) * 3 + ch] = x;
            }
            Role::Opacity => cl.opacity_logits[v] = x,
            Role::Scale(a) => cl.log_scales[v][a] = x,
            Role::Rot(a) => cl.rotations[v][a] = x,
            Role::Obj(j) => cl.extra[v * self.c + j] = x,
            Role::Ignored | Role::Pass(_) => {}
        }
    }

    /// The cloud, unless a value the model uses is not finite: NaN would spread through every
    /// edit and render of the file without a word.
    fn finish(mut self, path: &Path) -> Result<GaussianCloud, FileError> {
        if let Some((v, role, value)) = self.first_non_finite {
            let more = match self.non_finite - 1 {
                0 => String::new(),
                k => format!(" ({k} more non-finite values in the file)"),
            };
            // A double such as 1e300 is finite but has no 32-bit float.
            let what = if value.is_finite() { format!("{value:e} is outside the 32-bit float range") } else { "is not a finite number".into() };
            return Err(invalid(path, format!("vertex {v}: {} {what}{more}", role_name(role))));
        }
        self.cloud.passthrough = self.passthrough;
        Ok(self.cloud)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize, degree: u32, c: usize) -> GaussianCloud {
        let kt = sh_coeffs(degree);
        let f = |i: usize, s: f32| (i as f32 * 0.37 + s).sin();
        GaussianCloud {
            means: (0..n).map(|i| [f(i, 0.1), f(i, 0.2), f(i, 0.3)]).collect(),
            log_scales: (0..n).map(|i| [f(i, 1.1), f(i, 1.2), f(i, 1.3)]).collect(),
            rotations: (0..n).map(|i| [f(i, 2.1), f(i, 2.2), f(i, 2.3), f(i, 2.4)]).collect(),
            opacity_logits: (0..n).map(|i| f(i, 3.0)).collect(),
            sh_degree: degree,
            sh: (0..n * kt * 3).map(|i| f(i, 4.0)).collect(),
            extra_channels: c,
            extra: (0..n * c).map(|i| f(i, 5.0)).collect(),
            passthrough: Vec::new(),
        }
    }

    /// `cloud.ply` in a fresh folder that goes when the guard does.
    fn temp_path(name: &str) -> (crate::scene::test_util::TempDir, PathBuf) {
        let dir = crate::scene::test_util::temp_dir(&format!("ply-{name}"));
        let path = dir.join("cloud.ply");
        (dir, path)
    }

    #[test]
    fn a_folder_through_a_file_names_the_file() {
        let (_dir, file) = temp_path("through-a-file");
        std::fs::write(&file, b"not a folder").unwrap();
        let err = create_dir_all(&file.join("run/renders")).unwrap_err().to_string();
        assert_eq!(err, format!("{} is a file, not a folder", file.display()));
        let dir = file.with_file_name("made/inside");
        create_dir_all(&dir).unwrap();
        assert!(dir.is_dir());
    }

    #[test]
    fn atomic_writes_go_through_links_and_leave_special_files_alone() {
        let (_dir, file) = temp_path("links");
        std::fs::write(&file, b"old").unwrap();
        let link = file.with_file_name("link.json");
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink("cloud.ply", &link).unwrap();
            write_atomic(&link, b"new").unwrap();
            assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link stays a link");
            assert_eq!(std::fs::read(&file).unwrap(), b"new");
        }
        let folder = file.with_file_name("folder");
        std::fs::create_dir_all(&folder).unwrap();
        assert!(write_atomic(&folder, b"x").is_err() && folder.is_dir());
        #[cfg(unix)]
        if std::path::Path::new("/dev/null").exists() {
            // Not replaced (the test may run as root, who could).
            let err = write_atomic(Path::new("/dev/null"), b"x").unwrap_err();
            assert!(err.to_string().contains("not a regular file"), "{err}");
        }
    }

    #[test]
    fn round_trip_degree_0_and_3_with_extra_channels() {
        for (degree, c) in [(0, 0), (3, 0), (0, 16), (3, 16)] {
            let cloud = sample(7, degree, c);
            let (_dir, path) = temp_path(&format!("rt{degree}-{c}"));
            write_ply(&path, &cloud).unwrap();
            let back = read_ply(&path).unwrap();
            assert_eq!(back, cloud, "degree {degree}, {c} channels");
            assert!(!path.with_extension("ply.tmp").exists());
        }
    }

    #[test]
    fn non_finite_values_are_an_error_naming_the_first() {
        // Files from elsewhere: the writer itself refuses such a cloud (below).
        let unchecked = |cloud: &GaussianCloud| {
            let mut out = Vec::new();
            write_to(&mut out, cloud).unwrap();
            out
        };
        let mut cloud = sample(5, 1, 16);
        cloud.means[3][0] = f32::NAN;
        cloud.extra[4 * 16 + 2] = f32::INFINITY;
        let err = read_ply_bytes(&unchecked(&cloud)).unwrap_err().to_string();
        assert!(err.contains("vertex 3: x is not a finite number (1 more"), "{err}");
        let err = write_ply_bytes(&cloud).unwrap_err().to_string();
        assert!(err.contains("Gaussian 3 has a non-finite position"), "{err}");
        let mut cloud = sample(5, 1, 16);
        cloud.extra[4 * 16 + 2] = f32::NAN;
        let err = read_ply_bytes(&unchecked(&cloud)).unwrap_err().to_string();
        assert!(err.contains("vertex 4: obj_dc_2 is not a finite number") && !err.contains("more"), "{err}");
        // A finite value beyond f32 (a double, or an ASCII token) says so.
        let props = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"];
        let header: String = props.iter().map(|p| format!("property float {p}\n")).collect();
        let text = format!("ply\nformat ascii 1.0\nelement vertex 1\n{header}end_header\n0 1e39 0 0 0 0 0 -3 -3 -3 1 0 0 0\n");
        let err = read_ply_bytes(text.as_bytes()).unwrap_err().to_string();
        assert!(err.contains("vertex 0: y 1e39 is outside the 32-bit float range"), "{err}");
        let dir = std::env::temp_dir().join(format!("unilift-ply-nan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("nan.ply");
        let err = write_ply(&path, &cloud).unwrap_err().to_string();
        assert!(err.contains("nan.ply") && err.contains("Gaussian 4 has a non-finite feature"), "{err}");
        assert!(!path.exists(), "nothing is written");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn file_layout_is_channel_major_with_zero_normals() {
        let mut cloud = sample(1, 1, 0);
        // Coefficient k (1..=3) of channel ch holds 10·ch + k.
        for k in 1..4 {
            for ch in 0..3 {
                cloud.sh[k * 3 + ch] = (10 * ch + k) as f32;
            }
        }
        let bytes = write_ply_bytes(&cloud).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        let body_at = text.find("end_header\n").unwrap() + "end_header\n".len();
        let floats: Vec<f32> = bytes[body_at..].chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        assert_eq!(floats.len(), 6 + 3 + 9 + 1 + 3 + 4);
        assert_eq!(&floats[3..6], &[0.0, 0.0, 0.0]);
        assert_eq!(&floats[9..18], &[1.0, 2.0, 3.0, 11.0, 12.0, 13.0, 21.0, 22.0, 23.0]);
        assert!(text.contains("property float f_rest_8\nproperty float opacity\n"));
    }

    #[test]
    fn unknown_properties_survive() {
        let mut cloud = sample(3, 0, 2);
        cloud.passthrough = vec![
            PassthroughProperty { name: "red".into(), scalar: PlyScalar::U8, data: vec![0, 127, 255] },
            PassthroughProperty {
                name: "segment".into(),
                scalar: PlyScalar::I32,
                data: [-5i32, 0, i32::MAX].iter().flat_map(|v| v.to_le_bytes()).collect(),
            },
            PassthroughProperty {
                name: "confidence".into(),
                scalar: PlyScalar::F64,
                data: [0.1f64, -1e300, 3.5].iter().flat_map(|v| v.to_le_bytes()).collect(),
            },
        ];
        let back = read_ply_bytes(&write_ply_bytes(&cloud).unwrap()).unwrap();
        assert_eq!(back, cloud);
        assert_eq!(back.passthrough[1].value(0), Some(-5.0));
        assert_eq!(back.passthrough[2].value(1), Some(-1e300));
        let g = back.gather(&[2, 0]);
        assert_eq!(g.passthrough[0].data, vec![255, 0]);
        assert_eq!(g.passthrough[2].value(0), Some(3.5));
    }

    fn header(format: &str, count: usize, props: &[(&str, &str)], tail: &str) -> String {
        let mut h = format!("ply\nformat {format} 1.0\ncomment test\nelement vertex {count}\n");
        for (ty, name) in props {
            h.push_str(&format!("property {ty} {name}\n"));
        }
        h.push_str(tail);
        h.push_str("end_header\n");
        h
    }

    const REQUIRED: [&str; 14] = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"];

    #[test]
    fn ascii_with_aliases_and_trailing_face_element() {
        let mut props: Vec<(&str, &str)> = REQUIRED.iter().map(|n| ("float32", *n)).collect();
        props.push(("uint8", "label"));
        let mut text = header("ascii", 2, &props, "element face 1\nproperty list uchar int vertex_indices\n");
        text.push_str("1 2 3 0.5 0.5 0.5 0.0 -1 -2 -3 1 0 0 0 7\n");
        text.push_str("4 5 6 0.1 0.2 0.3 2.0 -1 -2 -3 1 0 0 0 200\n3 0 1 1\n");
        let cloud = read_ply_bytes(text.as_bytes()).unwrap();
        assert_eq!(cloud.len(), 2);
        assert_eq!(cloud.means[1], [4.0, 5.0, 6.0]);
        assert_eq!(cloud.sh[3..6], [0.1, 0.2, 0.3]);
        assert_eq!(cloud.passthrough[0].data, vec![7, 200]);
        // Without the face element, its values are left over after the declared vertices.
        let mut no_face = header("ascii", 2, &props, "");
        no_face.push_str(&text[text.find("end_header\n").unwrap() + 11..]);
        assert_err(no_face.as_bytes(), "but 4 more values follow them");
    }

    #[test]
    fn big_endian_and_double_known_properties() {
        let props: Vec<(&str, &str)> = REQUIRED.iter().map(|n| ("double", *n)).collect();
        let mut bytes = header("binary_big_endian", 1, &props, "").into_bytes();
        for i in 0..14 {
            bytes.extend_from_slice(&(i as f64 * 0.5).to_be_bytes());
        }
        let cloud = read_ply_bytes(&bytes).unwrap();
        assert_eq!(cloud.means[0], [0.0, 0.5, 1.0]);
        assert_eq!(cloud.rotations[0], [5.0, 5.5, 6.0, 6.5]);
    }

    fn assert_err(bytes: &[u8], needle: &str) {
        let (_dir, path) = temp_path(&format!("bad-{}", needle.replace(' ', "_")));
        std::fs::write(&path, bytes).unwrap();
        let err = read_ply(&path).unwrap_err().to_string();
        assert!(err.contains("cloud.ply"), "error does not name the file: {err}");
        assert!(err.contains(needle), "expected {needle:?} in {err}");
    }

    #[test]
    fn malformed_files_are_errors_naming_the_file() {
        let good = write_ply_bytes(&sample(4, 1, 0)).unwrap();
        // Truncated vertex data.
        assert_err(&good[..good.len() - 3], "file too short");
        // No end_header.
        let text = String::from_utf8_lossy(&good);
        let head_len = text.find("end_header").unwrap();
        assert_err(&good[..head_len], "no end_header");
        // Classic Mac line ends (CR alone) are named as such.
        let end = good.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let mut cr = good[..end].iter().map(|&b| if b == b'\n' { b'\r' } else { b }).collect::<Vec<u8>>();
        cr.extend_from_slice(&good[end..]);
        assert_err(&cr, "carriage return alone");
        // A huge count is rejected before any allocation.
        let huge = String::from_utf8_lossy(&good).replacen("element vertex 4", "element vertex 99999999999999", 1);
        assert_err(&huge.as_bytes()[..huge.find("end_header\n").unwrap() + 11], "file too short");
        // Missing required properties.
        let props: Vec<(&str, &str)> = REQUIRED.iter().filter(|n| **n != "scale_1").map(|n| ("float", *n)).collect();
        assert_err(header("binary_little_endian", 0, &props, "").as_bytes(), "missing required vertex properties: scale_1");
        // A list property in the vertex element.
        let mut h = header("binary_little_endian", 0, &REQUIRED.map(|n| ("float", n)), "");
        h = h.replace("end_header\n", "property list uchar int idx\nend_header\n");
        assert_err(h.as_bytes(), "is a list");
        // Not a PLY, wrong f_rest count.
        assert_err(b"hello\nend_header\n", "not a PLY");
        let mut props: Vec<(&str, &str)> = REQUIRED.map(|n| ("float", n)).to_vec();
        props.push(("float", "f_rest_0"));
        assert_err(header("binary_little_endian", 0, &props, "").as_bytes(), "f_rest");
        // Empty file.
        assert_err(b"", "no end_header");
        assert_err(b"", "empty");
        // Random bytes with carriage returns are not taken for a PLY with odd line ends.
        assert_err(b"\x89\x13\rzz\r\x00\x01end_header\r", "not a PLY");
        // A header that declares fewer vertices than the data holds (Gaussians would be
        // dropped silently); a final newline after the data is fine.
        let body = head_len + "end_header\n".len();
        let mut short_count = text[..body].replacen("element vertex 4", "element vertex 3", 1).into_bytes();
        short_count.extend_from_slice(&good[body..]);
        assert_err(&short_count, "1 more whole vertices");
        let mut newline = good.clone();
        newline.push(b'\n');
        assert_eq!(read_ply_bytes(&newline).unwrap().len(), 4);
    }
}
