//! The viewport camera: orbit / pan / zoom around a target, or fly (WASD + mouse look), framed
//! from the scene's training cameras. Pure math on `scene::Camera` (COLMAP axes: x right, y down,
//! z forward), no GPU and no egui, so it is unit-tested.

use glam::{Mat3, Vec3};

use crate::scene::Camera;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraMode {
    Orbit,
    Fly,
}

/// Where "reset view" goes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Home {
    pub target: Vec3,
    pub distance: f32,
    pub yaw: f32,
    pub pitch: f32,
    pub up: Vec3,
    pub fov_y: f32,
    /// Scene size, scales pan / fly speeds.
    pub extent: f32,
}

/// Pitch stays short of the poles so `forward × up` never degenerates.
const MAX_PITCH: f32 = 1.55;

/// One state for both modes: the eye sits at `target + distance · dir(yaw, pitch)`. Orbiting
/// turns about the target, flying moves target and eye together and looks about the eye.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewerCamera {
    pub mode: CameraMode,
    pub target: Vec3,
    pub distance: f32,
    pub yaw: f32,
    pub pitch: f32,
    pub fov_y: f32,
    up: Vec3,
    /// Horizontal axes ⊥ `up`, the reference of `yaw`.
    axis_a: Vec3,
    axis_b: Vec3,
    extent: f32,
    pub home: Home,
}

fn horizontal_axes(up: Vec3) -> (Vec3, Vec3) {
    let a = up.any_orthonormal_vector();
    (a, up.cross(a))
}

impl ViewerCamera {
    pub fn new(home: Home) -> ViewerCamera {
        let up = home.up.try_normalize().unwrap_or(Vec3::Z);
        let (axis_a, axis_b) = horizontal_axes(up);
        let mut cam = ViewerCamera {
            mode: CameraMode::Orbit,
            target: home.target,
            distance: home.distance,
            yaw: home.yaw,
            pitch: home.pitch,
            fov_y: home.fov_y,
            up,
            axis_a,
            axis_b,
            extent: home.extent.max(1e-3),
            home: Home { up, ..home },
        };
        cam.reset();
        cam
    }

    pub fn reset(&mut self) {
        let h = self.home;
        self.target = h.target;
        self.distance = h.distance.max(1e-3);
        self.yaw = h.yaw;
        self.pitch = h.pitch.clamp(-MAX_PITCH, MAX_PITCH);
        self.fov_y = h.fov_y;
    }

    /// Unit vector from the target to the eye.
    fn back(&self) -> Vec3 {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        cp * (cy * self.axis_a + sy * self.axis_b) + sp * self.up
    }

    pub fn eye(&self) -> Vec3 {
        self.target + self.distance * self.back()
    }

    /// Camera axes in world space: (right, down, forward).
    fn axes(&self) -> (Vec3, Vec3, Vec3) {
        let forward = -self.back();
        let right = forward.cross(self.up).normalize();
        let down = forward.cross(right);
        (right, down, forward)
    }

    /// A pinhole camera for a `width × height` image with square pixels.
    pub fn camera(&self, width: u32, height: u32) -> Camera {
        let (right, down, forward) = self.axes();
        let rotation = Mat3::from_cols(right, down, forward).transpose();
        let fy = 0.5 * height as f32 / (0.5 * self.fov_y).tan();
        Camera {
            width,
            height,
            fx: fy,
            fy,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            rotation,
            translation: -(rotation * self.eye()),
        }
    }

    /// Takes over a camera's pose (after "snap to training camera" the user keeps moving from
    /// there). Roll about the view axis is dropped; the target lies `focus_distance` ahead.
    pub fn set_pose(&mut self, cam: &Camera, focus_distance: f32) {
        let forward = cam.rotation.row(2).normalize();
        let back = -forward;
        self.pitch = back.dot(self.up).clamp(-1.0, 1.0).asin().clamp(-MAX_PITCH, MAX_PITCH);
        self.yaw = back.dot(self.axis_b).atan2(back.dot(self.axis_a));
        self.distance = focus_distance.max(1e-3 * self.extent);
        self.target = cam.center() + forward * self.distance;
        self.fov_y = 2.0 * (0.5 * cam.height as f32 / cam.fy).atan();
    }

    /// Mouse drag in screen points: orbits about the target, or looks around in fly mode.
    pub fn rotate(&mut self, dx: f32, dy: f32) {
        const RADIANS_PER_POINT: f32 = 0.006;
        let eye = self.eye();
        self.yaw -= dx * RADIANS_PER_POINT;
        self.pitch = (self.pitch + dy * RADIANS_PER_POINT).clamp(-MAX_PITCH, MAX_PITCH);
        if self.mode == CameraMode::Fly {
            // Looking around keeps the eye where it is.
            self.target = eye - self.distance * self.back();
        }
    }

    /// Drag in pixels of an image `height` pixels tall: the point under the cursor follows it.
    pub fn pan(&mut self, dx: f32, dy: f32, height: u32) {
        let (right, down, _) = self.axes();
        let world_per_pixel = 2.0 * self.distance * (0.5 * self.fov_y).tan() / height.max(1) as f32;
        self.target -= (right * dx + down * dy) * world_per_pixel;
    }

    /// Scroll: positive moves closer (orbit) or faster forward (fly).
    pub fn zoom(&mut self, scroll: f32) {
        match self.mode {
            CameraMode::Orbit => {
                self.distance = (self.distance * (-scroll * 0.002).exp()).clamp(1e-3 * self.extent, 100.0 * self.extent);
            }
            CameraMode::Fly => self.fly(Vec3::new(0.0, 0.0, scroll * 0.002), 1.0),
        }
    }

    /// Moves eye and target along the camera's (right, down, forward) axes; `amount` is in scene
    /// extents (WASD: `move · dt · speed`).
    pub fn fly(&mut self, local: Vec3, amount: f32) {
        let (right, down, forward) = self.axes();
        let step = (right * local.x + down * local.y + forward * local.z) * amount * self.extent;
        self.target += step;
    }

    pub fn extent(&self) -> f32 {
        self.extent
    }
}

/// Frames a scene: from its cameras (up = their mean up, target = the point their optical axes
/// pass closest to, pose of the first camera) or, without cameras, from the Gaussians alone.
pub fn frame_scene(cameras: &[Camera], means: &[[f32; 3]]) -> Home {
    if let Some(first) = cameras.first() {
        let up = cameras.iter().map(|c| -c.rotation.row(1)).sum::<Vec3>().try_normalize().unwrap_or(Vec3::Z);
        let centers: Vec<Vec3> = cameras.iter().map(|c| c.center()).collect();
        let mean_center = centers.iter().copied().sum::<Vec3>() / centers.len() as f32;
        let extent = centers.iter().map(|c| c.distance(mean_center)).fold(0.0f32, f32::max).max(1e-2);
        let target = focus_point(cameras).unwrap_or_else(|| median_point(means).unwrap_or(mean_center));
        let (axis_a, axis_b) = horizontal_axes(up);
        let back = (first.center() - target).try_normalize().unwrap_or(up);
        let mut dists: Vec<f32> = centers.iter().map(|c| c.distance(target)).collect();
        dists.sort_by(f32::total_cmp);
        return Home {
            target,
            distance: dists[dists.len() / 2].max(1e-2),
            yaw: back.dot(axis_b).atan2(back.dot(axis_a)),
            pitch: back.dot(up).clamp(-1.0, 1.0).asin(),
            up,
            fov_y: 2.0 * (0.5 * first.height as f32 / first.fy).atan(),
            extent: extent.max(first.center().distance(target)),
        };
    }
    let target = median_point(means).unwrap_or(Vec3::ZERO);
    let up = guess_up(means);
    let mut radii: Vec<f32> = means.iter().map(|m| Vec3::from(*m).distance(target)).collect();
    radii.sort_by(f32::total_cmp);
    let radius = radii.get(radii.len() * 8 / 10).copied().unwrap_or(1.0).max(1e-2);
    let fov_y = 50f32.to_radians();
    Home { target, distance: 1.2 * radius / (0.5 * fov_y).tan(), yaw: 0.0, pitch: 0.35, up, fov_y, extent: radius }
}

/// Least-squares point closest to every camera's optical axis; `None` when the axes are
/// (nearly) parallel.
fn focus_point(cameras: &[Camera]) -> Option<Vec3> {
    let mut a = Mat3::ZERO;
    let mut b = Vec3::ZERO;
    for cam in cameras {
        let d = cam.rotation.row(2).normalize();
        let p = Mat3::IDENTITY - Mat3::from_cols(d * d.x, d * d.y, d * d.z);
        a += p;
        b += p * cam.center();
    }
    // Well conditioned only when the axes cross at real angles.
    let det = a.determinant();
    if cameras.len() < 2 || det.abs() < 1e-3 * (cameras.len() as f32).powi(3) {
        return None;
    }
    let x = a.inverse() * b;
    x.is_finite().then_some(x)
}

fn median_point(means: &[[f32; 3]]) -> Option<Vec3> {
    if means.is_empty() {
        return None;
    }
    let median = |axis: usize| {
        let mut v: Vec<f32> = means.iter().map(|m| m[axis]).filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return 0.0;
        }
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, f32::total_cmp).1
    };
    Some(Vec3::new(median(0), median(1), median(2)))
}

/// Without cameras: scenes are flatter along up than across, so up is the axis of least spread
/// (+z for z-up scenes, −y for COLMAP's y-down habit, +x otherwise).
fn guess_up(means: &[[f32; 3]]) -> Vec3 {
    if means.len() < 3 {
        return Vec3::Z;
    }
    let n = means.len() as f32;
    let mean = means.iter().map(|m| Vec3::from(*m)).sum::<Vec3>() / n;
    let var = means.iter().map(|m| (Vec3::from(*m) - mean).powf(2.0)).sum::<Vec3>() / n;
    if var.z <= var.x && var.z <= var.y {
        Vec3::Z
    } else if var.y <= var.x {
        -Vec3::Y
    } else {
        Vec3::X
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn home() -> Home {
        Home { target: Vec3::new(1.0, 2.0, 0.5), distance: 4.0, yaw: 0.7, pitch: 0.3, up: Vec3::Z, fov_y: 0.9, extent: 3.0 }
    }

    fn assert_close(a: Vec3, b: Vec3, tol: f32) {
        assert!((a - b).length() < tol, "{a} vs {b}");
    }

    #[test]
    fn target_projects_to_the_image_centre_and_up_is_up() {
        let cam = ViewerCamera::new(home());
        let c = cam.camera(64, 48);
        let p = c.project(cam.target).expect("target in front");
        assert!((p.x - 32.0).abs() < 1e-3 && (p.y - 24.0).abs() < 1e-3, "{p}");
        // A point above the target appears higher in the image (smaller y).
        let above = c.project(cam.target + Vec3::Z * 0.5).unwrap();
        assert!(above.y < p.y);
        assert!((c.center() - cam.eye()).length() < 1e-4);
        assert!((c.center().distance(cam.target) - 4.0).abs() < 1e-4);
    }

    #[test]
    fn orbit_keeps_the_target_fly_look_keeps_the_eye() {
        let mut cam = ViewerCamera::new(home());
        let target = cam.target;
        cam.rotate(40.0, -25.0);
        assert_close(cam.target, target, 1e-5);
        assert!((cam.eye().distance(target) - 4.0).abs() < 1e-4);

        cam.mode = CameraMode::Fly;
        let eye = cam.eye();
        cam.rotate(-30.0, 10.0);
        assert_close(cam.eye(), eye, 1e-4);
        // Forward flight moves the eye along the view direction.
        let (_, _, forward) = cam.axes();
        cam.fly(Vec3::Z, 0.5);
        assert_close(cam.eye(), eye + forward * 1.5, 1e-4);
    }

    #[test]
    fn pan_moves_the_target_with_the_cursor_and_zoom_changes_distance() {
        let mut cam = ViewerCamera::new(home());
        let before = cam.camera(100, 100);
        let p = cam.target;
        cam.pan(10.0, 0.0, 100);
        // Dragging right moves the scene right: the old target is now 10 px right of the centre.
        let after = cam.camera(100, 100).project(p).unwrap();
        assert!((after.x - 60.0).abs() < 1e-2 && (after.y - 50.0).abs() < 1e-2, "{after}");
        assert!(before.project(p).is_some());
        cam.zoom(100.0);
        assert!(cam.distance < 4.0);
        cam.reset();
        assert_eq!(cam.target, home().target);
    }

    #[test]
    fn set_pose_reproduces_a_camera_without_roll() {
        let source = ViewerCamera::new(Home { yaw: -1.9, pitch: -0.4, ..home() }).camera(80, 60);
        let mut cam = ViewerCamera::new(home());
        cam.set_pose(&source, 2.5);
        let c = cam.camera(80, 60);
        assert_close(c.center(), source.center(), 1e-3);
        assert_close(c.rotation.row(2), source.rotation.row(2), 1e-3);
        assert_close(c.rotation.row(1), source.rotation.row(1), 1e-3);
        assert!((cam.fov_y - 0.9).abs() < 1e-4);
    }

    #[test]
    fn framing_from_cameras_looks_at_their_common_focus() {
        // Four cameras on a ring at height 1 looking at (0, 0, 0.2), z up.
        let target = Vec3::new(0.0, 0.0, 0.2);
        let cams: Vec<Camera> = (0..4)
            .map(|i| {
                let a = i as f32 * std::f32::consts::FRAC_PI_2;
                let h = Home { target, distance: 3.0, yaw: a, pitch: 0.3, up: Vec3::Z, fov_y: 0.8, extent: 1.0 };
                ViewerCamera::new(h).camera(64, 48)
            })
            .collect();
        let home = frame_scene(&cams, &[]);
        assert_close(home.target, target, 1e-3);
        assert_close(home.up, Vec3::Z, 1e-3);
        assert!((home.distance - 3.0).abs() < 1e-3);
        assert!((home.fov_y - 0.8).abs() < 1e-3);
        let first = ViewerCamera::new(home).camera(64, 48);
        assert_close(first.center(), cams[0].center(), 1e-2);
    }

    #[test]
    fn framing_without_cameras_sees_every_gaussian() {
        let means: Vec<[f32; 3]> = (0..200).map(|i| [(i % 10) as f32 * 0.2, (i / 10) as f32 * 0.1, 0.05 * (i % 3) as f32]).collect();
        let home = frame_scene(&[], &means);
        assert_eq!(home.up, Vec3::Z);
        let cam = ViewerCamera::new(home).camera(64, 64);
        let inside = means.iter().filter(|m| cam.project(Vec3::from(**m)).is_some_and(|p| p.x >= 0.0 && p.x < 64.0 && p.y >= 0.0 && p.y < 64.0)).count();
        assert!(inside >= 160, "{inside} of 200 in view");
    }
}
