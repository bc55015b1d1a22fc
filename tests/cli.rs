//! The real binary on a generated scene: synth → train (with checkpoint and resume) → render,
//! and clear errors for bad input.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn unilift(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_unilift")).args(args).env("WGPU_BACKEND", "vulkan").output().expect("run unilift")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("unilift-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn ok(out: &std::process::Output) -> String {
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "unilift failed:\n{text}");
    text
}

/// A path as a command-line argument.
fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// A fresh temporary folder `name` holding the generated `tiny` scene: (folder, scene).
fn tiny_scene(name: &str) -> (PathBuf, PathBuf) {
    let dir = temp_dir(name);
    let scene = dir.join("scene");
    ok(&unilift(&["synth", &s(&scene), "--preset", "tiny"]));
    (dir, scene)
}

fn metrics(run: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap()
}

#[test]
fn synth_train_resume_render() {
    if common::gpu::context().is_none() {
        return;
    }
    let (dir, scene) = tiny_scene("pipeline");
    let run = dir.join("run");
    let text = ok(&unilift(&["train", &s(&scene), "--out", &s(&run), "--iters", "40", "--save-every", "20", "--quiet"]));
    assert!(text.contains("test views: PSNR"), "{text}");
    for f in ["config.json", "point_cloud.ply", "metrics.json", "checkpoint.bin", "source.json"] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let m = metrics(&run);
    assert_eq!(m["iterations"], 40);
    assert!(m["test"]["psnr"].as_f64().unwrap() > 10.0, "{m}");
    // The memory shown held at least the parameters and Adam's two moments (59 floats each per
    // Gaussian for colour alone).
    let peak = m["peak_gpu_memory_bytes"].as_u64().unwrap();
    let floor = 3 * 4 * 59 * m["num_gaussians"].as_u64().unwrap();
    assert!(peak >= floor && peak < 2 << 30, "peak GPU memory {peak} bytes (parameters and moments alone: {floor})");
    // The last tenth of the 40 iterations (4 of them) took some time, and no more than the loop.
    let tail = m["tail_seconds_per_iteration"].as_f64().unwrap();
    let wall = m["wall_seconds"].as_f64().unwrap();
    assert!(tail > 0.0 && tail * 4.0 <= wall + 1e-9, "tail {tail} s/it, whole loop {wall} s");
    let config: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["iterations"], 40);

    let text = ok(&unilift(&["train", &s(&scene), "--resume", &s(&run), "--iters", "60", "--quiet"]));
    assert!(text.contains("resumed at iteration 40"), "{text}");
    assert_eq!(metrics(&run)["iterations"], 60);
    // Code usage: each step every mask of the view is assigned a code, so a level's usage
    // (a running mean with decay 0.99) sums to 1 − 0.99^steps; the resumed run carried it on.
    let book: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("codebook.json")).unwrap()).unwrap();
    assert!((book["min_usage"].as_f64().unwrap() - 1e-3).abs() < 1e-9, "{}", book["min_usage"]);
    for level in book["levels"].as_array().unwrap() {
        let usage: f64 = level["usage"].as_array().unwrap().iter().map(|u| u.as_f64().unwrap()).sum();
        let expected = 1.0 - 0.99f64.powi(60);
        assert!((usage - expected).abs() < 1e-3, "{}: usage sums to {usage}, expected {expected}", level["level"]);
    }

    // `--iters` counts from the start: asking for no more than the checkpoint has is an error
    // that changes nothing.
    let checkpoint = std::fs::read(run.join("checkpoint.bin")).unwrap();
    let out = unilift(&["train", &s(&scene), "--resume", &s(&run), "--iters", "60", "--quiet"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("at iteration 60 already"), "{err}");
    // Resuming into another folder continues there and leaves the run as it was.
    let fork = dir.join("fork");
    let text = ok(&unilift(&["train", &s(&scene), "--resume", &s(&run), "--out", &s(&fork), "--iters", "70", "--quiet"]));
    assert!(text.contains("resumed") && text.contains("at iteration 60"), "{text}");
    assert_eq!(metrics(&fork)["iterations"], 70);
    assert_eq!(metrics(&run)["iterations"], 60);
    assert!(std::fs::read(run.join("checkpoint.bin")).unwrap() == checkpoint, "the resumed run's checkpoint changed");
    // ... but never over another run.
    let out = unilift(&["train", &s(&scene), "--resume", &s(&run), "--out", &s(&fork), "--iters", "80", "--quiet"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("holds a run already"), "{err}");
    assert_eq!(metrics(&fork)["iterations"], 70);
    // Nor does a fresh run replace one, unless asked to.
    let out = unilift(&["train", &s(&scene), "--out", &s(&fork), "--iters", "3", "--quiet"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("holds a run already") && err.contains("--overwrite"), "{err}");
    assert_eq!(metrics(&fork)["iterations"], 70);
    // A resumed run keeps its codebooks' size.
    let out = unilift(&["train", &s(&scene), "--resume", &s(&fork), "--iters", "80", "--codebook-size", "16", "--quiet"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("codebook.json") && err.contains("256 codes"), "{err}");
    // A damaged checkpoint is refused before anything is written.
    let ckpt_path = fork.join("checkpoint.bin");
    let mut damaged = std::fs::read(&ckpt_path).unwrap();
    let mid = damaged.len() / 2;
    damaged[mid] ^= 0xff;
    std::fs::write(&ckpt_path, &damaged).unwrap();
    let model_before = std::fs::read(fork.join("point_cloud.ply")).unwrap();
    let out = unilift(&["train", &s(&scene), "--resume", &s(&fork), "--iters", "80", "--quiet"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("checkpoint.bin") && err.contains("corrupt"), "{err}");
    assert!(std::fs::read(fork.join("point_cloud.ply")).unwrap() == model_before, "the refused resume wrote the model");
    let text = ok(&unilift(&["train", &s(&scene), "--out", &s(&fork), "--iters", "3", "--no-segment", "--overwrite", "--quiet"]));
    assert!(text.contains("wrote"), "{text}");
    assert_eq!(metrics(&fork)["iterations"], 3);
    assert!(!fork.join("codebook.json").exists(), "a colour-only run over a segmented one keeps its stale codebooks");

    // Renders never land on the scene's inputs, also mask levels the render does not read.
    for folder in ["images", "object_mask", "object_mask_fine", "gt_instance"] {
        let before: Vec<_> = std::fs::read_dir(scene.join(folder)).unwrap().map(|e| std::fs::read(e.unwrap().path()).unwrap()).collect();
        let out = unilift(&["render", &s(&run), "--scene", &s(&scene), "--out", &s(&scene.join(folder))]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains("scene's own") && err.contains(folder), "{folder}: {err}");
        let after: Vec<_> = std::fs::read_dir(scene.join(folder)).unwrap().map(|e| std::fs::read(e.unwrap().path()).unwrap()).collect();
        assert!(before == after, "{folder} changed");
    }

    // A model without Gaussians (an export of nothing) renders the background, with a warning.
    let empty_model = dir.join("empty.ply");
    unilift::model::ply::write_ply(&empty_model, &unilift::model::GaussianCloud { sh_degree: 0, ..Default::default() }).unwrap();
    let out_dir = dir.join("render-empty");
    let text = ok(&unilift(&["render", &s(&empty_model), "--scene", &s(&scene), "--split", "test", "--out", &s(&out_dir), "--background", "1,0,0"]));
    assert!(text.contains("no Gaussians"), "{text}");

    let stems: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(scene.join("splits.json")).unwrap()).unwrap();
    let test_stems: Vec<&str> = stems["test"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    // The run trained segmentation (the tiny scene has masks): feature views too.
    for mode in ["rgb", "depth", "alpha", "pca", "uncertainty"] {
        let out = dir.join(format!("render-{mode}"));
        ok(&unilift(&["render", &s(&run), "--scene", &s(&scene), "--split", "test", "--mode", mode, "--out", &s(&out)]));
        for stem in &test_stems {
            let img = image::open(out.join(format!("{stem}.png"))).unwrap().to_rgb8();
            let (lo, hi) = img.pixels().fold((255u8, 0u8), |(lo, hi), p| (lo.min(p[0]), hi.max(p[0])));
            assert!(hi > lo + 20, "{mode} render of {stem} is flat ({lo}..{hi})");
        }
    }
    // Ids through the run folder and through its model file (codebook.json beside it) agree.
    let (by_run, by_file) = (dir.join("ids-run"), dir.join("ids-file"));
    ok(&unilift(&["render", &s(&run), "--scene", &s(&scene), "--split", "test", "--mode", "ids", "--out", &s(&by_run)]));
    ok(&unilift(&["render", &s(&run.join("point_cloud.ply")), "--scene", &s(&scene), "--split", "test", "--mode", "ids", "--out", &s(&by_file)]));
    for stem in &test_stems {
        let a = image::open(by_run.join(format!("{stem}.png"))).unwrap().to_luma16();
        assert_eq!(a, image::open(by_file.join(format!("{stem}.png"))).unwrap().to_luma16(), "{stem}");
        assert!(a.pixels().any(|p| p.0 != a.get_pixel(0, 0).0), "the ids of {stem} are one id");
    }
    for stem in &test_stems {
        let img = image::open(out_dir.join(format!("{stem}.png"))).unwrap().to_rgb8();
        assert!(img.pixels().all(|p| p.0 == [255, 0, 0]), "the empty model's render of {stem} is not the background");
    }

    // `cluster` replaces the trained codebooks by HDBSCAN's (named through the model file too),
    // and ids render from them.
    let text = ok(&unilift(&["cluster", &s(&run.join("point_cloud.ply")), "--min-cluster-size", "10"]));
    assert!(text.contains("Object: ") && text.contains("clusters"), "{text}");
    let book: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("codebook.json")).unwrap()).unwrap();
    let object = book["levels"].as_array().unwrap().iter().find(|l| l["level"] == "Object").unwrap();
    assert!(object["codes"].as_u64().unwrap() >= 1 && book["min_usage"] == 0.0, "{book}");
    let clustered = dir.join("ids-clustered");
    ok(&unilift(&["render", &s(&run), "--scene", &s(&scene), "--split", "test", "--mode", "ids", "--out", &s(&clustered)]));
    assert_eq!(std::fs::read_dir(&clustered).unwrap().count(), test_stems.len());
    // ... and the model's per-Gaussian ids (what export selects by) are those of the clusters.
    let model = unilift::model::ply::read_ply(&run.join("point_cloud.ply")).unwrap();
    let ids = unilift::edit::instance_ids(&model, unilift::scene::MaskLevel::Object).unwrap();
    let codes = object["codes"].as_u64().unwrap() as u32;
    assert!(ids.iter().all(|&i| i < codes), "ids beyond the {codes} clusters: {:?}", ids.iter().max());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Reads the child's stderr until a line contains `needle` (the rest is drained in the
/// background, so the child never blocks on a full pipe).
fn wait_for_line(child: &mut std::process::Child, needle: &str) -> String {
    use std::io::BufRead;
    let stderr = child.stderr.take().unwrap();
    let mut lines = std::io::BufReader::new(stderr).lines();
    let mut seen = String::new();
    for line in lines.by_ref() {
        let line = line.unwrap();
        seen.push_str(&line);
        seen.push('\n');
        if line.contains(needle) {
            std::thread::spawn(move || lines.for_each(drop));
            return seen;
        }
    }
    panic!("the child ended before printing {needle:?}:\n{seen}");
}

#[test]
#[cfg(unix)]
fn a_terminated_run_is_saved_whole_and_resumes_as_it_was_trained() {
    if common::gpu::context().is_none() {
        return;
    }
    let dir = temp_dir("terminated");
    let (scene, run) = (dir.join("scene"), dir.join("run"));
    ok(&unilift(&["synth", &s(&scene), "--preset", "tiny", "--res", "96"]));
    // SIGTERM (what `timeout`, `kill` and service managers send) saves as Ctrl-C does.
    let mut child = Command::new(env!("CARGO_BIN_EXE_unilift"))
        .args(["train", &s(&scene), "--out", &s(&run), "--iters", "100000", "--max-side", "64", "--method", "pl-gs", "--quiet"])
        .env("WGPU_BACKEND", "vulkan")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_line(&mut child, "iteration 100 ");
    assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status:?}");
    // Checkpoint, codebooks and model agree: the model is the checkpoint's, with its ids.
    let header = unilift::train::trainer::Checkpoint::read_header(&run.join("checkpoint.bin")).unwrap();
    assert!(header.step >= 100, "{header:?}");
    let model = unilift::model::ply::read_ply(&run.join("point_cloud.ply")).unwrap();
    assert_eq!((model.len(), model.extra_channels), (header.count, header.extra_channels));
    assert!(unilift::edit::instance_ids(&model, unilift::scene::MaskLevel::Object).is_some());
    assert!(run.join("codebook.json").exists() && !run.join("metrics.json").exists());

    // Resuming reads the scene as the run did (64 px, not the scene's 96), and a partial
    // --config changes only what it names: the method stays PL-GS.
    std::fs::write(dir.join("lr.json"), br#"{"sh_dc_lr": 0.002}"#).unwrap();
    let iters = (header.step + 10).to_string();
    let text = ok(&unilift(&["train", &s(&scene), "--resume", &s(&run), "--config", &s(&dir.join("lr.json")), "--iters", &iters, "--quiet"]));
    assert!(text.contains("at 64x48") && !text.contains("differently"), "{text}");
    let config: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!((config["contrastive"].as_bool(), config["sh_dc_lr"].as_f64()), (Some(false), Some(0.002)), "{config}");
    // A flag that reads it otherwise says so.
    let iters = (header.step + 20).to_string();
    let text = ok(&unilift(&["train", &s(&scene), "--resume", &s(&run), "--max-side", "96", "--iters", &iters, "--quiet"]));
    assert!(text.contains("reads its scene differently: --max-side 96 (the run was read with 64)"), "{text}");

    // A fresh run over it with --overwrite removes the old run's files first (names of its
    // objects too).
    std::fs::write(run.join("point_cloud.names.json"), br#"{"names": []}"#).unwrap();
    let text = ok(&unilift(&["train", &s(&scene), "--out", &s(&run), "--overwrite", "--iters", "5", "--max-side", "64", "--no-segment", "--quiet"]));
    assert!(text.contains("replacing the run"), "{text}");
    assert!(!run.join("codebook.json").exists() && !run.join("point_cloud.names.json").exists());

    // The clustering baseline's finished run (its codebook.json holds the clusters) resumes.
    let cc = dir.join("cc");
    ok(&unilift(&["train", &s(&scene), "--out", &s(&cc), "--iters", "20", "--max-side", "32", "--method", "contrastive-cluster", "--quiet"]));
    ok(&unilift(&["train", &s(&scene), "--resume", &s(&cc), "--iters", "30", "--quiet"]));
    assert_eq!(metrics(&cc)["iterations"], 30);

    // A learning rate that blows the model up (finite, but ±3e38) is named as divergence, not
    // as something a resume could fix.
    std::fs::write(dir.join("huge.json"), br#"{"sh_dc_lr": 3e38, "sh_rest_lr": 3e38}"#).unwrap();
    let out = unilift(&["train", &s(&scene), "--out", &s(&dir.join("diverged")), "--config", &s(&dir.join("huge.json")), "--iters", "300", "--max-side", "32", "--no-segment", "--quiet"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("training diverged by iteration") && err.contains("lower learning rates") && !err.contains("--resume"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_finished_run_extended_densifies_as_one_longer_run() {
    if common::gpu::context().is_none() {
        return;
    }
    let (dir, scene) = tiny_scene("extended");
    // Densification every 30 steps: the 60-step run ends on one, which it skips (its model is
    // the result); extended to 120 steps it does it first, with the statistics it saved.
    let config = dir.join("densify.json");
    std::fs::write(&config, br#"{"densify_from": 10, "densify_interval": 30, "densify_grad_threshold": 0.00005}"#).unwrap();
    let gaussians = |run: &Path| metrics(run)["num_gaussians"].as_f64().unwrap();
    let (whole, half) = (dir.join("whole"), dir.join("half"));
    ok(&unilift(&["train", &s(&scene), "--out", &s(&whole), "--iters", "120", "--max-side", "32", "--config", &s(&config), "--no-segment", "--quiet"]));
    ok(&unilift(&["train", &s(&scene), "--out", &s(&half), "--iters", "60", "--max-side", "32", "--config", &s(&config), "--no-segment", "--quiet"]));
    let at_60 = gaussians(&half);
    ok(&unilift(&["train", &s(&scene), "--resume", &s(&half), "--iters", "120", "--quiet"]));
    let (a, b) = (gaussians(&whole), gaussians(&half));
    // Float atomics sum in another order from run to run, so counts differ by about 1%; without
    // the step-60 densification the resumed run had about half as many.
    assert!(b > 2.0 * at_60 && (a - b).abs() / a < 0.05, "one run: {a} Gaussians; 60 + 60: {b} (at 60: {at_60})");
    // The loss curves go on from the first half's: one point per step, in order, as one run's.
    let history = |run: &Path| unilift::train::history::TrainingHistory::read(run);
    let (resumed, warning) = history(&half);
    assert_eq!(warning, None);
    let iterations: Vec<f32> = resumed.steps.iter().map(|s| s[0]).collect();
    assert_eq!(iterations, (1..=120).map(|i| i as f32).collect::<Vec<_>>(), "one point per step, none twice");
    assert_eq!(history(&whole).0.steps.len(), 120);
    let tests: Vec<f32> = resumed.test_psnr.iter().map(|t| t[0]).collect();
    assert_eq!(tests, vec![60.0, 120.0], "the test PSNR at the end of each invocation");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[cfg(unix)]
fn output_into_a_closed_pipe_ends_the_command_without_a_panic() {
    use std::os::unix::process::ExitStatusExt;
    let dir = temp_dir("closed-pipe");
    // The reader goes away before synth prints its summary (`unilift synth … | head -0`).
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_unilift"))
        .args(["synth", dir.join("scene").to_str().unwrap(), "--preset", "tiny"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.status.success() || out.status.signal() == Some(13), "{:?}: {err}", out.status);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_gives_clear_errors() {
    let dir = temp_dir("errors");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = unilift(&["train", &s(&empty), "--out", &s(&dir.join("run")), "--iters", "1"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("empty"), "error does not name the folder: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!dir.join("run").exists(), "a failed train left its run folder behind");

    let out = unilift(&["synth", &s(&dir.join("none")), "--preset", "tiny", "--objects", "0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--objects must be at least 1"), "{err}");
    assert!(!dir.join("none").exists());

    let bad_ply = dir.join("bad.ply");
    std::fs::write(&bad_ply, b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nend_header\n\x00\x01").unwrap();
    let out = unilift(&["render", &s(&bad_ply), "--scene", &s(&empty), "--out", &s(&dir.join("r"))]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.ply"), "error does not name the file: {err}");
    assert!(!err.contains("panicked"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_render_of_a_run_holds_out_the_views_the_run_held_out() {
    if common::gpu::context().is_none() {
        return;
    }
    let (dir, scene) = tiny_scene("render-split");
    // Without splits.json the run's --eval-every decides which views are test views.
    std::fs::remove_file(scene.join("splits.json")).unwrap();
    let run = dir.join("run");
    ok(&unilift(&["train", &s(&scene), "--out", &s(&run), "--iters", "2", "--max-side", "32", "--no-segment", "--eval-every", "4", "--quiet"]));
    let renders = dir.join("renders");
    ok(&unilift(&["render", &s(&run), "--scene", &s(&scene), "--split", "test", "--max-side", "32", "--out", &s(&renders)]));
    let mut stems: Vec<String> = std::fs::read_dir(&renders).unwrap().map(|e| e.unwrap().path().file_stem().unwrap().to_string_lossy().into_owned()).collect();
    stems.sort();
    assert_eq!(stems, ["0000", "0004", "0008", "0012"], "the run's every-4th test views");
    let _ = std::fs::remove_dir_all(&dir);
}
