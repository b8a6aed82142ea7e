//! Checkerboard inner-corner detection with sub-pixel refinement.
//!
//! 1. Saddle response `I_xy² − I_xx·I_yy` of the Gaussian-smoothed image, non-maximum suppression.
//! 2. Each candidate is verified on two rings around it: a checkerboard corner shows exactly four
//!    alternating dark/bright sectors, point-symmetric about the centre, with enough contrast.
//! 3. The grid is grown from seeds: the next corner is predicted by extrapolating along grid lines
//!    (quadratic, which follows perspective) or by parallelogram completion, and the nearest
//!    candidate within a fraction of the local spacing is taken.
//! 4. The grid must be complete and exactly COLS × ROWS (either way round): partial boards and
//!    boards of another size are refused with the size that was found.
//! 5. Order (DESIGN §5): row-major, `+x` along the `cols` direction, `+y` along `rows`, a right-
//!    handed target frame with `z` pointing into the board (away from the camera); corner 0 is
//!    the one next to a dark outer square when `cols + rows` is odd (OpenCV's standard boards);
//!    otherwise the one nearest the image's top-left.
//! 6. Sub-pixel refinement: the `cornerSubPix` criterion — the corner is the point that every
//!    image gradient in a window around it is orthogonal to — iterated to 1e-4 px.

use crate::CalibError;
use std::collections::HashMap;

/// A grey image, row-major, intensities in [0, 1].
#[derive(Clone, Debug)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Gray {
    pub fn new(width: usize, height: usize) -> Self {
        Gray {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
    /// Bilinear sample, clamped at the border.
    pub fn sample(&self, x: f64, y: f64) -> f64 {
        let xc = x.clamp(0.0, (self.width - 1) as f64);
        let yc = y.clamp(0.0, (self.height - 1) as f64);
        let x0 = (xc.floor() as usize).min(self.width.saturating_sub(2));
        let y0 = (yc.floor() as usize).min(self.height.saturating_sub(2));
        let fx = xc - x0 as f64;
        let fy = yc - y0 as f64;
        let a = self.at(x0, y0) as f64;
        let b = self.at(x0 + 1, y0) as f64;
        let c = self.at(x0, y0 + 1) as f64;
        let d = self.at(x0 + 1, y0 + 1) as f64;
        a * (1.0 - fx) * (1.0 - fy) + b * fx * (1.0 - fy) + c * (1.0 - fx) * fy + d * fx * fy
    }
    /// From an `image` crate image (any colour type; converted to luma).
    pub fn from_dynamic(img: &image::DynamicImage) -> Self {
        let l = img.to_luma32f();
        Gray {
            width: l.width() as usize,
            height: l.height() as usize,
            data: l.into_raw(),
        }
    }
    /// Load a PNG (or any format the `image` crate was built with).
    pub fn load(path: &std::path::Path) -> Result<Self, CalibError> {
        let img = image::open(path).map_err(|e| {
            CalibError::Input(format!("{}: cannot read image: {e}", path.display()))
        })?;
        Ok(Gray::from_dynamic(&img))
    }
    pub fn to_image(&self) -> image::GrayImage {
        image::GrayImage::from_fn(self.width as u32, self.height as u32, |x, y| {
            image::Luma([(self.at(x as usize, y as usize).clamp(0.0, 1.0) * 255.0).round() as u8])
        })
    }
}

/// Separable Gaussian blur.
pub fn gaussian(img: &Gray, sigma: f64) -> Gray {
    if sigma <= 0.0 {
        return img.clone();
    }
    let r = (3.0 * sigma).ceil() as isize;
    let k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let s: f32 = k.iter().sum();
    let k: Vec<f32> = k.iter().map(|v| v / s).collect();
    let (w, h) = (img.width as isize, img.height as isize);
    let mut tmp = Gray::new(img.width, img.height);
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (j, kv) in k.iter().enumerate() {
                let xx = (x + j as isize - r).clamp(0, w - 1);
                acc += kv * img.data[(y * w + xx) as usize];
            }
            tmp.data[(y * w + x) as usize] = acc;
        }
    }
    let mut out = Gray::new(img.width, img.height);
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (j, kv) in k.iter().enumerate() {
                let yy = (y + j as isize - r).clamp(0, h - 1);
                acc += kv * tmp.data[(yy * w + x) as usize];
            }
            out.data[(y * w + x) as usize] = acc;
        }
    }
    out
}

fn saddle_response(s: &Gray) -> Gray {
    let (w, h) = (s.width, s.height);
    let mut out = Gray::new(w, h);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let c = s.at(x, y);
            let ixx = s.at(x + 1, y) - 2.0 * c + s.at(x - 1, y);
            let iyy = s.at(x, y + 1) - 2.0 * c + s.at(x, y - 1);
            let ixy = (s.at(x + 1, y + 1) - s.at(x - 1, y + 1) - s.at(x + 1, y - 1)
                + s.at(x - 1, y - 1))
                / 4.0;
            out.data[y * w + x] = (ixy * ixy - ixx * iyy).max(0.0);
        }
    }
    out
}

/// Ring test: four alternating, point-symmetric sectors with contrast.
fn ring_ok(img: &Gray, x: f64, y: f64, radius: f64) -> bool {
    const N: usize = 32;
    let vals: Vec<f64> = (0..N)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / N as f64;
            img.sample(x + radius * a.cos(), y + radius * a.sin())
        })
        .collect();
    let max = vals.iter().cloned().fold(f64::MIN, f64::max);
    let min = vals.iter().cloned().fold(f64::MAX, f64::min);
    if max - min < 0.04 {
        return false;
    }
    let mid = 0.5 * (max + min);
    let signs: Vec<bool> = vals.iter().map(|v| *v > mid).collect();
    let changes = (0..N).filter(|&k| signs[k] != signs[(k + 1) % N]).count();
    if changes != 4 {
        return false;
    }
    let sym = (0..N / 2).filter(|&k| signs[k] == signs[k + N / 2]).count();
    sym + 4 >= N / 2
}

/// Corner candidates (integer positions), strongest first.
fn candidates(img: &Gray) -> Vec<(f64, f64, f32)> {
    let s = gaussian(img, 2.0);
    let r = saddle_response(&s);
    let max = r.data.iter().cloned().fold(0.0f32, f32::max);
    if max <= 0.0 {
        return Vec::new();
    }
    let thr = max * 0.01;
    let lite = gaussian(img, 1.0);
    let (w, h) = (img.width, img.height);
    let nms = 4usize;
    let mut out = Vec::new();
    for y in nms..h.saturating_sub(nms) {
        for x in nms..w.saturating_sub(nms) {
            let v = r.at(x, y);
            if v < thr {
                continue;
            }
            let mut is_max = true;
            'n: for yy in y - nms..=y + nms {
                for xx in x - nms..=x + nms {
                    let u = r.at(xx, yy);
                    if u > v || (u == v && (yy, xx) < (y, x)) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if !is_max {
                continue;
            }
            if ring_ok(&lite, x as f64, y as f64, 4.0) && ring_ok(&lite, x as f64, y as f64, 6.5) {
                out.push((x as f64, y as f64, v));
            }
        }
    }
    out.sort_by(|a, b| b.2.total_cmp(&a.2));
    out.truncate(5000);
    out
}

type P = [f64; 2];

fn sub(a: P, b: P) -> P {
    [a[0] - b[0], a[1] - b[1]]
}
fn norm(a: P) -> f64 {
    (a[0] * a[0] + a[1] * a[1]).sqrt()
}

struct Grower<'a> {
    pts: &'a [P],
    used: Vec<bool>,
    grid: HashMap<(i32, i32), usize>,
    cell_size: f64,
    buckets: HashMap<(i64, i64), Vec<usize>>,
}

impl<'a> Grower<'a> {
    fn nearest(&self, p: P, tol: f64) -> Option<usize> {
        let cx = (p[0] / self.cell_size).floor() as i64;
        let cy = (p[1] / self.cell_size).floor() as i64;
        let reach = (tol / self.cell_size).ceil() as i64 + 1;
        let mut best: Option<(f64, usize)> = None;
        for gy in cy - reach..=cy + reach {
            for gx in cx - reach..=cx + reach {
                if let Some(v) = self.buckets.get(&(gx, gy)) {
                    for &i in v {
                        if self.used[i] {
                            continue;
                        }
                        let d = norm(sub(self.pts[i], p));
                        if d < tol && best.is_none_or(|b| d < b.0) {
                            best = Some((d, i));
                        }
                    }
                }
            }
        }
        best.map(|b| b.1)
    }

    fn pos(&self, c: (i32, i32)) -> Option<P> {
        self.grid.get(&c).map(|&i| self.pts[i])
    }

    fn predict(&self, c: (i32, i32), d: (i32, i32)) -> Option<(P, f64)> {
        let t = (c.0 + d.0, c.1 + d.1);
        let p0 = self.pos(c)?;
        if let Some(p1) = self.pos((c.0 - d.0, c.1 - d.1)) {
            let pred = if let Some(p2) = self.pos((c.0 - 2 * d.0, c.1 - 2 * d.1)) {
                [
                    3.0 * p0[0] - 3.0 * p1[0] + p2[0],
                    3.0 * p0[1] - 3.0 * p1[1] + p2[1],
                ]
            } else {
                [2.0 * p0[0] - p1[0], 2.0 * p0[1] - p1[1]]
            };
            return Some((pred, norm(sub(pred, p0))));
        }
        for e in [(d.1, d.0), (-d.1, -d.0)] {
            if let (Some(a), Some(b)) = (
                self.pos((c.0 + e.0, c.1 + e.1)),
                self.pos((t.0 + e.0, t.1 + e.1)),
            ) {
                let pred = [p0[0] + b[0] - a[0], p0[1] + b[1] - a[1]];
                return Some((pred, norm(sub(pred, p0))));
            }
        }
        None
    }

    fn grow(&mut self, limit: i32) {
        loop {
            let mut added = false;
            let cells: Vec<(i32, i32)> = self.grid.keys().copied().collect();
            for c in cells {
                for d in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                    let t = (c.0 + d.0, c.1 + d.1);
                    if self.grid.contains_key(&t) || t.0.abs() > limit || t.1.abs() > limit {
                        continue;
                    }
                    let Some((pred, step)) = self.predict(c, d) else {
                        continue;
                    };
                    if let Some(i) = self.nearest(pred, 0.3 * step) {
                        self.used[i] = true;
                        self.grid.insert(t, i);
                        added = true;
                    }
                }
            }
            if !added {
                break;
            }
        }
    }
}

/// Detected corners in board order (px, pixel centres at integer coordinates).
pub fn detect_checkerboard(
    img: &Gray,
    cols: usize,
    rows: usize,
) -> Result<Vec<[f64; 2]>, CalibError> {
    if cols < 2 || rows < 2 {
        return Err(CalibError::Input(format!(
            "pattern {cols}x{rows}: need at least 2x2 inner corners"
        )));
    }
    if img.width < 16 || img.height < 16 {
        return Err(CalibError::Input(format!(
            "image {}x{} is too small",
            img.width, img.height
        )));
    }
    let cand = candidates(img);
    if cand.len() < cols * rows {
        return Err(CalibError::NotFound(format!(
            "partial board or no board in view: found only {} corner-like points, a {cols}x{rows} board has {}",
            cand.len(),
            cols * rows
        )));
    }
    let pts: Vec<P> = cand.iter().map(|c| [c.0, c.1]).collect();
    let cell_size = 16.0;
    let mut buckets: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in pts.iter().enumerate() {
        buckets
            .entry((
                (p[0] / cell_size).floor() as i64,
                (p[1] / cell_size).floor() as i64,
            ))
            .or_default()
            .push(i);
    }
    let limit = (cols.max(rows) * 2 + 2) as i32;
    let mut best: Option<HashMap<(i32, i32), usize>> = None;
    let seeds = pts.len().min(40);
    for seed in 0..seeds {
        let s = pts[seed];
        let mut near: Vec<(f64, usize)> = (0..pts.len())
            .filter(|&j| j != seed)
            .map(|j| (norm(sub(pts[j], s)), j))
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        near.truncate(8);
        if near.len() < 2 {
            continue;
        }
        let (d1, n1) = near[0];
        let v1 = sub(pts[n1], s);
        let Some(&(d2, n2)) = near[1..].iter().find(|(d, j)| {
            let v = sub(pts[*j], s);
            let c = (v[0] * v1[0] + v[1] * v1[1]) / (d * d1);
            c.abs() < 0.7
        }) else {
            continue;
        };
        if d2 > 2.5 * d1 {
            continue;
        }
        let mut g = Grower {
            pts: &pts,
            used: vec![false; pts.len()],
            grid: HashMap::new(),
            cell_size,
            buckets: buckets.clone(),
        };
        for (c, i) in [((0, 0), seed), ((1, 0), n1), ((0, 1), n2)] {
            g.used[i] = true;
            g.grid.insert(c, i);
        }
        g.grow(limit);
        let better = best.as_ref().is_none_or(|b| g.grid.len() > b.len());
        let done = g.grid.len() == cols * rows && is_rect(&g.grid, cols, rows);
        if better {
            best = Some(g.grid);
        }
        if done {
            break;
        }
    }
    let grid = best.ok_or_else(|| CalibError::NotFound("no grid of corners found".into()))?;
    let (i0, i1, j0, j1) = bbox(&grid);
    let (gw, gh) = ((i1 - i0 + 1) as usize, (j1 - j0 + 1) as usize);
    let full = grid.len() == gw * gh;
    if !full || !((gw == cols && gh == rows) || (gw == rows && gh == cols)) {
        let (gw, gh) = if (gw >= gh) == (cols >= rows) {
            (gw, gh)
        } else {
            (gh, gw)
        };
        let what = if full && gw * gh > cols * rows {
            format!("found a {gw}x{gh} board, expected {cols}x{rows} (check --pattern)")
        } else if full && gw * gh == cols * rows {
            format!("found a {gw}x{gh} grid, expected {cols}x{rows} (check --pattern)")
        } else if !full && grid.len() >= cols * rows {
            // As many corners as the board has, but they do not close into a rectangle: the grid
            // growth linked some of them wrongly (strong perspective, clutter beside the board).
            format!(
                "the {} corners found span a {gw}x{gh} box with holes, not a {cols}x{rows} grid \
                 (strong perspective or clutter beside the board?)",
                grid.len()
            )
        } else {
            format!(
                "partial board: only {} of the {} inner corners of the {cols}x{rows} board were found \
                 (is the whole board in view, evenly lit and in focus?)",
                grid.len().min(cols * rows),
                cols * rows
            )
        };
        return Err(CalibError::NotFound(what));
    }
    // Normalised grid: (i, j) with i along cols.
    let mut cells: HashMap<(usize, usize), P> = HashMap::new();
    for (&(i, j), &k) in &grid {
        let (a, b) = ((i - i0) as usize, (j - j0) as usize);
        let key = if gw == cols && gh == rows {
            (a, b)
        } else {
            (b, a)
        };
        cells.insert(key, pts[k]);
    }
    let mut order = ordering(img, &cells, cols, rows);
    // Sub-pixel refinement.
    let smooth = gaussian(img, 1.5);
    let (gx, gy) = gradients(&smooth);
    let spacing = min_spacing(&order, cols, rows);
    let half = (0.45 * spacing).clamp(3.0, 20.0);
    for p in order.iter_mut() {
        *p = corner_subpix(&gx, &gy, *p, half);
    }
    Ok(order)
}

fn is_rect(g: &HashMap<(i32, i32), usize>, cols: usize, rows: usize) -> bool {
    let (i0, i1, j0, j1) = bbox(g);
    let (w, h) = ((i1 - i0 + 1) as usize, (j1 - j0 + 1) as usize);
    (w == cols && h == rows) || (w == rows && h == cols)
}

fn bbox(g: &HashMap<(i32, i32), usize>) -> (i32, i32, i32, i32) {
    let i0 = g.keys().map(|c| c.0).min().unwrap_or(0);
    let i1 = g.keys().map(|c| c.0).max().unwrap_or(0);
    let j0 = g.keys().map(|c| c.1).min().unwrap_or(0);
    let j1 = g.keys().map(|c| c.1).max().unwrap_or(0);
    (i0, i1, j0, j1)
}

fn min_spacing(c: &[P], cols: usize, rows: usize) -> f64 {
    let mut m = f64::MAX;
    for j in 0..rows {
        for i in 0..cols {
            let p = c[j * cols + i];
            if i + 1 < cols {
                m = m.min(norm(sub(c[j * cols + i + 1], p)));
            }
            if j + 1 < rows {
                m = m.min(norm(sub(c[(j + 1) * cols + i], p)));
            }
        }
    }
    m
}

/// Pick among the symmetric re-labellings of the grid the one of DESIGN §5 (see module docs).
fn ordering(img: &Gray, cells: &HashMap<(usize, usize), P>, cols: usize, rows: usize) -> Vec<P> {
    // Candidate labellings (i, j) → original cell, all with i < cols, j < rows.
    let (w, h) = {
        let w = cells.keys().map(|c| c.0).max().unwrap_or(0) + 1;
        let h = cells.keys().map(|c| c.1).max().unwrap_or(0) + 1;
        (w, h)
    };
    let mut options: Vec<Vec<P>> = Vec::new();
    for transpose in [false, true] {
        for fi in [false, true] {
            for fj in [false, true] {
                let mut v = Vec::with_capacity(cols * rows);
                let mut ok = true;
                for j in 0..rows {
                    for i in 0..cols {
                        let (mut a, mut b) = if transpose { (j, i) } else { (i, j) };
                        let (wa, hb) = (w, h);
                        if a >= wa || b >= hb {
                            ok = false;
                            break;
                        }
                        if fi {
                            a = wa - 1 - a;
                        }
                        if fj {
                            b = hb - 1 - b;
                        }
                        match cells.get(&(a, b)) {
                            Some(p) => v.push(*p),
                            None => {
                                ok = false;
                                break;
                            }
                        }
                    }
                    if !ok {
                        break;
                    }
                }
                if ok && v.len() == cols * rows {
                    options.push(v);
                }
            }
        }
    }
    // Right-handed: +x → +y turns the same way as the image axes.
    options.retain(|v| {
        let u = sub(v[1], v[0]);
        let w = sub(v[cols], v[0]);
        u[0] * w[1] - u[1] * w[0] > 0.0
    });
    let dark_origin = |v: &Vec<P>| -> f64 {
        let u = sub(v[1], v[0]);
        let w = sub(v[cols], v[0]);
        let outside = [v[0][0] - 0.5 * (u[0] + w[0]), v[0][1] - 0.5 * (u[1] + w[1])];
        let beside = [v[0][0] + 0.5 * (u[0] - w[0]), v[0][1] + 0.5 * (u[1] - w[1])];
        img.sample(beside[0], beside[1]) - img.sample(outside[0], outside[1])
    };
    if (cols + rows) % 2 == 1 {
        options.sort_by(|a, b| dark_origin(b).total_cmp(&dark_origin(a)));
    } else {
        options.sort_by(|a, b| (a[0][0] + a[0][1]).total_cmp(&(b[0][0] + b[0][1])));
    }
    options.into_iter().next().unwrap_or_default()
}

/// Central-difference gradients.
pub fn gradients(img: &Gray) -> (Gray, Gray) {
    let (w, h) = (img.width, img.height);
    let mut gx = Gray::new(w, h);
    let mut gy = Gray::new(w, h);
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            gx.data[y * w + x] = 0.5 * (img.at(x + 1, y) - img.at(x - 1, y));
            gy.data[y * w + x] = 0.5 * (img.at(x, y + 1) - img.at(x, y - 1));
        }
    }
    (gx, gy)
}

/// `cornerSubPix` criterion: q = (Σ w g gᵀ)⁻¹ Σ w g gᵀ p over the pixels p of a window of
/// half-size `half` px around q (Gaussian weights centred on q). Gradients are taken at pixel
/// centres, never interpolated, which keeps the estimate free of interpolation bias.
pub fn corner_subpix(gx: &Gray, gy: &Gray, start: P, half: f64) -> P {
    let mut q = start;
    let r = half.ceil() as i64 + 1;
    let sigma2 = (half * half).max(1.0);
    let (w, h) = (gx.width as i64, gx.height as i64);
    for _ in 0..40 {
        let (mut a, mut b, mut c, mut bx, mut by) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let (cx, cy) = (q[0].round() as i64, q[1].round() as i64);
        for py in cy - r..=cy + r {
            for px in cx - r..=cx + r {
                if px < 1 || py < 1 || px > w - 2 || py > h - 2 {
                    continue;
                }
                let dx = px as f64 - q[0];
                let dy = py as f64 - q[1];
                let d2 = dx * dx + dy * dy;
                if d2 > half * half {
                    continue;
                }
                let wgt = (-d2 / (2.0 * sigma2)).exp();
                let ix = gx.at(px as usize, py as usize) as f64;
                let iy = gy.at(px as usize, py as usize) as f64;
                let (gxx, gxy, gyy) = (ix * ix * wgt, ix * iy * wgt, iy * iy * wgt);
                a += gxx;
                b += gxy;
                c += gyy;
                bx += gxx * px as f64 + gxy * py as f64;
                by += gxy * px as f64 + gyy * py as f64;
            }
        }
        let det = a * c - b * b;
        if det.abs() < 1e-18 {
            break;
        }
        let nq = [(c * bx - b * by) / det, (a * by - b * bx) / det];
        let shift = norm(sub(nq, q));
        if !(nq[0].is_finite() && nq[1].is_finite()) || norm(sub(nq, start)) > half {
            break;
        }
        q = nq;
        if shift < 1e-4 {
            break;
        }
    }
    q
}
