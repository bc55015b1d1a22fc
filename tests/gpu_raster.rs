//! The GPU rasterizer against the CPU f64 reference: forward images and backward gradients
//! (central finite differences of the reference).

mod common;

use common::fd::{group_gradient, relative_error, Group, ImageWeights};
use common::reference::{fragile_pixels, render_f64, CloudF64};
use common::scenes::{random_scene, SceneKind};
use unilift::model::gaussians::sh_coeffs;
use unilift::render::{FlatParams, ParamGroup};

fn max_err(gpu: &[f32], reference: &[f64], skip: &dyn Fn(usize) -> bool) -> (f64, usize) {
    let mut worst = (0.0, 0);
    for (i, (g, r)) in gpu.iter().zip(reference).enumerate() {
        if skip(i) {
            continue;
        }
        let e = (*g as f64 - r).abs();
        if e > worst.0 || e.is_nan() {
            worst = (e, i);
        }
    }
    worst
}

#[test]
fn forward_matches_reference_on_stress_scenes() {
    let Some(ctx) = common::gpu::context() else { return };
    // Counts of every residue mod 4 and every active degree of a degree-3 cloud: the projection
    // picks each Gaussian's floats out of whole vec4s, which depends on both.
    for (seed, n, c, degree) in [(7u64, 300usize, 16usize, 3u32), (11, 200, 0, 3), (23, 400, 16, 3), (29, 301, 0, 2), (31, 303, 4, 1), (37, 201, 0, 0)] {
        let mut scene = random_scene(seed, n, 3, c, SceneKind::Stress);
        scene.active_sh_degree = degree;
        let cloud64 = CloudF64::new(&scene.cloud);
        let reference = render_f64(&cloud64, &scene.camera, scene.active_sh_degree, scene.background);
        let fragile = fragile_pixels(&cloud64, &scene.camera, scene.active_sh_degree, 1e-4, 1e-3);
        let settings = common::gpu::settings(scene.active_sh_degree, scene.background, false);
        let gpu = common::gpu::render(ctx, &scene.cloud, &scene.camera, &settings);
        assert_eq!((gpu.width, gpu.height), (reference.width as u32, reference.height as u32));
        let skipped = fragile.iter().filter(|&&f| f).count();
        assert!(skipped * 50 < fragile.len(), "seed {seed}: {skipped} fragile pixels, the scene is badly conditioned");
        let (e, i) = max_err(&gpu.rgb, &reference.rgb, &|i| fragile[i / 3]);
        assert!(e <= 1e-3, "seed {seed}: rgb differs by {e} at pixel {} channel {}", i / 3, i % 3);
        let (e, i) = max_err(&gpu.alpha, &reference.alpha, &|i| fragile[i]);
        assert!(e <= 1e-3, "seed {seed}: alpha differs by {e} at pixel {i}");
        let (e, i) = max_err(&gpu.depth, &reference.depth, &|i| fragile[i]);
        assert!(e <= 1e-3 * (1.0 + reference.depth[i].abs()), "seed {seed}: depth differs by {e} at pixel {i}");
        if c > 0 {
            let (e, i) = max_err(&gpu.extra, &reference.extra, &|i| fragile[i / c]);
            assert!(e <= 1e-3, "seed {seed}: extra channel differs by {e} at pixel {} channel {}", i / c, i % c);
        }
        // The dominant Gaussian (the viewer's selection tint), where no near tie makes it fragile.
        let settled: Vec<usize> = (0..fragile.len()).filter(|&i| !fragile[i] && reference.dominant_margin[i] > 1e-3).collect();
        let wrong: Vec<usize> = settled.iter().copied().filter(|&i| gpu.dominant[i] != reference.dominant[i]).collect();
        assert!(wrong.is_empty(), "seed {seed}: dominant Gaussian differs at {} of {} pixels, e.g. pixel {:?}: gpu {:?} reference {:?}", wrong.len(), settled.len(), wrong.first(), wrong.first().map(|&i| gpu.dominant[i]), wrong.first().map(|&i| reference.dominant[i]));
        assert!(settled.iter().any(|&i| reference.dominant[i] != u32::MAX), "seed {seed}: no pixel has a dominant Gaussian");
        // Not a trivially empty picture.
        let covered = gpu.alpha.iter().filter(|&&a| a > 0.1).count();
        assert!(covered * 4 > gpu.alpha.len(), "seed {seed}: only {covered} pixels covered");
    }
}

/// GPU gradients in the reference's group layout.
fn gpu_group(flat: &FlatParams, group: Group, sh_degree: u32) -> Vec<f64> {
    let g = |p: ParamGroup| flat.groups[p as usize].iter().map(|&v| v as f64).collect::<Vec<f64>>();
    match group {
        Group::Means => g(ParamGroup::Means),
        Group::LogScales => g(ParamGroup::LogScales),
        Group::Rotations => g(ParamGroup::Quats),
        Group::Opacity => g(ParamGroup::Opacity),
        Group::Extra => g(ParamGroup::Extra),
        Group::Sh => {
            let k = sh_coeffs(sh_degree);
            let dc = g(ParamGroup::ShDc);
            let rest = g(ParamGroup::ShRest);
            let mut out = Vec::new();
            for i in 0..flat.count {
                out.extend_from_slice(&dc[3 * i..3 * i + 3]);
                out.extend_from_slice(&rest[45 * i..45 * i + 3 * (k - 1)]);
            }
            out
        }
    }
}

fn check_gradients(seed: u64, channels: usize, feature_geometry: bool) {
    let Some(ctx) = common::gpu::context() else { return };
    let scene = random_scene(seed, 6, 3, channels, SceneKind::WellConditioned);
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    let full = ImageWeights::random_rgb(seed + 100, w, h, channels);
    let mut with_extra = full.clone();
    with_extra.extra = ImageWeights::random(seed + 200, w, h, channels).extra;
    let mut rgb_only = with_extra.clone();
    rgb_only.extra.fill(0.0);

    let settings = common::gpu::settings(scene.active_sh_degree, scene.background, feature_geometry);
    let gpu = common::gpu::gradients_for(ctx, &scene, &settings, &with_extra);

    let cloud64 = CloudF64::new(&scene.cloud);
    let deg = scene.active_sh_degree;
    let bg = scene.background;
    for group in Group::ALL {
        if group == Group::Extra && channels == 0 {
            continue;
        }
        // Without the flag, feature gradients do not reach geometry: compare geometry with the
        // RGB part of the loss only.
        let weights = if group == Group::Extra || feature_geometry { &with_extra } else { &rgb_only };
        let fd = group_gradient(&cloud64, group, 1e-4, |c| weights.dot(&render_f64(c, &scene.camera, deg, bg)));
        let got = gpu_group(&gpu, group, scene.cloud.sh_degree);
        assert_eq!(got.len(), fd.len(), "{group:?}: gradient length");
        let norm = fd.iter().map(|v| v * v).sum::<f64>().sqrt();
        let err = relative_error(&got, &fd, 1e-6);
        eprintln!("seed {seed} C={channels} geometry={feature_geometry} {group:?}: relative error {err:.2e} (|fd| = {norm:.3e})");
        assert!(norm > 1e-6, "{group:?}: finite differences are zero, the test scene is degenerate");
        assert!(err <= 1e-2, "{group:?}: GPU gradient differs from finite differences by {err:.3e}\n gpu {got:?}\n fd  {fd:?}");
    }
}

/// The backward leaves no gradient of an earlier step behind: into buffers full of a stale value
/// it writes what it writes into zeroed ones, so Gaussians behind the camera and the SH bands
/// above the active degree end at exactly zero.
#[test]
fn backward_overwrites_stale_gradients_of_culled_gaussians_and_unused_bands() {
    let Some(ctx) = common::gpu::context() else { return };
    let scene = random_scene(11, 300, 3, 16, SceneKind::Stress);
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    let weights = ImageWeights::random(12, w, h, 16);
    let v_rgb: Vec<f32> = weights.rgb.iter().map(|&v| v as f32).collect();
    let v_extra: Vec<f32> = weights.extra.iter().map(|&v| v as f32).collect();
    // Degree 1 of a degree-3 cloud: bands 2 and 3 are stored but unused.
    let settings = common::gpu::settings(1, scene.background, false);
    let run = |stale: f32| common::gpu::gradients_over(ctx, &scene.cloud, &scene.camera, &settings, &v_rgb, &v_extra, stale);
    let (fresh, stale) = (run(0.0), run(7.0));
    let n = scene.cloud.len();
    let culled: Vec<usize> = (0..n)
        .filter(|&i| fresh.groups.iter().all(|g| { let c = g.len() / n; g[c * i..c * (i + 1)].iter().all(|&v| v == 0.0) }))
        .collect();
    assert!(!culled.is_empty() && culled.len() < n, "the stress scene should have some culled Gaussians, has {} of {n}", culled.len());
    // The float atomics of the blending backward sum in a different order from run to run, so
    // the runs agree to rounding; a stale 7.0 that survives is far outside that.
    for (k, (a, b)) in fresh.groups.iter().zip(&stale.groups).enumerate() {
        let scale = a.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        for (j, (&x, &y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= 1e-2 * x.abs() + 1e-4 * scale, "group {k}, scalar {j}: {y} after stale values, {x} after zeros");
        }
    }
    let rest = &stale.groups[ParamGroup::ShRest as usize];
    let used = 3 * (sh_coeffs(1) - 1);
    assert!(rest.chunks_exact(45).all(|g| g[used..].iter().all(|&v| v == 0.0)), "unused SH bands have non-zero gradients");
}

#[test]
fn backward_matches_finite_differences_rgb_only() {
    check_gradients(3, 0, false);
}

#[test]
fn backward_matches_finite_differences_with_features() {
    check_gradients(5, 16, false);
}

#[test]
fn backward_matches_finite_differences_features_reach_geometry() {
    check_gradients(9, 16, true);
}

/// Several batches per tile and many splats per subgroup: the per-subgroup culling of the tile
/// lists and the transposing subgroup reduction of the feature gradients, checked along random
/// directions (the loss is linear in the features, so a central difference along a direction is
/// exact up to rounding: 2 reference renders per direction instead of 2 per parameter).
#[test]
fn feature_gradients_match_the_reference_on_a_stress_scene() {
    use rand::{Rng, SeedableRng};
    let Some(ctx) = common::gpu::context() else { return };
    let channels = 16;
    let scene = random_scene(7, 300, 3, channels, SceneKind::Stress);
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    let weights = ImageWeights::random(41, w, h, channels);
    let settings = common::gpu::settings(scene.active_sh_degree, scene.background, false);
    let gpu = gpu_group(&common::gpu::gradients_for(ctx, &scene, &settings, &weights), Group::Extra, scene.cloud.sh_degree);
    let cloud64 = CloudF64::new(&scene.cloud);
    let base = Group::Extra.get(&cloud64);
    let loss = |values: &[f64]| weights.dot(&render_f64(&Group::Extra.set(&cloud64, values), &scene.camera, scene.active_sh_degree, scene.background));
    let mut rng = rand::rngs::SmallRng::seed_from_u64(43);
    let (mut got, mut want) = (Vec::new(), Vec::new());
    for _ in 0..12 {
        let dir: Vec<f64> = (0..base.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
        let eps = 1e-3;
        let plus: Vec<f64> = base.iter().zip(&dir).map(|(b, d)| b + eps * d).collect();
        let minus: Vec<f64> = base.iter().zip(&dir).map(|(b, d)| b - eps * d).collect();
        want.push((loss(&plus) - loss(&minus)) / (2.0 * eps));
        got.push(gpu.iter().zip(&dir).map(|(g, d)| g * d).sum::<f64>());
    }
    let err = relative_error(&got, &want, 1e-6);
    eprintln!("stress scene, C={channels}: directional feature gradients, relative error {err:.2e}");
    assert!(want.iter().any(|v| v.abs() > 1e-3), "the directional derivatives are all ~0: degenerate scene");
    assert!(err <= 2e-3, "feature gradients differ from the reference by {err:.3e}\n gpu {got:?}\n ref {want:?}");
}

/// The kernels built for the device's one subgroup size (constant shuffle offsets) and for a size
/// read at run time (what devices with several sizes get) give the same gradients, and a size the
/// shaders do not really run with is caught before any kernel takes it.
#[test]
fn fixed_and_runtime_subgroup_sizes_give_the_same_gradients() {
    let Some(ctx) = common::gpu::context() else { return };
    if ctx.caps.fixed_subgroup_size == 0 {
        eprintln!("skipping: {} has no single subgroup size (caps {:?})", ctx.describe(), ctx.caps);
        return;
    }
    // A size the shaders do not run with is not taken as a constant.
    let mut misreported = ctx.clone();
    misreported.caps.fixed_subgroup_size = 2 * ctx.caps.fixed_subgroup_size;
    misreported.confirm_fixed_subgroup_size();
    assert_eq!(misreported.caps.fixed_subgroup_size, 0, "a misreported subgroup size was kept");
    let mut confirmed = ctx.clone();
    confirmed.confirm_fixed_subgroup_size();
    assert_eq!(confirmed.caps, ctx.caps, "the device's own subgroup size was dropped");
    let mut runtime = ctx.clone();
    runtime.caps.fixed_subgroup_size = 0;
    let scene = random_scene(7, 300, 3, 16, SceneKind::Stress);
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    let mut weights = ImageWeights::random_rgb(5, w, h, 16);
    weights.extra = ImageWeights::random(6, w, h, 16).extra;
    for feature_geometry in [false, true] {
        let settings = common::gpu::settings(scene.active_sh_degree, scene.background, feature_geometry);
        let fixed = common::gpu::gradients_for(ctx, &scene, &settings, &weights);
        let read = common::gpu::gradients_for(&runtime, &scene, &settings, &weights);
        for group in ParamGroup::ALL {
            let (a, b) = (&fixed.groups[group as usize], &read.groups[group as usize]);
            let scale = a.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
            let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
            assert!(a.iter().any(|v| *v != 0.0) || group == ParamGroup::ShRest, "{group:?}: all gradients zero");
            assert!(worst <= 1e-4 * scale, "{group:?} (feature geometry {feature_geometry}): differs by {worst:e} of {scale:e}");
        }
    }
}

/// Gaussians on pixel centres, so small and faint that each reaches exactly one pixel (one lane
/// of a subgroup: the other lanes add zeros to the reduction). Features and SH are linear and
/// every pixel is far from the 1/255 cutoff, so central differences are exact enough per Gaussian.
#[test]
fn gradients_of_one_pixel_gaussians_match_the_reference() {
    use rand::{Rng, SeedableRng};
    let Some(ctx) = common::gpu::context() else { return };
    let channels = 16;
    let mut scene = random_scene(5, 200, 1, channels, SceneKind::Stress);
    let cam = scene.camera.clone();
    for g in 0..scene.cloud.len() {
        // Only the 0.3 px² low-pass left of the footprint: α = 0.012 on its pixel and 0.0023
        // one pixel away (below 1/255).
        let (px, py) = ((3 * g) % 75 + 1, (3 * (g / 25)) % 59 + 1);
        let depth = 2.0 + (g % 7) as f32 * 0.5;
        let c = glam::Vec3::new(depth * (px as f32 + 0.5 - cam.cx) / cam.fx, depth * (py as f32 + 0.5 - cam.cy) / cam.fy, depth);
        scene.cloud.means[g] = (cam.rotation.transpose() * (c - cam.translation)).to_array();
        scene.cloud.log_scales[g] = [(1e-5f32).ln(); 3];
        scene.cloud.opacity_logits[g] = (0.012f32 / 0.988).ln();
    }
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    // Upstream gradients on the colour and features (the backward takes no alpha or depth ones).
    let mut weights = ImageWeights::random(17, w, h, channels);
    weights.alpha.fill(0.0);
    weights.depth.fill(0.0);
    let settings = common::gpu::settings(scene.active_sh_degree, scene.background, false);
    let flat = common::gpu::gradients_for(ctx, &scene, &settings, &weights);
    let cloud64 = CloudF64::new(&scene.cloud);
    let sh_floats = sh_coeffs(scene.cloud.sh_degree) * 3;
    // One random direction per Gaussian, so a Gaussian whose gradient went missing shows. (The
    // features do not reach opacity, so its reference loss leaves them out.)
    let mut colour_only = weights.clone();
    colour_only.extra.fill(0.0);
    for (group, per, eps, weights) in [(Group::Extra, channels, 1e-2, &weights), (Group::Sh, sh_floats, 1e-3, &weights), (Group::Opacity, 1, 1e-3, &colour_only)] {
        let gpu = gpu_group(&flat, group, scene.cloud.sh_degree);
        let base = group.get(&cloud64);
        let loss = |values: &[f64]| weights.dot(&render_f64(&group.set(&cloud64, values), &scene.camera, scene.active_sh_degree, scene.background));
        let mut rng = rand::rngs::SmallRng::seed_from_u64(19);
        let (mut got, mut want) = (Vec::new(), Vec::new());
        for g in 0..scene.cloud.len() {
            let mut dir = vec![0.0f64; base.len()];
            for c in 0..per {
                dir[g * per + c] = rng.random_range(-1.0..1.0);
            }
            let plus: Vec<f64> = base.iter().zip(&dir).map(|(b, d)| b + eps * d).collect();
            let minus: Vec<f64> = base.iter().zip(&dir).map(|(b, d)| b - eps * d).collect();
            want.push((loss(&plus) - loss(&minus)) / (2.0 * eps));
            got.push(gpu.iter().zip(&dir).map(|(g, d)| g * d).sum::<f64>());
        }
        let visible = want.iter().filter(|v| v.abs() > 1e-6).count();
        assert!(visible * 2 > want.len(), "{group:?}: only {visible} of {} Gaussians reach a pixel: degenerate scene", want.len());
        for (g, (a, b)) in got.iter().zip(&want).enumerate() {
            assert!((a - b).abs() <= 1e-5 + 2e-3 * b.abs(), "{group:?}, Gaussian {g}: gradient {a:.6e}, reference {b:.6e}");
        }
    }
}

/// The viewer's colour frames skip the extra channels; a pick re-blends one tile with them.
#[test]
fn colour_frames_and_one_tile_reblend_match_the_full_forward() {
    use unilift::render::{GpuGaussians, Rasterizer};
    let Some(ctx) = common::gpu::context() else { return };
    let c = 16;
    let scene = random_scene(23, 400, 3, c, SceneKind::Stress);
    let full_settings = common::gpu::settings(scene.active_sh_degree, scene.background, false);
    let full = common::gpu::render(ctx, &scene.cloud, &scene.camera, &full_settings);
    let model = GpuGaussians::upload(ctx, &scene.cloud).unwrap();
    let mut r = Rasterizer::new(ctx, c);
    let colour = unilift::render::RenderSettings { blend_extra: false, ..full_settings };
    r.forward(&model, &scene.camera, &colour).unwrap();
    assert!(!r.extra_blended());
    let frame = r.read_frame().unwrap();
    assert!(frame.extra.is_empty(), "a colour frame reads no extra channels");
    for (name, a, b) in [("rgb", &frame.rgb, &full.rgb), ("alpha", &frame.alpha, &full.alpha), ("depth", &frame.depth, &full.depth)] {
        let worst = a.iter().zip(b.iter()).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-6, "{name} of the colour frame differs by {worst}");
    }
    assert_eq!(frame.dominant, full.dominant);
    // A pixel inside the second tile row and column: only its 16x16 tile gets the channels.
    let (w, h) = (frame.width as usize, frame.height as usize);
    let (x, y) = (21u32.min(frame.width - 1), 19u32.min(frame.height - 1));
    r.blend_extra_at(&model, x, y);
    let extra = unilift::gpu::kernel::read_f32(ctx, &r.outputs().extra, w * h * c).unwrap();
    let tile = (x as usize / 16, y as usize / 16);
    let mut compared = 0;
    for py in tile.1 * 16..((tile.1 + 1) * 16).min(h) {
        for px in tile.0 * 16..((tile.0 + 1) * 16).min(w) {
            for k in 0..c {
                let i = (py * w + px) * c + k;
                assert!((extra[i] - full.extra[i]).abs() <= 1e-5, "pixel ({px}, {py}) channel {k}: {} vs {}", extra[i], full.extra[i]);
                compared += (full.extra[i] != 0.0) as usize;
            }
        }
    }
    assert!(compared > 0, "the tile shows no features: pick another pixel");
    // Every other tile was left alone (its channels were never written since the buffers were made).
    let outside = (0..w * h).filter(|&p| (p % w / 16, p / w / 16) != tile).any(|p| (0..c).any(|k| extra[p * c + k] != 0.0 && extra[p * c + k] == full.extra[p * c + k]));
    assert!(!outside, "a colour frame plus one re-blended tile wrote features outside that tile");
}

/// Frames that may reuse the last sorted depth order (the viewer's moving frames) blend in that
/// order for at most `reuse_sorted_frame` frames in a row, then sort again; a model of another
/// Gaussian count always sorts; a frame that reuses nothing equals the exact frame.
#[test]
fn frames_reuse_the_kept_depth_order_only_as_allowed() {
    use unilift::render::{GpuGaussians, Rasterizer};
    let Some(ctx) = common::gpu::context() else { return };
    let scene = random_scene(41, 300, 3, 0, SceneKind::Stress);
    // The same box seen from the other side: the kept order is about reversed there.
    let behind = common::scenes::look_at_camera(glam::Vec3::new(-0.3, 4.0, 1.2), glam::Vec3::ZERO, 77, 61, 60.0);
    let exact = common::gpu::settings(3, scene.background, false);
    let moving = unilift::render::RenderSettings { reuse_sorted_frame: 2, ..exact };
    let model = GpuGaussians::upload(ctx, &scene.cloud).expect("upload");
    let mut r = Rasterizer::new(ctx, 0);
    let mut frame = |model: &GpuGaussians, cam: &unilift::scene::Camera, settings| {
        r.forward(model, cam, settings).expect("forward");
        r.read_frame().expect("readback").rgb
    };
    let exact_front = common::gpu::render(ctx, &scene.cloud, &scene.camera, &exact).rgb;
    let exact_behind = common::gpu::render(ctx, &scene.cloud, &behind, &exact).rgb;
    assert_eq!(frame(&model, &scene.camera, &moving), exact_front, "the first frame sorts");
    let stale = frame(&model, &behind, &moving);
    let differ = stale.iter().zip(&exact_behind).filter(|(a, b)| (*a - *b).abs() > 1e-3).count();
    assert!(differ * 10 > stale.len(), "a reused front order should blend the back view differently ({differ} of {} values differ)", stale.len());
    assert_eq!(frame(&model, &behind, &moving), stale, "the second frame in a row reuses the order too");
    assert_eq!(frame(&model, &behind, &moving), exact_behind, "the third frame sorts again");
    // Another Gaussian count: the kept order is not of this model.
    let fewer = scene.cloud.gather(&(0..299).collect::<Vec<_>>());
    let fewer_model = GpuGaussians::upload(ctx, &fewer).expect("upload");
    let exact_fewer = common::gpu::render(ctx, &fewer, &scene.camera, &exact).rgb;
    assert_eq!(frame(&fewer_model, &scene.camera, &moving), exact_fewer, "a model of another count sorts");
    assert_eq!(frame(&model, &behind, &exact), exact_behind, "reuse 0 always sorts");
}

/// Frames that reuse the kept depth order also reuse that frame's view-dependent colours: one
/// round Gaussian whose red channel depends on the view direction, seen from two opposite
/// cameras at the same distance (the same footprint in both images), shows the first camera's
/// colour in the second camera's reused frame. `forget_sorted_frame` and another SH degree make
/// the frame exact again.
#[test]
fn frames_that_reuse_the_order_reuse_its_colours() {
    use unilift::model::gaussians::GaussianCloud;
    use unilift::render::{GpuGaussians, Rasterizer, RenderSettings};
    let Some(ctx) = common::gpu::context() else { return };
    // Degree 1, coefficient-major rgb: coefficient 3 (the x band) drives red only.
    let mut sh = vec![0.0f32; 4 * 3];
    sh[3 * 3] = 0.8;
    let cloud = GaussianCloud {
        means: vec![[0.0; 3]],
        log_scales: vec![[0.3f32.ln(); 3]],
        rotations: vec![[1.0, 0.0, 0.0, 0.0]],
        opacity_logits: vec![2.0],
        sh_degree: 1,
        sh,
        ..Default::default()
    };
    let front = common::scenes::look_at_camera(glam::Vec3::new(4.0, 0.0, 0.0), glam::Vec3::ZERO, 48, 40, 50.0);
    let back = common::scenes::look_at_camera(glam::Vec3::new(-4.0, 0.0, 0.0), glam::Vec3::ZERO, 48, 40, 50.0);
    let exact = RenderSettings { sh_degree: 1, ..Default::default() };
    let moving = RenderSettings { reuse_sorted_frame: 2, ..exact };
    let model = GpuGaussians::upload(ctx, &cloud).expect("upload");
    let mut r = Rasterizer::new(ctx, 0);
    let frame = |r: &mut Rasterizer, cam: &unilift::scene::Camera, settings: &RenderSettings| {
        r.forward(&model, cam, settings).expect("forward");
        r.read_frame().expect("readback").rgb
    };
    let exact_front = frame(&mut r, &front, &exact);
    let exact_back = frame(&mut r, &back, &exact);
    let centre = (20 * 48 + 24) * 3;
    assert!(exact_front[centre] - exact_back[centre] > 0.3, "the test needs a view-dependent red: {} vs {}", exact_front[centre], exact_back[centre]);
    let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-5);

    assert!(close(&frame(&mut r, &front, &moving), &exact_front), "a frame that keeps its colours is exact");
    assert!(close(&frame(&mut r, &back, &moving), &exact_front), "the next frame shows the kept (front) colours");
    r.forget_sorted_frame();
    assert!(close(&frame(&mut r, &back, &moving), &exact_back), "after forget_sorted_frame the frame is exact");
    let degree_0 = RenderSettings { sh_degree: 0, ..moving };
    let flat = frame(&mut r, &front, &degree_0);
    assert!((flat[centre] - exact_front[centre]).abs() > 0.1, "colours kept at SH degree 1 must not serve a degree-0 frame");
}
