//! PCD (Point Cloud Library) files: `DATA ascii`, `binary` and `binary_compressed` (LZF, fields
//! stored one after another). Fields read: `x y z`, `normal_x normal_y normal_z`, and colour as
//! `rgb`/`rgba` (packed 0x00RRGGBB in a 4-byte float or unsigned int); other fields are skipped.
//! `WIDTH`/`HEIGHT` give the organisation (ordered when HEIGHT > 1). The frame is read from a
//! `# frame NAME` comment (default `camera`).

use super::{lzf, IoError};
use cell_types::PointCloud;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DataKind {
    Ascii,
    Binary,
    BinaryCompressed,
}

#[derive(Clone, Debug)]
struct Field {
    name: String,
    size: usize,
    ty: char,
    count: usize,
}

impl Field {
    fn value(&self, b: &[u8]) -> f64 {
        match (self.ty, self.size) {
            ('F', 4) => f32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
            ('F', 8) => f64::from_le_bytes(b[..8].try_into().unwrap()),
            ('U', 1) => b[0] as f64,
            ('U', 2) => u16::from_le_bytes(b[..2].try_into().unwrap()) as f64,
            ('U', 4) => u32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
            ('U', 8) => u64::from_le_bytes(b[..8].try_into().unwrap()) as f64,
            ('I', 1) => b[0] as i8 as f64,
            ('I', 2) => i16::from_le_bytes(b[..2].try_into().unwrap()) as f64,
            ('I', 4) => i32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
            ('I', 8) => i64::from_le_bytes(b[..8].try_into().unwrap()) as f64,
            _ => f64::NAN,
        }
    }
    /// Packed colour bits of a 4-byte field.
    fn bits(b: &[u8]) -> u32 {
        u32::from_le_bytes(b[..4].try_into().unwrap())
    }
}

/// Read a PCD file.
pub fn read(path: impl AsRef<Path>) -> Result<PointCloud, IoError> {
    super::parse_file(path.as_ref(), parse)
}

/// Parse PCD bytes; the error names the line or what is inconsistent.
pub fn parse(bytes: &[u8]) -> Result<PointCloud, String> {
    let mut pos = 0usize;
    let mut n = 0usize;
    let mut names: Vec<String> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    let mut types: Vec<char> = Vec::new();
    let mut counts: Vec<usize> = Vec::new();
    let (mut width, mut height, mut npoints) = (None::<usize>, None::<usize>, None::<usize>);
    let mut frame = super::DEFAULT_FRAME.to_string();
    let data;
    loop {
        if pos >= bytes.len() {
            return Err("header has no DATA line".into());
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|k| pos + k)
            .unwrap_or(bytes.len());
        let line = String::from_utf8_lossy(&bytes[pos..end]).trim().to_string();
        pos = (end + 1).min(bytes.len());
        n += 1;
        if line.is_empty() {
            continue;
        }
        if let Some(c) = line.strip_prefix('#') {
            let t: Vec<&str> = c.split_whitespace().collect();
            if t.len() == 2 && t[0] == "frame" {
                frame = t[1].to_string();
            }
            continue;
        }
        let tok: Vec<&str> = line.split_whitespace().collect();
        let nums = |what: &str| -> Result<Vec<usize>, String> {
            tok[1..]
                .iter()
                .map(|t| {
                    t.parse::<usize>()
                        .map_err(|_| format!("line {n}: {what}: `{t}` is not a count"))
                })
                .collect()
        };
        let one = |what: &str| -> Result<usize, String> {
            nums(what)?
                .first()
                .copied()
                .ok_or(format!("line {n}: {what} has no value"))
        };
        match tok[0] {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => names = tok[1..].iter().map(|s| s.to_string()).collect(),
            "SIZE" => sizes = nums("SIZE")?,
            "TYPE" => {
                types = tok[1..]
                    .iter()
                    .map(|t| match *t {
                        "F" | "U" | "I" => Ok(t.chars().next().unwrap()),
                        _ => Err(format!("line {n}: TYPE `{t}` is not F, U or I")),
                    })
                    .collect::<Result<_, _>>()?
            }
            "COUNT" => counts = nums("COUNT")?,
            "WIDTH" => width = Some(one("WIDTH")?),
            "HEIGHT" => height = Some(one("HEIGHT")?),
            "POINTS" => npoints = Some(one("POINTS")?),
            "DATA" => {
                data = match tok.get(1).copied() {
                    Some("ascii") => DataKind::Ascii,
                    Some("binary") => DataKind::Binary,
                    Some("binary_compressed") => DataKind::BinaryCompressed,
                    other => return Err(format!("line {n}: unknown DATA kind {other:?}")),
                };
                break;
            }
            other => return Err(format!("line {n}: unknown header keyword `{other}`")),
        }
    }
    if names.is_empty() {
        return Err("header has no FIELDS".into());
    }
    if counts.is_empty() {
        counts = vec![1; names.len()];
    }
    if sizes.len() != names.len() || types.len() != names.len() || counts.len() != names.len() {
        return Err(format!(
            "header: {} FIELDS but {} SIZE, {} TYPE and {} COUNT values",
            names.len(),
            sizes.len(),
            types.len(),
            counts.len()
        ));
    }
    let fields: Vec<Field> = (0..names.len())
        .map(|i| Field {
            name: names[i].clone(),
            size: sizes[i],
            ty: types[i],
            count: counts[i],
        })
        .collect();
    for f in &fields {
        if !matches!(f.size, 1 | 2 | 4 | 8) || (f.ty == 'F' && !matches!(f.size, 4 | 8)) {
            return Err(format!(
                "field `{}`: SIZE {} with TYPE {} is not supported",
                f.name, f.size, f.ty
            ));
        }
    }
    let width = width.ok_or("header has no WIDTH")?;
    let height = height.unwrap_or(1);
    let npoints = npoints.unwrap_or(width * height);
    if width * height != npoints {
        return Err(format!(
            "WIDTH × HEIGHT = {width} × {height} = {} but POINTS {npoints}",
            width * height
        ));
    }
    let fi = |name: &str| fields.iter().position(|f| f.name == name);
    let (Some(ix), Some(iy), Some(iz)) = (fi("x"), fi("y"), fi("z")) else {
        return Err("FIELDS must include x, y and z".into());
    };
    let normals_idx = match (fi("normal_x"), fi("normal_y"), fi("normal_z")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let color_idx = fi("rgb").or(fi("rgba")).filter(|&i| fields[i].size == 4);
    // Value getter: point i, field f, element 0 → (value, raw bytes offset).
    let rec: usize = fields.iter().map(|f| f.size * f.count).sum();
    let body = &bytes[pos..];
    let mut points = Vec::with_capacity(npoints.min(1 << 26));
    let mut normals = normals_idx.map(|_| Vec::with_capacity(npoints.min(1 << 26)));
    let mut colors = color_idx.map(|_| Vec::with_capacity(npoints.min(1 << 26)));
    let unpack = |bits: u32| {
        [
            ((bits >> 16) & 0xff) as u8,
            ((bits >> 8) & 0xff) as u8,
            (bits & 0xff) as u8,
        ]
    };
    match data {
        DataKind::Ascii => {
            let text = std::str::from_utf8(body).map_err(|_| "ASCII data is not valid text")?;
            let mut lines = text
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty());
            let mut col_start = Vec::new();
            let mut c = 0;
            for f in &fields {
                col_start.push(c);
                c += f.count;
            }
            for i in 0..npoints {
                let (ln, line) = lines
                    .next()
                    .ok_or(format!("data ends after {i} of {npoints} points"))?;
                let ln = ln + n + 1;
                let toks: Vec<&str> = line.split_whitespace().collect();
                if toks.len() != c {
                    return Err(format!(
                        "line {ln}: {} values, the header declares {c}",
                        toks.len()
                    ));
                }
                let val = |f: usize| -> Result<f64, String> {
                    let t = toks[col_start[f]];
                    t.parse::<f64>().map_err(|_| {
                        format!("line {ln}: `{t}` is not a number ({})", fields[f].name)
                    })
                };
                points.push([val(ix)? as f32, val(iy)? as f32, val(iz)? as f32]);
                if let (Some(ns), Some([a, b, cc])) = (normals.as_mut(), normals_idx) {
                    ns.push([val(a)? as f32, val(b)? as f32, val(cc)? as f32]);
                }
                if let (Some(cs), Some(k)) = (colors.as_mut(), color_idx) {
                    let t = toks[col_start[k]];
                    let bits = if fields[k].ty == 'F' {
                        t.parse::<f32>()
                            .map(f32::to_bits)
                            .map_err(|_| format!("line {ln}: `{t}` is not a colour"))?
                    } else {
                        t.parse::<u32>()
                            .map_err(|_| format!("line {ln}: `{t}` is not a colour"))?
                    };
                    cs.push(unpack(bits));
                }
            }
        }
        DataKind::Binary | DataKind::BinaryCompressed => {
            // Offsets of field f of point i.
            let owned;
            let (buf, soa) = if data == DataKind::Binary {
                if body.len() < rec * npoints {
                    return Err(format!(
                        "truncated: binary data has {} bytes, {npoints} points of {rec} bytes need {}",
                        body.len(),
                        rec * npoints
                    ));
                }
                (body, false)
            } else {
                if body.len() < 8 {
                    return Err("binary_compressed data has no size header".into());
                }
                let csize = u32::from_le_bytes(body[0..4].try_into().unwrap()) as usize;
                let usize_ = u32::from_le_bytes(body[4..8].try_into().unwrap()) as usize;
                if usize_ != rec * npoints {
                    return Err(format!("binary_compressed: uncompressed size {usize_}, {npoints} points of {rec} bytes need {}", rec * npoints));
                }
                if body.len() < 8 + csize {
                    return Err(format!(
                        "truncated: binary_compressed declares {csize} compressed bytes, {} present",
                        body.len() - 8
                    ));
                }
                owned = lzf::decompress(&body[8..8 + csize], usize_)
                    .map_err(|e| format!("binary_compressed: {e}"))?;
                (&owned[..], true)
            };
            let mut aos_off = Vec::new();
            let mut soa_off = Vec::new();
            let (mut a, mut s) = (0, 0);
            for f in &fields {
                aos_off.push(a);
                soa_off.push(s);
                a += f.size * f.count;
                s += f.size * f.count * npoints;
            }
            let at = |i: usize, f: usize| -> &[u8] {
                let o = if soa {
                    soa_off[f] + i * fields[f].size * fields[f].count
                } else {
                    i * rec + aos_off[f]
                };
                &buf[o..o + fields[f].size]
            };
            for i in 0..npoints {
                points.push([
                    fields[ix].value(at(i, ix)) as f32,
                    fields[iy].value(at(i, iy)) as f32,
                    fields[iz].value(at(i, iz)) as f32,
                ]);
                if let (Some(ns), Some([a, b, c])) = (normals.as_mut(), normals_idx) {
                    ns.push([
                        fields[a].value(at(i, a)) as f32,
                        fields[b].value(at(i, b)) as f32,
                        fields[c].value(at(i, c)) as f32,
                    ]);
                }
                if let (Some(cs), Some(k)) = (colors.as_mut(), color_idx) {
                    cs.push(unpack(Field::bits(at(i, k))));
                }
            }
        }
    }
    Ok(PointCloud {
        points,
        normals,
        colors,
        width,
        height,
        frame,
    })
}

/// Encode a cloud as PCD (fields x y z, normal_x.. when present, rgb as U4 when present).
pub fn encode(cloud: &PointCloud, kind: DataKind) -> Result<Vec<u8>, String> {
    cloud.check()?;
    let mut names = vec!["x", "y", "z"];
    if cloud.normals.is_some() {
        names.extend(["normal_x", "normal_y", "normal_z"]);
    }
    let has_rgb = cloud.colors.is_some();
    let nf = names.len();
    let mut h = String::from("# .PCD v0.7 - Point Cloud Data file format\n");
    h += &format!("# frame {}\n", super::frame_name(cloud));
    h += "VERSION 0.7\n";
    h += &format!(
        "FIELDS {}{}\n",
        names.join(" "),
        if has_rgb { " rgb" } else { "" }
    );
    h += &format!("SIZE {}\n", vec!["4"; nf + has_rgb as usize].join(" "));
    h += &format!(
        "TYPE {}{}\n",
        vec!["F"; nf].join(" "),
        if has_rgb { " U" } else { "" }
    );
    h += &format!("COUNT {}\n", vec!["1"; nf + has_rgb as usize].join(" "));
    h += &format!(
        "WIDTH {}\nHEIGHT {}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}\n",
        cloud.width,
        cloud.height,
        cloud.len()
    );
    h += match kind {
        DataKind::Ascii => "DATA ascii\n",
        DataKind::Binary => "DATA binary\n",
        DataKind::BinaryCompressed => "DATA binary_compressed\n",
    };
    let mut out = h.into_bytes();
    let np = cloud.len();
    let value = |i: usize, f: usize| -> f32 {
        if f < 3 {
            cloud.points[i][f]
        } else {
            cloud.normals.as_ref().unwrap()[i][f - 3]
        }
    };
    let rgb = |i: usize| -> u32 {
        let c = cloud.colors.as_ref().unwrap()[i];
        (c[0] as u32) << 16 | (c[1] as u32) << 8 | c[2] as u32
    };
    match kind {
        DataKind::Ascii => {
            for i in 0..np {
                let mut s: Vec<String> = (0..nf).map(|f| value(i, f).to_string()).collect();
                if has_rgb {
                    s.push(rgb(i).to_string());
                }
                out.extend_from_slice(s.join(" ").as_bytes());
                out.push(b'\n');
            }
        }
        DataKind::Binary => {
            for i in 0..np {
                for f in 0..nf {
                    out.extend_from_slice(&value(i, f).to_le_bytes());
                }
                if has_rgb {
                    out.extend_from_slice(&rgb(i).to_le_bytes());
                }
            }
        }
        DataKind::BinaryCompressed => {
            let mut raw = Vec::with_capacity(np * 4 * (nf + 1));
            for f in 0..nf {
                for i in 0..np {
                    raw.extend_from_slice(&value(i, f).to_le_bytes());
                }
            }
            if has_rgb {
                for i in 0..np {
                    raw.extend_from_slice(&rgb(i).to_le_bytes());
                }
            }
            let c = lzf::compress(&raw);
            out.extend_from_slice(&(c.len() as u32).to_le_bytes());
            out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
            out.extend_from_slice(&c);
        }
    }
    Ok(out)
}

/// Write a PCD file.
pub fn write(path: impl AsRef<Path>, cloud: &PointCloud, kind: DataKind) -> Result<(), IoError> {
    super::write_file(path.as_ref(), encode(cloud, kind))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// PCL's binary layout: little-endian f32 fields in FIELDS order, `rgb` packed 0x00RRGGBB.
    #[test]
    fn binary_byte_layout() {
        let cloud = PointCloud {
            points: vec![[1.0, f32::NAN, -2.5]],
            normals: Some(vec![[0.0, 0.0, 1.0]]),
            colors: Some(vec![[0x12, 0x34, 0x56]]),
            width: 1,
            height: 1,
            frame: "camera".into(),
        };
        let b = encode(&cloud, DataKind::Binary).unwrap();
        let header = "# .PCD v0.7 - Point Cloud Data file format\n# frame camera\nVERSION 0.7\n\
            FIELDS x y z normal_x normal_y normal_z rgb\nSIZE 4 4 4 4 4 4 4\nTYPE F F F F F F U\n\
            COUNT 1 1 1 1 1 1 1\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA binary\n";
        assert_eq!(&b[..header.len()], header.as_bytes());
        let data = &b[header.len()..];
        assert_eq!(data.len(), 28);
        assert_eq!(&data[0..4], &1.0f32.to_le_bytes());
        assert_eq!(&data[4..8], &f32::NAN.to_le_bytes());
        assert_eq!(&data[20..24], &1.0f32.to_le_bytes());
        assert_eq!(&data[24..28], &[0x56, 0x34, 0x12, 0x00]);
        // without normals and colours: x y z only
        let plain = PointCloud::unordered(vec![[0.0; 3]; 2], "camera");
        let b = encode(&plain, DataKind::Binary).unwrap();
        let text = String::from_utf8_lossy(&b);
        assert!(text.contains("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"));
        assert!(text.contains("WIDTH 2\nHEIGHT 1\n"));
    }
}
