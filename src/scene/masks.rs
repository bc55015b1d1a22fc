//! Per-view instance-id masks: single-channel PNGs (8- or 16-bit grayscale, or palette indices),
//! validated by header at load time and nearest-resized to the training size when read.

use std::io::Read;
use std::path::Path;

use super::{list_some, MaskLevel, SceneError, View, ViewSizes};

/// Masks this many pixels off the image size are taken as rounding slips and resized.
const SIZE_SLACK: u32 = 2;

pub(crate) const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// The fields of a PNG's IHDR chunk that matter here.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PngHeader {
    pub width: u32,
    pub height: u32,
    pub bit_depth: u8,
    /// 0 gray, 2 RGB, 3 palette, 4 gray+alpha, 6 RGBA.
    pub color_type: u8,
}

fn parse_ihdr(bytes: &[u8], path: &Path) -> Result<PngHeader, SceneError> {
    if bytes.len() < 33 || bytes[..8] != PNG_SIGNATURE || &bytes[12..16] != b"IHDR" {
        return Err(SceneError::invalid(path, "not a PNG file (masks must be PNG)"));
    }
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    Ok(PngHeader { width: be(16), height: be(20), bit_depth: bytes[24], color_type: bytes[25] })
}

/// Reads only the first 33 bytes of the file.
pub(crate) fn png_header(path: &Path) -> Result<PngHeader, SceneError> {
    let mut head = Vec::with_capacity(33);
    std::fs::File::open(path)
        .and_then(|f| f.take(33).read_to_end(&mut head))
        .map_err(|e| SceneError::io(path, e))?;
    parse_ihdr(&head, path)
}

fn check_single_channel(h: &PngHeader, path: &Path) -> Result<(), SceneError> {
    match h.color_type {
        0 | 3 | 4 => Ok(()),
        _ => Err(SceneError::invalid(
            path,
            "mask is an RGB(A) PNG; masks must be single-channel instance ids (8- or 16-bit grayscale or palette)",
        )),
    }
}

/// For every mask level whose folder exists (of `wanted`, when given), checks each view has a
/// usable `<stem>.png` and records it in `View::masks`. Returns the levels attached.
pub(crate) fn attach(root: &Path, views: &mut [View], sizes: &[ViewSizes], wanted: Option<&[MaskLevel]>, warnings: &mut Vec<String>) -> Result<Vec<MaskLevel>, SceneError> {
    let mut levels = Vec::new();
    for level in MaskLevel::ALL {
        let dir = root.join(level.folder());
        if !dir.is_dir() || wanted.is_some_and(|w| !w.contains(&level)) {
            continue;
        }
        let mut off = Vec::new();
        for (view, size) in views.iter_mut().zip(sizes) {
            let path = dir.join(format!("{}.png", view.stem));
            if !path.is_file() {
                let other = ["jpg", "jpeg", "tif", "tiff", "bmp", "webp"].iter().map(|e| dir.join(format!("{}.{e}", view.stem))).find(|p| p.is_file());
                let hint = other.map(|p| format!("; {} is there, but masks must be lossless PNG", p.display())).unwrap_or_default();
                return Err(SceneError::invalid(&path, format!("mask is missing ({} exists, so every view needs one){hint}", level.folder())));
            }
            let h = png_header(&path)?;
            check_single_channel(&h, &path)?;
            let mask = (h.width, h.height);
            let train = (view.camera.width, view.camera.height);
            let candidates = [train, size.originals[0], size.originals[1]];
            if !candidates.contains(&mask) {
                let near = |(w, h): (u32, u32)| w.abs_diff(mask.0) <= SIZE_SLACK && h.abs_diff(mask.1) <= SIZE_SLACK;
                if !candidates.iter().any(|&c| near(c)) {
                    let (ow, oh) = size.originals[1];
                    let expected = if (ow, oh) == train {
                        format!("{ow}×{oh} (the image's size)")
                    } else {
                        format!("{ow}×{oh} (the image) or {}×{} (the training size)", train.0, train.1)
                    };
                    return Err(SceneError::invalid(&path, format!("mask is {}×{}, expected {expected}", mask.0, mask.1)));
                }
                off.push(view.stem.clone());
            }
            view.masks.push((level, path));
        }
        if !off.is_empty() {
            warnings.push(format!(
                "{}: {} of {} masks are a few pixels off the image size and will be nearest-resized: {}",
                level.folder(),
                off.len(),
                views.len(),
                list_some(&off)
            ));
        }
        levels.push(level);
    }
    Ok(levels)
}

/// The PLTE chunk of the PNG at `path` (`None` when it has none or cannot be read).
pub fn palette_of(path: &Path) -> Option<Vec<u8>> {
    palette(&std::fs::read(path).ok()?).map(<[u8]>::to_vec)
}

/// The palette (PLTE) of a PNG, if it has one; chunk lengths are bounds-checked.
fn palette(bytes: &[u8]) -> Option<&[u8]> {
    let mut pos = 8;
    while pos + 8 <= bytes.len() {
        let len = u32::from_be_bytes([bytes[pos], bytes[pos + 1], bytes[pos + 2], bytes[pos + 3]]) as usize;
        let kind = &bytes[pos + 4..pos + 8];
        let data = bytes.get(pos + 8..(pos + 8).checked_add(len)?)?;
        match kind {
            b"PLTE" => return Some(data),
            b"IDAT" | b"IEND" => return None,
            _ => pos = pos + 12 + len,
        }
    }
    None
}

/// The palette indices of a palette PNG's pixels, row by row (1-, 2-, 4- or 8-bit).
fn palette_indices(bytes: &[u8]) -> Result<Vec<u16>, String> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(|e| e.to_string())?;
    let mut buf = vec![0; reader.output_buffer_size().ok_or("the image is too large")?];
    let info = reader.next_frame(&mut buf).map_err(|e| e.to_string())?;
    let bits = info.bit_depth as usize;
    if info.color_type != png::ColorType::Indexed || !matches!(bits, 1 | 2 | 4 | 8) {
        return Err(format!("a palette PNG decoded as {:?} at {bits} bits", info.color_type));
    }
    let (w, h) = (info.width as usize, info.height as usize);
    let per_byte = 8 / bits;
    let mask = ((1u16 << bits) - 1) as u8;
    let mut out = Vec::with_capacity(w * h);
    for row in buf.chunks(info.line_size).take(h) {
        out.extend((0..w).map(|x| {
            let shift = 8 - bits * (x % per_byte + 1);
            ((row[x / per_byte] >> shift) & mask) as u16
        }));
    }
    Ok(out)
}

/// Loads a mask as instance ids, nearest-resized to `width × height`. Gray (8/16-bit) values and
/// palette indices are the ids; gray+alpha takes the gray channel; RGB is an error.
pub fn load_mask(path: &Path, width: u32, height: u32) -> Result<Vec<u16>, SceneError> {
    let bytes = std::fs::read(path).map_err(|e| SceneError::io(path, e))?;
    let header = parse_ihdr(&bytes, path)?;
    check_single_channel(&header, path)?;
    let undecodable = |e: String| SceneError::invalid(path, format!("cannot decode mask: {e}"));
    let (sw, sh) = (header.width, header.height);
    let ids: Vec<u16> = match header.color_type {
        // The indices themselves: two entries may share a colour (image would expand them to
        // colours and merge them).
        3 => palette_indices(&bytes).map_err(undecodable)?,
        _ => {
            let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).map_err(|e| undecodable(e.to_string()))?;
            // The decoder scales 1/2/4-bit gray up to 8 bits; undo that so ids stay ids.
            let unscale = if header.bit_depth < 8 { 255 / ((1u16 << header.bit_depth) - 1) } else { 1 };
            match img {
                image::DynamicImage::ImageLuma8(b) => b.into_raw().into_iter().map(|v| v as u16 / unscale).collect(),
                image::DynamicImage::ImageLumaA8(b) => b.into_raw().chunks_exact(2).map(|p| p[0] as u16 / unscale).collect(),
                image::DynamicImage::ImageLuma16(b) => b.into_raw(),
                image::DynamicImage::ImageLumaA16(b) => b.into_raw().chunks_exact(2).map(|p| p[0]).collect(),
                other => return Err(SceneError::invalid(path, format!("unexpected mask pixel format {:?}", other.color()))),
            }
        }
    };
    Ok(nearest_resize(&ids, sw, sh, width, height))
}

fn nearest_resize(ids: &[u16], sw: u32, sh: u32, w: u32, h: u32) -> Vec<u16> {
    if (sw, sh) == (w, h) {
        return ids.to_vec();
    }
    if sw == 0 || sh == 0 || ids.len() < sw as usize * sh as usize {
        return vec![0; w as usize * h as usize];
    }
    let map = |o: u32, dst: u32, src: u32| (((o as u64 * 2 + 1) * src as u64 / (dst as u64 * 2)) as usize).min(src as usize - 1);
    let xs: Vec<usize> = (0..w).map(|x| map(x, w, sw)).collect();
    let mut out = Vec::with_capacity(w as usize * h as usize);
    for y in 0..h {
        let row = map(y, h, sh) * sw as usize;
        out.extend(xs.iter().map(|&x| ids[row + x]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::super::{colmap, load_scene, Camera, LoadOptions};
    use super::*;
    use glam::{Mat3, Vec3};

    fn scene_with_masks(name: &str, mask_size: (u32, u32)) -> TempDir {
        let root = temp_dir(name);
        let views: Vec<(String, Camera)> = (0..3)
            .map(|i| {
                let c = Camera { width: 40, height: 30, fx: 30.0, fy: 30.0, cx: 20.0, cy: 15.0, rotation: Mat3::IDENTITY, translation: Vec3::new(i as f32, 0.0, 3.0) };
                (format!("v{i}.jpg"), c)
            })
            .collect();
        colmap::write_binary(&root.join("sparse/0"), &views, None).unwrap();
        for (n, _) in &views {
            write_png(&root.join("images").join(n), 40, 30);
            let stem = n.trim_end_matches(".jpg");
            let m = image::GrayImage::from_fn(mask_size.0, mask_size.1, |x, _| image::Luma([(x / 10) as u8]));
            std::fs::create_dir_all(root.join("object_mask")).unwrap();
            m.save(root.join("object_mask").join(format!("{stem}.png"))).unwrap();
        }
        root
    }

    #[test]
    fn masks_are_attached_and_checked() {
        let root = scene_with_masks("masks-ok", (40, 30));
        let scene = load_scene(&root, &LoadOptions::default()).unwrap();
        assert_eq!(scene.mask_levels, vec![MaskLevel::Object]);
        assert!(scene.warnings.is_empty(), "{:?}", scene.warnings);
        let v = scene.all_views().next().unwrap();
        assert_eq!(v.masks.len(), 1);
        let ids = load_mask(&v.masks[0].1, 20, 15).unwrap();
        assert_eq!(ids.len(), 300);
        assert_eq!(&ids[..20], &[0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 3, 3, 3, 3, 3]);

        // Original-size masks are fine after downscaling too.
        let scene = load_scene(&root, &LoadOptions { downscale: Some(2), ..LoadOptions::default() }).unwrap();
        assert!(scene.warnings.is_empty(), "{:?}", scene.warnings);
    }

    #[test]
    fn only_the_mask_levels_asked_for_are_checked() {
        // A bad object level stops a load that uses it, not one that trains colour only or
        // reads another level.
        let root = scene_with_masks("masks-unused", (20, 30));
        assert!(load_scene(&root, &LoadOptions::default()).is_err());
        let colour = load_scene(&root, &LoadOptions { mask_levels: Some(Vec::new()), ..LoadOptions::default() }).unwrap();
        assert!(colour.mask_levels.is_empty() && colour.all_views().all(|v| v.masks.is_empty()));
        let fine = load_scene(&root, &LoadOptions { mask_levels: Some(vec![MaskLevel::Fine]), ..LoadOptions::default() }).unwrap();
        assert!(fine.mask_levels.is_empty());
    }

    #[test]
    fn masks_one_pixel_off_are_resized_with_a_warning() {
        let root = scene_with_masks("masks-off", (41, 29));
        let scene = load_scene(&root, &LoadOptions::default()).unwrap();
        assert_eq!(scene.warnings.len(), 1, "{:?}", scene.warnings);
        assert!(scene.warnings[0].contains("object_mask") && scene.warnings[0].contains("3 of 3"));
        let v = scene.all_views().next().unwrap();
        assert_eq!(load_mask(&v.masks[0].1, 40, 30).unwrap().len(), 1200);
    }

    #[test]
    fn bad_masks_are_errors_naming_the_file() {
        let root = scene_with_masks("masks-bad", (20, 30));
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("v0.png") && err.contains("20×30") && err.contains("40×30"), "{err}");
        assert!(!err.contains("training size"), "the one expected size is named twice: {err}");
        let err = load_scene(&root, &LoadOptions { downscale: Some(2), ..LoadOptions::default() }).unwrap_err().to_string();
        assert!(err.contains("40×30 (the image) or 20×15 (the training size)"), "{err}");
        // Downscaled below 16 px the images are refused before their masks are looked at.
        let err = load_scene(&root, &LoadOptions { downscale: Some(4), ..LoadOptions::default() }).unwrap_err().to_string();
        assert!(err.contains("--downscale 4") && err.contains("10×8"), "{err}");

        let root = scene_with_masks("masks-missing", (40, 30));
        std::fs::remove_file(root.join("object_mask/v1.png")).unwrap();
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("v1.png") && err.contains("missing"), "{err}");

        let root = scene_with_masks("masks-rgb", (40, 30));
        write_png(&root.join("object_mask/v2.png"), 40, 30);
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("v2.png") && err.contains("single-channel"), "{err}");
        let err = load_mask(&root.join("object_mask/v2.png"), 40, 30).unwrap_err().to_string();
        assert!(err.contains("single-channel"), "{err}");
    }

    #[test]
    fn sixteen_bit_and_gray_alpha_masks() {
        let dir = temp_dir("mask16");
        let p = dir.join("m.png");
        let m = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(4, 2, |x, y| image::Luma([(x + 4 * y) as u16 * 1000]));
        m.save(&p).unwrap();
        assert_eq!(load_mask(&p, 4, 2).unwrap(), vec![0, 1000, 2000, 3000, 4000, 5000, 6000, 7000]);
        // Nearest samples at pixel centres: source (1, 1) and (3, 1).
        assert_eq!(load_mask(&p, 2, 1).unwrap(), vec![5000, 7000]);
        let la = image::ImageBuffer::<image::LumaA<u8>, Vec<u8>>::from_fn(2, 1, |x, _| image::LumaA([x as u8 + 7, 255]));
        la.save(&p).unwrap();
        assert_eq!(load_mask(&p, 2, 1).unwrap(), vec![7, 8]);
    }

    #[test]
    fn palette_masks_give_indices() {
        // A hand-built 2×1 palette PNG (indices 2, 1): the png encoder inside `image` is not
        // exposed.
        let dir = temp_dir("mask-plte");
        let p = dir.join("m.png");
        std::fs::write(&p, palette_png(&[[0, 0, 0], [128, 0, 0], [0, 128, 0]], 2, 1, &[2, 1])).unwrap();
        assert_eq!(png_header(&p).unwrap().color_type, 3);
        assert_eq!(load_mask(&p, 2, 1).unwrap(), vec![2, 1]);
        // Entries that share a colour (an all-black palette) stay apart: the index is the id.
        std::fs::write(&p, palette_png(&[[0, 0, 0]; 4], 4, 1, &[0, 3, 1, 2])).unwrap();
        assert_eq!(load_mask(&p, 4, 1).unwrap(), vec![0, 3, 1, 2]);
    }
}
