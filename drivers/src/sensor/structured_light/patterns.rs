//! The projected pattern sequence: a white and a black frame, a Gray code with its inverse per
//! bit, and an N-step phase shift, all coding the projector column.
//!
//! Projector column coordinates follow the camera convention: pixel centres at integers, so
//! column `i` covers `[i − ½, i + ½)`. Internally `x = u + ½ ∈ [0, width)` is used.
//!
//! The Gray code resolves stripes half a phase period wide. Half-period stripes (one more bit than
//! the number of periods needs) let the decoder pick the phase period from the stripe centre,
//! which is a quarter period away from any stripe edge where a blurred bit may flip: the same
//! idea as the complementary Gray code of Zhang et al. (2018), without its extra frame.

use std::f64::consts::TAU;

/// What one frame of the sequence projects.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pattern {
    /// Full illumination: the reference for shadow detection.
    White,
    /// Projector dark: ambient light only.
    Black,
    /// Gray-code bit `bit` (0 = most significant), or its inverse.
    Gray { bit: u32, inverted: bool },
    /// Phase step `step` of `steps`: `½ + ½·cos(2π·x/period − 2π·step/steps)`.
    Phase { step: u32 },
}

/// Errors of a sequence definition.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PatternError {
    #[error("projector size must be at least 2×1 pixels, got {width}×{height}")]
    Size { width: u32, height: u32 },
    #[error("phase period must be an even number of projector pixels ≥ 4, got {0}")]
    Period(u32),
    #[error("phase shift needs at least 3 steps, got {0}")]
    Steps(u32),
}

/// A column-coding pattern sequence for a projector of `width × height` pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct PatternSequence {
    pub width: u32,
    pub height: u32,
    /// Phase period in projector pixels.
    pub period: u32,
    /// Number of phase-shifted frames.
    pub phase_steps: u32,
    /// Gray-code bits (stripes `period / 2` wide).
    pub gray_bits: u32,
}

impl PatternSequence {
    pub fn new(
        width: u32,
        height: u32,
        period: u32,
        phase_steps: u32,
    ) -> Result<Self, PatternError> {
        if width < 2 || height < 1 {
            return Err(PatternError::Size { width, height });
        }
        if period < 4 || !period.is_multiple_of(2) {
            return Err(PatternError::Period(period));
        }
        if phase_steps < 3 {
            return Err(PatternError::Steps(phase_steps));
        }
        let stripes = (2 * width).div_ceil(period);
        let gray_bits = 32 - (stripes.max(2) - 1).leading_zeros();
        Ok(PatternSequence {
            width,
            height,
            period,
            phase_steps,
            gray_bits,
        })
    }

    /// Number of frames: white, black, two per Gray bit, and the phase steps.
    pub fn len(&self) -> usize {
        2 + 2 * self.gray_bits as usize + self.phase_steps as usize
    }

    pub fn is_empty(&self) -> bool {
        false
    }

    /// Frame `index` of the sequence (`index < len()`).
    pub fn pattern(&self, index: usize) -> Pattern {
        let g = 2 * self.gray_bits as usize;
        match index {
            0 => Pattern::White,
            1 => Pattern::Black,
            i if i < 2 + g => Pattern::Gray {
                bit: ((i - 2) / 2) as u32,
                inverted: (i - 2) % 2 == 1,
            },
            i => {
                assert!(i < self.len(), "pattern index {i} out of {}", self.len());
                Pattern::Phase {
                    step: (i - 2 - g) as u32,
                }
            }
        }
    }

    /// Index of the first Gray-code frame (bit 0, not inverted).
    pub fn first_gray(&self) -> usize {
        2
    }

    /// Index of the first phase-shift frame.
    pub fn first_phase(&self) -> usize {
        2 + 2 * self.gray_bits as usize
    }

    /// Half-period stripe index of a column coordinate `u`.
    pub fn stripe(&self, u: f64) -> i64 {
        ((u + 0.5) / (self.period as f64 / 2.0)).floor() as i64
    }

    /// Relative projector radiance in [0, 1] of frame `index` at column coordinate `u`
    /// (continuous; outside the projector 0).
    pub fn intensity(&self, index: usize, u: f64) -> f64 {
        let x = u + 0.5;
        if !(0.0..self.width as f64).contains(&x) {
            return 0.0;
        }
        match self.pattern(index) {
            Pattern::White => 1.0,
            Pattern::Black => 0.0,
            Pattern::Gray { bit, inverted } => {
                let j = self.stripe(u) as u64;
                let gray = j ^ (j >> 1);
                let on = (gray >> (self.gray_bits - 1 - bit)) & 1 == 1;
                if on != inverted {
                    1.0
                } else {
                    0.0
                }
            }
            Pattern::Phase { step } => {
                let phi =
                    TAU * x / self.period as f64 - TAU * step as f64 / self.phase_steps as f64;
                0.5 + 0.5 * phi.cos()
            }
        }
    }

    /// The 8-bit projector image of frame `index` (row-major, `width × height`), sampled at pixel
    /// centres: what a real projector is loaded with.
    pub fn projector_image(&self, index: usize) -> Vec<u8> {
        let row: Vec<u8> = (0..self.width)
            .map(|i| (self.intensity(index, i as f64) * 255.0).round() as u8)
            .collect();
        let mut img = Vec::with_capacity(row.len() * self.height as usize);
        for _ in 0..self.height {
            img.extend_from_slice(&row);
        }
        img
    }

    /// Writes every frame's projector image as an 8-bit greyscale PNG `pattern_NNN.png`
    /// (`NNN` = sequence index) into `dir`: the files an integrator loads into the projector's
    /// pattern memory, frame `i` at slot `first_pattern + i`.
    pub fn write_projector_images(&self, dir: &std::path::Path) -> Result<(), String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        for i in 0..self.len() {
            let path = dir.join(format!("pattern_{i:03}.png"));
            image::save_buffer(
                &path,
                &self.projector_image(i),
                self.width,
                self.height,
                image::ExtendedColorType::L8,
            )
            .map_err(|e| format!("{}: {e}", path.display()))?;
        }
        Ok(())
    }
}

/// Inverse of the reflected binary code.
pub(crate) fn gray_to_binary(mut g: u32) -> u32 {
    let mut shift = 1;
    while shift < 32 {
        g ^= g >> shift;
        shift <<= 1;
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_layout() {
        let s = PatternSequence::new(1920, 1080, 16, 4).unwrap();
        // 1920 / 8 = 240 stripes → 8 bits
        assert_eq!(s.gray_bits, 8);
        assert_eq!(s.len(), 2 + 16 + 4);
        assert_eq!(s.pattern(0), Pattern::White);
        assert_eq!(s.pattern(1), Pattern::Black);
        assert_eq!(
            s.pattern(3),
            Pattern::Gray {
                bit: 0,
                inverted: true
            }
        );
        assert_eq!(s.pattern(s.first_phase()), Pattern::Phase { step: 0 });
        assert_eq!(s.pattern(s.len() - 1), Pattern::Phase { step: 3 });
        assert!(PatternSequence::new(1920, 1080, 15, 4).is_err());
        assert!(PatternSequence::new(1920, 1080, 16, 2).is_err());
    }

    #[test]
    fn gray_code_of_every_stripe_decodes_to_the_stripe() {
        let s = PatternSequence::new(1000, 1, 20, 4).unwrap();
        for i in 0..1000 {
            let u = i as f64;
            let mut g = 0u32;
            for b in 0..s.gray_bits {
                let on = s.intensity(s.first_gray() + 2 * b as usize, u);
                let off = s.intensity(s.first_gray() + 2 * b as usize + 1, u);
                assert_eq!(on + off, 1.0);
                g = (g << 1) | (on > off) as u32;
            }
            assert_eq!(gray_to_binary(g) as i64, s.stripe(u), "column {i}");
        }
    }

    #[test]
    fn projector_image_rows_repeat() {
        let s = PatternSequence::new(64, 3, 8, 4).unwrap();
        let img = s.projector_image(s.first_phase());
        assert_eq!(img.len(), 64 * 3);
        assert_eq!(&img[0..64], &img[128..192]);
        // x = 0.5 at column 0: ½ + ½ cos(2π·0.5/8)
        let want = (0.5 + 0.5 * (TAU * 0.5 / 8.0).cos()) * 255.0;
        assert_eq!(img[0], want.round() as u8);
    }
}
