//! Codebooks at inference: `id = argmax_k F · c_k` over the codes that training actually used.
//!
//! Training assigns each view's masks to codes one to one, so codes that only ever took a few
//! stray masks (or none) keep values near other objects' and split them at test time. A code
//! whose usage (the running share of training pixels assigned to it, `Codebook::usage`) is
//! below `min_usage` is left out of the argmax. `min_usage = 0` keeps every code, as released.

use crate::train::contrastive::FEATURE_DIM;

/// Per code: usage below `min_usage`. None when `min_usage` ≤ 0 or no usage was recorded (all
/// zero: codebooks made by clustering). The most used code always stays in.
pub fn exclusions(usage: &[f32], min_usage: f32) -> Vec<bool> {
    let recorded = usage.iter().any(|&u| u > 0.0);
    let mut excluded: Vec<bool> = usage.iter().map(|&u| recorded && min_usage > 0.0 && u < min_usage).collect();
    if excluded.iter().all(|&e| e) {
        if let Some(best) = (0..usage.len()).max_by(|&a, &b| usage[a].total_cmp(&usage[b])) {
            excluded[best] = false;
        }
    }
    excluded
}

#[derive(Clone, Debug, PartialEq)]
pub struct InferenceCodebook {
    /// `codes × 16` values.
    pub values: Vec<f32>,
    /// Per code: left out of the argmax.
    pub excluded: Vec<bool>,
}

impl InferenceCodebook {
    /// Every code takes part.
    pub fn new(values: Vec<f32>) -> InferenceCodebook {
        let codes = values.len() / FEATURE_DIM;
        InferenceCodebook { values, excluded: vec![false; codes] }
    }

    /// Codes whose usage is below `min_usage` are left out (no usage: every code takes part).
    /// At least one code always stays, the most used one.
    pub fn with_usage(values: Vec<f32>, usage: Option<&[f32]>, min_usage: f32) -> InferenceCodebook {
        let mut book = InferenceCodebook::new(values);
        if let Some(usage) = usage.filter(|u| u.len() == book.excluded.len()) {
            book.excluded = exclusions(usage, min_usage);
        }
        book
    }

    pub fn codes(&self) -> usize {
        self.excluded.len()
    }

    pub fn active_codes(&self) -> usize {
        self.excluded.iter().filter(|&&e| !e).count()
    }

    /// `argmax_k f · c_k` over the codes taking part; ties go to the lowest code (as on the GPU).
    pub fn argmax(&self, f: &[f32]) -> Option<u32> {
        let mut best = None;
        let mut best_score = f32::NEG_INFINITY;
        for (k, code) in self.values.chunks_exact(FEATURE_DIM).enumerate() {
            if self.excluded[k] {
                continue;
            }
            let s: f32 = code.iter().zip(f).map(|(a, b)| a * b).sum();
            if s > best_score {
                best_score = s;
                best = Some(k as u32);
            }
        }
        best
    }

    /// The layout the GPU argmax kernels read: the values, then one flag per code (1 = left
    /// out), padded to whole vec4s.
    pub fn gpu_words(&self) -> Vec<f32> {
        let mut words = self.values.clone();
        words.extend(self.excluded.iter().map(|&e| if e { 1.0 } else { 0.0 }));
        words.resize(self.values.len() + self.codes().next_multiple_of(4), 0.0);
        words
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn book() -> Vec<f32> {
        let mut v = vec![0.0f32; 3 * 16];
        v[0] = 1.0; // code 0: +x
        v[16] = 0.9; // code 1: +x, a little shorter
        v[32 + 1] = 1.0; // code 2: +y
        v
    }

    #[test]
    fn unused_codes_leave_the_argmax() {
        let f = {
            let mut f = [0.0f32; 16];
            f[0] = 1.0;
            f
        };
        assert_eq!(InferenceCodebook::new(book()).argmax(&f), Some(0));
        let b = InferenceCodebook::with_usage(book(), Some(&[1e-5, 0.2, 0.3]), 1e-3);
        assert_eq!((b.argmax(&f), b.active_codes()), (Some(1), 2));
        // min_usage 0 (released): every code.
        assert_eq!(InferenceCodebook::with_usage(book(), Some(&[1e-5, 0.2, 0.3]), 0.0).argmax(&f), Some(0));
        // Nothing reaches the threshold: the most used code stays.
        let b = InferenceCodebook::with_usage(book(), Some(&[1e-5, 2e-5, 1e-6]), 1e-3);
        assert_eq!((b.argmax(&f), b.active_codes()), (Some(1), 1));
        assert_eq!(b.gpu_words().len(), 48 + 4);
        // No usage recorded (a clustering codebook): every code.
        assert_eq!(InferenceCodebook::with_usage(book(), Some(&[0.0; 3]), 1e-3).active_codes(), 3);
        assert_eq!(&b.gpu_words()[48..], &[1.0, 0.0, 1.0, 0.0]);
    }
}
