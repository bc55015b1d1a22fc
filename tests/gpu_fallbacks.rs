//! The portable kernel variants (compare-exchange float atomics, no subgroups) give the same
//! gradients: this binary hides both features before the GPU context is created.

mod common;

use common::fd::{group_gradient, relative_error, Group, ImageWeights};
use common::reference::{render_f64, CloudF64};
use common::scenes::{random_scene, SceneKind};
use unilift::render::ParamGroup;

#[test]
fn backward_without_float_atomics_or_subgroups_matches_finite_differences() {
    // Set before the context exists (this test binary creates it here first).
    std::env::set_var("UNILIFT_NO_FLOAT_ATOMICS", "1");
    std::env::set_var("UNILIFT_NO_SUBGROUPS", "1");
    let Some(ctx) = common::gpu::context() else { return };
    assert!(!ctx.caps.float_atomics && !ctx.caps.subgroups, "fallbacks not selected: {:?}", ctx.caps);
    let scene = random_scene(21, 6, 3, 16, SceneKind::WellConditioned);
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    let mut weights = ImageWeights::random_rgb(7, w, h, 16);
    weights.extra = ImageWeights::random(8, w, h, 16).extra;
    let settings = common::gpu::settings(scene.active_sh_degree, scene.background, true);
    let gpu = common::gpu::gradients_for(ctx, &scene, &settings, &weights);
    let cloud64 = CloudF64::new(&scene.cloud);
    for (group, param) in [(Group::Means, ParamGroup::Means), (Group::Opacity, ParamGroup::Opacity), (Group::Extra, ParamGroup::Extra)] {
        let fd = group_gradient(&cloud64, group, 1e-4, |c| weights.dot(&render_f64(c, &scene.camera, scene.active_sh_degree, scene.background)));
        let got: Vec<f64> = gpu.groups[param as usize].iter().map(|&v| v as f64).collect();
        let err = relative_error(&got, &fd, 1e-6);
        assert!(err <= 1e-2, "{group:?}: relative error {err:.3e}");
    }
}
