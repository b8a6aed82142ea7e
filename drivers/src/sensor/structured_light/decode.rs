//! Decoding a captured pattern sequence into a projector column per camera pixel.
//!
//! Per pixel: the white/black pair gives the projector's contribution (too little → shadow); each
//! Gray bit is the sign of frame minus inverse frame (too small a margin → low contrast); the
//! phase follows from the N-step sums `S = Σ Iₛ sin δₛ`, `C = Σ Iₛ cos δₛ` as `atan2(S, C)`, with
//! modulation `B = 2/N·√(S² + C²)`; the Gray stripe picks the phase period.

use super::patterns::{gray_to_binary, PatternSequence};
use rayon::prelude::*;
use std::f64::consts::TAU;

/// Why a pixel has no projector column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum PixelStatus {
    Valid = 0,
    /// The projector does not reach the pixel: white − black below `min_contrast`.
    Shadow = 1,
    /// The phase modulation is below `min_modulation`.
    LowModulation = 2,
    /// More than one Gray bit differs from its inverse by less than `min_bit_margin` of the
    /// contrast.
    LowContrast = 3,
    /// Gray code and phase disagree by more than a quarter period (inter-reflection, blur).
    Inconsistent = 4,
    /// A frame is saturated.
    Saturated = 5,
    /// The decoded column lies outside the projector or within [`EDGE_MARGIN`] of its edge.
    OutOfRange = 6,
}

impl PixelStatus {
    pub fn from_u8(v: u8) -> Option<Self> {
        use PixelStatus::*;
        [
            Valid,
            Shadow,
            LowModulation,
            LowContrast,
            Inconsistent,
            Saturated,
            OutOfRange,
        ]
        .get(v as usize)
        .copied()
    }
}

/// Columns this close (projector pixels) to the projector's left or right edge are dropped.
pub const EDGE_MARGIN: f64 = 2.0;

/// Thresholds, in the image's grey levels.
#[derive(Clone, Debug, PartialEq)]
pub struct DecodeOptions {
    pub min_contrast: f32,
    pub min_modulation: f32,
    /// Fraction of (white − black).
    pub min_bit_margin: f32,
    /// Grey level at or above which a pixel counts as saturated (`None`: never).
    pub saturation: Option<f32>,
}

impl DecodeOptions {
    /// The defaults (made for 8-bit images) scaled to a camera of `bits` bits per pixel.
    pub fn for_bit_depth(bits: u32) -> Self {
        let d = DecodeOptions::default();
        let scale = 2f32.powi(bits as i32 - 8);
        DecodeOptions {
            min_contrast: d.min_contrast * scale,
            min_modulation: d.min_modulation * scale,
            min_bit_margin: d.min_bit_margin,
            saturation: Some(2f32.powi(bits as i32) - 1.0),
        }
    }
}

impl Default for DecodeOptions {
    fn default() -> Self {
        DecodeOptions {
            min_contrast: 12.0,
            min_modulation: 5.0,
            min_bit_margin: 0.1,
            saturation: Some(255.0),
        }
    }
}

/// Errors of the input images.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("the sequence has {want} frames but {got} images were given")]
    FrameCount { want: usize, got: usize },
    #[error("image {index} has {got} pixels, {width}×{height} needs {want}")]
    ImageSize {
        index: usize,
        got: usize,
        want: usize,
        width: u32,
        height: u32,
    },
}

/// The decoded sequence: projector column coordinate per camera pixel (NaN unless valid).
#[derive(Clone, Debug)]
pub struct Decoded {
    pub width: u32,
    pub height: u32,
    pub column: Vec<f32>,
    /// [`PixelStatus`] as `u8`, per pixel.
    pub status: Vec<u8>,
    /// Phase modulation `B` (grey levels).
    pub modulation: Vec<f32>,
}

impl Decoded {
    pub fn count(&self, s: PixelStatus) -> usize {
        self.status.iter().filter(|&&v| v == s as u8).count()
    }
}

/// A grey-level sample type of a camera image (8- or 16-bit).
pub trait Sample: Copy + Send + Sync {
    fn value(self) -> f32;
}
impl Sample for u8 {
    fn value(self) -> f32 {
        self as f32
    }
}
impl Sample for u16 {
    fn value(self) -> f32 {
        self as f32
    }
}
impl Sample for f32 {
    fn value(self) -> f32 {
        self
    }
}

/// Decode `images` (in sequence order, each `width × height` row-major) into projector columns.
pub fn decode<T: Sample>(
    seq: &PatternSequence,
    width: u32,
    height: u32,
    images: &[&[T]],
    opts: &DecodeOptions,
) -> Result<Decoded, DecodeError> {
    if images.len() != seq.len() {
        return Err(DecodeError::FrameCount {
            want: seq.len(),
            got: images.len(),
        });
    }
    let n = width as usize * height as usize;
    for (index, img) in images.iter().enumerate() {
        if img.len() != n {
            return Err(DecodeError::ImageSize {
                index,
                got: img.len(),
                want: n,
                width,
                height,
            });
        }
    }
    let steps = seq.phase_steps as usize;
    let (cos_d, sin_d): (Vec<f32>, Vec<f32>) = (0..steps)
        .map(|s| {
            let d = TAU * s as f64 / steps as f64;
            (d.cos() as f32, d.sin() as f32)
        })
        .unzip();
    let (g0, p0, bits) = (seq.first_gray(), seq.first_phase(), seq.gray_bits as usize);
    let period = seq.period as f64;
    let half = period / 2.0;
    let mut column = vec![f32::NAN; n];
    let mut status = vec![0u8; n];
    let mut modulation = vec![0f32; n];
    let row = width as usize;
    column
        .par_chunks_mut(row)
        .zip(status.par_chunks_mut(row))
        .zip(modulation.par_chunks_mut(row))
        .enumerate()
        .for_each(|(r, ((col, st), md))| {
            for c in 0..row {
                let i = r * row + c;
                let px = |k: usize| images[k][i].value();
                let (white, black) = (px(0), px(1));
                let contrast = white - black;
                let (s, v) = 'pixel: {
                    if contrast < opts.min_contrast {
                        break 'pixel (PixelStatus::Shadow, f32::NAN);
                    }
                    if let Some(sat) = opts.saturation {
                        if white >= sat || (p0..p0 + steps).any(|k| px(k) >= sat) {
                            break 'pixel (PixelStatus::Saturated, f32::NAN);
                        }
                    }
                    let (mut sum_s, mut sum_c) = (0f32, 0f32);
                    for k in 0..steps {
                        let v = px(p0 + k);
                        sum_s += v * sin_d[k];
                        sum_c += v * cos_d[k];
                    }
                    let b = 2.0 / steps as f32 * (sum_s * sum_s + sum_c * sum_c).sqrt();
                    md[c] = b;
                    if b < opts.min_modulation {
                        break 'pixel (PixelStatus::LowModulation, f32::NAN);
                    }
                    // One uncertain bit is a pixel on the edge between two adjacent stripes
                    // (a Gray code changes one bit per edge): either stripe unwraps the phase
                    // to the same column. Two uncertain bits are not adjacent stripes.
                    let margin = opts.min_bit_margin * contrast;
                    let mut gray = 0u32;
                    let mut uncertain = 0;
                    for bit in 0..bits {
                        let d = px(g0 + 2 * bit) - px(g0 + 2 * bit + 1);
                        uncertain += (d.abs() < margin) as u32;
                        gray = (gray << 1) | (d > 0.0) as u32;
                    }
                    if uncertain > 1 {
                        break 'pixel (PixelStatus::LowContrast, f32::NAN);
                    }
                    let stripe = gray_to_binary(gray) as f64;
                    let phi = (sum_s as f64).atan2(sum_c as f64).rem_euclid(TAU);
                    let x_phase = phi / TAU * period;
                    let x_stripe = (stripe + 0.5) * half;
                    let k = ((x_stripe - x_phase) / period).round();
                    let x = x_phase + k * period;
                    if (x - x_stripe).abs() > 0.375 * period {
                        break 'pixel (PixelStatus::Inconsistent, f32::NAN);
                    }
                    // The outermost columns mix pattern with the dark beyond the projector's
                    // edge once blurred.
                    if !(EDGE_MARGIN..seq.width as f64 - EDGE_MARGIN).contains(&x) {
                        break 'pixel (PixelStatus::OutOfRange, f32::NAN);
                    }
                    (PixelStatus::Valid, (x - 0.5) as f32)
                };
                st[c] = s as u8;
                col[c] = v;
            }
        });
    Ok(Decoded {
        width,
        height,
        column,
        status,
        modulation,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Camera = projector row: pixel c sees projector column `u(c)`; images in f32 so the
    /// decode is exact up to rounding.
    fn synth(seq: &PatternSequence, cols: &[f64], ambient: f32, gain: f32) -> Vec<Vec<f32>> {
        (0..seq.len())
            .map(|k| {
                cols.iter()
                    .map(|&u| ambient + gain * seq.intensity(k, u) as f32)
                    .collect()
            })
            .collect()
    }

    #[test]
    fn noise_free_columns_decode_exactly() {
        let seq = PatternSequence::new(1280, 800, 16, 4).unwrap();
        let cols: Vec<f64> = (0..5000)
            .map(|i| 1.51 + i as f64 * 1275.0 / 4999.0)
            .collect();
        let imgs = synth(&seq, &cols, 20.0, 200.0);
        let views: Vec<&[f32]> = imgs.iter().map(|v| v.as_slice()).collect();
        let opts = DecodeOptions {
            saturation: None,
            ..Default::default()
        };
        let d = decode(&seq, 5000, 1, &views, &opts).unwrap();
        for (i, &u) in cols.iter().enumerate() {
            assert_eq!(d.status[i], PixelStatus::Valid as u8, "pixel {i} u={u}");
            assert!(
                (d.column[i] as f64 - u).abs() < 2e-3,
                "pixel {i}: {} vs {u}",
                d.column[i]
            );
        }
    }

    #[test]
    fn noisy_columns_within_bound_and_masks() {
        let seq = PatternSequence::new(1024, 768, 16, 6).unwrap();
        let cols: Vec<f64> = (0..4000).map(|i| i as f64 * 0.255).collect();
        let mut imgs = synth(&seq, &cols, 10.0, 180.0);
        // Gaussian-ish noise σ ≈ 1 grey level (sum of uniforms), deterministic
        let mut state = 12345u64;
        for img in imgs.iter_mut() {
            for v in img.iter_mut() {
                let mut acc = 0.0;
                for _ in 0..12 {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    acc += (state >> 40) as f32 / (1u64 << 24) as f32;
                }
                *v += acc - 6.0;
            }
        }
        // pixel 0..100: shadow (no projector light)
        for img in imgs.iter_mut() {
            for v in img[..100].iter_mut() {
                *v = 10.0;
            }
        }
        let views: Vec<&[f32]> = imgs.iter().map(|v| v.as_slice()).collect();
        let d = decode(&seq, 4000, 1, &views, &DecodeOptions::default()).unwrap();
        assert!(d.status[..100]
            .iter()
            .all(|&s| s == PixelStatus::Shadow as u8));
        let mut sq = 0.0;
        let mut n = 0;
        for (i, &u) in cols.iter().enumerate().skip(100) {
            if d.status[i] == PixelStatus::Valid as u8 {
                sq += (d.column[i] as f64 - u).powi(2);
                n += 1;
            }
        }
        assert!(n >= 3880, "only {n} of 3900 lit pixels valid");
        // σ_φ = √(2/N)·σ/B = 0.577/90 rad → σ_u = σ_φ·P/2π ≈ 0.016 px
        let rms = (sq / n as f64).sqrt();
        assert!(rms < 0.03, "column rms {rms}");
    }

    #[test]
    fn wrong_frame_count_or_size_is_an_error() {
        let seq = PatternSequence::new(64, 8, 8, 4).unwrap();
        let img = vec![0u8; 10];
        let views: Vec<&[u8]> = vec![&img; 3];
        assert!(matches!(
            decode(&seq, 10, 1, &views, &DecodeOptions::default()),
            Err(DecodeError::FrameCount { .. })
        ));
        let views: Vec<&[u8]> = vec![&img; seq.len()];
        assert!(matches!(
            decode(&seq, 5, 1, &views, &DecodeOptions::default()),
            Err(DecodeError::ImageSize { index: 0, .. })
        ));
    }
}
