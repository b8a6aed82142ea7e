//! COLLADA `.dae` meshes: `<triangles>`, `<polylist>`, `<polygons>`, `<trifans>` and
//! `<tristrips>` under `library_geometries`, instanced through the scene's `visual_scene` nodes
//! (with their `matrix`/`translate`/`rotate`/`scale` transforms, `instance_node` and skinned
//! `instance_controller`), scaled to metres by `asset/unit@meter` and turned to z-up by
//! `asset/up_axis`. Without a visual scene every geometry is taken once, untransformed.

use super::{MeshError, TriMesh};
use nalgebra::{Matrix4, Unit, Vector3};
use roxmltree::{Document, Node};
use std::collections::HashMap;
use std::path::Path;

/// Instancing deeper than this is treated as a cycle.
const MAX_DEPTH: usize = 64;

struct Ctx<'a, 'input> {
    path: &'a Path,
    doc: &'a Document<'input>,
    ids: HashMap<&'a str, Node<'a, 'input>>,
    cache: HashMap<&'a str, TriMesh>,
}

impl<'a, 'input> Ctx<'a, 'input> {
    fn err(&self, node: Node, message: impl std::fmt::Display) -> MeshError {
        let pos = self.doc.text_pos_at(node.range().start);
        MeshError::format(
            self.path,
            format!("line {}: <{}>: {message}", pos.row, node.tag_name().name()),
        )
    }

    fn lookup(&self, from: Node, url: &str) -> Result<Node<'a, 'input>, MeshError> {
        let id = url.strip_prefix('#').ok_or_else(|| {
            self.err(
                from,
                format!("reference `{url}` is not a local `#id` reference"),
            )
        })?;
        self.ids
            .get(id)
            .copied()
            .ok_or_else(|| self.err(from, format!("reference `{url}` names no element")))
    }

    fn floats(&self, node: Node) -> Result<Vec<f64>, MeshError> {
        node.text()
            .unwrap_or("")
            .split_whitespace()
            .map(|w| {
                w.parse::<f64>()
                    .map_err(|_| self.err(node, format!("bad number `{w}`")))
            })
            .collect()
    }

    fn ints(&self, node: Node) -> Result<Vec<usize>, MeshError> {
        node.text()
            .unwrap_or("")
            .split_whitespace()
            .map(|w| {
                w.parse::<usize>()
                    .map_err(|_| self.err(node, format!("bad index `{w}`")))
            })
            .collect()
    }

    fn node_transform(&self, n: Node) -> Result<Matrix4<f64>, MeshError> {
        let mut m: Matrix4<f64> = Matrix4::identity();
        for c in n.children().filter(Node::is_element) {
            let want = |k: usize, v: &[f64]| -> Result<(), MeshError> {
                if v.len() == k {
                    Ok(())
                } else {
                    Err(self.err(c, format!("expected {k} numbers, got {}", v.len())))
                }
            };
            let t = match c.tag_name().name() {
                "matrix" => {
                    let v = self.floats(c)?;
                    want(16, &v)?;
                    Matrix4::from_row_slice(&v)
                }
                "translate" => {
                    let v = self.floats(c)?;
                    want(3, &v)?;
                    Matrix4::new_translation(&Vector3::new(v[0], v[1], v[2]))
                }
                "scale" => {
                    let v = self.floats(c)?;
                    want(3, &v)?;
                    Matrix4::new_nonuniform_scaling(&Vector3::new(v[0], v[1], v[2]))
                }
                "rotate" => {
                    let v = self.floats(c)?;
                    want(4, &v)?;
                    let axis = Vector3::new(v[0], v[1], v[2]);
                    if axis.norm() == 0.0 {
                        if v[3] == 0.0 {
                            continue;
                        }
                        return Err(self.err(c, "rotation axis is zero"));
                    }
                    nalgebra::Rotation3::from_axis_angle(
                        &Unit::new_normalize(axis),
                        v[3].to_radians(),
                    )
                    .to_homogeneous()
                }
                "lookat" | "skew" => {
                    return Err(self.err(c, "this node transform is not supported"));
                }
                _ => continue,
            };
            m *= t;
        }
        if m.iter().any(|x| !x.is_finite()) {
            return Err(self.err(n, "node transform is not finite"));
        }
        Ok(m)
    }

    fn walk(
        &mut self,
        n: Node<'a, 'input>,
        parent: &Matrix4<f64>,
        depth: usize,
        out: &mut TriMesh,
    ) -> Result<(), MeshError> {
        if depth > MAX_DEPTH {
            return Err(self.err(
                n,
                "node instancing nested too deep (a cycle of instance_node?)",
            ));
        }
        let m = parent * self.node_transform(n)?;
        for c in n.children().filter(Node::is_element) {
            match c.tag_name().name() {
                "node" => self.walk(c, &m, depth + 1, out)?,
                "instance_node" => {
                    let url = c.attribute("url").unwrap_or("");
                    let target = self.lookup(c, url)?;
                    self.walk(target, &m, depth + 1, out)?;
                }
                "instance_geometry" => {
                    let url = c.attribute("url").unwrap_or("");
                    let g = self.lookup(c, url)?;
                    self.instance(g, &m, out)?;
                }
                "instance_controller" => {
                    let url = c.attribute("url").unwrap_or("");
                    let ctrl = self.lookup(c, url)?;
                    let Some(skin) = ctrl.children().find(|k| k.tag_name().name() == "skin") else {
                        return Err(self.err(ctrl, "controller without <skin> is not supported"));
                    };
                    let src = skin.attribute("source").unwrap_or("");
                    let g = self.lookup(skin, src)?;
                    self.instance(g, &m, out)?;
                }
                _ => {}
            }
        }
        Ok(())
    }

    fn instance(
        &mut self,
        g: Node<'a, 'input>,
        m: &Matrix4<f64>,
        out: &mut TriMesh,
    ) -> Result<(), MeshError> {
        if g.tag_name().name() != "geometry" {
            return Err(self.err(
                g,
                "instance_geometry refers to something that is not a <geometry>",
            ));
        }
        let id = g.attribute("id").unwrap_or("");
        if !self.cache.contains_key(id) {
            let mesh = self.geometry(g)?;
            self.cache.insert(id, mesh);
        }
        out.merge(&self.cache[id].transformed_affine(m));
        Ok(())
    }

    /// Positions of a `<source>` (x, y, z of every accessor element).
    fn positions(&self, src: Node) -> Result<Vec<[f64; 3]>, MeshError> {
        let arr = src
            .children()
            .find(|c| c.tag_name().name() == "float_array")
            .ok_or_else(|| self.err(src, "position source has no <float_array>"))?;
        let data = self.floats(arr)?;
        let accessor = src
            .descendants()
            .find(|c| c.tag_name().name() == "accessor");
        let stride = accessor
            .and_then(|a| a.attribute("stride"))
            .map_or(Ok(3), |s| {
                s.parse::<usize>()
                    .map_err(|_| self.err(src, format!("bad accessor stride `{s}`")))
            })?;
        let offset = accessor
            .and_then(|a| a.attribute("offset"))
            .map_or(Ok(0), |s| {
                s.parse::<usize>()
                    .map_err(|_| self.err(src, format!("bad accessor offset `{s}`")))
            })?;
        if stride < 3 {
            return Err(self.err(src, format!("position stride {stride} is less than 3")));
        }
        let count = accessor
            .and_then(|a| a.attribute("count"))
            .and_then(|s| s.parse::<usize>().ok())
            .unwrap_or((data.len().saturating_sub(offset)) / stride);
        if offset + count * stride > data.len() + (stride - 3) {
            return Err(self.err(
                arr,
                format!("accessor needs {count} positions of stride {stride} but the array has {} numbers", data.len()),
            ));
        }
        let mut out = Vec::with_capacity(count);
        for i in 0..count {
            let k = offset + i * stride;
            let p = [data[k], data[k + 1], data[k + 2]];
            if p.iter().any(|c| !c.is_finite()) {
                return Err(self.err(arr, format!("position {i} is not finite: {p:?}")));
            }
            out.push(p);
        }
        Ok(out)
    }

    fn geometry(&self, g: Node<'a, 'input>) -> Result<TriMesh, MeshError> {
        let mesh = g
            .children()
            .find(|c| c.tag_name().name() == "mesh")
            .ok_or_else(|| {
                self.err(
                    g,
                    "geometry has no <mesh> (only polygon meshes are supported)",
                )
            })?;
        let mut out = TriMesh::default();
        // Position source id -> index of its first vertex in `out`, and its length.
        let mut bases: HashMap<String, (u32, usize)> = HashMap::new();
        for prim in mesh.children().filter(Node::is_element) {
            let kind = prim.tag_name().name();
            if !matches!(
                kind,
                "triangles" | "polylist" | "polygons" | "trifans" | "tristrips"
            ) {
                continue;
            }
            let inputs: Vec<Node> = prim
                .children()
                .filter(|c| c.tag_name().name() == "input")
                .collect();
            let mut stride = 1;
            let mut pos_input = None;
            for i in &inputs {
                let off = i.attribute("offset").unwrap_or("0");
                let off = off
                    .parse::<usize>()
                    .map_err(|_| self.err(*i, format!("bad offset `{off}`")))?;
                stride = stride.max(off + 1);
                if matches!(i.attribute("semantic"), Some("VERTEX") | Some("POSITION"))
                    && pos_input.is_none()
                {
                    pos_input = Some((*i, off));
                }
            }
            let Some((input, pos_off)) = pos_input else {
                return Err(self.err(prim, "primitive has no VERTEX input"));
            };
            let src_url = input.attribute("source").unwrap_or("");
            let mut src = self.lookup(input, src_url)?;
            if src.tag_name().name() == "vertices" {
                let p = src
                    .children()
                    .find(|c| {
                        c.tag_name().name() == "input"
                            && c.attribute("semantic") == Some("POSITION")
                    })
                    .ok_or_else(|| self.err(src, "<vertices> has no POSITION input"))?;
                src = self.lookup(p, p.attribute("source").unwrap_or(""))?;
            }
            let key = src.attribute("id").unwrap_or("").to_string();
            let (base, n) = match bases.get(&key) {
                Some(b) => *b,
                None => {
                    let pts = self.positions(src)?;
                    let b = (out.vertices.len() as u32, pts.len());
                    out.vertices.extend(pts);
                    bases.insert(key, b);
                    b
                }
            };
            // Polygons as lists of position indices.
            let mut polys: Vec<(Vec<usize>, Node)> = Vec::new();
            let ps: Vec<Node> = prim
                .children()
                .flat_map(|c| {
                    if c.tag_name().name() == "ph" {
                        c.children()
                            .filter(|k| k.tag_name().name() == "p")
                            .collect::<Vec<_>>()
                    } else if c.tag_name().name() == "p" {
                        vec![c]
                    } else {
                        vec![]
                    }
                })
                .collect();
            let pick = |p: Node, all: &[usize]| -> Result<Vec<usize>, MeshError> {
                if !all.len().is_multiple_of(stride) {
                    return Err(self.err(
                        p,
                        format!(
                            "{} indices is not a multiple of the input stride {stride}",
                            all.len()
                        ),
                    ));
                }
                Ok(all.chunks_exact(stride).map(|c| c[pos_off]).collect())
            };
            match kind {
                "triangles" => {
                    for p in &ps {
                        let idx = pick(*p, &self.ints(*p)?)?;
                        if !idx.len().is_multiple_of(3) {
                            return Err(self.err(
                                *p,
                                format!("{} vertices is not a multiple of 3", idx.len()),
                            ));
                        }
                        for t in idx.chunks_exact(3) {
                            polys.push((t.to_vec(), *p));
                        }
                    }
                }
                "polylist" => {
                    let vc = prim
                        .children()
                        .find(|c| c.tag_name().name() == "vcount")
                        .ok_or_else(|| self.err(prim, "polylist has no <vcount>"))?;
                    let counts = self.ints(vc)?;
                    let Some(p) = ps.first() else { continue };
                    let idx = pick(*p, &self.ints(*p)?)?;
                    let total: usize = counts.iter().sum();
                    if total != idx.len() {
                        return Err(self.err(
                            *p,
                            format!(
                                "<vcount> sums to {total} vertices but <p> has {}",
                                idx.len()
                            ),
                        ));
                    }
                    let mut k = 0;
                    for c in counts {
                        polys.push((idx[k..k + c].to_vec(), *p));
                        k += c;
                    }
                }
                "polygons" | "trifans" => {
                    for p in &ps {
                        polys.push((pick(*p, &self.ints(*p)?)?, *p));
                    }
                }
                _ => {
                    // tristrips: alternate the winding.
                    for p in &ps {
                        let idx = pick(*p, &self.ints(*p)?)?;
                        for k in 2..idx.len() {
                            let t = if k % 2 == 0 {
                                vec![idx[k - 2], idx[k - 1], idx[k]]
                            } else {
                                vec![idx[k - 1], idx[k - 2], idx[k]]
                            };
                            polys.push((t, *p));
                        }
                    }
                }
            }
            for (poly, p) in polys {
                if let Some(&bad) = poly.iter().find(|&&i| i >= n) {
                    return Err(self.err(
                        p,
                        format!("vertex index {bad} out of range (the source has {n} positions)"),
                    ));
                }
                for k in 1..poly.len().saturating_sub(1) {
                    out.triangles.push([
                        base + poly[0] as u32,
                        base + poly[k] as u32,
                        base + poly[k + 1] as u32,
                    ]);
                }
            }
        }
        Ok(out)
    }
}

fn child<'a, 'i>(n: Node<'a, 'i>, name: &str) -> Option<Node<'a, 'i>> {
    n.children().find(|c| c.tag_name().name() == name)
}

pub(super) fn parse(path: &Path, bytes: &[u8]) -> Result<TriMesh, MeshError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| MeshError::format(path, format!("COLLADA file is not valid UTF-8 ({e})")))?;
    let doc =
        Document::parse(text).map_err(|e| MeshError::format(path, format!("invalid XML: {e}")))?;
    let root = doc.root_element();
    if root.tag_name().name() != "COLLADA" {
        return Err(MeshError::format(
            path,
            format!(
                "not a COLLADA document: root element is <{}>",
                root.tag_name().name()
            ),
        ));
    }
    let mut ids = HashMap::new();
    for n in doc.descendants().filter(Node::is_element) {
        if let Some(id) = n.attribute("id") {
            ids.entry(id).or_insert(n);
        }
    }
    let mut ctx = Ctx {
        path,
        doc: &doc,
        ids,
        cache: HashMap::new(),
    };

    let asset = child(root, "asset");
    let meter = match asset
        .and_then(|a| child(a, "unit"))
        .and_then(|u| u.attribute("meter").map(|m| (u, m)))
    {
        Some((u, m)) => match m.parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 => v,
            _ => return Err(ctx.err(u, format!("bad unit meter=\"{m}\""))),
        },
        None => 1.0,
    };
    let up = asset.and_then(|a| child(a, "up_axis"));
    #[rustfmt::skip]
    let up_m = match up.and_then(|u| u.text()).map(str::trim).unwrap_or("Y_UP") {
        // The rotation that takes the file's up axis to +z.
        "Z_UP" => Matrix4::identity(),
        "Y_UP" => Matrix4::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        "X_UP" => Matrix4::new(0.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        other => return Err(ctx.err(up.expect("text came from the element"), format!("unknown up_axis `{other}`"))),
    };
    let top = up_m * Matrix4::new_scaling(meter);

    let scene = child(root, "scene")
        .and_then(|s| child(s, "instance_visual_scene"))
        .map(|ivs| ctx.lookup(ivs, ivs.attribute("url").unwrap_or("")))
        .transpose()?
        .or_else(|| child(root, "library_visual_scenes").and_then(|l| child(l, "visual_scene")));
    let mut out = TriMesh::default();
    match scene {
        Some(vs) => {
            for n in vs.children().filter(|c| c.tag_name().name() == "node") {
                ctx.walk(n, &top, 0, &mut out)?;
            }
        }
        None => {
            let geoms: Vec<Node> = child(root, "library_geometries")
                .map(|l| {
                    l.children()
                        .filter(|c| c.tag_name().name() == "geometry")
                        .collect()
                })
                .unwrap_or_default();
            for g in geoms {
                ctx.instance(g, &top, &mut out)?;
            }
        }
    }
    Ok(out)
}
