//! Checks of the CPU reference itself (the oracle of the GPU tests), against hand computations.

mod common;

use std::time::Instant;

use common::fd::{central_difference, group_gradient, relative_error, Group, ImageWeights};
use common::loss::{self, gaussian_window, l1_dssim_loss, ssim, ssim_map};
use common::reference::{self, eval_sh, render, render_f64, tile_rect, CameraF64, CloudF64, SH_C0};
use common::scenes::{look_at_camera, random_scene, training_target_scene, SceneKind};
use glam::Vec3;
use unilift::model::GaussianCloud;
use unilift::scene::Camera;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// An odd-sized camera on the −Y axis looking at the origin, so pixel (16, 16) is centred on it.
fn centred_camera() -> Camera {
    look_at_camera(Vec3::new(0.0, -4.0, 0.0), Vec3::ZERO, 33, 33, 60.0)
}

fn single_gaussian(mean: [f32; 3], scale: f32, opacity: f32, rgb: [f32; 3]) -> GaussianCloud {
    GaussianCloud {
        means: vec![mean],
        log_scales: vec![[scale.ln(); 3]],
        rotations: vec![[0.3, -0.2, 0.5, 0.1]],
        opacity_logits: vec![(opacity / (1.0 - opacity)).ln()],
        sh_degree: 0,
        sh: rgb.map(|c| ((c as f64 - 0.5) / SH_C0) as f32).to_vec(),
        extra_channels: 2,
        extra: vec![1.0, -2.0],
        passthrough: vec![],
    }
}

fn concat(clouds: &[GaussianCloud]) -> GaussianCloud {
    let mut out = GaussianCloud {
        sh_degree: clouds[0].sh_degree,
        extra_channels: clouds[0].extra_channels,
        ..Default::default()
    };
    for c in clouds {
        out.means.extend(&c.means);
        out.log_scales.extend(&c.log_scales);
        out.rotations.extend(&c.rotations);
        out.opacity_logits.extend(&c.opacity_logits);
        out.sh.extend(&c.sh);
        out.extra.extend(&c.extra);
    }
    out
}

#[test]
fn look_at_camera_conventions() {
    let cam = look_at_camera(Vec3::new(1.0, -3.0, 2.0), Vec3::new(0.0, 0.5, 0.2), 40, 30, 60.0);
    assert!((cam.center() - Vec3::new(1.0, -3.0, 2.0)).length() < 1e-5);
    let c = cam.project(Vec3::new(0.0, 0.5, 0.2)).unwrap();
    assert!((c - glam::Vec2::new(20.0, 15.0)).length() < 1e-4, "{c}");
    // World +Z is up in the image (smaller y), and the rotation is proper.
    let up = cam.project(Vec3::new(0.0, 0.5, 0.4)).unwrap();
    assert!(up.y < c.y);
    assert!((cam.rotation.determinant() - 1.0).abs() < 1e-5);
    // fov_x: the image edge is at tan(30°) of the depth.
    assert!((cam.fx - 20.0 / 30f32.to_radians().tan()).abs() < 1e-4);
    let c64 = CameraF64::new(&cam);
    let cc = c64.center();
    assert!((Vec3::new(cc[0] as f32, cc[1] as f32, cc[2] as f32) - cam.center()).length() < 1e-5);
}

#[test]
fn zero_gaussians_give_background() {
    let cam = centred_camera();
    let cloud = GaussianCloud { sh_degree: 2, extra_channels: 3, ..Default::default() };
    let bg = [0.25, 0.5, 0.75];
    let img = render(&cloud, &cam, 2, bg);
    assert_eq!((img.width, img.height), (33, 33));
    for p in 0..33 * 33 {
        assert_eq!(&img.rgb[p * 3..p * 3 + 3], &bg);
        assert_eq!(img.alpha[p], 0.0);
        assert_eq!(img.depth[p], 0.0);
        assert_eq!(img.count[p], 0);
    }
    assert_eq!(img.extra, vec![0.0; 33 * 33 * 3]);
}

#[test]
fn single_isotropic_gaussian_at_the_centre() {
    let cam = centred_camera();
    let (scale, opacity, rgb) = (0.1f32, 0.6f32, [0.9f32, 0.4, 0.2]);
    let cloud = single_gaussian([0.0, 0.0, 0.0], scale, opacity, rgb);
    let bg = [0.1, 0.2, 0.3];
    let img = render(&cloud, &cam, 0, bg);
    let (o, s) = (opacity as f64, scale as f64);
    let rgb64 = rgb.map(|c| c as f64);

    // Peak: power = 0 at the centre pixel, α = o.
    let peak = img.pixel_rgb(16, 16);
    for ch in 0..3 {
        let want = rgb64[ch] * o + (1.0 - o) * bg[ch];
        assert!(close(peak[ch], want, 1e-5), "channel {ch}: {} vs {want}", peak[ch]);
    }
    assert!(close(img.alpha[16 * 33 + 16], o, 1e-5));
    assert!(close(img.depth[16 * 33 + 16], 4.0 * o, 1e-4));
    assert!(close(img.extra[(16 * 33 + 16) * 2], o, 1e-5));
    assert!(close(img.extra[(16 * 33 + 16) * 2 + 1], -2.0 * o, 1e-5));
    assert_eq!(img.count[16 * 33 + 16], 1);

    // The footprint: isotropic screen variance (s·f/z)² + 0.3, whatever the quaternion.
    let f = cam.fx as f64;
    let var = (s * f / 4.0).powi(2) + 0.3;
    for (px, py) in [(17, 16), (16, 13), (19, 18), (12, 21)] {
        let d2 = (px as f64 - 16.0).powi(2) + (py as f64 - 16.0).powi(2);
        let alpha = o * (-0.5 * d2 / var).exp();
        let want = if alpha < 1.0 / 255.0 { 0.0 } else { alpha };
        assert!(close(img.alpha[py * 33 + px], want, 1e-5), "({px},{py}): {} vs {want}", img.alpha[py * 33 + px]);
    }
    // Symmetric about the centre.
    for (px, py) in [(10, 16), (16, 10), (12, 14)] {
        let mirrored = (32 - py) * 33 + (32 - px);
        assert!(close(img.alpha[py * 33 + px], img.alpha[mirrored], 1e-9));
    }
    // Far away it is cut off by the 1/255 test and the tile rect: background exactly.
    assert_eq!(img.pixel_rgb(0, 0), bg);
    assert_eq!(img.count[0], 0);
}

#[test]
fn blending_is_front_to_back_by_depth() {
    let cam = centred_camera();
    // Listed back first: the renderer must sort by depth.
    let back = single_gaussian([0.0, 1.0, 0.0], 0.2, 0.5, [0.0, 0.0, 1.0]);
    let front = single_gaussian([0.0, -1.0, 0.0], 0.2, 0.7, [1.0, 0.0, 0.0]);
    let bg = [0.0, 1.0, 0.0];
    let img = render(&concat(&[back, front]), &cam, 0, bg);
    let p = img.pixel_rgb(16, 16);
    let (a_front, a_back) = (0.7, 0.5);
    let want = [a_front, (1.0 - a_front) * (1.0 - a_back), (1.0 - a_front) * a_back];
    for ch in 0..3 {
        assert!(close(p[ch], want[ch], 1e-5), "{p:?} vs {want:?}");
    }
    assert!(close(img.depth[16 * 33 + 16], 3.0 * a_front + 5.0 * (1.0 - a_front) * a_back, 1e-4));
    assert_eq!(img.count[16 * 33 + 16], 2);
}

#[test]
fn early_termination_and_alpha_clamp() {
    let cam = centred_camera();
    let g = |y: f32, o: f32| single_gaussian([0.0, y, 0.0], 0.3, o, [1.0, 1.0, 1.0]);
    // α = 0.98 three times: T = 0.02, 4e-4, then 8e-6 < 1e-4 so the third is not blended.
    let img = render(&concat(&[g(0.0, 0.98), g(0.5, 0.98), g(1.0, 0.98)]), &cam, 0, [0.0; 3]);
    let pix = 16 * 33 + 16;
    assert_eq!(img.count[pix], 2);
    assert!(close(img.alpha[pix], 1.0 - 0.02 * 0.02, 1e-6));
    assert!(close(img.rgb[pix * 3], 1.0 - 4e-4, 1e-6));
    // α is clamped at 0.99.
    let img = render(&g(0.0, 0.999_99), &cam, 0, [0.0; 3]);
    assert!(close(img.alpha[pix], 0.99, 1e-9));
}

#[test]
fn culling() {
    let cam = centred_camera();
    // Behind the camera, at the near plane (z = 0.01 → culled), just in front (z = 0.02 → kept).
    let cloud = concat(&[
        single_gaussian([0.0, -5.0, 0.0], 0.1, 0.5, [1.0; 3]),
        single_gaussian([0.0, -3.99, 0.0], 0.001, 0.5, [1.0; 3]),
        single_gaussian([0.0, -3.98, 0.0], 0.001, 0.5, [1.0; 3]),
    ]);
    let projected = reference::preprocess(&CloudF64::new(&cloud), &CameraF64::new(&cam), 0);
    assert!(projected[0].is_none());
    assert!(projected[1].is_none());
    assert!(projected[2].is_some());
    // Entirely off screen: empty rect.
    let off = single_gaussian([6.0, 0.0, 0.0], 0.01, 0.5, [1.0; 3]);
    assert!(reference::preprocess(&CloudF64::new(&off), &CameraF64::new(&cam), 0)[0].is_none());
}

#[test]
fn tile_rects() {
    // Worked examples of [trunc((m − r)/16), trunc((m + r + 15)/16)) clamped to the grid.
    assert_eq!(tile_rect([20.0, 5.0], 3.0, 5, 4), ([1, 0], [2, 1]));
    assert_eq!(tile_rect([20.0, 5.0], 5.0, 5, 4), ([0, 0], [2, 1]));
    assert_eq!(tile_rect([-30.0, 70.0], 4.0, 5, 4), ([0, 4], [0, 4]));
    assert_eq!(tile_rect([40.0, 40.0], 100.0, 5, 4), ([0, 0], [5, 4]));
    assert_eq!(tile_rect([31.9, 32.0], 0.0, 5, 4), ([1, 2], [2, 2]));

    // A Gaussian is only blended in the tiles of its rect, even where α ≥ 1/255: an anisotropic
    // large one (σ ≈ 6 px, r = 19 ≈ 3.15σ) whose rect is cut at a tile edge.
    let cam = look_at_camera(Vec3::new(0.0, -4.0, 0.0), Vec3::ZERO, 64, 64, 60.0);
    let mut cloud = single_gaussian([0.0, 0.0, 0.0], 0.433, 0.99, [1.0; 3]);
    let mut p = reference::project_gaussian(&CloudF64::new(&cloud), 0, &CameraF64::new(&cam), 0).unwrap();
    // Move it so that mean + r = 32.9: rect_max = trunc((32.9 + 15)/16) = 2, so pixel columns 32
    // and 33 (0.4 and 1.4 px inside the radius, α ≈ 0.008 there) are in a tile outside the rect.
    for _ in 0..3 {
        let target_x = 32.9 - p.radius;
        cloud.means[0][0] = ((target_x - cam.cx as f64) * 4.0 / cam.fx as f64) as f32;
        p = reference::project_gaussian(&CloudF64::new(&cloud), 0, &CameraF64::new(&cam), 0).unwrap();
    }
    assert_eq!(p.rect_max[0], 2, "{p:?}");
    let img = render(&cloud, &cam, 0, [0.0; 3]);
    let py = p.mean2d[1] as usize;
    let mut cut = 0;
    for px in 0..64 {
        let alpha = p.opacity * reference::gaussian_power(&p, px, py).exp();
        let inside = px < p.rect_max[0] * 16 && px >= p.rect_min[0] * 16;
        let want = if inside && alpha >= 1.0 / 255.0 { alpha.min(0.99) } else { 0.0 };
        if !inside && alpha >= 1.0 / 255.0 {
            cut += 1;
        }
        assert!(close(img.alpha[py * 64 + px], want, 1e-12), "px {px}");
    }
    assert!(cut > 0, "the test should cut a visible part of the Gaussian");
}

#[test]
fn sh_basis_is_orthonormal_and_degree_limited() {
    // ∫ Y_i Y_j dΩ = δ_ij over the sphere (midpoint rule in θ, uniform in φ).
    let k = 16;
    let basis = |dir: [f64; 3]| -> Vec<f64> {
        (0..k)
            .map(|i| {
                let mut sh = vec![0.0; k * 3];
                sh[i * 3] = 1.0;
                eval_sh(3, &sh, dir)[0]
            })
            .collect()
    };
    let (nt, np) = (200, 24);
    let mut gram = vec![0.0; k * k];
    for it in 0..nt {
        let theta = (it as f64 + 0.5) / nt as f64 * std::f64::consts::PI;
        for ip in 0..np {
            let phi = ip as f64 / np as f64 * std::f64::consts::TAU;
            let dir = [theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()];
            let w = theta.sin() * (std::f64::consts::PI / nt as f64) * (std::f64::consts::TAU / np as f64);
            let b = basis(dir);
            for i in 0..k {
                for j in 0..k {
                    gram[i * k + j] += w * b[i] * b[j];
                }
            }
        }
    }
    for i in 0..k {
        for j in 0..k {
            let want = if i == j { 1.0 } else { 0.0 };
            assert!(close(gram[i * k + j], want, 1e-3), "<Y{i}, Y{j}> = {}", gram[i * k + j]);
        }
    }
    // Bands above the active degree are ignored.
    let sh: Vec<f64> = (0..k * 3).map(|i| 0.1 * i as f64 - 0.7).collect();
    let dir = reference::normalize([0.3, -0.5, 0.8]);
    let full = eval_sh(3, &sh, dir);
    let truncated = eval_sh(1, &sh, dir);
    let mut only_deg1 = sh.clone();
    only_deg1[12..].fill(0.0);
    assert_eq!(truncated, eval_sh(3, &only_deg1, dir));
    assert_ne!(full, truncated);
    assert_eq!(eval_sh(0, &sh, dir), [SH_C0 * sh[0], SH_C0 * sh[1], SH_C0 * sh[2]]);
}

#[test]
fn central_difference_of_a_quadratic_is_exact() {
    let f = |x: &[f64]| 3.0 * x[0] * x[0] - 2.0 * x[0] * x[1] + 0.5 * x[2] * x[2] + 4.0 * x[1] - 1.0;
    let x = [0.7, -1.3, 2.0];
    let want = [6.0 * x[0] - 2.0 * x[1], -2.0 * x[0] + 4.0, x[2]];
    for eps in [1e-2, 1e-3, 1e-4] {
        let g = central_difference(f, &x, eps);
        for i in 0..3 {
            assert!(close(g[i], want[i], 1e-8), "eps {eps}: {g:?} vs {want:?}");
        }
    }
}

#[test]
fn groups_round_trip() {
    let scene = random_scene(3, 5, 2, 3, SceneKind::Stress);
    let cloud = CloudF64::new(&scene.cloud);
    let sizes = [15, 15, 20, 5, 5 * 9 * 3, 15];
    for (group, size) in Group::ALL.into_iter().zip(sizes) {
        let v = group.get(&cloud);
        assert_eq!(v.len(), size, "{group:?}");
        assert_eq!(group.set(&cloud, &v), cloud);
        let shifted: Vec<f64> = v.iter().map(|x| x + 0.25).collect();
        let moved = group.set(&cloud, &shifted);
        assert_eq!(group.get(&moved), shifted);
        assert_eq!(group.set_f32(&scene.cloud, &v), scene.cloud);
    }
}

#[test]
fn loss_of_identical_images() {
    let scene = random_scene(11, 40, 3, 0, SceneKind::Stress);
    let img = scene.render();
    let (w, h) = (img.width, img.height);
    assert!(close(ssim(&img.rgb, &img.rgb, w, h), 1.0, 1e-12));
    assert!(ssim_map(&img.rgb, &img.rgb, w, h).iter().all(|&v| close(v, 1.0, 1e-9)));
    assert_eq!(l1_dssim_loss(&img.rgb, &img.rgb, w, h), 0.0);

    // The window: 11 taps, normalised, symmetric, peak at the centre.
    let win = gaussian_window();
    assert_eq!(win.len(), 11);
    assert!(close(win.iter().sum::<f64>(), 1.0, 1e-15));
    assert!(close(win[5], 0.26601172486179436, 1e-12));
    for i in 0..5 {
        assert_eq!(win[i], win[10 - i]);
    }

    // A constant offset: L1 = offset exactly; SSIM < 1.
    let shifted: Vec<f64> = img.rgb.iter().map(|v| v + 0.1).collect();
    assert!(close(loss::l1(&shifted, &img.rgb), 0.1, 1e-12));
    let s = ssim(&shifted, &img.rgb, w, h);
    assert!(s < 1.0 && s > 0.5, "{s}");
    let l = l1_dssim_loss(&shifted, &img.rgb, w, h);
    assert!(close(l, 0.8 * 0.1 + 0.2 * (1.0 - s), 1e-12));

    // Zero padding: constant images still give SSIM 1 at the border (μ1 = μ2 there).
    let flat = vec![0.5; 20 * 10 * 3];
    assert!(ssim_map(&flat, &flat, 20, 10).iter().all(|&v| close(v, 1.0, 1e-12)));
    // ...but a constant 0.5 vs 0.6 is penalised more at the border, where the zero padding
    // lowers both means, than in the interior.
    let (flat, other) = (vec![0.5; 30 * 30 * 3], vec![0.6; 30 * 30 * 3]);
    let map = ssim_map(&flat, &other, 30, 30);
    let (corner, centre) = (map[0], map[(15 * 30 + 15) * 3]);
    assert!(corner < centre, "{corner} {centre}");
    // In the interior it is the luminance term only: (2·0.5·0.6 + C1) / (0.25 + 0.36 + C1).
    let c1 = loss::SSIM_C1;
    assert!(close(centre, (0.6 + c1) / (0.61 + c1), 1e-9), "{centre}");
}

#[test]
fn well_conditioned_scenes_are_found_quickly() {
    let start = Instant::now();
    for n in 1..=8 {
        for seed in 0..3 {
            let scene = random_scene(seed, n, 1, 1, SceneKind::WellConditioned);
            assert_eq!(scene.cloud.len(), n);
        }
    }
    println!("24 well-conditioned scenes in {:?}", start.elapsed());
}

#[test]
fn ssim_matches_a_direct_2d_convolution() {
    // The separable filter equals the 11×11 zero-padded 2D convolution.
    let (w, h) = (13, 9);
    let plane: Vec<f64> = (0..w * h).map(|i| ((i * 37) % 11) as f64 / 10.0).collect();
    let win = gaussian_window();
    let fast = loss::filter_plane(&plane, w, h);
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for j in 0..11 {
                for i in 0..11 {
                    let (xx, yy) = (x as isize + i as isize - 5, y as isize + j as isize - 5);
                    if xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
                        s += win[i] * win[j] * plane[yy as usize * w + xx as usize];
                    }
                }
            }
            assert!(close(fast[y * w + x], s, 1e-12));
        }
    }
}

#[test]
fn stress_scene_exercises_the_edge_cases() {
    let scene = random_scene(7, 300, 3, 4, SceneKind::Stress);
    scene.cloud.validate().unwrap();
    let cloud = CloudF64::new(&scene.cloud);
    let m = reference::margins(&cloud, &scene.camera, 3, 0.0);
    println!("{m:?}");
    assert!(m.culled > 10, "culled {}", m.culled);
    assert!(m.max_alpha > 0.99);
    assert!(m.min_transmittance < 1e-4);
    assert!(m.min_rgb < 0.0);
    assert!(m.frustum_clamp < 0.0);
    let img = scene.render();
    assert!(img.rgb.iter().chain(&img.alpha).chain(&img.depth).chain(&img.extra).all(|v| v.is_finite()));
    assert!(img.alpha.iter().all(|&a| (0.0..=1.0).contains(&a)));
    assert!(img.count.iter().max().unwrap() > &10);
    // Deterministic.
    assert_eq!(random_scene(7, 300, 3, 4, SceneKind::Stress).cloud, scene.cloud);
    // Pixels near a threshold (to skip in f32-vs-f64 comparisons) are rare at f32-sized margins
    // and appear as the margins grow.
    let count = |margin: f64, slack: f64| {
        reference::fragile_pixels(&cloud, &scene.camera, 3, margin, slack).iter().filter(|&&f| f).count()
    };
    let (tight, loose) = (count(1e-5, 1e-3), count(1e-2, 0.0));
    println!("fragile pixels: {tight} at 1e-5, {loose} at 1e-2 of {}", img.alpha.len());
    assert!(tight * 100 < img.alpha.len());
    assert!(loose > tight && loose < img.alpha.len());
}

/// FD of a random linear functional of every output, for each group, at two step sizes.
fn fd_gradients(scene: &common::scenes::TestScene, eps: f64) -> Vec<(Group, Vec<f64>)> {
    let cloud = CloudF64::new(&scene.cloud);
    let cam = &scene.camera;
    let weights = ImageWeights::random(99, cam.width as usize, cam.height as usize, scene.cloud.extra_channels);
    let f = |c: &CloudF64| weights.dot(&render_f64(c, cam, scene.active_sh_degree, scene.background));
    Group::ALL.into_iter().map(|g| (g, group_gradient(&cloud, g, eps, f))).collect()
}

#[test]
fn well_conditioned_scene_has_smooth_finite_differences() {
    for seed in [1, 2] {
        let scene = random_scene(seed, 6, 3, 2, SceneKind::WellConditioned);
        let m = reference::margins(&CloudF64::new(&scene.cloud), &scene.camera, 3, 0.05);
        println!("seed {seed}: {m:?}");
        assert_eq!(m.culled, 0);
        assert!(m.rects_stable && m.max_alpha < 0.9 && m.min_transmittance > 1e-2 && m.min_rgb > 0.2);

        let coarse = fd_gradients(&scene, 1e-3);
        let mid = fd_gradients(&scene, 1e-4);
        let fine = fd_gradients(&scene, 1e-5);
        for ((group, c), ((_, m), (_, f))) in coarse.iter().zip(mid.iter().zip(&fine)) {
            let e_fine = relative_error(m, f, 1e-9);
            let e_coarse = relative_error(c, m, 1e-9);
            let norm = f.iter().map(|v| v * v).sum::<f64>().sqrt();
            println!(
                "seed {seed} {group:?}: |g| = {norm:.4e}, 1e-4 vs 1e-5: {e_fine:.2e}, 1e-3 vs 1e-4: {e_coarse:.2e}"
            );
            assert!(norm > 1e-6, "{group:?} has no gradient");
            assert!(e_fine < 1e-4, "{group:?}: FD at 1e-4 and 1e-5 differ by {e_fine}");
        }
    }
}

#[test]
fn training_target_scene_renders_quickly() {
    let start = Instant::now();
    let scene = training_target_scene();
    let elapsed = start.elapsed();
    println!("training target: {} Gaussians, {} views in {elapsed:?}", scene.cloud.len(), scene.cameras.len());
    assert_eq!(scene.cameras.len(), 16);
    assert_eq!(scene.images.len(), 16);
    assert_eq!(scene.instance_ids.len(), scene.cloud.len());
    scene.cloud.validate().unwrap();
    for (i, img) in scene.images.iter().enumerate() {
        assert_eq!((img.width, img.height), (64, 64));
        // The cluster is in the middle of every view, the floor fills the lower part.
        let centre = img.alpha[32 * 64 + 32];
        assert!(centre > 0.9, "view {i}: alpha {centre} at the centre");
        let bottom = img.alpha[60 * 64 + 32];
        assert!(bottom > 0.9, "view {i}: no floor at the bottom ({bottom})");
        let coverage = img.alpha.iter().filter(|&&a| a > 0.5).count();
        assert!(coverage > 64 * 64 / 4 && coverage < 64 * 64, "view {i}: coverage {coverage}");
    }
    assert!(elapsed.as_secs_f64() < 5.0);
}
