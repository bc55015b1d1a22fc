//! PNG writers for the scene folder (every file goes to a temporary name, then is renamed).

use std::path::Path;

use anyhow::Context;
use image::codecs::png::PngEncoder;
use image::{ExtendedColorType, ImageEncoder};

use crate::model::ply::write_atomic;

fn encode(path: &Path, width: u32, height: u32, bytes: &[u8], color: ExtendedColorType) -> anyhow::Result<()> {
    let mut png = Vec::new();
    PngEncoder::new(&mut png)
        .write_image(bytes, width, height, color)
        .with_context(|| format!("{}: cannot encode PNG", path.display()))?;
    write_atomic(path, &png).with_context(|| format!("{}: cannot write", path.display()))
}

pub fn write_rgb8(path: &Path, width: u32, height: u32, rgb: &[u8]) -> anyhow::Result<()> {
    encode(path, width, height, rgb, ExtendedColorType::Rgb8)
}

/// Writes ids as an 8-bit gray PNG when `sixteen` is false (every id must then be ≤ 255), else
/// 16-bit.
pub fn write_ids<T: Copy + Into<u32>>(path: &Path, width: u32, height: u32, ids: &[T], sixteen: bool) -> anyhow::Result<()> {
    if sixteen {
        // PNG stores 16-bit samples big-endian; the encoder takes them in native order.
        let mut bytes = Vec::with_capacity(ids.len() * 2);
        for &v in ids {
            let v: u32 = v.into();
            anyhow::ensure!(v <= u16::MAX as u32, "{}: id {v} does not fit 16 bits", path.display());
            bytes.extend_from_slice(&(v as u16).to_ne_bytes());
        }
        encode(path, width, height, &bytes, ExtendedColorType::L16)
    } else {
        let mut bytes = Vec::with_capacity(ids.len());
        for &v in ids {
            let v: u32 = v.into();
            anyhow::ensure!(v <= u8::MAX as u32, "{}: id {v} does not fit 8 bits", path.display());
            bytes.push(v as u8);
        }
        encode(path, width, height, &bytes, ExtendedColorType::L8)
    }
}
