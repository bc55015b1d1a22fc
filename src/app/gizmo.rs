//! The on-canvas gizmo: three axis handles at the selection's centre (moved by the pending
//! translation), a rotation ring about each world axis, a scale circle, and the outline of where
//! the selection's box goes, drawn over the viewport. Dragging a handle changes the editor's
//! pending translation, rotation or scale; "Move" and "Paste copy" then apply it. Pure geometry
//! here; the window does the input and drawing.

use eframe::egui::{pos2, Pos2, Rect, Vec2};
use glam::{EulerRot, Quat, Vec3};

use super::editor::Gizmo;
use crate::scene::Camera;

/// On-screen length of each axis handle, in points.
pub const HANDLE_POINTS: f32 = 60.0;
/// How close (points) a press must be to a handle to grab it.
pub const GRAB_POINTS: f32 = 8.0;
/// World radius of the rotation rings, in handle lengths.
const RING_RADIUS: f32 = 0.8;
/// Screen radius of the scale circle, in handle lengths.
pub const SCALE_RADIUS: f32 = 1.3;
const RING_SEGMENTS: usize = 48;
/// Box edges are cut where they cross this camera depth (the rasterizer's near plane): a corner
/// just in front of the camera would otherwise project far off screen and draw a line across it.
const NEAR: f32 = 0.01;

/// What a press grabbed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Handle {
    /// Translate along world axis 0, 1, 2.
    Move(usize),
    /// Rotate about world axis 0, 1, 2.
    Rotate(usize),
    /// Uniform scale.
    Scale,
}

/// The gizmo as drawn in one frame (screen points).
#[derive(Clone, Debug, PartialEq)]
pub struct GizmoView {
    /// The moved pivot.
    pub origin: Pos2,
    /// The tip of each axis handle (x, y, z).
    pub tips: [Pos2; 3],
    /// World length of a handle (so a drag along it converts to world units).
    pub handle_world: f32,
    /// The 12 edges of the selection's box after the gizmo transform, cut at the near plane
    /// (edges wholly behind it are left out).
    pub box_edges: Vec<(Pos2, Pos2)>,
    /// Each rotation ring as a closed screen polyline, in the direction of a positive rotation
    /// about its axis (empty when part of it is behind the camera).
    pub rings: [Vec<Pos2>; 3],
    /// +1 when a positive rotation about the axis turns clockwise on screen (y down), -1
    /// counter-clockwise, 0 when the ring is seen edge-on.
    pub ring_turn: [f32; 3],
    /// Screen radius of the scale circle about `origin`, in points.
    pub scale_radius: f32,
}

/// Render pixel → screen point for an image of `size` render pixels drawn into `rect`.
fn to_screen(rect: Rect, size: (u32, u32), p: glam::Vec2) -> Pos2 {
    pos2(rect.min.x + p.x / size.0.max(1) as f32 * rect.width(), rect.min.y + p.y / size.1.max(1) as f32 * rect.height())
}

/// Lays the gizmo out for `camera` (render pixels of `size`, drawn into `rect`), a selection box
/// `[lo, hi]` about `pivot`, and the pending transform. `None` when the moved pivot is behind the
/// camera.
pub fn layout(camera: &Camera, rect: Rect, size: (u32, u32), pivot: Vec3, lo: Vec3, hi: Vec3, gizmo: &Gizmo) -> Option<GizmoView> {
    let moved = pivot + Vec3::from(gizmo.translation);
    let depth = camera.world_to_camera(moved).z;
    let origin = to_screen(rect, size, camera.project(moved)?);
    let points_per_pixel = rect.width() / size.0.max(1) as f32;
    let handle_world = HANDLE_POINTS * depth / (camera.fx * points_per_pixel).max(1e-6);
    let tip = |axis: Vec3| camera.project(moved + axis * handle_world).map(|p| to_screen(rect, size, p)).unwrap_or(origin);
    let tips = [tip(Vec3::X), tip(Vec3::Y), tip(Vec3::Z)];
    let transform = gizmo.transform(pivot);
    let corner = |i: usize| Vec3::new(if i & 1 == 0 { lo.x } else { hi.x }, if i & 2 == 0 { lo.y } else { hi.y }, if i & 4 == 0 { lo.z } else { hi.z });
    let corners: Vec<Vec3> = (0..8).map(|i| camera.world_to_camera(transform.apply_point(corner(i)))).collect();
    let pixel = |c: Vec3| to_screen(rect, size, camera.pixel_of(c));
    let mut box_edges = Vec::new();
    for a in 0..8usize {
        for bit in [1, 2, 4] {
            let b = a | bit;
            if b != a {
                if let Some((p, q)) = clip_to_near(corners[a], corners[b], NEAR) {
                    box_edges.push((pixel(p), pixel(q)));
                }
            }
        }
    }
    let ring = |axis: Vec3| -> Vec<Pos2> {
        let u = axis.any_orthonormal_vector();
        let v = axis.cross(u);
        let r = RING_RADIUS * handle_world;
        let points: Option<Vec<Pos2>> = (0..RING_SEGMENTS)
            .map(|i| {
                let t = i as f32 / RING_SEGMENTS as f32 * std::f32::consts::TAU;
                camera.project(moved + r * (u * t.cos() + v * t.sin())).map(|p| to_screen(rect, size, p))
            })
            .collect();
        points.unwrap_or_default()
    };
    let rings = [ring(Vec3::X), ring(Vec3::Y), ring(Vec3::Z)];
    let ring_turn = std::array::from_fn(|a| {
        // Twice the signed area of the projected ring (positive: clockwise with y down).
        let pts = &rings[a];
        let area: f32 = (0..pts.len()).map(|i| cross(pts[i] - origin, pts[(i + 1) % pts.len()] - origin)).sum();
        let scale = (HANDLE_POINTS * RING_RADIUS).powi(2);
        if area.abs() < 0.05 * scale {
            0.0
        } else {
            area.signum()
        }
    });
    Some(GizmoView { origin, tips, handle_world, box_edges, rings, ring_turn, scale_radius: SCALE_RADIUS * HANDLE_POINTS })
}

/// The part of the camera-space segment `a`–`b` at depth ≥ `near`, if any.
fn clip_to_near(a: Vec3, b: Vec3, near: f32) -> Option<(Vec3, Vec3)> {
    match (a.z >= near, b.z >= near) {
        (true, true) => Some((a, b)),
        (false, false) => None,
        (a_in, _) => {
            let cut = a.lerp(b, (near - a.z) / (b.z - a.z));
            Some(if a_in { (a, cut) } else { (cut, b) })
        }
    }
}

fn cross(a: Vec2, b: Vec2) -> f32 {
    a.x * b.y - a.y * b.x
}

/// Distance from `p` to the segment `a`–`b`.
fn segment_distance(p: Pos2, a: Pos2, b: Pos2) -> f32 {
    let ab = b - a;
    let t = ((p - a).dot(ab) / ab.length_sq().max(1e-6)).clamp(0.0, 1.0);
    (p - (a + ab * t)).length()
}

/// The handle a press at `p` grabs: the nearest within `GRAB_POINTS` (axis handles first).
pub fn hit(view: &GizmoView, p: Pos2) -> Option<Handle> {
    let nearest = |candidates: Vec<(Handle, f32)>| candidates.into_iter().filter(|&(_, d)| d <= GRAB_POINTS).min_by(|a, b| a.1.total_cmp(&b.1)).map(|(h, _)| h);
    let moves = (0..3).map(|axis| (Handle::Move(axis), segment_distance(p, view.origin, view.tips[axis]))).collect();
    let rings = (0..3)
        .filter(|&axis| view.ring_turn[axis] != 0.0)
        .map(|axis| {
            let pts = &view.rings[axis];
            let d = (0..pts.len()).map(|i| segment_distance(p, pts[i], pts[(i + 1) % pts.len()])).fold(f32::INFINITY, f32::min);
            (Handle::Rotate(axis), d)
        })
        .collect();
    let scale = vec![(Handle::Scale, ((p - view.origin).length() - view.scale_radius).abs())];
    nearest(moves).or_else(|| nearest(rings)).or_else(|| nearest(scale))
}

/// Applies a drag of `handle` from `from` to `to` (screen points) to the pending transform:
/// translation along the axis, rotation about the world axis by the angle swept around the
/// gizmo's centre (composed with the rotation so far), or scale by the ratio of distances from
/// the centre.
pub fn drag(view: &GizmoView, handle: Handle, gizmo: &mut Gizmo, from: Pos2, to: Pos2) {
    match handle {
        Handle::Move(axis) => gizmo.translation[axis] += drag_amount(view, axis, to - from),
        Handle::Rotate(axis) => {
            let (a, b) = (from - view.origin, to - view.origin);
            if a.length() < 1.0 || b.length() < 1.0 || view.ring_turn[axis] == 0.0 {
                return;
            }
            let angle = cross(a, b).atan2(a.dot(b)) * view.ring_turn[axis];
            let [x, y, z] = gizmo.rotation_deg.map(f32::to_radians);
            let q = Quat::from_axis_angle(Vec3::AXES[axis], angle) * Quat::from_euler(EulerRot::XYZ, x, y, z);
            let (x, y, z) = q.normalize().to_euler(EulerRot::XYZ);
            gizmo.rotation_deg = [x, y, z].map(f32::to_degrees);
        }
        Handle::Scale => {
            let (a, b) = ((from - view.origin).length(), (to - view.origin).length());
            if a >= 1.0 {
                gizmo.scale = (gizmo.scale * b / a).clamp(0.01, 100.0);
            }
        }
    }
}

/// World distance along `axis` for a pointer drag of `delta` points: the drag's component along
/// the handle's screen direction, in handle lengths. Handles seen end-on (shorter than 5
/// points on screen) do not move.
pub fn drag_amount(view: &GizmoView, axis: usize, delta: Vec2) -> f32 {
    let along = view.tips[axis] - view.origin;
    let len = along.length();
    if len < 5.0 {
        return 0.0;
    }
    delta.dot(along / len) / len * view.handle_world
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Mat3;

    /// Looking down +z from the origin; world x is screen right, world y screen down.
    fn camera() -> Camera {
        Camera { width: 200, height: 100, fx: 100.0, fy: 100.0, cx: 100.0, cy: 50.0, rotation: Mat3::IDENTITY, translation: Vec3::ZERO }
    }

    #[test]
    fn handles_grab_and_drag_in_world_units() {
        let rect = Rect::from_min_size(pos2(10.0, 20.0), eframe::egui::vec2(400.0, 200.0)); // 2 points per pixel
        let pivot = Vec3::new(0.0, 0.0, 5.0);
        let mut g = Gizmo::default();
        let v = layout(&camera(), rect, (200, 100), pivot, pivot - 0.5, pivot + 0.5, &g).unwrap();
        assert_eq!(v.origin, pos2(210.0, 120.0));
        // 60 points = 30 pixels at depth 5 with fx 100: 1.5 world units.
        assert!((v.handle_world - 1.5).abs() < 1e-5);
        assert!((v.tips[0] - pos2(270.0, 120.0)).length() < 1e-3 && (v.tips[1] - pos2(210.0, 180.0)).length() < 1e-3);
        // The z handle points at the camera: seen end-on, it does not move.
        assert_eq!(drag_amount(&v, 2, eframe::egui::vec2(30.0, 30.0)), 0.0);
        assert_eq!(v.box_edges.len(), 12);
        assert_eq!(hit(&v, pos2(250.0, 123.0)), Some(Handle::Move(0)));
        assert_eq!(hit(&v, pos2(212.0, 160.0)), Some(Handle::Move(1)));
        assert_eq!(hit(&v, pos2(300.0, 300.0)), None);
        // Half a handle to the right: 0.75 world units along x; the perpendicular part is ignored.
        let dx = drag_amount(&v, 0, eframe::egui::vec2(30.0, 17.0));
        assert!((dx - 0.75).abs() < 1e-5, "{dx}");
        // The moved gizmo is drawn at the moved pivot.
        g.translation[0] = dx;
        let moved = layout(&camera(), rect, (200, 100), pivot, pivot - 0.5, pivot + 0.5, &g).unwrap();
        assert!((moved.origin - pos2(240.0, 120.0)).length() < 1e-3, "{:?}", moved.origin);
        // The z ring is seen face-on (radius 48 points), the x and y rings edge-on.
        assert_eq!(v.ring_turn[0], 0.0);
        assert_eq!(v.ring_turn[1], 0.0);
        assert_ne!(v.ring_turn[2], 0.0);
        assert_eq!(hit(&v, pos2(210.0 - 48.0 * 0.6, 120.0 + 48.0 * 0.8)), Some(Handle::Rotate(2)));
        assert_eq!(hit(&v, pos2(210.0, 120.0 - 78.0)), Some(Handle::Scale));
        // Behind the camera: nothing to draw.
        assert!(layout(&camera(), rect, (200, 100), -pivot, -pivot - 0.5, -pivot + 0.5, &Gizmo::default()).is_none());
    }

    #[test]
    fn ring_and_circle_drags_rotate_and_scale() {
        let rect = Rect::from_min_size(pos2(0.0, 0.0), eframe::egui::vec2(200.0, 100.0));
        let pivot = Vec3::new(0.0, 0.0, 5.0);
        let mut g = Gizmo::default();
        let v = layout(&camera(), rect, (200, 100), pivot, pivot - 0.5, pivot + 0.5, &g).unwrap();
        // Screen right to screen down about the centre: world +x to world +y, +90° about z.
        drag(&v, Handle::Rotate(2), &mut g, v.origin + eframe::egui::vec2(40.0, 0.0), v.origin + eframe::egui::vec2(0.0, 40.0));
        assert!((g.rotation_deg[2] - 90.0).abs() < 1e-3 && g.rotation_deg[0].abs() < 1e-3 && g.rotation_deg[1].abs() < 1e-3, "{:?}", g.rotation_deg);
        let moved = g.transform(pivot).apply_point(pivot + Vec3::X);
        assert!((moved - (pivot + Vec3::Y)).length() < 1e-4, "{moved}");
        // A second ring composes about the world axis: a camera looking down world +x (screen
        // right = world -z, down = world y) sees the x ring face-on; dragging from screen down
        // (world +y) to screen left (world +z) is +90° about x, which takes the rotated +x (now
        // +y) to +z.
        let side = Camera { rotation: Mat3::from_rotation_y(-std::f32::consts::FRAC_PI_2), ..camera() };
        let pivot_x = Vec3::new(5.0, 0.0, 0.0);
        let v = layout(&side, rect, (200, 100), pivot_x, pivot_x - 0.5, pivot_x + 0.5, &g).unwrap();
        assert_ne!(v.ring_turn[0], 0.0);
        drag(&v, Handle::Rotate(0), &mut g, v.origin + eframe::egui::vec2(0.0, 40.0), v.origin + eframe::egui::vec2(-40.0, 0.0));
        let moved = g.transform(pivot).apply_point(pivot + Vec3::X);
        assert!((moved - (pivot + Vec3::Z)).length() < 1e-3, "{moved} {:?}", g.rotation_deg);
        // Twice as far from the centre: twice the size.
        drag(&v_scale(&g), Handle::Scale, &mut g, pos2(100.0, 50.0) + eframe::egui::vec2(30.0, 0.0), pos2(100.0, 50.0) + eframe::egui::vec2(60.0, 0.0));
        assert!((g.scale - 2.0).abs() < 1e-5, "{}", g.scale);
        // Translation untouched by either.
        assert_eq!(g.translation, [0.0; 3]);
    }

    #[test]
    fn box_edges_through_the_camera_plane_are_cut_at_the_near_plane() {
        let rect = Rect::from_min_size(pos2(0.0, 0.0), eframe::egui::vec2(200.0, 100.0));
        let pivot = Vec3::new(0.0, 0.0, 2.0);
        // The box reaches behind the camera: its four z = -1 edges are dropped, the four edges
        // along z are cut where they cross the near plane, the four z = 3 edges stay whole.
        let v = layout(&camera(), rect, (200, 100), pivot, Vec3::new(-0.5, -0.5, -1.0), Vec3::new(0.5, 0.5, 3.0), &Gizmo::default()).unwrap();
        assert_eq!(v.box_edges.len(), 8);
        assert!(v.box_edges.iter().all(|(a, b)| a.x.is_finite() && a.y.is_finite() && b.x.is_finite() && b.y.is_finite()));
        // A cut end lies on the near plane: x = 0.5 at depth NEAR.
        let far_x = v.box_edges.iter().flat_map(|(a, b)| [a.x, b.x]).fold(0.0f32, |m, x| m.max(x));
        assert!((far_x - (100.0 + 100.0 * 0.5 / NEAR)).abs() < 1.0, "{far_x}");
        assert_eq!(clip_to_near(Vec3::new(0.0, 0.0, -1.0), Vec3::new(0.0, 0.0, 1.0), 0.5), Some((Vec3::new(0.0, 0.0, 0.5), Vec3::new(0.0, 0.0, 1.0))));
        assert_eq!(clip_to_near(Vec3::new(0.0, 0.0, -1.0), Vec3::new(1.0, 0.0, 0.0), 0.5), None);
    }

    fn v_scale(g: &Gizmo) -> GizmoView {
        let pivot = Vec3::new(0.0, 0.0, 5.0);
        layout(&camera(), Rect::from_min_size(pos2(0.0, 0.0), eframe::egui::vec2(200.0, 100.0)), (200, 100), pivot, pivot - 0.5, pivot + 0.5, g).unwrap()
    }
}
