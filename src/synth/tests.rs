//! Scene-level tests of the generator (the ray tracer and masks have their own).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::*;
use crate::scene::{load_scene, LoadOptions};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("unilift-synth-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn tiny(seed: u64) -> SynthConfig {
    SynthConfig::from_preset("tiny", seed).unwrap()
}

#[test]
fn same_seed_same_bytes() {
    let (a, b, c) = (temp_dir("det-a"), temp_dir("det-b"), temp_dir("det-c"));
    let ra = generate(&tiny(7), &a).unwrap();
    generate(&tiny(7), &b).unwrap();
    generate(&tiny(8), &c).unwrap();
    let (fa, fb, fc) = (files(&a), files(&b), files(&c));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (name, bytes) in &fa {
        if name != Path::new("timing.json") {
            assert!(bytes == &fb[name], "{} differs between two runs with one seed", name.display());
        }
    }
    assert_ne!(fa[Path::new("images/0000.png")], fc[Path::new("images/0000.png")], "another seed, another scene");
    assert_eq!(ra.views, 16);
    assert!(!fa.keys().any(|k| k.to_string_lossy().ends_with(".tmp")));
    // Re-running into an existing scene folder replaces it; a foreign folder is refused.
    generate(&tiny(7), &a).unwrap();
    let foreign = temp_dir("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), b"mine").unwrap();
    let err = generate(&tiny(7), &foreign).unwrap_err().to_string();
    assert!(err.contains("not empty"), "{err}");
    for d in [a, b, c, foreign] {
        let _ = std::fs::remove_dir_all(d);
    }
}

fn read_ids(path: &Path) -> (u32, u32, Vec<u16>) {
    let img = image::open(path).unwrap();
    let (w, h) = (img.width(), img.height());
    let ids = match img {
        image::DynamicImage::ImageLuma16(b) => b.into_raw(),
        image::DynamicImage::ImageLuma8(b) => b.into_raw().into_iter().map(u16::from).collect(),
        other => panic!("{}: {:?}", path.display(), other.color()),
    };
    (w, h, ids)
}

#[test]
fn ground_truth_masks_and_cameras_agree() {
    let root = temp_dir("scene");
    let report = generate(&tiny(1), &root).unwrap();
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(root.join("meta.json")).unwrap()).unwrap();
    let n_obj = meta["objects"].as_u64().unwrap() as u16;
    assert_eq!(meta["object_list"].as_array().unwrap().len(), n_obj as usize);

    // gt_instance: 16-bit, ids within range, every object visible in some view, the room in all.
    let mut seen = BTreeSet::new();
    for i in 0..report.views {
        let (w, h, ids) = read_ids(&root.join(format!("gt_instance/{i:04}.png")));
        assert_eq!((w, h), (report.width, report.height));
        assert!(image::open(root.join(format!("gt_instance/{i:04}.png"))).unwrap().color() == image::ColorType::L16);
        assert!(ids.iter().all(|&v| v <= n_obj));
        assert!(ids.contains(&0));
        seen.extend(ids);
        for folder in ["object_mask", "object_mask_fine", "object_mask_coarse"] {
            let (mw, mh, _) = read_ids(&root.join(format!("{folder}/{i:04}.png")));
            assert_eq!((mw, mh), (w, h));
        }
    }
    assert_eq!(seen.len(), n_obj as usize + 1, "objects never seen: {seen:?}");

    // The loader reads the COLMAP cameras; without sparse/ it reads transforms.json. Both must
    // project a known 3D point (each object's centre) to the same pixel as the generator's camera.
    let colmap_scene = load_scene(&root, &LoadOptions::default()).unwrap();
    let json_root = temp_dir("scene-json");
    for (rel, bytes) in files(&root) {
        if rel.starts_with("sparse") {
            continue;
        }
        let p = json_root.join(&rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
    let json_scene = load_scene(&json_root, &LoadOptions::default()).unwrap();
    assert_eq!(colmap_scene.test.iter().map(|v| &v.stem).collect::<Vec<_>>(), report.test.iter().collect::<Vec<_>>());
    assert_eq!(json_scene.test.iter().map(|v| &v.stem).collect::<Vec<_>>(), report.test.iter().collect::<Vec<_>>());
    assert_eq!(colmap_scene.mask_levels.len(), 3);
    let layout_cams = &report.cameras;
    let centres: Vec<glam::Vec3> = meta["object_list"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            let v = |k: &str| glam::Vec3::from_slice(&o[k].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect::<Vec<_>>());
            0.5 * (v("bbox_min") + v("bbox_max"))
        })
        .collect();
    let mut projected = 0;
    for (a, b) in colmap_scene.all_views().zip(json_scene.all_views()) {
        assert_eq!(a.stem, b.stem);
        let own = &layout_cams[a.stem.parse::<usize>().unwrap()];
        for &p in &centres {
            let (Some(pa), Some(pb), Some(po)) = (a.camera.project(p), b.camera.project(p), own.project(p)) else { continue };
            assert!(pa.distance(pb) < 1e-2 && pa.distance(po) < 1e-2, "{}: {pa} vs {pb} vs {po}", a.stem);
            projected += 1;
        }
    }
    assert!(projected > 20);
    let points = colmap_scene.points.as_ref().expect("points3D");
    assert_eq!(points.positions.len(), report.points);

    // The first object's centre of mass in the GT image is where its centre projects, roughly:
    // checks that the ids are drawn with the same camera convention (pixel centres at i + 0.5).
    let cam = &layout_cams[0];
    let (w, _, ids) = read_ids(&root.join("gt_instance/0000.png"));
    for (k, c) in centres.iter().enumerate() {
        let id = k as u16 + 1;
        let pix: Vec<(f32, f32)> = ids.iter().enumerate().filter(|(_, &v)| v == id).map(|(i, _)| ((i % w as usize) as f32 + 0.5, (i / w as usize) as f32 + 0.5)).collect();
        let Some(p) = cam.project(*c) else { continue };
        if pix.len() < 30 || p.x < 0.0 || p.y < 0.0 {
            continue;
        }
        // The projected centre lies inside the object's pixel bounding box (objects are convex-ish).
        let (x0, x1) = pix.iter().fold((f32::MAX, f32::MIN), |(a, b), q| (a.min(q.0), b.max(q.0)));
        let (y0, y1) = pix.iter().fold((f32::MAX, f32::MIN), |(a, b), q| (a.min(q.1), b.max(q.1)));
        assert!(p.x >= x0 - 2.0 && p.x <= x1 + 2.0 && p.y >= y0 - 2.0 && p.y <= y1 + 2.0, "object {id}: {p} outside {x0}..{x1} × {y0}..{y1}");
    }
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&json_root);
}

#[test]
fn mask_noise_matches_the_preset() {
    // The tiny preset on a few more views, so that the counts mean something.
    let root = temp_dir("noise");
    let mut config = tiny(3);
    config.views = 32;
    let report = generate(&config, &root).unwrap();
    let p = config.preset.noise;
    for (folder, s) in &report.noise {
        let lr = s.logged_rates();
        let counts = [s.small_units, s.merge_eligible, s.over_eligible];
        for (k, &target) in [p.p_miss_small, p.p_merge, p.p_over].iter().enumerate() {
            let n = counts[k] as f32;
            if n < 20.0 {
                continue;
            }
            // Binomial bounds: within 3.5 standard deviations.
            let tol = 3.5 * (target * (1.0 - target) / n).sqrt() + 0.01;
            assert!((lr[k] - target).abs() <= tol, "{folder}: rate {k} = {} (n = {n}), preset {target}", lr[k]);
        }
        // Logged over-segmentations show in the masks.
        assert!(s.measured_over as f32 >= 0.7 * s.logged_over as f32, "{folder}: {s:?}");
        assert!(s.units > 100, "{folder}: {s:?}");
    }
    // Ids are shuffled per view: the same object rarely keeps its mask id.
    let (_, _, gt0) = read_ids(&root.join("gt_instance/0000.png"));
    let (_, _, gt1) = read_ids(&root.join("gt_instance/0001.png"));
    let (_, _, m0) = read_ids(&root.join("object_mask/0000.png"));
    let (_, _, m1) = read_ids(&root.join("object_mask/0001.png"));
    let main_id = |gt: &[u16], m: &[u16], id: u16| {
        let mut c: BTreeMap<u16, usize> = BTreeMap::new();
        for (g, v) in gt.iter().zip(m) {
            if *g == id {
                *c.entry(*v).or_default() += 1;
            }
        }
        c.into_iter().max_by_key(|(_, n)| *n).map(|(v, _)| v)
    };
    let common: Vec<u16> = (1..=config.objects as u16).filter(|&id| gt0.contains(&id) && gt1.contains(&id)).collect();
    let same = common.iter().filter(|&&id| main_id(&gt0, &m0, id) == main_id(&gt1, &m1, id)).count();
    assert!(same < common.len().max(1), "ids were not shuffled: {same} of {}", common.len());
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn presets_are_listed_and_checked() {
    let text = presets::describe();
    for name in ["tiny", "messy-25", "messy-50", "messy-100", "messy-500", "replica-like"] {
        assert!(text.contains(name), "{text}");
        assert!(SynthConfig::from_preset(name, 0).is_ok());
    }
    let err = SynthConfig::from_preset("messy-7", 0).unwrap_err().to_string();
    assert!(err.contains("messy-7") && err.contains("messy-25"), "{err}");
    let mut c = tiny(0);
    c.views = 1;
    assert!(generate(&c, &temp_dir("bad")).is_err());
}

#[test]
fn a_generation_cut_short_is_replaced_and_a_foreign_folder_is_not() {
    // What an interrupted run leaves: the in-progress marker and some images, no meta.json.
    let cut = temp_dir("cut-short");
    std::fs::create_dir_all(cut.join("images")).unwrap();
    std::fs::write(cut.join(IN_PROGRESS), b"").unwrap();
    std::fs::write(cut.join("images/0000.png"), b"half a file").unwrap();
    generate(&tiny(0), &cut).unwrap();
    assert!(cut.join("meta.json").is_file() && !cut.join(IN_PROGRESS).exists());
    // A folder of someone's files is refused, and left as it was.
    let foreign = temp_dir("foreign");
    std::fs::create_dir_all(foreign.join("images")).unwrap();
    std::fs::write(foreign.join("images/holiday.jpg"), b"a photo").unwrap();
    let err = format!("{:#}", generate(&tiny(0), &foreign).unwrap_err());
    assert!(err.contains("not a scene written by `unilift synth`"), "{err}");
    assert_eq!(std::fs::read(foreign.join("images/holiday.jpg")).unwrap(), b"a photo");
    let _ = std::fs::remove_dir_all(&cut);
    let _ = std::fs::remove_dir_all(&foreign);
}
