//! Deterministic test scenes: cameras, random Gaussian clouds and a small training target.
//!
//! World convention of these scenes: +Z is up.

use glam::{Mat3, Vec3};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use unilift::model::GaussianCloud;
use unilift::scene::Camera;

use super::reference::{self, CameraF64, CloudF64, RefImage, SH_C0};

/// A pinhole camera at `eye` looking at `target`, OpenCV axes (x right, y down, z forward),
/// with world up = +Z. Square pixels, principal point at the image centre.
pub fn look_at_camera(eye: Vec3, target: Vec3, width: u32, height: u32, fov_x_deg: f32) -> Camera {
    look_at_camera_up(eye, target, Vec3::Z, width, height, fov_x_deg)
}

/// [`look_at_camera`] with an explicit world up vector.
pub fn look_at_camera_up(eye: Vec3, target: Vec3, up: Vec3, width: u32, height: u32, fov_x_deg: f32) -> Camera {
    let forward = (target - eye).normalize();
    let mut right = forward.cross(up);
    if right.length() < 1e-6 {
        // Looking along `up`: any perpendicular will do.
        right = forward.any_orthonormal_vector();
    }
    let right = right.normalize();
    let down = forward.cross(right);
    // Rows of the world-to-camera rotation are the camera axes in world coordinates.
    let rotation = Mat3::from_cols(right, down, forward).transpose();
    let fx = 0.5 * width as f32 / (0.5 * fov_x_deg.to_radians()).tan();
    Camera {
        width,
        height,
        fx,
        fy: fx,
        cx: 0.5 * width as f32,
        cy: 0.5 * height as f32,
        rotation,
        translation: -(rotation * eye),
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneKind {
    /// Everything that can go wrong: Gaussians behind the camera and at the near plane, huge and
    /// sub-pixel ones, needles, off-screen ones under the Jacobian clamp, opaque ones (α clamp,
    /// early termination), random SH up to the given degree (the colour clamp at 0 is hit), many
    /// overlaps. Camera 77×61 (partial tiles at the right and bottom).
    Stress,
    /// For gradient checks: a few medium Gaussians (σ ≈ 2–3 px) with their 3σ extent inside a 48×48
    /// view, moderate anisotropy, opacities 0.3–0.7, colours in (0.2, 0.8), no Jacobian clamp, and
    /// checked with [`reference::margins`] to be far from every discontinuity (α cutoff at 1/255,
    /// tile-rect edges, α clamp, early termination), so FD with eps ≤ 1e-4 is smooth.
    WellConditioned,
}

/// A cloud with the camera and background to render it with.
#[derive(Clone, Debug)]
pub struct TestScene {
    pub cloud: GaussianCloud,
    pub camera: Camera,
    pub background: [f64; 3],
    /// The SH degree to render with (= the cloud's).
    pub active_sh_degree: u32,
}

impl TestScene {
    pub fn render(&self) -> RefImage {
        reference::render(&self.cloud, &self.camera, self.active_sh_degree, self.background)
    }
}

fn random_quaternion(rng: &mut SmallRng) -> [f32; 4] {
    loop {
        let q: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        if n > 0.2 {
            // Unnormalised on purpose: the renderer must normalise.
            let scale = rng.random_range(0.5..2.0);
            return q.map(|v| v * scale);
        }
    }
}

fn logit(p: f64) -> f32 {
    (p / (1.0 - p)).ln() as f32
}

/// World point of a camera-space point.
fn camera_to_world(cam: &Camera, p_cam: Vec3) -> Vec3 {
    cam.rotation.transpose() * (p_cam - cam.translation)
}

fn empty_cloud(sh_degree: u32, extra_channels: usize) -> GaussianCloud {
    GaussianCloud { sh_degree, extra_channels, ..Default::default() }
}

/// Random Gaussians of the given kind, deterministic in `seed`.
pub fn random_scene(seed: u64, n: usize, sh_degree: u32, extra_channels: usize, kind: SceneKind) -> TestScene {
    match kind {
        SceneKind::Stress => stress_scene(seed, n, sh_degree, extra_channels),
        SceneKind::WellConditioned => well_conditioned_scene(seed, n, sh_degree, extra_channels),
    }
}

fn stress_scene(seed: u64, n: usize, sh_degree: u32, extra_channels: usize) -> TestScene {
    let mut rng = SmallRng::seed_from_u64(seed ^ 0x5752_4553_5300);
    let eye = Vec3::new(0.3, -4.0, 1.2);
    let camera = look_at_camera(eye, Vec3::ZERO, 77, 61, 60.0);
    let k = reference::sh_coeffs(sh_degree);
    let mut cloud = empty_cloud(sh_degree, extra_channels);
    for _ in 0..n {
        let box_point = |rng: &mut SmallRng| Vec3::from_array(std::array::from_fn(|_| rng.random_range(-1.5..1.5)));
        let mut log_scale: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.03f32..0.3).ln());
        let mut opacity_logit = rng.random_range(-2.0..3.0);
        let mean;
        match rng.random_range(0..100) {
            // Behind the camera.
            0..8 => {
                let z = rng.random_range(-2.0..0.0);
                mean = camera_to_world(&camera, Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), z));
            }
            // Around the near plane (some culled at z ≤ 0.01, some very close and enormous on screen).
            8..15 => {
                let z: f32 = rng.random_range(-0.02..0.3);
                let xy = rng.random_range(-0.5..0.5) * z.abs();
                mean = camera_to_world(&camera, Vec3::new(xy, -xy * 0.5, z));
                log_scale = std::array::from_fn(|_| rng.random_range(0.005f32..0.05).ln());
            }
            // Huge: about the scene size.
            15..23 => {
                mean = box_point(&mut rng);
                log_scale = std::array::from_fn(|_| rng.random_range(1.0f32..4.0).ln());
                opacity_logit = rng.random_range(-3.0..0.0);
            }
            // Tiny: far below a pixel (the 0.3 dilation dominates).
            23..31 => {
                mean = box_point(&mut rng);
                log_scale = std::array::from_fn(|_| rng.random_range(1e-4f32..2e-3).ln());
            }
            // Needles and discs.
            31..41 => {
                mean = box_point(&mut rng);
                let axis = rng.random_range(0..3);
                let big = rng.random_bool(0.5);
                for (i, s) in log_scale.iter_mut().enumerate() {
                    *s = if (i == axis) == big {
                        rng.random_range(0.3f32..1.0).ln()
                    } else {
                        rng.random_range(0.003f32..0.01).ln()
                    };
                }
            }
            // Off screen or at the border, partly under the Jacobian clamp (lim = 1.3·tan(30°) ≈ 0.75).
            41..49 => {
                let z = rng.random_range(1.0..5.0);
                let sx = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let (u, v) = if rng.random_bool(0.5) {
                    (sx * rng.random_range(0.45..1.5), rng.random_range(-0.5..0.5))
                } else {
                    (rng.random_range(-0.6..0.6), sx * rng.random_range(0.35..1.2))
                };
                mean = camera_to_world(&camera, Vec3::new(u * z, v * z, z));
                log_scale = std::array::from_fn(|_| rng.random_range(0.1f32..0.8).ln());
            }
            // Nearly opaque: α clamp at 0.99 and early termination.
            49..60 => {
                mean = box_point(&mut rng);
                opacity_logit = rng.random_range(4.0..9.0);
            }
            _ => mean = box_point(&mut rng),
        }
        cloud.means.push(mean.to_array());
        cloud.log_scales.push(log_scale);
        cloud.rotations.push(random_quaternion(&mut rng));
        cloud.opacity_logits.push(opacity_logit);
        for coef in 0..k {
            for _ in 0..3 {
                let range = if coef == 0 { 1.6 } else { 0.4 };
                cloud.sh.push(rng.random_range(-range..range));
            }
        }
        for _ in 0..extra_channels {
            cloud.extra.push(rng.random_range(-1.0..1.0));
        }
    }
    let background = std::array::from_fn(|_| rng.random_range(0.0..1.0));
    TestScene { cloud, camera, background, active_sh_degree: sh_degree }
}

/// How far from the discontinuities a well-conditioned scene must be.
const WC_ALPHA_CUTOFF_MARGIN: f64 = 0.01;
const WC_RECT_SLACK_PX: f64 = 0.05;

fn well_conditioned_scene(seed: u64, n: usize, sh_degree: u32, extra_channels: usize) -> TestScene {
    let eye = Vec3::new(0.4, -4.0, 0.8);
    let camera = look_at_camera(eye, Vec3::ZERO, 48, 48, 50.0);
    let cam64 = CameraF64::new(&camera);
    let k = reference::sh_coeffs(sh_degree);
    for attempt in 0..10_000u64 {
        let mut rng = SmallRng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ attempt);
        let mut cloud = empty_cloud(sh_degree, extra_channels);
        for _ in 0..n {
            let z = rng.random_range(3.5..4.5);
            let (u, v) = (rng.random_range(12.0..36.0), rng.random_range(12.0..36.0));
            let p_cam = Vec3::new((u - camera.cx) * z / camera.fx, (v - camera.cy) * z / camera.fy, z);
            cloud.means.push(camera_to_world(&camera, p_cam).to_array());
            let sigma_px = rng.random_range(1.8..3.0);
            let sigma_world = sigma_px * z / camera.fx;
            cloud.log_scales.push(std::array::from_fn(|_| (sigma_world * rng.random_range(0.6f32..1.5)).ln()));
            cloud.rotations.push(random_quaternion(&mut rng));
            cloud.opacity_logits.push(logit(rng.random_range(0.3..0.7)));
            for coef in 0..k {
                for _ in 0..3 {
                    let value = if coef == 0 {
                        (rng.random_range(0.3..0.7) - 0.5) / SH_C0
                    } else {
                        rng.random_range(-0.03..0.03)
                    };
                    cloud.sh.push(value as f32);
                }
            }
            for _ in 0..extra_channels {
                cloud.extra.push(rng.random_range(-1.0..1.0));
            }
        }
        let background = std::array::from_fn(|_| rng.random_range(0.2..0.8));
        let scene = TestScene { cloud, camera: camera.clone(), background, active_sh_degree: sh_degree };
        if is_well_conditioned(&scene, &cam64) {
            return scene;
        }
    }
    panic!("no well-conditioned scene with {n} Gaussians found (use n ≤ 8)");
}

fn is_well_conditioned(scene: &TestScene, cam: &CameraF64) -> bool {
    let cloud = CloudF64::new(&scene.cloud);
    let projected = reference::preprocess(&cloud, cam, scene.active_sh_degree);
    for p in &projected {
        let Some(p) = p else { return false };
        // 3σ extent inside the image.
        let (ex, ey) = (3.0 * p.cov2d[0].sqrt(), 3.0 * p.cov2d[2].sqrt());
        if p.mean2d[0] - ex < 0.0
            || p.mean2d[0] + ex > cam.width as f64
            || p.mean2d[1] - ey < 0.0
            || p.mean2d[1] + ey > cam.height as f64
        {
            return false;
        }
        if p.rgb_unclamped.iter().any(|&c| !(0.2..0.8).contains(&c)) {
            return false;
        }
    }
    let m = reference::margins(&cloud, &scene.camera, scene.active_sh_degree, WC_RECT_SLACK_PX);
    m.culled == 0
        && m.alpha_cutoff > WC_ALPHA_CUTOFF_MARGIN
        && m.max_alpha < 0.9
        && m.min_transmittance > 1e-2
        && m.frustum_clamp > 0.1
        && m.rects_stable
}

/// Ground truth for a training test: Gaussians, the cameras that see them and their renderings.
#[derive(Clone, Debug)]
pub struct TrainingScene {
    /// The ground-truth Gaussians: a floor of flat Gaussians, then the object cluster.
    pub cloud: GaussianCloud,
    /// Instance per Gaussian: 0 for the floor, 1.. for the cluster Gaussians (one per Gaussian).
    pub instance_ids: Vec<u32>,
    pub cameras: Vec<Camera>,
    /// `images[i]` is `cloud` rendered from `cameras[i]` by the reference.
    pub images: Vec<RefImage>,
    pub background: [f64; 3],
    pub active_sh_degree: u32,
}

impl TrainingScene {
    /// The RGB of view `i` in f32, interleaved (what a trainer consumes).
    pub fn image_f32(&self, i: usize) -> Vec<f32> {
        self.images[i].rgb.iter().map(|&v| v as f32).collect()
    }
}

/// A small training target: 18 coloured Gaussians (some anisotropic) around (0, 0, 0.5) above a
/// 12×12 checkerboard floor of flat Gaussians at z = 0, seen by 16 cameras on two rings
/// (8 at height 1.0, radius 3.2; 8 at height 2.2, radius 2.8, staggered), 64×64, SH degree 0.
pub fn training_target_scene() -> TrainingScene {
    training_target_scene_sized(64, 64)
}

/// [`training_target_scene`] at another resolution.
pub fn training_target_scene_sized(width: u32, height: u32) -> TrainingScene {
    let mut rng = SmallRng::seed_from_u64(20_240_607);
    let mut cloud = empty_cloud(0, 0);
    let mut instance_ids = Vec::new();
    let mut push = |cloud: &mut GaussianCloud,
                    mean: Vec3,
                    log_scale: [f32; 3],
                    rotation: [f32; 4],
                    opacity: f64,
                    rgb: [f64; 3],
                    id: u32| {
        cloud.means.push(mean.to_array());
        cloud.log_scales.push(log_scale);
        cloud.rotations.push(rotation);
        cloud.opacity_logits.push(logit(opacity));
        cloud.sh.extend(rgb.map(|c| ((c - 0.5) / SH_C0) as f32));
        instance_ids.push(id);
    };

    // Floor: checkerboard of flat, overlapping Gaussians.
    let cells = 12;
    let spacing = 0.5f32;
    for i in 0..cells {
        for j in 0..cells {
            let x = (i as f32 - (cells as f32 - 1.0) / 2.0) * spacing;
            let y = (j as f32 - (cells as f32 - 1.0) / 2.0) * spacing;
            let rgb = if (i + j) % 2 == 0 { [0.85, 0.75, 0.55] } else { [0.25, 0.35, 0.6] };
            let s = (0.28f32).ln();
            push(&mut cloud, Vec3::new(x, y, 0.0), [s, s, (0.01f32).ln()], [1.0, 0.0, 0.0, 0.0], 0.97, rgb, 0);
        }
    }
    // Object cluster.
    for id in 1..=18u32 {
        let mean = loop {
            let p = Vec3::from_array(std::array::from_fn(|_| rng.random_range(-0.5f32..0.5)));
            if p.length() <= 0.5 {
                break p + Vec3::new(0.0, 0.0, 0.55);
            }
        };
        let base = rng.random_range(0.07f32..0.16);
        let anisotropic = id % 3 == 0;
        let log_scale: [f32; 3] = std::array::from_fn(|axis| {
            let factor = if anisotropic && axis == 0 {
                3.0
            } else if anisotropic {
                0.6
            } else {
                rng.random_range(0.8..1.25)
            };
            (base * factor).ln()
        });
        let rgb = std::array::from_fn(|_| rng.random_range(0.1..0.9));
        let opacity = rng.random_range(0.75..0.98);
        push(&mut cloud, mean, log_scale, random_quaternion(&mut rng), opacity, rgb, id);
    }

    let target = Vec3::new(0.0, 0.0, 0.4);
    let mut cameras = Vec::new();
    for (ring, (elevation, radius, offset)) in [(1.0f32, 3.2f32, 0.0f32), (2.2, 2.8, 0.5)].into_iter().enumerate() {
        for i in 0..8 {
            let angle = (i as f32 + offset) / 8.0 * std::f32::consts::TAU + ring as f32 * 0.1;
            let eye = Vec3::new(radius * angle.cos(), radius * angle.sin(), elevation);
            cameras.push(look_at_camera(eye, target, width, height, 55.0));
        }
    }

    let background = [0.1, 0.12, 0.18];
    let active_sh_degree = 0;
    let cloud64 = CloudF64::new(&cloud);
    let images = cameras.iter().map(|cam| reference::render_f64(&cloud64, cam, active_sh_degree, background)).collect();
    TrainingScene { cloud, instance_ids, cameras, images, background, active_sh_degree }
}
