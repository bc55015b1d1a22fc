//! Pinhole cameras in COLMAP/OpenCV axes (x right, y down, z forward).

use glam::{Mat3, Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// A pinhole camera. Pixel (i, j) covers [i, i+1) x [j, j+1): its centre is at (i + 0.5, j + 0.5),
/// the COLMAP convention, so a world point maps to `(fx·x/z + cx, fy·y/z + cy)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// World-to-camera rotation.
    pub rotation: Mat3,
    /// World-to-camera translation: `p_cam = rotation · p_world + translation`.
    pub translation: Vec3,
}

impl Camera {
    /// Camera centre in world coordinates.
    pub fn center(&self) -> Vec3 {
        -(self.rotation.transpose() * self.translation)
    }

    pub fn world_to_camera(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// Pixel coordinates of a world point, or `None` when it is not in front of the camera.
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        let c = self.world_to_camera(p);
        (c.z > 1e-6).then(|| self.pixel_of(c))
    }

    /// Pixel coordinates of a camera-space point (in front of the camera: z > 0).
    pub fn pixel_of(&self, c: Vec3) -> Vec2 {
        Vec2::new(self.fx * c.x / c.z + self.cx, self.fy * c.y / c.z + self.cy)
    }

    /// The same camera for an image resized to `width × height`.
    pub fn resized(&self, width: u32, height: u32) -> Camera {
        let sx = width as f32 / self.width as f32;
        let sy = height as f32 / self.height as f32;
        Camera {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            ..self.clone()
        }
    }

    /// Builds a camera from a camera-to-world matrix in OpenGL axes (x right, y up, z backwards),
    /// as transforms.json stores it.
    pub fn from_opengl_c2w(c2w: glam::Mat4, width: u32, height: u32, fx: f32, fy: f32, cx: f32, cy: f32) -> Camera {
        let flip = Mat3::from_diagonal(Vec3::new(1.0, -1.0, -1.0));
        let r_c2w = Mat3::from_mat4(c2w) * flip;
        let center = c2w.w_axis.truncate();
        let rotation = r_c2w.transpose();
        Camera { width, height, fx, fy, cx, cy, rotation, translation: -(rotation * center) }
    }
}
