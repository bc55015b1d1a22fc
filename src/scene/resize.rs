//! Image resizing for training photos: an exact area (box) filter when shrinking, so every source
//! pixel counts once (no aliasing); `image`'s Triangle filter when enlarging.

use rayon::prelude::*;

use super::RgbImage;

pub(crate) fn resize(img: RgbImage, width: u32, height: u32) -> RgbImage {
    if (img.width, img.height) == (width, height) {
        return img;
    }
    if width <= img.width && height <= img.height {
        let tmp = area_rows(&img, width);
        return area_cols(&tmp, height);
    }
    let Some(buf) = image::Rgb32FImage::from_raw(img.width, img.height, img.data) else {
        // Unreachable for images built by this module; keep the size promise anyway.
        return RgbImage { width, height, data: vec![0.0; width as usize * height as usize * 3] };
    };
    let out = image::imageops::resize(&buf, width, height, image::imageops::FilterType::Triangle);
    RgbImage { width, height, data: out.into_raw() }
}

/// For each output sample, the first source index and the weights of the source samples it covers.
fn area_weights(src: u32, dst: u32) -> Vec<(usize, Vec<f32>)> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|o| {
            let a = o as f64 * scale;
            let b = ((o + 1) as f64 * scale).min(src as f64);
            let first = a.floor() as usize;
            let last = (b.ceil() as usize).clamp(first + 1, src as usize);
            let w = (first..last).map(|i| ((b.min(i as f64 + 1.0) - a.max(i as f64)).max(0.0) / scale) as f32).collect();
            (first, w)
        })
        .collect()
}

/// Shrinks the width.
fn area_rows(img: &RgbImage, width: u32) -> RgbImage {
    if width == img.width {
        return img.clone();
    }
    let weights = area_weights(img.width, width);
    let (sw, dw) = (img.width as usize * 3, width as usize * 3);
    let mut data = vec![0.0f32; dw * img.height as usize];
    data.par_chunks_mut(dw).zip(img.data.par_chunks(sw)).for_each(|(out, row)| {
        for (o, (first, w)) in weights.iter().enumerate() {
            let mut acc = [0.0f32; 3];
            for (j, &wt) in w.iter().enumerate() {
                let p = &row[(first + j) * 3..(first + j) * 3 + 3];
                acc[0] += wt * p[0];
                acc[1] += wt * p[1];
                acc[2] += wt * p[2];
            }
            out[o * 3..o * 3 + 3].copy_from_slice(&acc);
        }
    });
    RgbImage { width, height: img.height, data }
}

/// Shrinks the height.
fn area_cols(img: &RgbImage, height: u32) -> RgbImage {
    if height == img.height {
        return img.clone();
    }
    let weights = area_weights(img.height, height);
    let stride = img.width as usize * 3;
    let mut data = vec![0.0f32; stride * height as usize];
    data.par_chunks_mut(stride).zip(weights.par_iter()).for_each(|(out, (first, w))| {
        for (j, &wt) in w.iter().enumerate() {
            let row = &img.data[(first + j) * stride..(first + j + 1) * stride];
            for (o, &v) in out.iter_mut().zip(row) {
                *o += wt * v;
            }
        }
    });
    RgbImage { width: img.width, height, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(w: u32, h: u32, f: impl Fn(u32, u32) -> f32) -> RgbImage {
        let mut data = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let v = f(x, y);
                data.extend_from_slice(&[v, v, v]);
            }
        }
        RgbImage { width: w, height: h, data }
    }

    #[test]
    fn integer_factor_is_a_box_average() {
        let src = img(4, 4, |x, y| (x + 4 * y) as f32);
        let out = resize(src, 2, 2);
        let g: Vec<f32> = out.data.chunks(3).map(|p| p[0]).collect();
        assert_eq!(g, vec![2.5, 4.5, 10.5, 12.5]);
    }

    #[test]
    fn fractional_factor_preserves_the_mean() {
        let src = img(7, 5, |x, y| ((x * 13 + y * 7) % 10) as f32);
        let mean = src.data.iter().sum::<f32>() / src.data.len() as f32;
        let out = resize(src, 3, 2);
        let m2 = out.data.iter().sum::<f32>() / out.data.len() as f32;
        assert!((mean - m2).abs() < 1e-4, "{mean} vs {m2}");
        let up = resize(img(2, 2, |_, _| 0.5), 5, 3);
        assert_eq!(up.data.len(), 5 * 3 * 3);
        assert!(up.data.iter().all(|&v| (v - 0.5).abs() < 1e-5));
    }
}
