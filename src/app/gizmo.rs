//! The on-canvas gizmo: three axis handles at the selection's centre (moved by the pending
//! translation) and the outline of where the selection's box goes, drawn over the viewport.
//! Dragging a handle changes the editor's gizmo translation along that axis; "Move" and
//! "Paste copy" then apply it. Pure geometry here; the window does the input and drawing.

use eframe::egui::{pos2, Pos2, Rect, Vec2};
use glam::Vec3;

use super::editor::Gizmo;
use crate::scene::Camera;

/// On-screen length of each axis handle, in points.
pub const HANDLE_POINTS: f32 = 60.0;
/// How close (points) a press must be to a handle to grab it.
pub const GRAB_POINTS: f32 = 8.0;

/// The gizmo as drawn in one frame (screen points).
#[derive(Clone, Debug, PartialEq)]
pub struct GizmoView {
    /// The moved pivot.
    pub origin: Pos2,
    /// The tip of each axis handle (x, y, z).
    pub tips: [Pos2; 3],
    /// World length of a handle (so a drag along it converts to world units).
    pub handle_world: f32,
    /// The 12 edges of the selection's box after the gizmo transform (edges behind the camera
    /// are left out).
    pub box_edges: Vec<(Pos2, Pos2)>,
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
    let screen: Vec<Option<Pos2>> = (0..8).map(|i| camera.project(transform.apply_point(corner(i))).map(|p| to_screen(rect, size, p))).collect();
    let mut box_edges = Vec::new();
    for a in 0..8usize {
        for bit in [1, 2, 4] {
            let b = a | bit;
            if b != a {
                if let (Some(p), Some(q)) = (screen[a], screen[b]) {
                    box_edges.push((p, q));
                }
            }
        }
    }
    Some(GizmoView { origin, tips, handle_world, box_edges })
}

/// Distance from `p` to the segment `a`–`b`.
fn segment_distance(p: Pos2, a: Pos2, b: Pos2) -> f32 {
    let ab = b - a;
    let t = ((p - a).dot(ab) / ab.length_sq().max(1e-6)).clamp(0.0, 1.0);
    (p - (a + ab * t)).length()
}

/// The handle a press at `p` grabs (the nearest within `GRAB_POINTS`).
pub fn hit(view: &GizmoView, p: Pos2) -> Option<usize> {
    (0..3)
        .map(|axis| (axis, segment_distance(p, view.origin, view.tips[axis])))
        .filter(|&(_, d)| d <= GRAB_POINTS)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(axis, _)| axis)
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
        assert_eq!(hit(&v, pos2(250.0, 123.0)), Some(0));
        assert_eq!(hit(&v, pos2(212.0, 160.0)), Some(1));
        assert_eq!(hit(&v, pos2(300.0, 300.0)), None);
        // Half a handle to the right: 0.75 world units along x; the perpendicular part is ignored.
        let dx = drag_amount(&v, 0, eframe::egui::vec2(30.0, 17.0));
        assert!((dx - 0.75).abs() < 1e-5, "{dx}");
        // The moved gizmo is drawn at the moved pivot.
        g.translation[0] = dx;
        let moved = layout(&camera(), rect, (200, 100), pivot, pivot - 0.5, pivot + 0.5, &g).unwrap();
        assert!((moved.origin - pos2(240.0, 120.0)).length() < 1e-3, "{:?}", moved.origin);
        // Behind the camera: nothing to draw.
        assert!(layout(&camera(), rect, (200, 100), -pivot, -pivot - 0.5, -pivot + 0.5, &Gizmo::default()).is_none());
    }
}
