//! NeRF / instant-ngp / nerfstudio `transforms*.json` scenes and their writer.

use std::path::{Path, PathBuf};

use glam::{Mat3, Mat4, Vec4};
use serde_json::{json, Map, Value};

use super::{image_dims, list_some, Camera, SceneError, Source, SourceView};
use crate::model::ply::write_atomic;

const DISTORTION_KEYS: [&str; 6] = ["k1", "k2", "k3", "k4", "p1", "p2"];
const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// `(main json, optional test json)`: `transforms.json`, or `transforms_train.json` with
/// `transforms_test.json` when present.
pub(crate) fn find(root: &Path) -> Option<(PathBuf, Option<PathBuf>)> {
    let single = root.join("transforms.json");
    if single.is_file() {
        return Some((single, None));
    }
    let train = root.join("transforms_train.json");
    let test = root.join("transforms_test.json");
    train.is_file().then(|| (train, test.is_file().then_some(test)))
}

pub(crate) fn load(root: &Path, images_dir: Option<&str>) -> Result<Source, SceneError> {
    let (main, test) = find(root).ok_or_else(|| SceneError::invalid(root.join("transforms.json"), "file is missing"))?;
    let mut warnings = Vec::new();
    let mut distortion = false;
    let mut views = read_file(&main, root, images_dir, &mut warnings, &mut distortion)?;
    let unused = ["transforms_train.json", "transforms_test.json"].map(|f| root.join(f)).into_iter().filter(|p| *p != main && test.as_ref() != Some(p) && p.is_file());
    for p in unused {
        warnings.push(format!(
            "{} is not read: {} is there, and it holds every view (put the test views in splits.json, or use transforms_train.json with transforms_test.json)",
            file_name(&p),
            file_name(&main)
        ));
    }
    let mut test_names = None;
    if let Some(test) = test {
        let test_views = read_file(&test, root, images_dir, &mut warnings, &mut distortion)?;
        test_names = Some(test_views.iter().map(|v| v.name.clone()).collect());
        views.extend(test_views);
    }
    if distortion {
        warnings.push(format!("{}: lens distortion (k1/k2/p1/p2) is ignored; images are treated as undistorted pinhole", file_name(&main)));
    }
    Ok(Source { views, test_names, points: None, warnings })
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// A number from the frame, else from the top level; present-but-not-a-number is an error.
fn number(frame: &Map<String, Value>, top: &Map<String, Value>, key: &str, path: &Path, what: &str) -> Result<Option<f64>, SceneError> {
    match frame.get(key).or_else(|| top.get(key)) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => v
            .as_f64()
            .filter(|x| x.is_finite())
            .map(Some)
            .ok_or_else(|| SceneError::invalid(path, format!("{what}: {key} is not a number ({v})"))),
    }
}

/// The image a `file_path` refers to, trying the usual extensions when it has none that exists.
fn resolve_image(base: &Path, root: &Path, file_path: &str, images_dir: Option<&str>) -> (PathBuf, Option<PathBuf>) {
    let rel = Path::new(file_path);
    let path = match (images_dir, rel.file_name()) {
        (Some(dir), Some(name)) => root.join(dir).join(name),
        _ => base.join(rel),
    };
    if path.is_file() {
        return (path.clone(), Some(path));
    }
    for ext in IMAGE_EXTENSIONS {
        let mut p = path.clone().into_os_string();
        p.push(".");
        p.push(ext);
        let p = PathBuf::from(p);
        if p.is_file() {
            return (path, Some(p));
        }
    }
    (path, None)
}

fn read_file(path: &Path, root: &Path, images_dir: Option<&str>, warnings: &mut Vec<String>, distortion: &mut bool) -> Result<Vec<SourceView>, SceneError> {
    let text = std::fs::read_to_string(path).map_err(|e| SceneError::io(path, e))?;
    let json: Value = serde_json::from_str(&text).map_err(|e| SceneError::invalid(path, format!("not valid JSON: {e}")))?;
    let top = json.as_object().ok_or_else(|| SceneError::invalid(path, "top level is not a JSON object"))?;
    let frames = top.get("frames").and_then(Value::as_array).ok_or_else(|| SceneError::invalid(path, "no frames array"))?;
    if frames.is_empty() {
        return Err(SceneError::invalid(path, "frames array is empty"));
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let fname = file_name(path);
    if let Some(dir) = images_dir.filter(|d| !root.join(d).is_dir()) {
        return Err(SceneError::invalid(&root.join(dir), format!("the image folder is missing (--images {dir})")));
    }
    let mut views = Vec::with_capacity(frames.len());
    let mut missing = Vec::new();
    // Frames whose size is known only from a substitute image (--images) of unknown scale.
    let mut size_from_substitute = 0usize;
    let mut loss_masks = 0usize;
    for (i, frame) in frames.iter().enumerate() {
        let frame = frame.as_object().ok_or_else(|| SceneError::invalid(path, format!("frame {i} is not an object")))?;
        let file_path = frame.get("file_path").and_then(Value::as_str).ok_or_else(|| SceneError::invalid(path, format!("frame {i} has no file_path")))?;
        let what = format!("frame {i} ({file_path})");
        let (wanted, found) = resolve_image(base, root, file_path, images_dir);
        let Some(image_path) = found else {
            missing.push(wanted.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| file_path.to_string()));
            continue;
        };

        // instant-ngp's colmap2nerf marks an equidistant fisheye so (k1..k4 beside it): not a
        // pinhole even with zero coefficients.
        if frame.get("is_fisheye").or_else(|| top.get("is_fisheye")).and_then(Value::as_bool) == Some(true) {
            return Err(SceneError::invalid(path, format!("{what}: is_fisheye: fisheye cameras are not supported (pinhole cameras only); undistort the images first")));
        }
        if frame.get("mask_path").is_some() {
            loss_masks += 1;
        }
        if let Some(model) = frame.get("camera_model").or_else(|| top.get("camera_model")).and_then(Value::as_str) {
            if model != "OPENCV" && model != "PINHOLE" && model != "SIMPLE_PINHOLE" {
                return Err(SceneError::invalid(path, format!("{what}: camera_model {model} is not supported (pinhole cameras only)")));
            }
        }
        for key in DISTORTION_KEYS {
            if number(frame, top, key, path, &what)?.is_some_and(|v| v != 0.0) {
                *distortion = true;
            }
        }

        let c2w = matrix(frame.get("transform_matrix")).ok_or_else(|| {
            SceneError::invalid(path, format!("{what}: transform_matrix must be a 3×4 or 4×4 array of finite numbers"))
        })?;
        let size = |key: &str| -> Result<Option<u32>, SceneError> {
            match number(frame, top, key, path, &what)? {
                Some(v) if v >= 1.0 && v <= u32::MAX as f64 && v.fract() == 0.0 => Ok(Some(v as u32)),
                Some(v) => Err(SceneError::invalid(path, format!("{what}: {key} = {v} is not a valid image size"))),
                None => Ok(None),
            }
        };
        // Without w/h the intrinsics are for the image file_path names (instant-ngp); with
        // --images that is not the image read, which may be a downscaled copy.
        let (width, height) = match (size("w")?, size("h")?) {
            (Some(w), Some(h)) => (w, h),
            _ => match images_dir.and_then(|_| resolve_image(base, root, file_path, None).1) {
                Some(original) => image_dims(&original)?,
                None => {
                    size_from_substitute += images_dir.is_some() as usize;
                    image_dims(&image_path)?
                }
            },
        };
        let (w, h) = (width as f64, height as f64);
        // The frame's own intrinsics (focal or angle) before the file's shared ones.
        let focal = |fl: &str, angle: &str, extent: f64| -> Result<Option<f64>, SceneError> {
            for scope in [frame, top] {
                if let Some(f) = number(scope, scope, fl, path, &what)? {
                    return Ok(Some(f));
                }
                if let Some(a) = number(scope, scope, angle, path, &what)? {
                    return Ok(Some(0.5 * extent / (0.5 * a).tan()));
                }
            }
            Ok(None)
        };
        let fx = focal("fl_x", "camera_angle_x", w)?
            .ok_or_else(|| SceneError::invalid(path, format!("{what}: no focal length (fl_x or camera_angle_x)")))?;
        let fy = focal("fl_y", "camera_angle_y", h)?.unwrap_or(fx);
        let cx = number(frame, top, "cx", path, &what)?.unwrap_or(w / 2.0);
        let cy = number(frame, top, "cy", path, &what)?.unwrap_or(h / 2.0);
        if !(fx > 0.0 && fy > 0.0 && fx.is_finite() && fy.is_finite()) {
            return Err(SceneError::invalid(path, format!("{what}: bad focal length fx={fx} fy={fy}")));
        }
        if Mat3::from_mat4(c2w).determinant().abs() < 1e-9 {
            return Err(SceneError::invalid(path, format!("{what}: transform_matrix has a singular rotation")));
        }
        let camera = Camera::from_opengl_c2w(c2w, width, height, fx as f32, fy as f32, cx as f32, cy as f32);
        let name = image_path.strip_prefix(base).unwrap_or(&image_path).to_string_lossy().into_owned();
        views.push(SourceView { name, image_path, camera, camera_source: fname.clone() });
    }
    if views.is_empty() {
        return Err(SceneError::invalid(path, format!("none of the {} frames has its image: {}", frames.len(), list_some(&missing))));
    }
    if !missing.is_empty() {
        warnings.push(format!("{fname}: skipped {} of {} frames whose image is missing: {}", missing.len(), frames.len(), list_some(&missing)));
    }
    if size_from_substitute > 0 {
        warnings.push(format!(
            "{fname}: {size_from_substitute} frames have no w/h and their file_path images are absent: their intrinsics are taken to be for the --images {} size",
            images_dir.unwrap_or_default()
        ));
    }
    if loss_masks > 0 {
        warnings.push(format!("{fname}: the mask_path of {loss_masks} frames (loss masks) is not used: every pixel is trained"));
    }
    Ok(views)
}

/// A row-major 3×4 or 4×4 JSON matrix.
fn matrix(v: Option<&Value>) -> Option<Mat4> {
    let rows = v?.as_array()?;
    if rows.len() != 3 && rows.len() != 4 {
        return None;
    }
    let mut m = [[0.0f32; 4]; 4];
    m[3] = [0.0, 0.0, 0.0, 1.0];
    for (r, row) in rows.iter().enumerate() {
        let row = row.as_array().filter(|row| row.len() == 4)?;
        for (c, x) in row.iter().enumerate() {
            let x = x.as_f64().filter(|x| x.is_finite())?;
            m[r][c] = x as f32;
        }
    }
    let [r0, r1, r2, r3] = m.map(Vec4::from_array);
    Some(Mat4::from_cols(r0, r1, r2, r3).transpose())
}

/// The OpenGL camera-to-world matrix of a camera (inverse of `Camera::from_opengl_c2w`).
pub fn opengl_c2w(camera: &Camera) -> Mat4 {
    let flip = Mat3::from_diagonal(glam::Vec3::new(1.0, -1.0, -1.0));
    let r = camera.rotation.transpose() * flip;
    Mat4::from_cols(r.x_axis.extend(0.0), r.y_axis.extend(0.0), r.z_axis.extend(0.0), camera.center().extend(1.0))
}

/// Writes a transforms.json with per-frame intrinsics (`fl_x fl_y cx cy w h`) and OpenGL
/// camera-to-world matrices; `file_path` is relative to the json's folder.
pub fn write_transforms(path: &Path, frames: &[(String, Camera)]) -> std::io::Result<()> {
    let frames: Vec<Value> = frames
        .iter()
        .map(|(file_path, c)| {
            let m = opengl_c2w(c).transpose().to_cols_array_2d();
            let rows: Vec<Vec<f64>> = m.iter().map(|r| r.iter().map(|&v| v as f64).collect()).collect();
            json!({
                "file_path": file_path,
                "fl_x": c.fx as f64, "fl_y": c.fy as f64, "cx": c.cx as f64, "cy": c.cy as f64,
                "w": c.width, "h": c.height,
                "transform_matrix": rows,
            })
        })
        .collect();
    let bytes = serde_json::to_vec_pretty(&json!({ "frames": frames })).map_err(std::io::Error::other)?;
    write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::super::{load_image, load_scene, LoadOptions};
    use super::*;
    use glam::Vec3;

    fn cams(n: usize) -> Vec<(String, Camera)> {
        (0..n)
            .map(|i| {
                let rotation = Mat3::from_euler(glam::EulerRot::XYZ, 0.2 * i as f32, 0.5, -0.1);
                let c = Camera { width: 32, height: 24, fx: 30.0, fy: 31.0, cx: 16.5, cy: 11.5, rotation, translation: Vec3::new(0.0, 0.1 * i as f32, 3.0) };
                (format!("images/f{i:03}.png"), c)
            })
            .collect()
    }

    #[test]
    fn round_trip_and_missing_frames_are_counted() {
        let root = temp_dir("nerf");
        let frames = cams(6);
        write_transforms(&root.join("transforms.json"), &frames).unwrap();
        for (p, c) in &frames[..4] {
            write_png(&root.join(p), c.width, c.height);
        }
        let scene = load_scene(&root, &LoadOptions { eval_every: 3, ..LoadOptions::default() }).unwrap();
        let views: Vec<_> = scene.all_views().collect();
        assert_eq!(views.len(), 4);
        assert_eq!(scene.test.iter().map(|v| v.stem.as_str()).collect::<Vec<_>>(), ["f000", "f003"]);
        let w: Vec<&String> = scene.warnings.iter().filter(|w| w.contains("skipped")).collect();
        assert_eq!(w.len(), 1);
        assert!(w[0].contains("skipped 2 of 6 frames") && w[0].contains("f004.png") && w[0].contains("f005.png"), "{}", w[0]);
        let v = scene.train.iter().find(|v| v.stem == "f001").unwrap();
        let c = &frames[1].1;
        assert!(v.camera.rotation.abs_diff_eq(c.rotation, 1e-5));
        assert!(v.camera.translation.abs_diff_eq(c.translation, 1e-5));
        assert_eq!((v.camera.fx, v.camera.cx, v.camera.width), (30.0, 16.5, 32));

        for (p, _) in &frames[..4] {
            std::fs::remove_file(root.join(p)).unwrap();
        }
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("transforms.json") && err.contains("none of the 6 frames"), "{err}");
    }

    #[test]
    fn real_tools_variants_load_as_they_mean() {
        let root = temp_dir("nerf-variants");
        let mat = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 4.0], [0.0, 0.0, 0.0, 1.0]];
        let frames: Vec<Value> = (0..3).map(|i| json!({"file_path": format!("images/f{i}.png"), "transform_matrix": mat})).collect();
        let write = |extra: Value| {
            let mut j = json!({"fl_x": 40.0, "fl_y": 42.0, "cx": 20.0, "cy": 11.0, "frames": frames});
            j.as_object_mut().unwrap().extend(extra.as_object().unwrap().clone());
            std::fs::write(root.join("transforms.json"), j.to_string()).unwrap();
        };
        for i in 0..3 {
            write_png(&root.join(format!("images/f{i}.png")), 32, 24);
            write_png(&root.join(format!("images_2/f{i}.png")), 16, 12);
        }
        // No w/h: the intrinsics are for the images file_path names, so images_2 halves them.
        write(json!({}));
        let half = load_scene(&root, &LoadOptions { images_dir: Some("images_2".into()), ..LoadOptions::default() }).unwrap();
        let c = &half.train[0].camera;
        assert_eq!((c.width, c.fx, c.fy, c.cx, c.cy), (16, 20.0, 21.0, 10.0, 5.5));
        let err = load_scene(&root, &LoadOptions { images_dir: Some("images_4".into()), ..LoadOptions::default() }).unwrap_err().to_string();
        assert!(err.contains("images_4") && err.contains("--images images_4"), "{err}");
        // instant-ngp's fisheye flag is not a pinhole camera.
        write(json!({"is_fisheye": true}));
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("is_fisheye"), "{err}");
        // Loss masks are not used, and the user is told.
        let with_masks: Vec<Value> = (0..3).map(|i| json!({"file_path": format!("images/f{i}.png"), "mask_path": format!("masks/f{i}.png"), "transform_matrix": mat})).collect();
        std::fs::write(root.join("transforms.json"), json!({"fl_x": 40.0, "frames": with_masks}).to_string()).unwrap();
        let scene = load_scene(&root, &LoadOptions::default()).unwrap();
        assert!(scene.warnings.iter().any(|w| w.contains("mask_path of 3 frames")), "{:?}", scene.warnings);
    }

    #[test]
    fn blender_style_train_test_files_with_camera_angle() {
        let root = temp_dir("blender");
        let mat = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 4.0], [0.0, 0.0, 0.0, 1.0]];
        for (split, n) in [("train", 3), ("test", 2)] {
            let frames: Vec<Value> = (0..n).map(|i| json!({"file_path": format!("./{split}/r_{i}"), "transform_matrix": mat})).collect();
            let j = json!({"camera_angle_x": 0.6911112070083618, "frames": frames});
            std::fs::write(root.join(format!("transforms_{split}.json")), j.to_string()).unwrap();
            std::fs::create_dir_all(root.join(split)).unwrap();
            for i in 0..n {
                let img = image::RgbaImage::from_pixel(20, 10, image::Rgba([255, 0, 0, 128]));
                img.save(root.join(format!("{split}/r_{i}.png"))).unwrap();
            }
        }
        let scene = load_scene(&root, &LoadOptions::default()).unwrap();
        assert_eq!(scene.train.len(), 3);
        assert_eq!(scene.test.len(), 2);
        // Stems clash between train/ and test/, so every view is named by its path.
        assert!(scene.test.iter().all(|v| v.stem.starts_with("test_r_")), "{:?}", scene.test.iter().map(|v| &v.stem).collect::<Vec<_>>());
        assert!(scene.train.iter().all(|v| v.stem.starts_with("train_r_")), "{:?}", scene.train.iter().map(|v| &v.stem).collect::<Vec<_>>());
        let c = &scene.train[0].camera;
        assert_eq!((c.width, c.height, c.cx, c.cy), (20, 10, 10.0, 5.0));
        assert!((c.fx - 0.5 * 20.0 / (0.5f32 * 0.6911112).tan()).abs() < 1e-3);
        assert_eq!(c.fy, c.fx);
        // Camera at z = 4 looking down -z (OpenGL): the origin is straight ahead.
        let uv = c.project(Vec3::ZERO).unwrap();
        assert!((uv.x - 10.0).abs() < 1e-4 && (uv.y - 5.0).abs() < 1e-4);
        let img = load_image(&scene.train[0], [0.0; 3]).unwrap();
        assert!((img.data[0] - 128.0 / 255.0).abs() < 1e-6 && img.data[1] == 0.0);

        // A frame's own angle wins over a focal length the file shares.
        let frames: Vec<Value> = (0..3).map(|i| json!({"file_path": format!("./train/r_{i}"), "transform_matrix": mat, "camera_angle_x": 1.0})).collect();
        std::fs::write(root.join("transforms_train.json"), json!({"fl_x": 5.0, "frames": frames}).to_string()).unwrap();
        let c = load_scene(&root, &LoadOptions::default()).unwrap().train[0].camera.clone();
        assert!((c.fx - 10.0 / 0.5f32.tan()).abs() < 1e-3, "fx {}", c.fx);

        // A frame listed in both files: the error names it and both files.
        let frames: Vec<Value> = (0..2).map(|i| json!({"file_path": format!("./train/r_{i}"), "transform_matrix": mat})).collect();
        std::fs::write(root.join("transforms_test.json"), json!({"camera_angle_x": 0.69, "frames": frames}).to_string()).unwrap();
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("train/r_0.png (in transforms_test.json)") && err.contains("(in transforms_train.json)") && err.contains("listed twice"), "{err}");
    }

    #[test]
    fn bad_json_names_the_file() {
        let root = temp_dir("badjson");
        std::fs::write(root.join("transforms.json"), b"{\"frames\": [{\"file_path\": \"a\", \"transform_matrix\": NaN}]}").unwrap();
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("transforms.json"), "{err}");
        write_png(&root.join("a.png"), 4, 4);
        std::fs::write(root.join("transforms.json"), b"{\"fl_x\": 3, \"frames\": [{\"file_path\": \"a\", \"transform_matrix\": [[1,0,0]]}]}").unwrap();
        let err = load_scene(&root, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("transforms.json") && err.contains("transform_matrix"), "{err}");
    }

    #[test]
    fn fox_loads() {
        let root = Path::new("/work/shared/data/fox");
        if !root.join("transforms.json").exists() {
            eprintln!("skipping fox_loads: {} is absent", root.display());
            return;
        }
        let scene = load_scene(root, &LoadOptions::default()).unwrap();
        let n = scene.all_views().count();
        assert!(n >= 50, "{n} views");
        assert!(scene.warnings.iter().any(|w| w.contains("distortion")), "{:?}", scene.warnings);
        let skipped = scene.warnings.iter().filter(|w| w.contains("skipped")).count();
        assert!(skipped <= 1);
        let v = &scene.train[0];
        assert_eq!((v.camera.width, v.camera.height), (1080, 1920));
        assert_eq!(scene.test.len(), n.div_ceil(8));

        let small = load_scene(root, &LoadOptions { max_side: Some(256), ..LoadOptions::default() }).unwrap();
        let v = &small.train[0];
        assert_eq!((v.camera.width, v.camera.height), (144, 256));
        let img = load_image(v, [0.0; 3]).unwrap();
        assert_eq!(img.data.len(), 144 * 256 * 3);
        assert!(img.data.iter().all(|x| (0.0..=1.0).contains(x)));
    }
}
