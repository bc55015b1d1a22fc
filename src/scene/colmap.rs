//! COLMAP sparse models (`cameras`, `images`, `points3D`, binary or text) and their writers.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::{DMat3, DQuat, Vec3};

use super::{Camera, PointCloud, SceneError, Source, SourceView};
use crate::model::ply::write_atomic;

/// COLMAP camera models: (id, name, parameter count).
const MODELS: [(u32, &str, usize); 12] = [
    (0, "SIMPLE_PINHOLE", 3),
    (1, "PINHOLE", 4),
    (2, "SIMPLE_RADIAL", 4),
    (3, "RADIAL", 5),
    (4, "OPENCV", 8),
    (5, "OPENCV_FISHEYE", 8),
    (6, "FULL_OPENCV", 12),
    (7, "FOV", 5),
    (8, "SIMPLE_RADIAL_FISHEYE", 4),
    (9, "RADIAL_FISHEYE", 5),
    (10, "THIN_PRISM_FISHEYE", 12),
    (11, "RAD_TAN_THIN_PRISM_FISHEYE", 16),
];

struct RawCamera {
    model: &'static str,
    width: u64,
    height: u64,
    params: Vec<f64>,
}

struct RawImage {
    /// [qw, qx, qy, qz, tx, ty, tz]
    pose: [f64; 7],
    camera_id: u32,
    name: String,
}

/// `root/sparse/0` or `root/sparse`, whichever holds a cameras file.
pub(crate) fn find_sparse_dir(root: &Path) -> Option<PathBuf> {
    [root.join("sparse").join("0"), root.join("sparse")]
        .into_iter()
        .find(|d| d.join("cameras.bin").is_file() || d.join("cameras.txt").is_file())
}

/// `<dir>/<stem>.bin` if present, else `.txt`.
fn pick(dir: &Path, stem: &str) -> Option<PathBuf> {
    ["bin", "txt"].iter().map(|ext| dir.join(format!("{stem}.{ext}"))).find(|p| p.is_file())
}

fn is_bin(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "bin")
}

fn read(path: &Path) -> Result<Vec<u8>, SceneError> {
    std::fs::read(path).map_err(|e| SceneError::io(path, e))
}

fn read_text(path: &Path) -> Result<String, SceneError> {
    String::from_utf8(read(path)?).map_err(|_| SceneError::invalid(path, "not UTF-8 text"))
}

pub(crate) fn load(root: &Path, sparse: &Path, images_dir: Option<&str>) -> Result<Source, SceneError> {
    let cameras_path = pick(sparse, "cameras").ok_or_else(|| SceneError::invalid(sparse.join("cameras.bin"), "file is missing"))?;
    let images_path = pick(sparse, "images").ok_or_else(|| SceneError::invalid(sparse.join("images.bin"), "file is missing"))?;
    let cameras = if is_bin(&cameras_path) {
        parse_cameras_bin(&read(&cameras_path)?, &cameras_path)?
    } else {
        parse_cameras_txt(&read_text(&cameras_path)?, &cameras_path)?
    };
    if cameras.is_empty() {
        return Err(SceneError::invalid(&cameras_path, "holds no cameras"));
    }
    let images = if is_bin(&images_path) {
        parse_images_bin(&read(&images_path)?, &images_path)?
    } else {
        parse_images_txt(&read_text(&images_path)?, &images_path)?
    };
    if images.is_empty() {
        return Err(SceneError::invalid(&images_path, "holds no images"));
    }
    let points = match pick(sparse, "points3D") {
        Some(p) if is_bin(&p) => Some(parse_points_bin(&read(&p)?, &p)?),
        Some(p) => Some(parse_points_txt(&read_text(&p)?, &p)?),
        None => None,
    };

    let cam_file = file_name(&cameras_path);
    let img_file = file_name(&images_path);
    let mut warnings = Vec::new();
    let mut distorted: Vec<&'static str> = Vec::new();
    let mut intrinsics: HashMap<u32, (Camera, bool)> = HashMap::new();
    for (&id, raw) in &cameras {
        let what = format!("camera {id}");
        let (cam, has_distortion) = to_camera(raw).map_err(|m| SceneError::invalid(&cameras_path, format!("{what}: {m}")))?;
        if has_distortion && !distorted.contains(&raw.model) {
            distorted.push(raw.model);
        }
        intrinsics.insert(id, (cam, has_distortion));
    }
    if !distorted.is_empty() {
        warnings.push(format!(
            "{cam_file}: camera model {} has lens distortion, which is ignored (images are treated as undistorted pinhole; run `colmap image_undistorter` for exact results)",
            distorted.join(", ")
        ));
    }

    let image_root = root.join(images_dir.unwrap_or("images"));
    if !image_root.is_dir() {
        let flag = images_dir.map(|d| format!(" (--images {d})")).unwrap_or_default();
        return Err(SceneError::invalid(&image_root, format!("the image folder is missing{flag}")));
    }
    let mut views = Vec::with_capacity(images.len());
    let mut names = std::collections::HashSet::new();
    for img in images {
        if !names.insert(img.name.clone()) {
            return Err(SceneError::invalid(&images_path, format!("image {} is listed twice", img.name)));
        }
        let (base, _) = intrinsics.get(&img.camera_id).ok_or_else(|| {
            SceneError::invalid(&images_path, format!("image {} refers to camera {}, which {cam_file} does not hold", img.name, img.camera_id))
        })?;
        let [qw, qx, qy, qz, tx, ty, tz] = img.pose;
        if !img.pose.iter().all(|v| v.is_finite()) {
            return Err(SceneError::invalid(&images_path, format!("image {} has a non-finite pose {:?}", img.name, img.pose)));
        }
        let q = DQuat::from_xyzw(qx, qy, qz, qw);
        if q.length() < 1e-9 {
            return Err(SceneError::invalid(&images_path, format!("image {} has a zero rotation quaternion", img.name)));
        }
        let rotation = DMat3::from_quat(q.normalize()).as_mat3();
        let camera = Camera { rotation, translation: Vec3::new(tx as f32, ty as f32, tz as f32), ..base.clone() };
        let image_path = image_root.join(&img.name);
        if !image_path.is_file() {
            return Err(SceneError::invalid(&image_path, format!("image file is missing (listed in {img_file})")));
        }
        views.push(SourceView { camera_source: format!("{cam_file} camera {}", img.camera_id), name: img.name, image_path, camera });
    }
    Ok(Source { views, test_names: None, points, warnings })
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

fn model_by_id(id: u32) -> Option<(&'static str, usize)> {
    MODELS.iter().find(|m| m.0 == id).map(|m| (m.1, m.2))
}

fn model_by_name(name: &str) -> Option<(&'static str, usize)> {
    MODELS.iter().find(|m| m.1 == name).map(|m| (m.1, m.2))
}

/// Pinhole intrinsics of a COLMAP camera and whether it carries (ignored) distortion.
fn to_camera(raw: &RawCamera) -> Result<(Camera, bool), String> {
    let p = &raw.params;
    let (fx, fy, cx, cy, dist): (f64, f64, f64, f64, &[f64]) = match (raw.model, p.as_slice()) {
        ("SIMPLE_PINHOLE", [f, cx, cy]) => (*f, *f, *cx, *cy, &[]),
        ("PINHOLE", [fx, fy, cx, cy]) => (*fx, *fy, *cx, *cy, &[]),
        ("SIMPLE_RADIAL", [f, cx, cy, rest @ ..]) | ("RADIAL", [f, cx, cy, rest @ ..]) => (*f, *f, *cx, *cy, rest),
        ("OPENCV", [fx, fy, cx, cy, rest @ ..]) => (*fx, *fy, *cx, *cy, rest),
        (model, _) => {
            return Err(format!(
                "camera model {model} is not supported (PINHOLE and SIMPLE_PINHOLE are; SIMPLE_RADIAL, RADIAL and OPENCV with distortion ignored); undistort the images with `colmap image_undistorter`"
            ))
        }
    };
    if !p.iter().all(|v| v.is_finite()) || fx <= 0.0 || fy <= 0.0 {
        return Err(format!("bad intrinsics {p:?}"));
    }
    let (Ok(width), Ok(height)) = (u32::try_from(raw.width), u32::try_from(raw.height)) else {
        return Err(format!("bad size {}×{}", raw.width, raw.height));
    };
    if width == 0 || height == 0 {
        return Err(format!("bad size {width}×{height}"));
    }
    let camera = Camera {
        width,
        height,
        fx: fx as f32,
        fy: fy as f32,
        cx: cx as f32,
        cy: cy as f32,
        rotation: glam::Mat3::IDENTITY,
        translation: Vec3::ZERO,
    };
    Ok((camera, dist.iter().any(|&d| d != 0.0)))
}

// ---------------------------------------------------------------------------------------------
// Binary

/// A bounds-checked little-endian cursor; every error names the file and the byte offset.
struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn new(data: &'a [u8], path: &'a Path) -> Reader<'a> {
        Reader { data, pos: 0, path }
    }

    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], SceneError> {
        if n > self.remaining() {
            return Err(SceneError::invalid(self.path, format!("truncated: file ends at byte {} while reading {what}", self.data.len())));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], SceneError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }

    fn u64(&mut self, what: &str) -> Result<u64, SceneError> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }

    fn u32(&mut self, what: &str) -> Result<u32, SceneError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }

    fn f64(&mut self, what: &str) -> Result<f64, SceneError> {
        Ok(f64::from_le_bytes(self.array(what)?))
    }

    fn u8(&mut self, what: &str) -> Result<u8, SceneError> {
        Ok(self.array::<1>(what)?[0])
    }

    /// A count whose records take at least `min_record` bytes each, checked against the file.
    fn count(&mut self, min_record: usize, what: &str) -> Result<usize, SceneError> {
        let n = self.u64(&format!("the number of {what}"))?;
        let fits = usize::try_from(n).ok().filter(|&n| n.checked_mul(min_record).is_some_and(|b| b <= self.remaining()));
        fits.ok_or_else(|| {
            SceneError::invalid(self.path, format!("declares {n} {what} but the file is too short for that (bad count or truncated)"))
        })
    }

    fn finish(&self, what: &str) -> Result<(), SceneError> {
        if self.remaining() == 0 {
            Ok(())
        } else {
            Err(SceneError::invalid(self.path, format!("{} bytes left after the last of the {what} (bad count?)", self.remaining())))
        }
    }
}

fn parse_cameras_bin(data: &[u8], path: &Path) -> Result<HashMap<u32, RawCamera>, SceneError> {
    let mut r = Reader::new(data, path);
    let n = r.count(24, "cameras")?;
    let mut cameras = HashMap::with_capacity(n);
    for i in 0..n {
        let what = format!("camera {i}");
        let id = r.u32(&what)?;
        let model_id = r.u32(&what)?;
        let (model, n_params) = model_by_id(model_id)
            .ok_or_else(|| SceneError::invalid(path, format!("camera {id} has unknown camera model id {model_id}")))?;
        let width = r.u64(&what)?;
        let height = r.u64(&what)?;
        let params = (0..n_params).map(|_| r.f64(&what)).collect::<Result<Vec<_>, _>>()?;
        if cameras.insert(id, RawCamera { model, width, height, params }).is_some() {
            return Err(SceneError::invalid(path, format!("camera id {id} appears twice")));
        }
    }
    r.finish("cameras")?;
    Ok(cameras)
}

fn parse_images_bin(data: &[u8], path: &Path) -> Result<Vec<RawImage>, SceneError> {
    let mut r = Reader::new(data, path);
    let n = r.count(4 + 56 + 4 + 1 + 8, "images")?;
    let mut images = Vec::with_capacity(n);
    for i in 0..n {
        let what = format!("image {i}");
        let _id = r.u32(&what)?;
        let mut pose = [0.0; 7];
        for v in &mut pose {
            *v = r.f64(&what)?;
        }
        let camera_id = r.u32(&what)?;
        let rest = &r.data[r.pos..];
        let len = rest.iter().position(|&b| b == 0).ok_or_else(|| {
            SceneError::invalid(path, format!("truncated: the name of image {i} has no terminating NUL"))
        })?;
        let name = String::from_utf8(r.take(len, &what)?.to_vec())
            .map_err(|_| SceneError::invalid(path, format!("the name of image {i} is not UTF-8")))?;
        r.take(1, &what)?;
        let n_points = r.count(24, &format!("2D points of image {name}"))?;
        r.take(n_points * 24, &what)?;
        images.push(RawImage { pose, camera_id, name });
    }
    r.finish("images")?;
    Ok(images)
}

fn parse_points_bin(data: &[u8], path: &Path) -> Result<PointCloud, SceneError> {
    let mut r = Reader::new(data, path);
    let n = r.count(8 + 24 + 3 + 8 + 8, "points")?;
    let mut pc = PointCloud { positions: Vec::with_capacity(n), colors: Vec::with_capacity(n) };
    for i in 0..n {
        let what = format!("point {i}");
        let _id = r.u64(&what)?;
        let p = [r.f64(&what)?, r.f64(&what)?, r.f64(&what)?];
        let c = [r.u8(&what)?, r.u8(&what)?, r.u8(&what)?];
        let _error = r.f64(&what)?;
        let track = r.count(8, &format!("track entries of point {i}"))?;
        r.take(track * 8, &what)?;
        push_point(&mut pc, p, c, path, &what)?;
    }
    r.finish("points")?;
    Ok(pc)
}

/// `what`: where the point stands in the file (a point's index, or a text line).
fn push_point(pc: &mut PointCloud, p: [f64; 3], c: [u8; 3], path: &Path, what: &str) -> Result<(), SceneError> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err(SceneError::invalid(path, format!("{what}: a point with a non-finite position {p:?}")));
    }
    pc.positions.push(Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32));
    pc.colors.push(Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32) / 255.0);
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Text

/// Non-comment lines with their 1-based line numbers.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

fn num<T: std::str::FromStr>(tok: Option<&str>, path: &Path, line: usize, what: &str) -> Result<T, SceneError> {
    tok.and_then(|t| t.parse().ok()).ok_or_else(|| match tok {
        Some(t) => SceneError::invalid(path, format!("line {line}: bad {what} {t:?}")),
        None => SceneError::invalid(path, format!("line {line}: missing {what}")),
    })
}

fn parse_cameras_txt(text: &str, path: &Path) -> Result<HashMap<u32, RawCamera>, SceneError> {
    let mut cameras = HashMap::new();
    for (line, l) in data_lines(text) {
        let mut t = l.split_whitespace();
        let id: u32 = num(t.next(), path, line, "camera id")?;
        let model_name = t.next().unwrap_or("");
        let (model, n_params) = model_by_name(model_name)
            .ok_or_else(|| SceneError::invalid(path, format!("line {line}: unknown camera model {model_name:?}")))?;
        let width: u64 = num(t.next(), path, line, "width")?;
        let height: u64 = num(t.next(), path, line, "height")?;
        let params = t.map(|v| num(Some(v), path, line, "parameter")).collect::<Result<Vec<f64>, _>>()?;
        if params.len() != n_params {
            return Err(SceneError::invalid(path, format!("line {line}: {model} takes {n_params} parameters, found {}", params.len())));
        }
        if cameras.insert(id, RawCamera { model, width, height, params }).is_some() {
            return Err(SceneError::invalid(path, format!("line {line}: camera id {id} appears twice")));
        }
    }
    Ok(cameras)
}

fn parse_images_txt(text: &str, path: &Path) -> Result<Vec<RawImage>, SceneError> {
    let mut images = Vec::new();
    let mut lines = text.lines().enumerate().peekable();
    while let Some((i, l)) = lines.next() {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let line = i + 1;
        let mut t = l.split_whitespace();
        let _id: u32 = num(t.next(), path, line, "image id")?;
        let mut pose = [0.0; 7];
        for (v, what) in pose.iter_mut().zip(["qw", "qx", "qy", "qz", "tx", "ty", "tz"]) {
            *v = num(t.next(), path, line, what)?;
        }
        let camera_id: u32 = num(t.next(), path, line, "camera id")?;
        let name = t.collect::<Vec<_>>().join(" ");
        if name.is_empty() {
            return Err(SceneError::invalid(path, format!("line {line}: missing image name")));
        }
        // Each image line is followed by its 2D points line (possibly empty), which we skip;
        // hand-written files sometimes omit it, so only skip a line that looks like points.
        let is_points = |l: &str| l.split_whitespace().all(|t| t.parse::<f64>().is_ok());
        if lines.peek().is_some_and(|(_, next)| is_points(next)) {
            lines.next();
        }
        images.push(RawImage { pose, camera_id, name });
    }
    Ok(images)
}

fn parse_points_txt(text: &str, path: &Path) -> Result<PointCloud, SceneError> {
    let mut pc = PointCloud::default();
    for (line, l) in data_lines(text) {
        let mut t = l.split_whitespace();
        let _id: u64 = num(t.next(), path, line, "point id")?;
        let p = [num(t.next(), path, line, "x")?, num(t.next(), path, line, "y")?, num(t.next(), path, line, "z")?];
        let c = [num(t.next(), path, line, "r")?, num(t.next(), path, line, "g")?, num(t.next(), path, line, "b")?];
        push_point(&mut pc, p, c, path, &format!("line {line}"))?;
    }
    Ok(pc)
}

// ---------------------------------------------------------------------------------------------
// Writers

/// COLMAP quaternion (w, x, y, z) of a world-to-camera rotation, w ≥ 0.
fn quat_of(camera: &Camera) -> [f64; 4] {
    let q = DQuat::from_mat3(&camera.rotation.as_dmat3()).normalize();
    let q = if q.w < 0.0 { -q } else { q };
    [q.w, q.x, q.y, q.z]
}

fn color_u8(c: f32) -> u8 {
    (c * 255.0).round().clamp(0.0, 255.0) as u8
}

/// Writes `cameras.txt`, `images.txt`, `points3D.txt` into `sparse_dir` (created if needed), one
/// PINHOLE camera per view. Numbers are written as f64 so f32 values survive exactly.
pub fn write_text(sparse_dir: &Path, views: &[(String, Camera)], points: Option<&PointCloud>) -> std::io::Result<()> {
    std::fs::create_dir_all(sparse_dir)?;
    let mut cams = format!("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n# Number of cameras: {}\n", views.len());
    let mut imgs = format!(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n# Number of images: {}\n",
        views.len()
    );
    for (i, (name, c)) in views.iter().enumerate() {
        let id = i + 1;
        let _ = writeln!(cams, "{id} PINHOLE {} {} {} {} {} {}", c.width, c.height, c.fx as f64, c.fy as f64, c.cx as f64, c.cy as f64);
        let [qw, qx, qy, qz] = quat_of(c);
        let t = c.translation.as_dvec3();
        let _ = writeln!(imgs, "{id} {qw} {qx} {qy} {qz} {} {} {} {id} {name}\n", t.x, t.y, t.z);
    }
    let mut pts = String::from("# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    if let Some(pc) = points {
        for (i, (p, c)) in pc.positions.iter().zip(&pc.colors).enumerate() {
            let _ = writeln!(pts, "{} {} {} {} {} {} {} 0", i + 1, p.x as f64, p.y as f64, p.z as f64, color_u8(c.x), color_u8(c.y), color_u8(c.z));
        }
    }
    write_atomic(&sparse_dir.join("cameras.txt"), cams.as_bytes())?;
    write_atomic(&sparse_dir.join("images.txt"), imgs.as_bytes())?;
    write_atomic(&sparse_dir.join("points3D.txt"), pts.as_bytes())
}

/// Writes `cameras.bin`, `images.bin`, `points3D.bin` into `sparse_dir` (created if needed).
pub fn write_binary(sparse_dir: &Path, views: &[(String, Camera)], points: Option<&PointCloud>) -> std::io::Result<()> {
    std::fs::create_dir_all(sparse_dir)?;
    let mut cams = Vec::new();
    let mut imgs = Vec::new();
    cams.extend_from_slice(&(views.len() as u64).to_le_bytes());
    imgs.extend_from_slice(&(views.len() as u64).to_le_bytes());
    for (i, (name, c)) in views.iter().enumerate() {
        let id = (i + 1) as u32;
        cams.extend_from_slice(&id.to_le_bytes());
        cams.extend_from_slice(&1u32.to_le_bytes()); // PINHOLE
        cams.extend_from_slice(&(c.width as u64).to_le_bytes());
        cams.extend_from_slice(&(c.height as u64).to_le_bytes());
        for v in [c.fx, c.fy, c.cx, c.cy] {
            cams.extend_from_slice(&(v as f64).to_le_bytes());
        }
        imgs.extend_from_slice(&id.to_le_bytes());
        let t = c.translation.as_dvec3();
        for v in quat_of(c).into_iter().chain([t.x, t.y, t.z]) {
            imgs.extend_from_slice(&v.to_le_bytes());
        }
        imgs.extend_from_slice(&id.to_le_bytes());
        imgs.extend_from_slice(name.as_bytes());
        imgs.push(0);
        imgs.extend_from_slice(&0u64.to_le_bytes());
    }
    let mut pts = Vec::new();
    let empty = PointCloud::default();
    let pc = points.unwrap_or(&empty);
    let n = pc.positions.len().min(pc.colors.len());
    pts.extend_from_slice(&(n as u64).to_le_bytes());
    for (i, (p, c)) in pc.positions.iter().zip(&pc.colors).enumerate() {
        pts.extend_from_slice(&(i as u64 + 1).to_le_bytes());
        for v in p.to_array() {
            pts.extend_from_slice(&(v as f64).to_le_bytes());
        }
        pts.extend_from_slice(&[color_u8(c.x), color_u8(c.y), color_u8(c.z)]);
        pts.extend_from_slice(&0f64.to_le_bytes());
        pts.extend_from_slice(&0u64.to_le_bytes());
    }
    write_atomic(&sparse_dir.join("cameras.bin"), &cams)?;
    write_atomic(&sparse_dir.join("images.bin"), &imgs)?;
    write_atomic(&sparse_dir.join("points3D.bin"), &pts)
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::super::{load_scene, LoadOptions, Scene};
    use super::*;
    use glam::Mat3;

    fn cameras(n: usize) -> Vec<(String, Camera)> {
        (0..n)
            .map(|i| {
                let a = i as f32 * 0.7;
                let rotation = Mat3::from_euler(glam::EulerRot::YXZ, a, 0.3 * a.sin(), 0.1);
                let c = Camera { width: 40, height: 30, fx: 35.5 + i as f32, fy: 36.25, cx: 20.1, cy: 14.9, rotation, translation: Vec3::new(0.1 * i as f32, -0.5, 4.0) };
                (format!("{:04}.png", i + 1), c)
            })
            .collect()
    }

    fn fixture(name: &str, binary: bool, n: usize) -> (TempDir, Vec<(String, Camera)>) {
        let root = temp_dir(name);
        let views = cameras(n);
        let pts = PointCloud { positions: vec![Vec3::new(1.0, 2.0, 3.0), Vec3::splat(-0.25)], colors: vec![Vec3::new(1.0, 0.0, 0.5), Vec3::ZERO] };
        let sparse = root.join("sparse/0");
        if binary {
            write_binary(&sparse, &views, Some(&pts)).unwrap();
        } else {
            write_text(&sparse, &views, Some(&pts)).unwrap();
        }
        for (name, c) in &views {
            write_png(&root.join("images").join(name), c.width, c.height);
        }
        (root, views)
    }

    fn assert_same_cameras(scene: &Scene, views: &[(String, Camera)]) {
        let mut all: Vec<_> = scene.all_views().collect();
        all.sort_by(|a, b| a.stem.cmp(&b.stem));
        assert_eq!(all.len(), views.len());
        for (v, (name, c)) in all.iter().zip(views) {
            assert_eq!(format!("{}.png", v.stem), *name);
            let l = &v.camera;
            assert_eq!((l.width, l.height, l.fx, l.fy, l.cx, l.cy), (c.width, c.height, c.fx, c.fy, c.cx, c.cy));
            assert!(l.rotation.abs_diff_eq(c.rotation, 1e-6), "{:?} vs {:?}", l.rotation, c.rotation);
            assert!(l.translation.abs_diff_eq(c.translation, 1e-6));
        }
    }

    #[test]
    fn a_non_finite_point_names_its_line() {
        let text = "# POINT3D_ID X Y Z R G B ERROR TRACK[]\n1 0 0 0 10 20 30 0.5\n\n2 0 nan 1 10 20 30 0.5\n";
        let err = parse_points_txt(text, Path::new("points3D.txt")).unwrap_err().to_string();
        assert!(err.contains("points3D.txt") && err.contains("line 4") && err.contains("non-finite"), "{err}");
    }

    #[test]
    fn binary_and_text_round_trip() {
        for binary in [true, false] {
            let (root, views) = fixture(if binary { "bin" } else { "txt" }, binary, 10);
            let scene = load_scene(&root, &LoadOptions::default()).unwrap();
            assert_same_cameras(&scene, &views);
            // Every 8th image (sorted) is a test view: 0001 and 0009.
            let test: Vec<&str> = scene.test.iter().map(|v| v.stem.as_str()).collect();
            assert_eq!(test, ["0001", "0009"]);
            assert_eq!(scene.train.len(), 8);
            let pts = scene.points.as_ref().unwrap();
            assert_eq!(pts.positions, vec![Vec3::new(1.0, 2.0, 3.0), Vec3::splat(-0.25)]);
            assert_eq!(pts.colors[0], Vec3::new(1.0, 0.0, 128.0 / 255.0));
            assert!(scene.warnings.is_empty(), "{:?}", scene.warnings);
        }
    }

    #[test]
    fn sparse_dir_without_zero_and_downscale() {
        let root = temp_dir("flat");
        let views = cameras(3);
        write_text(&root.join("sparse"), &views, None).unwrap();
        for (name, c) in &views {
            write_png(&root.join("images").join(name), c.width, c.height);
        }
        let opts = LoadOptions { downscale: Some(2), ..LoadOptions::default() };
        let scene = load_scene(&root, &opts).unwrap();
        let v = scene.all_views().find(|v| v.stem == "0001").unwrap();
        assert_eq!((v.camera.width, v.camera.height), (20, 15));
        assert_eq!(v.camera.fx, views[0].1.fx / 2.0);
        assert_eq!(scene.points.as_ref().map(|p| p.positions.len()), Some(0));
    }

    #[test]
    fn pre_downscaled_image_folder_scales_intrinsics() {
        let (root, views) = fixture("images2", true, 2);
        for (name, c) in &views {
            write_png(&root.join("images_2").join(name), c.width / 2, c.height / 2);
        }
        let opts = LoadOptions { images_dir: Some("images_2".into()), ..LoadOptions::default() };
        let scene = load_scene(&root, &opts).unwrap();
        let v = scene.all_views().next().unwrap();
        assert_eq!((v.camera.width, v.camera.height), (20, 15));
        assert!(scene.warnings.iter().any(|w| w.contains("1/2")), "{:?}", scene.warnings);
    }

    fn expect_err(root: &Path, needles: &[&str]) {
        let err = load_scene(root, &LoadOptions::default()).unwrap_err().to_string();
        for n in needles {
            assert!(err.contains(n), "expected {n:?} in: {err}");
        }
    }

    #[test]
    fn malformed_models_are_errors_naming_the_file() {
        // Truncated images.bin.
        let (root, _) = fixture("trunc", true, 3);
        let p = root.join("sparse/0/images.bin");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 20]).unwrap();
        expect_err(&root, &["images.bin", "truncated"]);

        // A count far beyond the file size.
        let (root, _) = fixture("count", true, 3);
        let p = root.join("sparse/0/cameras.bin");
        let mut bytes = std::fs::read(&p).unwrap();
        bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        std::fs::write(&p, &bytes).unwrap();
        expect_err(&root, &["cameras.bin", "declares"]);

        // Unknown model, by id (bin) and by name (txt); a distorting model we reject by name.
        let (root, _) = fixture("model-bin", true, 2);
        let p = root.join("sparse/0/cameras.bin");
        let mut bytes = std::fs::read(&p).unwrap();
        bytes[12..16].copy_from_slice(&77u32.to_le_bytes());
        std::fs::write(&p, &bytes).unwrap();
        expect_err(&root, &["cameras.bin", "unknown camera model id 77"]);
        let (root, _) = fixture("model-txt", false, 2);
        let p = root.join("sparse/0/cameras.txt");
        let text = std::fs::read_to_string(&p).unwrap().replacen("PINHOLE 40 30", "FANCY 40 30", 1);
        std::fs::write(&p, text).unwrap();
        expect_err(&root, &["cameras.txt", "FANCY"]);
        let text = std::fs::read_to_string(&p).unwrap().replacen("FANCY 40 30 35.5 36.25", "OPENCV_FISHEYE 40 30 35.5 36.25 1 2 3 4", 1);
        std::fs::write(&p, text).unwrap();
        expect_err(&root, &["cameras.txt", "OPENCV_FISHEYE is not supported"]);

        // Zero cameras.
        let (root, _) = fixture("zero", true, 2);
        std::fs::write(root.join("sparse/0/cameras.bin"), 0u64.to_le_bytes()).unwrap();
        expect_err(&root, &["cameras.bin", "no cameras"]);

        // NaN in a pose.
        let (root, _) = fixture("nan", false, 2);
        let p = root.join("sparse/0/images.txt");
        let text = std::fs::read_to_string(&p).unwrap();
        let line = text.lines().find(|l| l.starts_with("2 ")).unwrap();
        let mut t: Vec<&str> = line.split(' ').collect();
        t[5] = "nan";
        std::fs::write(&p, text.replace(line, &t.join(" "))).unwrap();
        expect_err(&root, &["images.txt", "non-finite pose", "0002.png"]);

        // A referenced image that does not exist, and one that does not decode.
        let (root, _) = fixture("noimg", true, 2);
        std::fs::remove_file(root.join("images/0002.png")).unwrap();
        expect_err(&root, &["0002.png", "missing"]);
        std::fs::write(root.join("images/0002.png"), b"garbage").unwrap();
        expect_err(&root, &["0002.png", "cannot read image"]);

        // Image size disagreeing with its camera.
        let (root, _) = fixture("size", true, 2);
        write_png(&root.join("images/0001.png"), 41, 30);
        expect_err(&root, &["0001.png", "41×30", "40×30"]);
    }

    #[test]
    fn images_txt_without_points_lines() {
        let (root, views) = fixture("nopoints", false, 3);
        let p = root.join("sparse/0/images.txt");
        let text = std::fs::read_to_string(&p).unwrap();
        let compact: String = text.lines().filter(|l| !l.is_empty()).map(|l| format!("{l}\n")).collect();
        std::fs::write(&p, compact).unwrap();
        let scene = load_scene(&root, &LoadOptions::default()).unwrap();
        assert_same_cameras(&scene, &views);
    }

    #[test]
    fn distortion_is_ignored_with_one_warning() {
        let (root, _) = fixture("opencv", false, 3);
        let p = root.join("sparse/0/cameras.txt");
        let text = std::fs::read_to_string(&p).unwrap();
        let mut out = String::new();
        for l in text.lines() {
            if l.starts_with('#') {
                out.push_str(l);
            } else {
                let t: Vec<&str> = l.split(' ').collect();
                out.push_str(&format!("{} OPENCV {} {} {} {} {} {} 0.01 -0.002 0 0", t[0], t[2], t[3], t[4], t[5], t[6], t[7]));
            }
            out.push('\n');
        }
        std::fs::write(&p, out).unwrap();
        let scene = load_scene(&root, &LoadOptions::default()).unwrap();
        assert_eq!(scene.warnings.len(), 1, "{:?}", scene.warnings);
        assert!(scene.warnings[0].contains("OPENCV") && scene.warnings[0].contains("ignored"));
    }
}
