//! A moved copy must look, from a correspondingly moved camera, exactly like the original: checked
//! with the CPU f64 reference renderer (the renderer's SH basis, projection and blending), so the
//! position, quaternion, log-scale and SH-band updates of `edit::ops` agree with what is drawn.

mod common;

use glam::{Mat3, Quat, Vec3};
use rand::{Rng, SeedableRng};
use unilift::edit::ops;
use unilift::edit::{RigidTransform, Selection};
use unilift::model::GaussianCloud;
use unilift::scene::Camera;

/// The camera that sees `t`-moved Gaussians as `cam` saw the originals: with x' = s·R·x + b,
/// R_c' = R_c·Rᵀ and t' = s·t − R_c'·b give p_cam' = s·p_cam (same pixels, same colour).
fn moved_camera(cam: &Camera, t: &RigidTransform) -> Camera {
    let r = Mat3::from_quat(t.rotation.normalize());
    let b = t.apply_point(Vec3::ZERO);
    let rotation = cam.rotation * r.transpose();
    Camera { rotation, translation: t.scale * cam.translation - rotation * b, ..cam.clone() }
}

fn max_diff(a: &common::RefImage, b: &common::RefImage) -> f64 {
    a.rgb.iter().zip(&b.rgb).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// A degree-3 scene with strongly view-dependent colour (band ≥ 1 coefficients up to ±0.25).
fn scene(seed: u64) -> (GaussianCloud, Camera) {
    let s = common::random_scene(seed, 8, 3, 0, common::SceneKind::WellConditioned);
    let mut cloud = s.cloud;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed ^ 17);
    let k = cloud.sh_per_gaussian();
    for g in 0..cloud.len() {
        for v in &mut cloud.sh[g * k + 3..(g + 1) * k] {
            *v = rng.random_range(-0.25..0.25);
        }
    }
    (cloud, s.camera)
}

#[test]
fn a_transformed_scene_seen_from_the_transformed_camera_renders_the_same() {
    for seed in [3, 4, 5] {
        check_transforms(seed);
    }
}

fn check_transforms(seed: u64) {
    let (cloud, cam) = scene(seed);
    let before = common::render(&cloud, &cam, 3, [0.0; 3]);
    let all = Selection::all(cloud.len());
    let transforms = [
        RigidTransform::new(Vec3::ZERO, Quat::from_rotation_z(std::f32::consts::FRAC_PI_2), 1.0),
        RigidTransform::new(Vec3::new(0.5, -1.0, 2.0), Quat::from_axis_angle(Vec3::new(1.0, 2.0, -0.5).normalize(), 2.1), 1.3)
            .with_pivot(Vec3::new(0.2, 0.1, -0.3)),
    ];
    for t in transforms {
        let moved = ops::transform(&cloud, &all, &t).unwrap();
        let after = common::render(&moved, &moved_camera(&cam, &t), 3, [0.0; 3]);
        let diff = max_diff(&before, &after);
        assert!(diff < 1e-5, "{t:?}: max colour difference {diff}");

        // Without the SH rotation the colours are visibly wrong: the check has teeth.
        let mut unrotated_sh = moved.clone();
        unrotated_sh.sh = cloud.sh.clone();
        let wrong = max_diff(&before, &common::render(&unrotated_sh, &moved_camera(&cam, &t), 3, [0.0; 3]));
        assert!(wrong > 2e-2, "{t:?}: SH rotation made no visible difference ({wrong})");
    }
}

#[test]
fn a_pasted_copy_moved_away_leaves_the_original_view_unchanged() {
    let (cloud, cam) = scene(3);
    let before = common::render(&cloud, &cam, 3, [0.0; 3]);
    // Paste far behind the camera: the original view must not change at all.
    let behind = cam.center() - (cam.rotation.transpose() * Vec3::Z) * 50.0;
    let t = RigidTransform::from_translation(behind);
    let (pasted, copy) = ops::paste(&cloud, &Selection::all(cloud.len()), &t).unwrap();
    assert_eq!(copy.len(), cloud.len());
    let after = common::render(&pasted, &cam, 3, [0.0; 3]);
    assert_eq!(max_diff(&before, &after), 0.0);
}
