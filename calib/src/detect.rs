//! Checkerboard inner-corner detection with sub-pixel refinement.
//!
//! 1. Saddle response `I_xy² − I_xx·I_yy` of the Gaussian-smoothed image, non-maximum suppression.
//! 2. Each candidate is verified on two rings around it: a checkerboard corner shows exactly four
//!    alternating dark/bright sectors, point-symmetric about the centre, with enough contrast.
//! 3. The grid is grown from seeds: the next corner is predicted by extrapolating along grid lines
//!    (quadratic, which follows perspective) or by parallelogram completion, and the nearest
//!    candidate within a fraction of the local spacing is taken. Every link between
//!    neighbouring corners must lie on a dark/bright edge whose sign alternates like the
//!    squares of a checkerboard, which keeps the growth on the board; a few stray corners
//!    left outside a unique complete window are dropped.
//! 4. The grid must be complete and exactly COLS × ROWS (either way round): partial boards and
//!    boards of another size are refused with the size that was found.
//! 5. Order (DESIGN §5): row-major, `+x` along the `cols` direction, `+y` along `rows`, a right-
//!    handed target frame with `z` pointing into the board (away from the camera); corner 0 is
//!    the one next to a dark outer square when `cols + rows` is odd (OpenCV's standard boards);
//!    otherwise the one nearest the image's top-left.
//! 6. Sub-pixel refinement: the `cornerSubPix` criterion — the corner is the point that every
//!    image gradient in a window around it is orthogonal to — iterated to 1e-3 px, on the image
//!    blurred to a total edge blur of σ = 1 px (crisp renders are band-limited, photographs
//!    blurred by their optics are left nearly as they are), in the largest window up to
//!    OpenCV's customary 23 × 23 px that stays clear of the neighbouring corners and in which
//!    the refinement is stable.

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

/// Ring test: four alternating, point-symmetric sectors with contrast. Returns the contrast
/// (brightest minus darkest sample on the ring) when the test passes.
fn ring_ok(img: &Gray, x: f64, y: f64, radius: f64) -> Option<f64> {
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
        return None;
    }
    let mid = 0.5 * (max + min);
    let signs: Vec<bool> = vals.iter().map(|v| *v > mid).collect();
    let changes = (0..N).filter(|&k| signs[k] != signs[(k + 1) % N]).count();
    if changes != 4 {
        return None;
    }
    let sym = (0..N / 2).filter(|&k| signs[k] == signs[k + N / 2]).count();
    (sym + 4 >= N / 2).then_some(max - min)
}

/// A corner candidate: integer position, saddle response, ring contrast.
struct Candidate {
    p: P,
    response: f32,
    contrast: f64,
}

/// Corner candidates, strongest first, and the lightly smoothed image they were verified on.
fn candidates(img: &Gray) -> (Vec<Candidate>, Gray) {
    let s = gaussian(img, 2.0);
    let r = saddle_response(&s);
    let max = r.data.iter().cloned().fold(0.0f32, f32::max);
    let lite = gaussian(img, 1.0);
    if max <= 0.0 {
        return (Vec::new(), lite);
    }
    let thr = max * 0.01;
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
            let (xf, yf) = (x as f64, y as f64);
            if let (Some(c1), Some(c2)) = (ring_ok(&lite, xf, yf, 4.0), ring_ok(&lite, xf, yf, 6.5))
            {
                out.push(Candidate {
                    p: [xf, yf],
                    response: v,
                    contrast: c1.min(c2),
                });
            }
        }
    }
    out.sort_by(|a, b| b.response.total_cmp(&a.response));
    out.truncate(5000);
    (out, lite)
}

/// The edge between two adjacent inner corners `a` → `b` separates a dark and a bright square:
/// the signed contrast across the segment (left minus right of `a → b`), sampled at three
/// points along it a quarter of its length to either side, must keep its sign and exceed
/// `min_contrast` everywhere. Returns the sign. A background corner that happens to sit where
/// the grid predicts one rarely has such an edge to its neighbour, which is what keeps the
/// grid from growing off the board into clutter.
fn edge_sign(img: &Gray, a: P, b: P, min_contrast: f64) -> Option<f64> {
    let d = sub(b, a);
    let len = norm(d);
    if len < 3.0 {
        return None;
    }
    let n = [-d[1] / len, d[0] / len];
    let off = 0.25 * len;
    let mut sign = 0.0;
    for t in [0.3, 0.5, 0.7] {
        let m = [a[0] + t * d[0], a[1] + t * d[1]];
        let v = img.sample(m[0] + off * n[0], m[1] + off * n[1])
            - img.sample(m[0] - off * n[0], m[1] - off * n[1]);
        if v.abs() < min_contrast || (sign != 0.0 && v.signum() != sign) {
            return None;
        }
        sign = v.signum();
    }
    Some(sign)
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
    contrast: &'a [f64],
    img: &'a Gray,
    /// Edge sign of the link (0,0)→(1,0) and (0,0)→(0,1); it alternates with the parity of the
    /// lower cell (the squares of a checkerboard alternate).
    sign: [f64; 2],
    used: Vec<bool>,
    grid: HashMap<(i32, i32), usize>,
    cell_size: f64,
    buckets: HashMap<(i64, i64), Vec<usize>>,
}

impl<'a> Grower<'a> {
    /// Unused candidates within `tol` of `p`, nearest first.
    fn near(&self, p: P, tol: f64) -> Vec<usize> {
        let cx = (p[0] / self.cell_size).floor() as i64;
        let cy = (p[1] / self.cell_size).floor() as i64;
        let reach = (tol / self.cell_size).ceil() as i64 + 1;
        let mut found: Vec<(f64, usize)> = Vec::new();
        for gy in cy - reach..=cy + reach {
            for gx in cx - reach..=cx + reach {
                if let Some(v) = self.buckets.get(&(gx, gy)) {
                    for &i in v {
                        if self.used[i] {
                            continue;
                        }
                        let d = norm(sub(self.pts[i], p));
                        if d < tol {
                            found.push((d, i));
                        }
                    }
                }
            }
        }
        found.sort_by(|a, b| a.0.total_cmp(&b.0));
        found.into_iter().map(|f| f.1).collect()
    }

    /// Whether candidate `i` placed at cell `t` has a board edge of the right sign to every
    /// neighbour already in the grid.
    fn links_ok(&self, t: (i32, i32), i: usize) -> bool {
        for (axis, d) in [(0usize, (1, 0)), (1, (0, 1))] {
            for back in [false, true] {
                let o = if back {
                    (t.0 - d.0, t.1 - d.1)
                } else {
                    (t.0 + d.0, t.1 + d.1)
                };
                let Some(&j) = self.grid.get(&o) else {
                    continue;
                };
                // Link from the lower cell to the higher one.
                let (lo, a, b) = if back { (o, j, i) } else { (t, i, j) };
                let parity = if (lo.0 + lo.1).rem_euclid(2) == 0 {
                    1.0
                } else {
                    -1.0
                };
                let min_c = 0.3 * self.contrast[a].min(self.contrast[b]);
                match edge_sign(self.img, self.pts[a], self.pts[b], min_c) {
                    Some(s) if s == parity * self.sign[axis] => {}
                    _ => return false,
                }
            }
        }
        true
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
                    let pick = self
                        .near(pred, 0.3 * step)
                        .into_iter()
                        .find(|&i| self.links_ok(t, i));
                    if let Some(i) = pick {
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

/// The inner corners of a `cols × rows` checkerboard in board order (px, pixel centres at
/// integer coordinates; see the module docs).
pub fn detect_checkerboard(
    img: &Gray,
    cols: usize,
    rows: usize,
) -> Result<Vec<[f64; 2]>, CalibError> {
    detect(img, cols, rows).map(|d| d.corners)
}

/// A detected board and how its corners were refined.
#[derive(Clone, Debug)]
pub struct Detection {
    /// Inner corners (px) in board order.
    pub corners: Vec<[f64; 2]>,
    /// Half-size of the sub-pixel refinement window: (2·half+1)² px, the `winSize` of
    /// OpenCV's `cornerSubPix` that computes the same criterion.
    pub window_half: usize,
    /// Measured blur of the board's edges (Gaussian σ, px); NaN if it could not be measured.
    pub edge_blur_px: f64,
}

/// [`detect_checkerboard`], also reporting the refinement window and the measured edge blur.
pub fn detect(img: &Gray, cols: usize, rows: usize) -> Result<Detection, CalibError> {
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
    let (cand, lite) = candidates(img);
    if cand.len() < cols * rows {
        return Err(CalibError::NotFound(format!(
            "partial board or no board in view: found only {} corner-like points, a {cols}x{rows} board has {}",
            cand.len(),
            cols * rows
        )));
    }
    let pts: Vec<P> = cand.iter().map(|c| c.p).collect();
    let contrast: Vec<f64> = cand.iter().map(|c| c.contrast).collect();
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
        let min_c = |a: usize, b: usize| 0.3 * contrast[a].min(contrast[b]);
        let (Some(s1), Some(s2)) = (
            edge_sign(&lite, s, pts[n1], min_c(seed, n1)),
            edge_sign(&lite, s, pts[n2], min_c(seed, n2)),
        ) else {
            continue;
        };
        let mut g = Grower {
            pts: &pts,
            contrast: &contrast,
            img: &lite,
            sign: [s1, s2],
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
        let grid = board_window(g.grid, cols, rows);
        let better = best.as_ref().is_none_or(|b| grid.len() > b.len());
        let done = grid.len() == cols * rows && is_rect(&grid, cols, rows);
        if better {
            best = Some(grid);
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
    let order = ordering(img, &cells, cols, rows);
    let edge_blur_px = edge_blur(img, &order, cols, rows);
    let band_limited = gaussian(img, pre_blur(edge_blur_px));
    let (corners, window_half) = refine_all(&band_limited, &order, cols, rows);
    Ok(Detection {
        corners,
        window_half,
        edge_blur_px,
    })
}

/// Total blur (σ, px) the sub-pixel refinement works at. Crisp renders (edge σ ≈ 0.55 px) are
/// blurred to it, which removes the several hundredths of a pixel that aliased edges otherwise
/// bias the estimate by; a photograph's optics usually blur by that much already (edge σ
/// 0.9-1.2 px on OpenCV's sample photos) and get little or no extra blur, so that the corner is
/// where `cornerSubPix` finds it on the raw image. A checkerboard corner is point-symmetric, so
/// a symmetric blur does not move it on the ideal board.
const REFINE_BLUR_PX: f64 = 1.0;

/// The σ of the Gaussian that brings edges of blur σ `edge` to [`REFINE_BLUR_PX`] (blurs
/// add in quadrature); 0.8 px when the edge blur could not be measured.
fn pre_blur(edge: f64) -> f64 {
    if !edge.is_finite() {
        return 0.8;
    }
    (REFINE_BLUR_PX * REFINE_BLUR_PX - edge * edge)
        .max(0.0)
        .sqrt()
}

/// Sub-pixel refinement of every corner in one window size for the whole board: up to 23 × 23
/// px (OpenCV's customary `cornerSubPix` window of half-size 11), at most 0.4 × the smallest
/// spacing between neighbouring corners so that it stays clear of them, and shrunk further
/// until the board's refinement is stable: a window that reaches other structure (the board's
/// rim, a strongly blurred and distorted neighbour) makes the criterion's fixed point jump by
/// pixels between one window size and the next, where on a clean corner the two agree to a few
/// hundredths (measured on OpenCV's sample photos: jumps of 0.5-12 px, against ≤ 0.15 px
/// otherwise). Returns the corners and the half-size used.
fn refine_all(img: &Gray, start: &[P], cols: usize, rows: usize) -> (Vec<P>, usize) {
    const STABLE_PX: f64 = 0.3;
    let spacing = min_spacing(start, cols, rows);
    let refine =
        |half: i64| -> Vec<P> { start.iter().map(|&p| corner_subpix(img, p, half)).collect() };
    let mut half = ((0.4 * spacing).floor() as i64).clamp(2, 11);
    let mut here = refine(half);
    while half > 2 {
        let smaller = refine(half - 1);
        let jump = here
            .iter()
            .zip(&smaller)
            .map(|(a, b)| norm(sub(*a, *b)))
            .fold(0.0, f64::max);
        if jump <= STABLE_PX {
            break;
        }
        half -= 1;
        here = smaller;
    }
    (here, half as usize)
}

/// A grown grid can carry a few stray corners outside the board (clutter that passed every
/// test). If exactly one placement of a complete `cols × rows` window (either way round) exists,
/// keep only that window; otherwise (none, or several: a bigger board) leave the grid as it is
/// so that the size check reports what was found.
fn board_window(
    g: HashMap<(i32, i32), usize>,
    cols: usize,
    rows: usize,
) -> HashMap<(i32, i32), usize> {
    if g.len() <= cols * rows {
        return g;
    }
    let (i0, i1, j0, j1) = bbox(&g);
    let mut found: Vec<(i32, i32, i32, i32)> = Vec::new();
    let sizes = if cols == rows {
        vec![(cols, rows)]
    } else {
        vec![(cols, rows), (rows, cols)]
    };
    for (w, h) in sizes {
        let (w, h) = (w as i32, h as i32);
        for a in i0..=i1 - w + 1 {
            for b in j0..=j1 - h + 1 {
                let complete = (a..a + w).all(|i| (b..b + h).all(|j| g.contains_key(&(i, j))));
                if complete {
                    found.push((a, b, w, h));
                }
            }
        }
    }
    if found.len() != 1 {
        return g;
    }
    let (a, b, w, h) = found[0];
    g.into_iter()
        .filter(|((i, j), _)| (a..a + w).contains(i) && (b..b + h).contains(j))
        .collect()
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

/// The blur of the board's edges, as the σ of a Gaussian-blurred step: the median over the links
/// between neighbouring corners of the 10-90 % rise distance across the edge (bilinear samples
/// every 0.1 px on the unsmoothed image, three profiles per link) divided by 2.563 (= 2 ·
/// 1.2816, the 10-90 % width of a Gaussian edge in σ). NaN when no edge could be measured.
fn edge_blur(img: &Gray, c: &[P], cols: usize, rows: usize) -> f64 {
    let mut widths = Vec::new();
    let mut profile = Vec::new();
    let mut link = |a: P, b: P| {
        let d = sub(b, a);
        let l = norm(d);
        if l.is_nan() || l <= 4.0 {
            return;
        }
        let u = [d[0] / l, d[1] / l];
        let n = [-u[1], u[0]];
        let reach = 0.3 * l;
        let steps = (2.0 * reach / 0.1) as usize;
        for along in [-0.15, 0.0, 0.15] {
            let m = [
                0.5 * (a[0] + b[0]) + u[0] * along * l,
                0.5 * (a[1] + b[1]) + u[1] * along * l,
            ];
            profile.clear();
            profile.extend((0..=steps).map(|k| {
                let t = -reach + k as f64 * 0.1;
                img.sample(m[0] + t * n[0], m[1] + t * n[1])
            }));
            let (first, last) = (profile[0], profile[steps]);
            if first > last {
                profile.reverse();
            }
            let lo = profile[..steps / 4].iter().sum::<f64>() / (steps / 4) as f64;
            let hi = profile[steps - steps / 4..].iter().sum::<f64>() / (steps / 4) as f64;
            if hi - lo < 0.05 {
                continue;
            }
            let cross = |f: f64| {
                let level = lo + f * (hi - lo);
                let k = profile.iter().position(|&v| v > level)?;
                (k > 0).then(|| {
                    let (v0, v1) = (profile[k - 1], profile[k]);
                    (k - 1) as f64 + (level - v0) / (v1 - v0)
                })
            };
            if let (Some(x10), Some(x90)) = (cross(0.1), cross(0.9)) {
                widths.push((x90 - x10) * 0.1);
            }
        }
    };
    for j in 0..rows {
        for i in 0..cols {
            let p = c[j * cols + i];
            if i + 1 < cols {
                link(p, c[j * cols + i + 1]);
            }
            if j + 1 < rows {
                link(p, c[(j + 1) * cols + i]);
            }
        }
    }
    if widths.is_empty() {
        return f64::NAN;
    }
    widths.sort_by(f64::total_cmp);
    widths[widths.len() / 2] / 2.563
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

/// Keys' cubic convolution weights (a = −0.5) for the four taps around a sample at offset `t`
/// in [0, 1) from the second tap.
fn cubic_weights(t: f64) -> [f64; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    [
        -0.5 * t3 + t2 - 0.5 * t,
        1.5 * t3 - 2.5 * t2 + 1.0,
        -1.5 * t3 + 2.0 * t2 + 0.5 * t,
        0.5 * t3 - 0.5 * t2,
    ]
}

/// The (2·half+3)² window of `img` centred on `q`, resampled with cubic convolution (clamped at
/// the border). All samples share one sub-pixel phase, so the weights are computed once.
fn resample_window(img: &Gray, q: P, half: i64, out: &mut [f64]) {
    let m = (2 * half + 3) as usize;
    let (fx, fy) = (q[0].floor(), q[1].floor());
    let (wx, wy) = (cubic_weights(q[0] - fx), cubic_weights(q[1] - fy));
    let (x0, y0) = (fx as i64 - half - 1, fy as i64 - half - 1);
    let (w, h) = (img.width as i64, img.height as i64);
    let at = |x: i64, y: i64| img.at(x.clamp(0, w - 1) as usize, y.clamp(0, h - 1) as usize) as f64;
    for i in 0..m as i64 {
        for j in 0..m as i64 {
            let (x, y) = (x0 + j, y0 + i);
            let mut v = 0.0;
            for (a, wya) in wy.iter().enumerate() {
                let yy = y - 1 + a as i64;
                let row = wx[0] * at(x - 1, yy)
                    + wx[1] * at(x, yy)
                    + wx[2] * at(x + 1, yy)
                    + wx[3] * at(x + 2, yy);
                v += wya * row;
            }
            out[i as usize * m + j as usize] = v;
        }
    }
}

/// `cornerSubPix` criterion: every image gradient in a window around the corner q is orthogonal
/// to the vector from q to where it is taken, so q = (Σ w g gᵀ)⁻¹ Σ w g gᵀ p. As in OpenCV, the
/// (2·half+1)² window is resampled around the current estimate at every iteration, weighted by
/// exp(−(x/half)² − (y/half)²), and its gradients are central differences; unlike OpenCV the
/// resampling is cubic, not bilinear: bilinear resampling of crisp edges pulls the corner
/// towards the pixel grid by several hundredths of a pixel (on blurred real photographs both
/// agree to a few thousandths). Iterated until the step is below 1e-3 px (30 iterations at
/// most); a result further than `half` from the start is a failed refinement and the start is
/// kept.
pub fn corner_subpix(img: &Gray, start: P, half: i64) -> P {
    let n = (2 * half + 1) as usize;
    let m = n + 2;
    let hf = half as f64;
    let mask: Vec<f64> = (0..n * n)
        .map(|k| {
            let y = ((k / n) as i64 - half) as f64 / hf;
            let x = ((k % n) as i64 - half) as f64 / hf;
            (-(x * x) - y * y).exp()
        })
        .collect();
    let mut win = vec![0.0f64; m * m];
    let mut q = start;
    for _ in 0..30 {
        resample_window(img, q, half, &mut win);
        let (mut a, mut b, mut c, mut bx, mut by) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for i in 0..n {
            let py = i as f64 - hf;
            for j in 0..n {
                let px = j as f64 - hf;
                let at = (i + 1) * m + j + 1;
                let gx = win[at + 1] - win[at - 1];
                let gy = win[at + m] - win[at - m];
                let w = mask[i * n + j];
                let (gxx, gxy, gyy) = (gx * gx * w, gx * gy * w, gy * gy * w);
                a += gxx;
                b += gxy;
                c += gyy;
                bx += gxx * px + gxy * py;
                by += gxy * px + gyy * py;
            }
        }
        let det = a * c - b * b;
        if det.abs() <= f64::EPSILON * f64::EPSILON {
            break;
        }
        let step = [(c * bx - b * by) / det, (a * by - b * bx) / det];
        if !(step[0].is_finite() && step[1].is_finite()) {
            break;
        }
        q = [q[0] + step[0], q[1] + step[1]];
        let outside = q[0] < 0.0
            || q[1] < 0.0
            || q[0] > (img.width - 1) as f64
            || q[1] > (img.height - 1) as f64;
        if outside || norm(step) < 1e-3 {
            break;
        }
    }
    if (q[0] - start[0]).abs() > hf || (q[1] - start[1]).abs() > hf {
        return start;
    }
    q
}
