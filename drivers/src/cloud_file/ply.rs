//! PLY point clouds and meshes: ASCII, binary little- and big-endian; vertex positions, normals
//! (`nx ny nz`), colours (`red green blue`, 8-bit or float 0..1), faces (`vertex_indices` or
//! `vertex_index` lists; polygons are fan-triangulated).
//!
//! Conventions of this project for what PLY has no standard for:
//! - ordered clouds: header lines `obj_info width W` and `obj_info height H` (or the same as
//!   `comment` lines); then the vertex count must be W·H, row-major, NaN coordinates for pixels
//!   without a point. Without them a cloud is unordered (height 1).
//! - the frame: a header line `comment frame NAME` (default `camera`).

use super::IoError;
use cell_types::PointCloud;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// A PLY file's content: the vertices as a cloud and the faces (triangles), if any.
#[derive(Clone, Debug, PartialEq)]
pub struct PlyData {
    pub cloud: PointCloud,
    pub faces: Vec<[u32; 3]>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
    fn read(self, b: &[u8], le: bool) -> f64 {
        macro_rules! rd {
            ($t:ty, $n:expr) => {{
                let a: [u8; $n] = b[..$n].try_into().unwrap();
                (if le {
                    <$t>::from_le_bytes(a)
                } else {
                    <$t>::from_be_bytes(a)
                }) as f64
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => rd!(i16, 2),
            Scalar::U16 => rd!(u16, 2),
            Scalar::I32 => rd!(i32, 4),
            Scalar::U32 => rd!(u32, 4),
            Scalar::F32 => rd!(f32, 4),
            Scalar::F64 => rd!(f64, 8),
        }
    }
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    ty: Scalar,
    /// For a list property: the count type.
    list: Option<Scalar>,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

/// Read a PLY file.
pub fn read(path: impl AsRef<Path>) -> Result<PlyData, IoError> {
    super::parse_file(path.as_ref(), parse)
}

/// Parse PLY bytes; the error is a message naming the line or byte.
pub fn parse(bytes: &[u8]) -> Result<PlyData, String> {
    // Header: lines up to and including `end_header`.
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut next_line = |pos: &mut usize| -> Option<String> {
        if *pos >= bytes.len() {
            return None;
        }
        let end = bytes[*pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|k| *pos + k)
            .unwrap_or(bytes.len());
        let s = String::from_utf8_lossy(&bytes[*pos..end])
            .trim_end_matches('\r')
            .to_string();
        *pos = (end + 1).min(bytes.len());
        line_no += 1;
        Some(s)
    };
    let first = next_line(&mut pos).ok_or("empty file")?;
    if first.trim() != "ply" {
        return Err("line 1: not a PLY file (first line must be `ply`)".into());
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut width: Option<usize> = None;
    let mut height: Option<usize> = None;
    let mut frame = super::DEFAULT_FRAME.to_string();
    let mut n = 1usize;
    loop {
        let line = next_line(&mut pos).ok_or("header has no `end_header` line")?;
        n += 1;
        let tok: Vec<&str> = line.split_whitespace().collect();
        match tok.first().copied() {
            None => {}
            Some("format") => {
                format = Some(match tok.get(1).copied() {
                    Some("ascii") => Format::Ascii,
                    Some("binary_little_endian") => Format::BinaryLittleEndian,
                    Some("binary_big_endian") => Format::BinaryBigEndian,
                    other => return Err(format!("line {n}: unknown format {other:?}")),
                });
            }
            Some("comment") | Some("obj_info") => match (tok.get(1).copied(), tok.get(2)) {
                (Some("width"), Some(v)) => {
                    width = Some(
                        v.parse()
                            .map_err(|_| format!("line {n}: width `{v}` is not a count"))?,
                    )
                }
                (Some("height"), Some(v)) => {
                    height = Some(
                        v.parse()
                            .map_err(|_| format!("line {n}: height `{v}` is not a count"))?,
                    )
                }
                (Some("frame"), Some(v)) => frame = v.to_string(),
                _ => {}
            },
            Some("element") => {
                if tok.len() != 3 {
                    return Err(format!("line {n}: expected `element NAME COUNT`"));
                }
                let count = tok[2]
                    .parse()
                    .map_err(|_| format!("line {n}: element count `{}` is not a count", tok[2]))?;
                elements.push(Element {
                    name: tok[1].to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let el = elements
                    .last_mut()
                    .ok_or(format!("line {n}: property before any element"))?;
                let prop = if tok.get(1) == Some(&"list") {
                    if tok.len() != 5 {
                        return Err(format!(
                            "line {n}: expected `property list COUNT_TYPE ITEM_TYPE NAME`"
                        ));
                    }
                    let ct = Scalar::parse(tok[2])
                        .ok_or(format!("line {n}: unknown type `{}`", tok[2]))?;
                    let it = Scalar::parse(tok[3])
                        .ok_or(format!("line {n}: unknown type `{}`", tok[3]))?;
                    Property {
                        name: tok[4].to_string(),
                        ty: it,
                        list: Some(ct),
                    }
                } else {
                    if tok.len() != 3 {
                        return Err(format!("line {n}: expected `property TYPE NAME`"));
                    }
                    let t = Scalar::parse(tok[1])
                        .ok_or(format!("line {n}: unknown type `{}`", tok[1]))?;
                    Property {
                        name: tok[2].to_string(),
                        ty: t,
                        list: None,
                    }
                };
                el.props.push(prop);
            }
            Some("end_header") => break,
            Some(other) => return Err(format!("line {n}: unknown header keyword `{other}`")),
        }
    }
    let format = format.ok_or("header has no `format` line")?;
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or("header declares no `vertex` element")?;
    let vprops = &elements[vi].props;
    let find = |name: &str| {
        vprops
            .iter()
            .position(|p| p.name == name && p.list.is_none())
    };
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err("vertex element needs float properties x, y and z".into());
    };
    let normal_idx = match (find("nx"), find("ny"), find("nz")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let color_idx = match (find("red"), find("green"), find("blue")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let nverts = elements[vi].count;
    let mut points = Vec::with_capacity(nverts.min(1 << 26));
    let mut normals = normal_idx.map(|_| Vec::with_capacity(nverts.min(1 << 26)));
    let mut colors = color_idx.map(|_| Vec::with_capacity(nverts.min(1 << 26)));
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let color_of = |v: f64, ty: Scalar| -> u8 {
        let v = if ty.is_float() { v * 255.0 } else { v };
        v.round().clamp(0.0, 255.0) as u8
    };

    // Body reader: yields element records as Vec<Vec<f64>> (one Vec per property).
    let body = &bytes[pos..];
    let mut ascii_lines = if format == Format::Ascii {
        Some(
            std::str::from_utf8(body)
                .map_err(|_| "ASCII body is not valid text".to_string())?
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty()),
        )
    } else {
        None
    };
    let le = format == Format::BinaryLittleEndian;
    let mut off = 0usize;
    let header_lines = n;
    let mut record: Vec<Vec<f64>> = Vec::new();
    for el in &elements {
        for idx in 0..el.count {
            record.clear();
            if let Some(lines) = ascii_lines.as_mut() {
                let Some((ln, line)) = lines.next() else {
                    return Err(format!(
                        "file ends before {} {} of {} (ASCII body too short)",
                        el.name, idx, el.count
                    ));
                };
                let ln = ln + header_lines + 1;
                let mut toks = line.split_whitespace();
                let mut next = |what: &str| -> Result<f64, String> {
                    let t = toks.next().ok_or(format!(
                        "line {ln}: {} {idx}: missing value for `{what}`",
                        el.name
                    ))?;
                    t.parse::<f64>().map_err(|_| {
                        format!(
                            "line {ln}: {} {idx}: `{t}` is not a number ({what})",
                            el.name
                        )
                    })
                };
                for p in &el.props {
                    if p.list.is_some() {
                        let c = next(&p.name)?;
                        if !(c >= 0.0 && c.fract() == 0.0 && c < 1e6) {
                            return Err(format!(
                                "line {ln}: {} {idx}: bad list length {c}",
                                el.name
                            ));
                        }
                        let mut v = Vec::with_capacity(c as usize);
                        for _ in 0..c as usize {
                            v.push(next(&p.name)?);
                        }
                        record.push(v);
                    } else {
                        record.push(vec![next(&p.name)?]);
                    }
                }
                if toks.next().is_some() {
                    return Err(format!(
                        "line {ln}: {} {idx}: more values than the header declares",
                        el.name
                    ));
                }
            } else {
                for p in &el.props {
                    let mut take = |ty: Scalar| -> Result<f64, String> {
                        if off + ty.size() > body.len() {
                            return Err(format!(
                                "file ends inside {} {idx} of {} (binary body too short: {} bytes)",
                                el.name,
                                el.count,
                                body.len()
                            ));
                        }
                        let v = ty.read(&body[off..], le);
                        off += ty.size();
                        Ok(v)
                    };
                    if let Some(ct) = p.list {
                        let c = take(ct)?;
                        if !(0.0..1e6).contains(&c) {
                            return Err(format!("{} {idx}: bad list length {c}", el.name));
                        }
                        let mut v = Vec::with_capacity(c as usize);
                        for _ in 0..c as usize {
                            v.push(take(p.ty)?);
                        }
                        record.push(v);
                    } else {
                        record.push(vec![take(p.ty)?]);
                    }
                }
            }
            if el.name == "vertex" {
                points.push([
                    record[ix][0] as f32,
                    record[iy][0] as f32,
                    record[iz][0] as f32,
                ]);
                if let (Some(ns), Some([a, b, c])) = (normals.as_mut(), normal_idx) {
                    ns.push([
                        record[a][0] as f32,
                        record[b][0] as f32,
                        record[c][0] as f32,
                    ]);
                }
                if let (Some(cs), Some([a, b, c])) = (colors.as_mut(), color_idx) {
                    let pr = &el.props;
                    cs.push([
                        color_of(record[a][0], pr[a].ty),
                        color_of(record[b][0], pr[b].ty),
                        color_of(record[c][0], pr[c].ty),
                    ]);
                }
            } else if el.name == "face" {
                let Some(fi) = el.props.iter().position(|p| {
                    p.list.is_some() && (p.name == "vertex_indices" || p.name == "vertex_index")
                }) else {
                    continue;
                };
                let ids = &record[fi];
                if ids.len() < 3 {
                    return Err(format!(
                        "face {idx}: {} vertices (at least 3 needed)",
                        ids.len()
                    ));
                }
                for &v in ids {
                    if !(v >= 0.0 && (v as usize) < nverts && v.fract() == 0.0) {
                        return Err(format!("face {idx}: vertex index {v} out of range (there are {nverts} vertices)"));
                    }
                }
                for k in 1..ids.len() - 1 {
                    faces.push([ids[0] as u32, ids[k] as u32, ids[k + 1] as u32]);
                }
            }
        }
    }
    if format != Format::Ascii && off != body.len() {
        return Err(format!(
            "{} bytes after the last element (header and body disagree)",
            body.len() - off
        ));
    }
    let (w, h) = match (width, height) {
        (Some(w), Some(h)) if h > 1 || w != points.len() => {
            if w * h != points.len() {
                return Err(format!(
                    "ordered cloud: width × height = {w} × {h} = {} but {} vertices",
                    w * h,
                    points.len()
                ));
            }
            (w, h)
        }
        (None, Some(h)) if h > 1 => return Err("ordered cloud: height given without width".into()),
        (Some(w), None) if w != points.len() => {
            return Err(format!(
                "width {w} given without height does not match {} vertices",
                points.len()
            ))
        }
        _ => (points.len(), 1),
    };
    let cloud = PointCloud {
        points,
        normals,
        colors,
        width: w,
        height: h,
        frame,
    };
    Ok(PlyData { cloud, faces })
}

/// Encode a cloud (and optional triangles) as PLY.
pub fn encode(
    cloud: &PointCloud,
    faces: Option<&[[u32; 3]]>,
    format: Format,
) -> Result<Vec<u8>, String> {
    cloud.check()?;
    let mut h = String::from("ply\n");
    h += match format {
        Format::Ascii => "format ascii 1.0\n",
        Format::BinaryLittleEndian => "format binary_little_endian 1.0\n",
        Format::BinaryBigEndian => "format binary_big_endian 1.0\n",
    };
    h += "comment written by cell (https://example.invalid/cell)\n";
    h += &format!("comment frame {}\n", super::frame_name(cloud));
    if cloud.height > 1 {
        h += &format!(
            "obj_info width {}\nobj_info height {}\n",
            cloud.width, cloud.height
        );
    }
    h += &format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        cloud.len()
    );
    if cloud.normals.is_some() {
        h += "property float nx\nproperty float ny\nproperty float nz\n";
    }
    if cloud.colors.is_some() {
        h += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
    }
    let faces = faces.unwrap_or(&[]);
    if !faces.is_empty() {
        h += &format!(
            "element face {}\nproperty list uchar int vertex_indices\n",
            faces.len()
        );
    }
    h += "end_header\n";
    let mut out = h.into_bytes();
    let put_f = |out: &mut Vec<u8>, v: f32| match format {
        Format::BinaryLittleEndian => out.extend_from_slice(&v.to_le_bytes()),
        Format::BinaryBigEndian => out.extend_from_slice(&v.to_be_bytes()),
        Format::Ascii => unreachable!(),
    };
    for i in 0..cloud.len() {
        let p = cloud.points[i];
        if format == Format::Ascii {
            let mut s = format!("{} {} {}", p[0], p[1], p[2]);
            if let Some(n) = &cloud.normals {
                s += &format!(" {} {} {}", n[i][0], n[i][1], n[i][2]);
            }
            if let Some(c) = &cloud.colors {
                s += &format!(" {} {} {}", c[i][0], c[i][1], c[i][2]);
            }
            s.push('\n');
            out.extend_from_slice(s.as_bytes());
        } else {
            for v in p {
                put_f(&mut out, v);
            }
            if let Some(n) = &cloud.normals {
                for v in n[i] {
                    put_f(&mut out, v);
                }
            }
            if let Some(c) = &cloud.colors {
                out.extend_from_slice(&c[i]);
            }
        }
    }
    for (k, f) in faces.iter().enumerate() {
        if f.iter().any(|&v| v as usize >= cloud.len()) {
            return Err(format!(
                "face {k} {f:?} indexes past the {} vertices",
                cloud.len()
            ));
        }
        match format {
            Format::Ascii => {
                out.extend_from_slice(format!("3 {} {} {}\n", f[0], f[1], f[2]).as_bytes())
            }
            _ => {
                out.push(3);
                for &v in f {
                    let v = v as i32;
                    out.extend_from_slice(&if format == Format::BinaryLittleEndian {
                        v.to_le_bytes()
                    } else {
                        v.to_be_bytes()
                    });
                }
            }
        }
    }
    Ok(out)
}

/// Write a cloud (and optional triangles) as a PLY file.
pub fn write(
    path: impl AsRef<Path>,
    cloud: &PointCloud,
    faces: Option<&[[u32; 3]]>,
    format: Format,
) -> Result<(), IoError> {
    super::write_file(path.as_ref(), encode(cloud, faces, format))
}
