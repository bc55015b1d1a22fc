//! Measured segmentation quality: `unilift bench-seg` at a tiny size (the CI variant of the
//! benchmark) trains the full method on a generated scene whose masks are relabelled per view,
//! renders the test views' ids and scores them. The ids must match the ground truth well and be
//! consistent across views (PQ^scene concatenates all test views, so an id that changes from
//! view to view cannot score), far above the raw per-view masks.

mod common;

use std::process::Command;

#[test]
fn bench_seg_tiny_full_method_beats_raw_masks() {
    if common::gpu::context().is_none() {
        return;
    }
    let dir = std::env::temp_dir().join(format!("unilift-quality-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("bench");
    let bench_md = dir.join("BENCH.md");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(&bench_md, "# Benchmarks\n").unwrap();
    let result = Command::new(env!("CARGO_BIN_EXE_unilift"))
        .args(["bench-seg", "--presets", "tiny", "--iters", "400", "--methods", "unilift", "--out"])
        .arg(&out)
        .arg("--write")
        .arg(&bench_md)
        .env("XDG_CACHE_HOME", dir.join("cache"))
        .env("WGPU_BACKEND", "vulkan")
        .output()
        .expect("run unilift");
    let text = format!("{}{}", String::from_utf8_lossy(&result.stdout), String::from_utf8_lossy(&result.stderr));
    assert!(result.status.success(), "bench-seg failed:\n{text}");
    let rows: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("tiny/results.json")).unwrap()).unwrap();
    let row = |name: &str| rows.as_array().unwrap().iter().find(|r| r["method"].as_str().unwrap().starts_with(name)).unwrap_or_else(|| panic!("no {name} row in {rows}")).clone();
    let full = row("unilift");
    let masks = row("input masks");
    let (miou, pq, masks_pq) = (full["miou"].as_f64().unwrap(), full["pq_scene"].as_f64().unwrap(), masks["pq_scene"].as_f64().unwrap());
    eprintln!("unilift after 400 iterations: mIoU {miou:.3}, PQ^scene {pq:.3} (raw masks: PQ^scene {masks_pq:.3})");
    // Measured here: mIoU 0.325 and PQ^scene 0.346 at 400 iterations (0.45 / 0.37 at 500); the
    // raw masks score 0.033 PQ^scene. GPU float atomics make runs differ slightly, hence the margin.
    assert!(miou > 0.25, "matched mIoU {miou:.3}");
    assert!(pq > masks_pq + 0.15, "PQ^scene {pq:.3} is not well above the raw masks' {masks_pq:.3}");
    let md = std::fs::read_to_string(&bench_md).unwrap();
    assert!(md.starts_with("# Benchmarks") && md.contains("| unilift |") && md.contains("bench-seg:begin"), "{md}");
    let _ = std::fs::remove_dir_all(&dir);
}
